"""Where live poses go: the trajectory file as it grows (`TrajectoryFile`) and MAVLink
ODOMETRY back to the autopilot (`OdometrySender`, frames in `mavframes`). The Foxglove view
is `view.FoxgloveView`.

The file is written by a thread, so formatting and syncing to disk never delay a pose: the
pipeline hands over the rows collected since the last flush (at most `flush_s` apart), and
the thread appends them as complete lines, then fsyncs. A power cut loses at most that much.
"""

from __future__ import annotations

import io
import os
import queue
import threading
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import state as S
from ..errors import InputError
from ..estimator.odometry import rows_to_trajectory
from ..pose import Pose
from ..stream import Odometer
from ..trajectory import COV_COLUMNS, POSE_COLUMNS
from .mavframes import QUALITY_FLOW, QUALITY_PREDICTED, odometry_fields
from .reorder import Sample
from .source import Setup

Array = NDArray[np.float64]
FILE_FORMATS = ("csv", "tum")
# Flushes waiting for the writer thread at most: beyond, a replay faster than the disk waits
# for it (memory stays bounded); a live link's flushes, `flush_s` apart, never queue up.
QUEUED_FLUSHES = 8


class SinkBase:
    """No-op defaults for the `pipeline.Sink` protocol."""

    wants_samples = False

    def start(self, setup: Setup) -> None:
        """The estimator is starting with `setup`."""

    def pose(self, pose: Pose, received: float) -> None:
        """A new pose; `received`: the receipt time (perf_counter s) of its flow sample."""

    def sample(self, sample: Sample) -> None:
        """A sample was applied (only with `wants_samples`)."""

    def tick(self, now: float, odometer: Odometer, flow_silent: bool) -> None:
        """Called a few times a second (now: perf_counter s)."""

    def close(self) -> None:
        """The run is over: write out and release everything."""


def file_format(path: str | Path, fmt: str | None) -> str:
    """The live trajectory format for a file name: tum for --format tum, else csv; a format
    that cannot grow line by line (Parquet, bags) is refused."""
    fmt = fmt or ("csv" if Path(path).suffix.lower() != ".parquet" else "parquet")
    if fmt not in FILE_FORMATS:
        raise InputError(str(path), f"live output is csv, tum or .mcap, not {fmt}")
    return fmt


class TrajectoryFile(SinkBase):
    """The trajectory as CSV (every column `flowodom run` writes, and every extra) or TUM,
    appended at least every `flush_s` seconds and readable while it grows."""

    def __init__(self, path: str | Path, fmt: str, flush_s: float) -> None:
        self.path = Path(path)
        self.fmt = fmt
        self.flush_s = flush_s
        self._rows = np.empty((256, S.OUT_WIDTH))
        self._n = 0
        self._last_flush = -np.inf
        self._queue: queue.Queue[Array | None] = queue.Queue(maxsize=QUEUED_FLUSHES)
        self._error: OSError | None = None
        self._f: Any = None
        self._thread = threading.Thread(target=self._write_loop, name="flowodom-traj", daemon=True)

    def start(self, setup: Setup) -> None:
        """Open (truncate) the file only now that the estimator starts: a start-up that
        fails (a busy port, a bad URL, no flow ever) leaves an existing file as it was."""
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = self.path.open("wb")
        except OSError as e:
            raise InputError(str(self.path), f"cannot write: {e.strerror}") from None
        if self.fmt == "csv":
            names = [*POSE_COLUMNS, *COV_COLUMNS, *S.EXTRA_COLUMNS]
            self._f.write((",".join(names) + "\n").encode())
        self._thread.start()

    def pose(self, pose: Pose, received: float) -> None:
        if self._n == len(self._rows):
            self._rows = np.concatenate([self._rows, np.empty_like(self._rows)])
        self._rows[self._n] = pose.row
        self._n += 1

    def tick(self, now: float, odometer: Odometer, flow_silent: bool) -> None:
        if now - self._last_flush >= self.flush_s:
            self._last_flush = now
            self._hand_over()
        self._raise()

    def close(self) -> None:
        if self._f is None:
            return  # never started: nothing was opened
        try:
            self._hand_over()
            self._put(None)
        finally:
            self._thread.join()
        self._raise()

    def _hand_over(self) -> None:
        # A flush always syncs, rows or not: the header is on disk from the first second.
        self._put(self._rows[: self._n].copy())
        self._n = 0

    def _put(self, item: Array | None) -> None:
        """Queue `item` for the writer, waiting while it is behind; a writer that has
        stopped (a write failed) is reported, not waited for."""
        while True:
            self._raise()
            try:
                self._queue.put(item, timeout=0.2)
                return
            except queue.Full:
                if not self._thread.is_alive():
                    self._raise()
                    raise InputError(str(self.path), "the writer stopped") from None

    def _raise(self) -> None:
        if self._error is not None:
            raise InputError(str(self.path), f"cannot write: {self._error.strerror}")

    def _write_loop(self) -> None:
        f = self._f
        try:
            while (rows := self._queue.get()) is not None:
                if len(rows):
                    f.write(self._text(rows))
                f.flush()
                os.fsync(f.fileno())
        except OSError as e:
            self._error = e
        finally:
            try:
                f.close()  # flushes what is left: fails again on a full disk
            except OSError as e:
                self._error = self._error or e

    def _text(self, rows: Array) -> bytes:
        traj = rows_to_trajectory(rows)
        if self.fmt == "tum":
            buf = io.BytesIO()
            tum = np.column_stack([traj.t, traj.position, traj.quat_wxyz[:, [1, 2, 3, 0]]])
            np.savetxt(buf, tum, fmt="%.9f")
            return buf.getvalue()
        from ..io.tables import csv_rows

        lead = {"t": traj.t, **{n: traj.position[:, i] for i, n in enumerate("xyz")}}
        return csv_rows(lead, rows[:, S.OUT_Q :].astype(np.float32))


class OdometrySender(SinkBase):
    """MAVLink ODOMETRY at up to `rate_hz` (vehicle clock) over `connection` (pymavlink),
    with pose and twist covariance (the twist's variances from the noise densities over one
    flow interval, as the bag writer's); while the flow stream is silent the latest pose is sent
    with its covariance grown to the latest IMU time, at the same rate in wall-clock time."""

    def __init__(
        self, connection: Any, rate_hz: float, latency: Any = None, name: str = "--send-odometry"
    ) -> None:
        self.connection = connection
        self.name = name  # the link, in an error
        self.period = 1.0 / rate_hz
        self.latency = latency  # a status.Latency, or None
        self.sent = 0
        self.speed_density = self.gyro_density = 0.0
        self._last_t = -np.inf
        self._last_wall = -np.inf
        self._prev: Pose | None = None
        self._dt = self.period  # flow interval (s), for the twist's variance

    def start(self, setup: Setup) -> None:
        noise = setup.config["noise"]
        self.speed_density, self.gyro_density = noise["speed_density"], noise["gyro_density"]

    def pose(self, pose: Pose, received: float) -> None:
        if self._prev is not None and pose.t > self._prev.t:
            self._dt = pose.t - self._prev.t
        if pose.t - self._last_t >= self.period - 1e-9:
            self._send(pose, received)
        self._prev = pose

    def tick(self, now: float, odometer: Odometer, flow_silent: bool) -> None:
        if flow_silent and now - self._last_wall >= self.period:
            pose = odometer.pose_at(odometer.t_last)
            # Only newer than the last message: an autopilot drops older ones.
            if pose is not None and pose.t > self._last_t:
                self._send(pose, None, QUALITY_PREDICTED)

    def _send(self, pose: Pose, received: float | None, quality: int = QUALITY_FLOW) -> None:
        import time

        fields = odometry_fields(
            pose,
            self._prev,
            self.speed_density**2 / self._dt,
            self.gyro_density**2 / self._dt,
            quality,
        )
        try:
            self.connection.mav.odometry_send(**fields)
        except OSError as e:  # the network refused it (unreachable, no route): one line
            raise InputError(self.name, f"cannot send ODOMETRY: {e.strerror or e}") from None
        now = time.perf_counter()
        if received is not None and self.latency is not None:
            self.latency.add(now - received)
        self._last_t = pose.t
        self._last_wall = now
        self.sent += 1
