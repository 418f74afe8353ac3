"""Merging streams that arrive out of order and late: the reorder buffer and the height track.

A `Sample` is one measurement as a source delivers it, already in the project's units and
frames: (t s vehicle clock, kind, arrival number, values, receipt time s on
`time.perf_counter`). `ReorderBuffer` holds samples until the newest time stamp seen is
`max_latency_s` past them, then releases them in time order (ties in the batch order: IMU,
flow, wheels, stationary, reference, magnetometer, orientation; then in arrival order); a
sample older than the last one released is counted and dropped, never applied out of order.
"""

from __future__ import annotations

import heapq
import math
from collections import deque

import numpy as np

from .. import state as S
from ..checks import MIN_HEIGHT_M

# Sample kinds: the estimator's events first (their numbers are `state.EV_*`, which also
# orders ties as the batch run does), then the streams it does not take.
IMU, FLOW, WHEELS, STATIONARY = S.EV_IMU, S.EV_FLOW, S.EV_WHEELS, S.EV_STATIONARY
REFERENCE = S.EV_REFERENCE  # reference position: x y z ENU m (about the first GPS fix)
MAG = S.EV_MAG  # magnetometer: mx my mz uT, body FLU
# The vehicle's own attitude: qw qx qy qz body FLU to ENU, roll pitch yaw 1-sigma rad (NaN:
# not reported).
ORIENTATION = S.EV_ORIENTATION
HEIGHT = S.N_STREAMS  # a range finder's reading along the flow sensor's axis, m (NaN: no echo)
KIND_NAMES = ("imu", "flow", "wheels", "stationary", "reference", "mag", "orientation", "height")

# (t, kind, arrival, values, received)
Sample = tuple[float, int, int, tuple[float, ...], float]


class ReorderBuffer:
    """Holds samples for `max_latency_s` (vehicle clock) and releases them in time order."""

    def __init__(self, max_latency_s: float) -> None:
        self.max_latency_s = max_latency_s
        self._heap: list[Sample] = []
        self._newest = -math.inf  # newest time stamp seen (s)
        self._released = -math.inf  # time of the last sample released (s)
        self._last_of_kind = [-math.inf] * len(KIND_NAMES)
        self.dropped_late = [0] * len(KIND_NAMES)  # per kind: arrived after their time passed
        self.dropped_duplicate = [0] * len(KIND_NAMES)  # per kind: a time stamp seen twice

    def push(self, sample: Sample) -> None:
        """Take one sample; a sample older than the last released one is dropped (counted)."""
        t, kind = sample[0], sample[1]
        if t < self._released:
            self.dropped_late[kind] += 1
            return
        heapq.heappush(self._heap, sample)
        if t > self._newest:
            self._newest = t

    def pop_ready(self, out: list[Sample]) -> None:
        """Append to `out` every held sample at least `max_latency_s` older than the newest."""
        self._release(self._newest - self.max_latency_s, out)

    def flush(self, out: list[Sample]) -> None:
        """Release everything held (the end of the stream)."""
        self._release(math.inf, out)

    def _release(self, until: float, out: list[Sample]) -> None:
        heap = self._heap
        while heap and heap[0][0] <= until:
            sample = heapq.heappop(heap)
            t, kind = sample[0], sample[1]
            # A recorder that sends a sample twice: keep the first, as the file readers do.
            if t <= self._last_of_kind[kind]:
                self.dropped_duplicate[kind] += 1
                continue
            self._last_of_kind[kind] = t
            self._released = t
            out.append(sample)

    @property
    def held(self) -> int:
        """Samples waiting in the buffer."""
        return len(self._heap)


class HeightTrack:
    """The latest range readings (m) by time (s), for flow samples that carry no height of
    their own: the height at a flow time is interpolated between the readings around it and
    held beyond them, as the file readers fill a flow stream's heights."""

    def __init__(self, keep: int = 32) -> None:
        self._t: deque[float] = deque(maxlen=keep)
        self._h: deque[float] = deque(maxlen=keep)

    def add(self, t: float, height: float) -> None:
        """One reading; invalid ones (NaN, below `MIN_HEIGHT_M`: no echo) carry no height and
        are skipped."""
        if not height >= MIN_HEIGHT_M or not math.isfinite(height):
            return
        if self._t and t <= self._t[-1]:  # late or repeated: the readings stay sorted
            return
        self._t.append(t)
        self._h.append(height)

    def __bool__(self) -> bool:
        return bool(self._t)

    def at(self, t: float) -> float:
        """Height (m) at time t (s); NaN before any valid reading."""
        if not self._t:
            return math.nan
        return float(np.interp(t, self._t, self._h))
