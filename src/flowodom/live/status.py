"""What the live path tells its user: per-stream rates, drops, latency, the pose and its sigma.

`Latency` is a fixed log-spaced histogram (constant memory over any run) giving p50 and p99;
`Status` counts arrivals per stream, notices a stream that went silent for `stale_s` or for
STALE_INTERVALS of its own mean interval, whichever is longer (a stream published every few
seconds is not stale between its samples; once, and again when it comes back), and renders
the one-line status: redrawn in place within the terminal's width, or off a terminal (a pipe,
a CI log) printed as a line of its own every PIPE_EVERY_S.
"""

from __future__ import annotations

import math
import shutil
import sys
import time
from typing import TextIO

import numpy as np

from ..pose import Pose
from .reorder import KIND_NAMES

STALE_INTERVALS = 5.0
PIPE_EVERY_S = 5.0
# Each stream's name on the status line (KIND_NAMES' order), short: a MAVLink link's eight
# streams must leave room for the pose.
LABELS = ("imu", "flow", "whl", "stop", "ref", "mag", "ori", "rng")
CORE = (KIND_NAMES.index("imu"), KIND_NAMES.index("flow"))  # the streams a pose needs


class Latency:
    """Latencies (s) in a histogram of `per_decade` log-spaced bins from 1 us to 100 s."""

    def __init__(self, per_decade: int = 50) -> None:
        self._per_decade = per_decade
        self._counts = np.zeros(8 * per_decade + 2, dtype=np.int64)
        self.count = 0
        self.max = 0.0

    def add(self, seconds: float) -> None:
        """One latency (s)."""
        k = 0 if seconds <= 1e-6 else int((math.log10(seconds) + 6.0) * self._per_decade) + 1
        self._counts[min(k, len(self._counts) - 1)] += 1
        self.count += 1
        if seconds > self.max:
            self.max = seconds

    def quantile(self, q: float) -> float:
        """The q-quantile (s) to the histogram's resolution (the bin's geometric middle;
        NaN before any latency was added)."""
        if self.count == 0:
            return math.nan
        k = int(np.searchsorted(np.cumsum(self._counts), q * self.count, side="left"))
        if k == 0:
            return 1e-6
        return float(10.0 ** ((k - 0.5) / self._per_decade - 6.0))


class Status:
    """Counters and the status line of a live run (wall-clock times in s, `perf_counter`)."""

    def __init__(self, stale_s: float, out: TextIO | None = None, tty: bool = True) -> None:
        self.stale_s = stale_s
        self.out = out
        self.tty = tty
        self._printed = -math.inf  # when the last line went to a pipe (perf_counter s)
        n = len(KIND_NAMES)
        self.arrived = [0] * n
        self._first_arrival = [math.nan] * n
        self.invalid = [0] * n  # refused by the source (non-finite, out of range, no height)
        self._last_arrival = [math.nan] * n
        self._stale = [False] * n
        self._window = ([0] * n, math.nan)  # arrivals at the start of the rate window
        self.rates = [0.0] * n  # Hz, over the last rate window
        self.pose_latency = Latency()
        self.odometry_latency = Latency()
        self.events: list[str] = []  # notices not yet shown (stale, back, errors)
        self._line_len = 0

    def arrival(self, kind: int, now: float) -> None:
        """A sample of `kind` arrived at `now`."""
        self.arrived[kind] += 1
        if self._stale[kind]:
            gap = now - self._last_arrival[kind]
            self._stale[kind] = False
            self.events.append(f"{KIND_NAMES[kind]} back after {gap:.1f} s")
        if self.arrived[kind] == 1:
            self._first_arrival[kind] = now
        self._last_arrival[kind] = now

    def stale_after(self, kind: int) -> float:
        """How long (s) stream `kind` may be silent before it is stale: `stale_s`, or
        STALE_INTERVALS of its mean interval so far when that is longer (inf before its
        second sample: a stream heard once has no rate to miss)."""
        n = self.arrived[kind]
        if n < 2:
            return math.inf
        mean = (self._last_arrival[kind] - self._first_arrival[kind]) / (n - 1)
        return max(self.stale_s, STALE_INTERVALS * mean)

    def check(self, now: float) -> None:
        """Rates over the last second and streams gone silent (each reported once)."""
        counts, since = self._window
        if math.isnan(since):
            self._window = (list(self.arrived), now)
        elif now - since >= 1.0:
            self.rates = [
                (a - c) / (now - since) for a, c in zip(self.arrived, counts, strict=True)
            ]
            self._window = (list(self.arrived), now)
        for k, last in enumerate(self._last_arrival):
            if not self._stale[k] and now - last > self.stale_after(k):
                self._stale[k] = True
                self.events.append(f"{KIND_NAMES[k]} silent for {now - last:.1f} s")

    def stale(self, kind: int) -> bool:
        """Whether stream `kind` is silent (heard from before, not for `stale_s`)."""
        return self._stale[kind]

    def line(self, pose: Pose | None, dropped: int, held: int, width: int = 1000) -> str:
        """The one-line status within `width` characters: the pose and its sigma first, then
        rates per stream (`LABELS`), drops, latency. What does not fit is left out, least
        needed first: the latency, the rates of the streams beyond the IMU and the flow that
        are not stale (the last first), the drops, the remaining rates."""
        where = "pose -"
        if pose is not None:
            x, y, z = pose.position
            sigma = math.sqrt(max(pose.cov[0, 0] + pose.cov[1, 1], 0.0))
            where = f"t {pose.t:.1f} s  {x:.2f} {y:.2f} {z:.2f} m +-{sigma:.2f}"
        shown = [k for k in range(len(KIND_NAMES)) if self.arrived[k]]
        p50, p99 = self.pose_latency.quantile(0.5), self.pose_latency.quantile(0.99)
        lat = f"lat {p50 * 1e3:.2f}/{p99 * 1e3:.2f} ms" if p50 == p50 else ""
        drops = f"drop {dropped + sum(self.invalid)} held {held}"
        optional = [k for k in reversed(shown) if k not in CORE and not self._stale[k]]
        while True:
            rates = " ".join(
                f"{LABELS[k]} {self.rates[k]:.0f}{' STALE' if self._stale[k] else ''}"
                for k in shown
            )
            parts = [where, f"{rates} Hz" if rates else "", drops, lat]
            text = " | ".join(p for p in parts if p)
            if len(text) <= width:
                return text
            if lat:
                lat = ""
            elif optional:
                shown.remove(optional.pop(0))
            elif drops:
                drops = ""
            elif shown:
                shown = []
            else:
                return text[:width]

    def show(self, pose: Pose | None, dropped: int, held: int) -> None:
        """Print the notices on lines of their own, then redraw the status line in place."""
        if self.out is None:
            self.events.clear()
            return
        if not self.tty:
            for e in self.events:
                self.out.write(f"flowodom: {e}\n")
            self.events.clear()
            now = time.perf_counter()
            if now - self._printed >= PIPE_EVERY_S:
                self.out.write(f"flowodom: {self.line(pose, dropped, held)}\n")
                self._printed = now
            self.out.flush()
            return
        for e in self.events:
            self.out.write("\r" + " " * self._line_len + "\r" + f"flowodom: {e}\n")
        self.events.clear()
        # One column short of the width: a full line would wrap on some terminals.
        text = self.line(pose, dropped, held, shutil.get_terminal_size().columns - 1)
        pad = max(self._line_len - len(text), 0)
        self.out.write("\r" + text + " " * pad)
        self.out.flush()
        self._line_len = len(text)

    def finish(self) -> None:
        """End the status line (the terminal's next output starts on a line of its own)."""
        if self.out is not None and self.tty and self._line_len:
            self.out.write("\n")
            self.out.flush()
            self._line_len = 0


def terminal(stale_s: float) -> Status:
    """The status of a live run on stderr when it is a terminal, a line redrawn in place;
    elsewhere (logs, pipes) only the summary at the end (a `Status(stale_s, out, tty=False)`
    prints a line every PIPE_EVERY_S instead)."""
    return Status(stale_s, sys.stderr if sys.stderr.isatty() else None)
