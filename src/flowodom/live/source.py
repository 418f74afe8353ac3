"""Where live samples come from: a replayed log (`ReplaySource`) or a MAVLink link
(`mavlink.MavlinkSource`). Both deliver `reorder.Sample`s in the project's units and frames and
say how to start the estimator (`Setup`); everything after them is one path (`pipeline`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from ..config import Config, for_log, show
from ..estimator.merge import aid_tables
from ..flowlag import timed
from ..log import Log
from ..stream import Odometer
from .reorder import FLOW, IMU, MAG, ORIENTATION, REFERENCE, STATIONARY, WHEELS, Sample

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Setup:
    """How the estimator starts: its configuration and a factory for the Odometer (with the
    start pose; its argument is the `history` to keep), once the source knows them;
    `geodetic_origin` (lat deg, lon deg, alt m) anchors the reference's ENU frame."""

    config: Config
    odometer: Callable[[int], Odometer]
    geodetic_origin: tuple[float, float, float] | None = None


class Source(Protocol):
    """A stream of samples: `poll` returns what arrived (maybe nothing) within `timeout` s,
    None once the stream has ended; `setup` is None until the estimator can start."""

    name: str

    def poll(self, timeout: float) -> list[Sample] | None: ...

    def setup(self) -> Setup | None: ...

    def close(self) -> None: ...


def check_replay(config: Config) -> None:
    """A ConfigError for what a replay cannot do: `speed.scale = 'batch'` and
    `reference.use_attitude` are post hoc (they need the whole log: `flowodom run`)."""
    for key, post_hoc in (("speed.scale", "batch"), ("reference.use_attitude", True)):
        section, name = key.split(".")
        if config[section][name] == post_hoc:
            message = f"live: {key} = {show(post_hoc)} is post hoc (use flowodom run)"
            raise config.error(key, message)


class ReplaySource:
    """A log's samples in time order, delivered at `rate` times real time (math.inf: as fast
    as they are taken). Each sample's receipt time is when it is due (rate-limited) or taken
    (as fast as possible), so latency counts from there.

    The estimator starts as `Odometer.for_log(log, config)` does, so a replay gives the
    batch run's numbers (`flowodom run LOG`).
    """

    BLOCK = 4096  # samples turned into Python values at a time (bounded memory)

    def __init__(self, log: Log, config: Config, rate: float = math.inf) -> None:
        if not rate > 0.0:
            raise ValueError(f"replay rate {rate!r} must be > 0")
        check_replay(config)
        self.name = log.source
        self.rate = rate
        self._setup = Setup(
            config,
            lambda history: Odometer.for_log(log, config, history=history),
            log.reference.geodetic_origin if log.reference is not None else None,
        )
        # The flow at its stamps minus [flow] time_offset_s and the lag found in the log, as
        # the batch run and `Odometer.for_log` take it (the log's own settings under `config`).
        self._tables, times, kinds = _streams(timed(for_log(log, config), log)[1])
        # Every sample's time, kind and row in its stream, in the order the batch run merges
        # them (time, then kind); the values are fetched a block at a time.
        order = np.lexsort((kinds, times))
        self._t = times[order]
        self._kind = kinds[order]
        self._row = _rows_within(kinds)[order]
        self._next = 0
        self._block: list[Sample] = []
        self._at = 0
        self._t0 = float(self._t[0]) if len(self._t) else 0.0
        self._wall0 = math.nan

    def setup(self) -> Setup:
        return self._setup

    def poll(self, timeout: float) -> list[Sample] | None:
        if self._at == len(self._block):
            if self._next == len(self._t):
                return None
            self._fill()
        now = time.perf_counter()
        if math.isnan(self._wall0):
            self._wall0 = now
        if math.isinf(self.rate):
            sample = self._block[self._at]
            self._at += 1
            return [(sample[0], sample[1], sample[2], sample[3], now)]
        out: list[Sample] = []
        while self._at < len(self._block):
            s = self._block[self._at]
            due = self._wall0 + (s[0] - self._t0) / self.rate
            if due > now:
                if not out:
                    time.sleep(min(due - now, timeout))
                break
            out.append((s[0], s[1], s[2], s[3], due))
            self._at += 1
        return out

    def close(self) -> None:
        self._block = []

    def _fill(self) -> None:
        a, b = self._next, min(self._next + self.BLOCK, len(self._t))
        kinds, rows = self._kind[a:b], self._row[a:b]
        values: list[tuple[float, ...]] = [()] * (b - a)
        for kind, table in enumerate(self._tables):
            where = np.flatnonzero(kinds == kind)
            if len(where):
                for p, v in zip(where.tolist(), table[rows[where]].tolist(), strict=True):
                    values[p] = tuple(v)
        times = self._t[a:b].tolist()
        self._block = [
            (t, int(k), a + i, v, 0.0)
            for i, (t, k, v) in enumerate(zip(times, kinds.tolist(), values, strict=True))
        ]
        self._at = 0
        self._next = b


def _streams(log: Log) -> tuple[list[Array], Array, NDArray[np.int64]]:
    """Each kind's value table (indexed by kind), and every sample's time and kind."""
    empty = np.empty((0, 1))
    f, w, s, r = log.flow, log.wheels, log.stationary, log.reference
    # The aids' payloads as the batch run's merge takes them (sigmas not reported: 0).
    m_t, m_d, o_t, o_d = aid_tables(log)
    tables = [
        np.column_stack([log.imu.gyro, log.imu.accel]),
        np.column_stack([f.v, f.height, f.quality]),
        w.speed if w is not None else empty,
        s.stationary.astype(np.float64)[:, None] if s is not None else empty,
        r.position if r is not None else empty,
        m_d,
        o_d,
    ]
    stamps = [
        (IMU, log.imu.t),
        (FLOW, f.t),
        (WHEELS, w.t if w is not None else np.empty(0)),
        (STATIONARY, s.t if s is not None else np.empty(0)),
        (REFERENCE, r.t if r is not None else np.empty(0)),
        (MAG, m_t),
        (ORIENTATION, o_t),
    ]
    times = np.concatenate([t for _, t in stamps])
    kinds = np.concatenate([np.full(len(t), k, dtype=np.int64) for k, t in stamps])
    return tables, times, kinds


def _rows_within(kinds: NDArray[np.int64]) -> NDArray[np.int64]:
    """Each sample's row in its own stream, for `kinds` concatenated stream by stream."""
    starts = np.flatnonzero(np.r_[True, kinds[1:] != kinds[:-1]])
    counts = np.diff(np.r_[starts, len(kinds)])
    return np.arange(len(kinds)) - np.repeat(starts, counts)
