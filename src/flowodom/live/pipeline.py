"""The one live path: source -> reorder buffer -> streaming estimator -> sinks.

Replay and MAVLink differ only in their source. Samples are merged in time order by the
reorder buffer, held until the source knows how to start the estimator (`Setup`), fed to one
`Odometer` (the batch run's compiled step, one sample at a time), and every new pose goes to
the sinks (trajectory file, MAVLink ODOMETRY, Foxglove view) as soon as it exists. A few times
a second the status line is redrawn, silent streams are noticed and the sinks get a `tick`
(file flushes, ODOMETRY during a flow outage).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Protocol

from ..checks import MIN_HEIGHT_M
from ..config import Config
from ..errors import InputError, SplitError
from ..pose import Pose
from ..stream import Odometer
from .reorder import (
    FLOW,
    HEIGHT,
    IMU,
    MAG,
    ORIENTATION,
    REFERENCE,
    STATIONARY,
    WHEELS,
    HeightTrack,
    ReorderBuffer,
)
from .reorder import Sample as Sample
from .source import Setup, Source
from .status import Status

TICK_S = 0.1  # wall-clock period of the status line, stale checks and sink ticks
MAX_PENDING = 100_000  # samples held while the source cannot yet say how to start
# Poses the odometer keeps: those it makes at once when its start-up window (the first
# initial.accel_window_s of samples, for the tilt) is released must all reach the sinks.
START_HISTORY = 8192


def warm_up() -> None:
    """Load the streaming estimator's compiled code now (a second or more from numba's cache),
    before a link is opened: samples arriving meanwhile would wait in, or overflow, the
    socket's buffer."""
    odo = Odometer({"initial": {"attitude": "config"}, "speed": {"scale": "none"}})
    odo.add_imu(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 9.8))
    odo.add_flow(0.01, 0.1, 0.0, 0.3)
    odo.pose_at(0.02)


class Sink(Protocol):
    """Where poses go. `pose` gets each new pose with the receipt time (`perf_counter` s) of
    the flow sample that made it; `sample` every sample applied when `wants_samples`;
    `tick` is called a few times a second with the odometer and the flow stream's state."""

    wants_samples: bool

    def start(self, setup: Setup) -> None: ...

    def pose(self, pose: Pose, received: float) -> None: ...

    def sample(self, sample: Sample) -> None: ...

    def tick(self, now: float, odometer: Odometer, flow_silent: bool) -> None: ...

    def close(self) -> None: ...


@dataclass
class Summary:
    """What a live run did: poses made, samples per stream, drops, latency (s)."""

    poses: int
    arrived: list[int]
    dropped_late: list[int]
    dropped_duplicate: list[int]
    invalid: list[int]
    pose_p50: float
    pose_p99: float
    odometry_p50: float
    odometry_p99: float
    ended: str  # "end of stream", "stopped"
    warnings: tuple[str, ...] = ()  # the Odometer's (gaps, clipped IMU, ...), as run's
    notes: tuple[str, ...] = ()  # the Odometer's (the flow's timing, the attitude's sources)


class Pipeline:
    """Runs a source through the estimator into sinks until the source ends or `stop` is set."""

    def __init__(
        self, source: Source, sinks: list[Sink], config: Config, status: Status | None = None
    ) -> None:
        live = config["live"]
        self.source = source
        self.sinks = sinks
        self.status = status or Status(live["stale_s"])
        self.buffer = ReorderBuffer(live["max_latency_s"])
        self.heights = HeightTrack()
        self.odometer: Odometer | None = None
        self.poses = 0
        self._pending: deque[Sample] = deque(maxlen=MAX_PENDING)
        self._ready: list[Sample] = []
        self._samplers = [s for s in sinks if s.wants_samples]
        self.refused = 0  # samples the odometer refused (out of range, time going back)
        self._first_refusal = ""

    def run(self, stop: threading.Event | None = None) -> Summary:
        """Process until the stream ends (or `stop` is set); closes the source and every sink
        whatever happens."""
        stop = stop or threading.Event()
        ended = "stopped"
        next_tick = time.perf_counter()
        try:
            while not stop.is_set():
                samples = self.source.poll(TICK_S)
                if samples is None:
                    ended = "end of stream"
                    break
                for s in samples:
                    self._arrive(s)
                now = time.perf_counter()
                if now >= next_tick:
                    self._tick(now)
                    next_tick = now + TICK_S
            self.buffer.flush(self._ready)
            self._apply()
            self._tick(time.perf_counter())
        finally:
            self.status.finish()
            self.source.close()
            for sink in self.sinks:
                sink.close()
        st = self.status
        return Summary(
            self.poses,
            list(st.arrived),
            list(self.buffer.dropped_late),
            list(self.buffer.dropped_duplicate),
            list(st.invalid),
            st.pose_latency.quantile(0.5),
            st.pose_latency.quantile(0.99),
            st.odometry_latency.quantile(0.5),
            st.odometry_latency.quantile(0.99),
            ended,
            (*self._source_warnings(), *(() if self.odometer is None else self.odometer.warnings)),
            () if self.odometer is None else self.odometer.notes,
        )

    def _source_warnings(self) -> list[str]:
        """What the source said (a clock reset) and the samples the odometer refused."""
        out = list(getattr(self.source, "warnings", ()))
        if self.refused:
            out.append(
                f"{self.source.name}: {self.refused} sample(s) refused and skipped, the run "
                f"going on without them; the first: {self._first_refusal}"
            )
        return out

    def _arrive(self, s: Sample) -> None:
        self.status.arrival(s[1], s[4])
        if s[1] == HEIGHT:
            # Range readings fill in flow heights on release; they are not estimator events.
            self.heights.add(s[0], s[3][0])
            return
        self.buffer.push(s)
        self.buffer.pop_ready(self._ready)
        if self._ready:
            self._apply()

    def _start(self) -> bool:
        setup = self.source.setup()
        if setup is None:
            return False
        for sink in self.sinks:
            sink.start(setup)
        self.odometer = setup.odometer(START_HISTORY)
        return True

    def _apply(self) -> None:
        ready, self._ready = self._ready, []
        if self.odometer is None:
            self._pending.extend(ready)
            if not self._start():
                return
            ready, self._pending = list(self._pending), deque(maxlen=MAX_PENDING)
        odo = self.odometer
        assert odo is not None
        for s in ready:
            try:
                made = self._feed(odo, s)
            except SplitError:
                raise  # gaps.on_split = error: every later sample would be refused too
            except InputError as e:
                # One bad packet costs its sample, never the run (the odometer is as if it
                # had not come): counted, and the first said in the run's warnings.
                self.status.invalid[s[1]] += 1
                self.refused += 1
                self._first_refusal = self._first_refusal or str(e)
                continue
            if made is None:
                continue
            if made:
                self._emit(odo, s[4])
            for sink in self._samplers:
                sink.sample(s)

    def _feed(self, odo: Odometer, s: Sample) -> bool | None:
        """One sample into the odometer: whether it made a pose, None when it was unusable
        (a flow sample without a height); InputError when the odometer refused it."""
        t, kind, values = s[0], s[1], s[3]
        if kind == IMU:
            odo.add_imu(t, values[:3], values[3:])
        elif kind == FLOW:
            height = values[2]
            if math.isnan(height):
                height = self.heights.at(t)
            if not height >= MIN_HEIGHT_M:
                self.status.invalid[FLOW] += 1
                return None
            return odo.add_flow(t, values[0], values[1], height, values[3]) is not None
        elif kind == WHEELS:
            odo.add_wheels(t, values)
        elif kind == STATIONARY:
            odo.add_stationary(t, values[0] > 0.5)
        elif kind == REFERENCE:
            odo.add_reference(t, values[:3])
        elif kind == MAG:
            odo.add_mag(t, values)
        elif kind == ORIENTATION:
            odo.add_orientation(t, values[:4], values[4:])
        else:
            raise ValueError(f"{self.source.name}: unknown sample kind {kind}")
        return False

    def _emit(self, odo: Odometer, received: float) -> None:
        """Every pose the last sample made to the sinks: one, or the start-up window's."""
        count = odo.count
        new = count - self.poses
        poses = [odo.pose] if new == 1 else odo.latest(new)
        if len(poses) < new:
            raise InputError(self.source.name, f"{new - len(poses)} poses lost at the start")
        for pose in poses:
            assert pose is not None
            for sink in self.sinks:
                sink.pose(pose, received)
        self.poses = count
        self.status.pose_latency.add(time.perf_counter() - received)

    def _tick(self, now: float) -> None:
        st = self.status
        st.check(now)
        odo = self.odometer
        pose = None
        if odo is not None:
            silent = st.stale(FLOW)
            for sink in self.sinks:
                sink.tick(now, odo, silent)
            pose = odo.pose_at(odo.t_last) if silent else odo.pose
        dropped = sum(self.buffer.dropped_late) + sum(self.buffer.dropped_duplicate)
        st.show(pose, dropped, self.buffer.held)
