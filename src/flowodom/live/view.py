"""The live Foxglove view (`flowodom live --view`), and the same channels recorded to MCAP.

Channels (layout: docs/live-layout.json): `/flowodom/pose` (FrameTransform odom -> base_link),
`/flowodom/path` (PosesInFrame, the path so far, thinned to a point every `PATH_STEP_M`),
`/flowodom/covariance` (SceneUpdate: the horizontal 3-sigma ellipse), `/flowodom/state`
(JSON: position and its sigmas, speed, scale, stationary), `/flowodom/imu` and
`/flowodom/flow` (JSON: the raw values), `/flowodom/reference` (JSON: the reference
position). Each is published at up to `live.view_rate_hz` in the vehicle's time, so the view
never slows the estimator. Time stamps are the vehicle clock in ns.
"""

from __future__ import annotations

import math
import os
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from .. import state as S
from ..errors import InputError
from ..pose import Pose
from ..stream import Odometer
from .reorder import FLOW, IMU, REFERENCE, Sample
from .sink import SinkBase
from .source import Setup

PATH_STEP_M = 0.1  # the path keeps a point every this far
PATH_POINTS = 5000  # and at most this many (the latest)
FRAME_WORLD, FRAME_BODY = "odom", "base_link"


class FoxgloveView(SinkBase):
    """Publishes the pose, path, covariance ellipse, state plots and raw values to a Foxglove
    WebSocket server (`host`:`port`) and/or an MCAP file (`record`)."""

    wants_samples = True

    def __init__(
        self,
        rate_hz: float,
        *,
        host: str | None = None,
        port: int = 8765,
        record: str | Path | None = None,
        flush_s: float = 1.0,
    ) -> None:
        import foxglove
        from foxglove.channels import FrameTransformChannel, PosesInFrameChannel, SceneUpdateChannel

        self._fg = foxglove
        self.period = 1.0 / rate_hz
        self.flush_s = flush_s
        self.context = foxglove.Context()
        ctx = self.context
        self.server = None
        self._file: Any = None
        self._mcap: Any = None
        if host is not None:
            try:
                self.server = foxglove.start_server(
                    name="flowodom", host=host, port=port, context=ctx
                )
            except Exception as e:  # the SDK raises its own error types for a taken port
                raise InputError(
                    f"{host}:{port}", f"cannot start the Foxglove server: {e}"
                ) from None
        self._record = record
        self.pose_channel = FrameTransformChannel("/flowodom/pose", context=ctx)
        self.path_channel = PosesInFrameChannel("/flowodom/path", context=ctx)
        self.ellipse_channel = SceneUpdateChannel("/flowodom/covariance", context=ctx)
        self.state_channel = foxglove.Channel("/flowodom/state", context=ctx)
        self.imu_channel = foxglove.Channel("/flowodom/imu", context=ctx)
        self.flow_channel = foxglove.Channel("/flowodom/flow", context=ctx)
        self.reference_channel = foxglove.Channel("/flowodom/reference", context=ctx)
        self._path: deque[Any] = deque(maxlen=PATH_POINTS)
        self._path_last = np.full(3, np.inf)
        self._next = {"pose": -math.inf, IMU: -math.inf, FLOW: -math.inf}
        self._last_flush = -math.inf
        self.published = 0

    def start(self, setup: Setup) -> None:
        """Open (truncate) the MCAP file only now that the estimator starts, so a start-up
        that fails leaves an existing file as it was."""
        if self._record is None:
            return
        from foxglove.mcap import MCAPWriteOptions

        try:
            self._file = Path(self._record).open("wb")
        except OSError as e:
            raise InputError(str(self._record), f"cannot write: {e.strerror}") from None
        # Unchunked: every flushed message is readable while the file grows.
        options = MCAPWriteOptions(use_chunks=False, compression=None)
        self._mcap = self._fg.open_mcap(self._file, context=self.context, writer_options=options)

    @property
    def port(self) -> int | None:
        """The server's port (the one given, or the one picked for port 0)."""
        return None if self.server is None else int(self.server.port)

    def pose(self, pose: Pose, received: float) -> None:
        if pose.t < self._next["pose"]:
            return
        self._next["pose"] = pose.t + self.period
        m = self._fg.messages
        ns = int(round(pose.t * 1e9))
        stamp = m.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)
        x, y, z = (float(v) for v in pose.position)
        qw, qx, qy, qz = (float(v) for v in pose.quat_wxyz)
        quat = m.Quaternion(x=qx, y=qy, z=qz, w=qw)
        self.pose_channel.log(
            m.FrameTransform(
                timestamp=stamp,
                parent_frame_id=FRAME_WORLD,
                child_frame_id=FRAME_BODY,
                translation=m.Vector3(x=x, y=y, z=z),
                rotation=quat,
            ),
            log_time=ns,
        )
        if np.linalg.norm(pose.position - self._path_last) >= PATH_STEP_M:
            self._path_last = pose.position.copy()
            self._path.append(m.Pose(position=m.Vector3(x=x, y=y, z=z), orientation=quat))
            self.path_channel.log(
                m.PosesInFrame(timestamp=stamp, frame_id=FRAME_WORLD, poses=list(self._path)),
                log_time=ns,
            )
        self.ellipse_channel.log(_ellipse(m, stamp, pose), log_time=ns)
        row = pose.row
        cov = pose.cov
        self.state_channel.log(
            {
                "t": pose.t,
                "x": x,
                "y": y,
                "z": z,
                "yaw_deg": math.degrees(float(pose.rpy[2])),
                "sigma_x": math.sqrt(max(cov[0, 0], 0.0)),
                "sigma_y": math.sqrt(max(cov[1, 1], 0.0)),
                "sigma_yaw_deg": math.degrees(math.sqrt(max(cov[5, 5], 0.0))),
                "speed": pose.speed,
                "scale": _number(row[S.OUT_SCALE]),
                "scale_std": _number(row[S.OUT_SCALE_STD]),
                "stationary": _number(row[S.OUT_STATIONARY]),
            },
            log_time=ns,
        )
        self.published += 1

    def sample(self, sample: Sample) -> None:
        t, kind, v = sample[0], sample[1], sample[3]
        if kind == REFERENCE:
            self.reference_channel.log({"t": t, "x": v[0], "y": v[1], "z": v[2]})
            return
        if kind not in (IMU, FLOW) or t < self._next[kind]:
            return
        self._next[kind] = t + self.period
        ns = int(round(t * 1e9))
        # The samples' values are the estimator's event payloads (`state.IMU_*`, `FLOW_*`).
        if kind == IMU:
            g, a = S.IMU_GYRO, S.IMU_ACCEL
            imu = {"t": t, "gyro": list(v[g : g + 3]), "accel": list(v[a : a + 3])}
            self.imu_channel.log(imu, log_time=ns)
        else:
            vx, vy = v[S.FLOW_V], v[S.FLOW_V + 1]
            flow = {"t": t, "vx": vx, "vy": vy, "height": _number(v[S.FLOW_H])}
            self.flow_channel.log({**flow, "quality": _number(v[S.FLOW_QUALITY])}, log_time=ns)

    def tick(self, now: float, odometer: Odometer, flow_silent: bool) -> None:
        if self._mcap is not None and now - self._last_flush >= self.flush_s:
            self._last_flush = now
            self._mcap.flush()
            assert self._file is not None
            os.fsync(self._file.fileno())

    def close(self) -> None:
        if self._mcap is not None:
            self._mcap.close()
            self._mcap = None
        if self._file is not None:
            self._file.close()
            self._file = None
        if self.server is not None:
            self.server.stop()
            self.server = None


def _number(v: float) -> float | None:
    """A value for JSON: NaN (not reported) as null."""
    return None if math.isnan(v) else float(v)


def _ellipse(m: Any, stamp: Any, pose: Pose) -> Any:
    """The horizontal 3-sigma covariance ellipse as a flat ellipsoid at the pose."""
    vals, vecs = np.linalg.eigh(pose.cov[:2, :2])
    a, b = (3.0 * math.sqrt(max(float(v), 0.0)) for v in vals[::-1])
    angle = math.atan2(float(vecs[1, 1]), float(vecs[0, 1]))  # the major axis
    x, y, z = (float(v) for v in pose.position)
    sphere = m.SpherePrimitive(
        pose=m.Pose(
            position=m.Vector3(x=x, y=y, z=z),
            orientation=m.Quaternion(x=0.0, y=0.0, z=math.sin(angle / 2), w=math.cos(angle / 2)),
        ),
        size=m.Vector3(x=2 * a, y=2 * b, z=0.01),
        color=m.Color(r=0.2, g=0.6, b=1.0, a=0.35),
    )
    entity = m.SceneEntity(timestamp=stamp, frame_id=FRAME_WORLD, id="covariance", spheres=[sphere])
    return m.SceneUpdate(entities=[entity])
