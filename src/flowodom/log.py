"""The validated `Log`: one array-backed stream per sensor, in SI units and the project's frames.

Frames: body x forward, y left, z up; world ENU. Time `t` in seconds (float64), strictly increasing.
Every reader builds these streams and calls `Log.validate()`; estimators only ever see a valid Log.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .checks import (
    ACCEL,
    ANGULAR_FLOW,
    GYRO,
    HEIGHT,
    IMU_NAMES,
    MAG,
    MAG_NAMES,
    METRIC_FLOW,
    MIN_HEIGHT_M,
    POSITION,
    WHEEL_SPEED,
    Array,
    Origin,
    accel_check,
    check_blocks,
    check_finite,
    check_quaternions,
    check_time,
    height_check,
    height_problem,
    mag_median,
    quality_problem,
    unknown_origin,
)

# One chunk of a stream, as a reader hands it on (`io.logdir.read_log_dir_chunks`) and the
# merge takes it (`estimator.merge`): its times (s), its payload tables (imu: gyro, accel;
# flow: vx vy height quality [+ batch scale, reference attitude]; wheels: speeds; stationary:
# flag; reference: position), each (n, w) float64 C-contiguous, and the index of its first
# sample in the stream.
Chunk = tuple[Array, tuple[Array, ...], int]


@dataclass(frozen=True)
class ImuStream:
    """Gyro `gyro` (N, 3) rad/s and accelerometer `accel` (N, 3) m/s^2 (specific force),
    body frame."""

    t: Array
    gyro: Array
    accel: Array
    origin: Origin = field(default_factory=lambda: unknown_origin("imu"))

    def validate(self, units: bool = True) -> None:
        """Every check; `units=False` leaves out the unit check (`accel_check`), for a
        stream read in chunks that makes it over the whole stream."""
        o = self.origin
        check_time(self.t, o)
        check_finite(self.gyro, o, ("gx", "gy", "gz"))
        check_finite(self.accel, o, ("ax", "ay", "az"))
        GYRO.check(self.gyro, o, IMU_NAMES[:3])
        ACCEL.check(self.accel, o, IMU_NAMES[3:])
        if units:
            check_blocks(accel_check(o), np.linalg.norm(self.accel, axis=1))


@dataclass(frozen=True)
class FlowStream:
    """Optical flow.

    `kind == "metric"`: `v` (N, 2) is the sensor's velocity over the ground in its own frame, m/s
    (the paper's unit). `kind == "angular"`: `v` is image-motion rate about the sensor's x and y
    axes in rad/s (PMW3901-style sensors), turned into metric velocity by `speed.py`.
    `height` (N,) is the distance to the ground along the optical axis, m; `quality` (N,) is the
    sensor's tracking quality from 0 (lost) to 1 (best), all NaN when not reported.
    """

    t: Array
    v: Array
    height: Array
    quality: Array
    kind: str = "metric"
    origin: Origin = field(default_factory=lambda: unknown_origin("flow"))

    def validate(self, units: bool = True) -> None:
        """Every check; `units=False` leaves out the unit check (`height_check`), for a
        stream read in chunks that makes it over the whole stream."""
        o = self.origin
        check_time(self.t, o)
        check_finite(self.v, o, ("vx", "vy") if self.kind == "metric" else ("wx", "wy"))
        check_finite(self.height[:, None], o, ("height",))
        bad = np.flatnonzero(self.height < MIN_HEIGHT_M)
        if bad.size:
            raise o.error(height_problem(self.height[bad[0]]), int(bad[0]), "height")
        if units:
            check_blocks(height_check(o), self.height)
        HEIGHT.check(self.height[:, None], o, ("height",))
        if self.kind == "metric":
            METRIC_FLOW.check(self.v, o, ("vx", "vy"))
        elif self.kind == "angular":
            ANGULAR_FLOW.check(self.v, o, ("wx", "wy"))
        else:
            raise o.error(f"unknown flow kind '{self.kind}' (metric or angular)")
        self._check_quality()

    def _check_quality(self) -> None:
        """Quality is reported for every sample or for none (all NaN), within 0..1."""
        q, o = self.quality, self.origin
        missing = np.isnan(q)
        if missing.all():
            return
        if missing.any():
            i = int(np.flatnonzero(missing)[0])
            raise o.error("quality is missing (a stream reports it for every sample)", i, "quality")
        out = np.flatnonzero(~((q >= 0.0) & (q <= 1.0)))
        if out.size:
            i = int(out[0])
            raise o.error(str(quality_problem(q[i])), i, "quality")


@dataclass(frozen=True)
class WheelStream:
    """Wheel surface speeds `speed` (N, W) m/s, forward positive; `names` labels the W wheels."""

    t: Array
    speed: Array
    names: tuple[str, ...]
    origin: Origin = field(default_factory=lambda: unknown_origin("wheels"))

    def validate(self) -> None:
        o = self.origin
        check_time(self.t, o)
        if self.speed.shape[1] < 1:
            raise o.error("needs at least one wheel column after t")
        if self.speed.shape[1] > 8:
            raise o.error(f"{self.speed.shape[1]} wheels given; at most 8 are supported")
        check_finite(self.speed, o, self.names)
        WHEEL_SPEED.check(self.speed, o, self.names)


@dataclass(frozen=True)
class StationaryStream:
    """The vehicle's own knowledge that it is parked: `stationary` (N,) bool from time t on."""

    t: Array
    stationary: NDArray[np.bool_]
    origin: Origin = field(default_factory=lambda: unknown_origin("stationary"))

    def validate(self) -> None:
        check_time(self.t, self.origin)


@dataclass(frozen=True)
class ReferenceStream:
    """Reference pose (GPS-INS, motion capture): `position` (N, 3) ENU m, `quat` (N, 4) qw qx qy qz
    body-to-world or None. `geodetic_origin` is (lat deg, lon deg, alt m) when converted from
    geodetic coordinates."""

    t: Array
    position: Array
    quat: Array | None = None
    geodetic_origin: tuple[float, float, float] | None = None
    origin: Origin = field(default_factory=lambda: unknown_origin("reference"))

    def validate(self) -> None:
        o = self.origin
        check_time(self.t, o)
        check_finite(self.position, o, ("x", "y", "z"))
        POSITION.check(self.position, o, ("x", "y", "z"))
        if self.quat is not None:
            check_quaternions(self.quat, o)


@dataclass(frozen=True)
class OrientationStream:
    """The attitude an IMU reports of itself (its AHRS: sensor_msgs/Imu orientation, PX4's
    vehicle_attitude, MAVLink ATTITUDE), after the reader's frame conversion: `quat` (N, 4)
    qw qx qy qz of the body (the IMU frame rotated into it when the mounting is known) in
    ENU, and `sigma` (N, 3) its roll, pitch, yaw 1-sigma (rad), NaN where not reported."""

    t: Array
    quat: Array
    sigma: Array
    origin: Origin = field(default_factory=lambda: unknown_origin("orientation"))

    def validate(self) -> None:
        o = self.origin
        check_time(self.t, o)
        check_quaternions(self.quat, o)


@dataclass(frozen=True)
class MagStream:
    """The magnetometer as measured, before any iron correction: `b` (N, 3) magnetic flux
    density in microtesla (uT) on the sensor's axes as FLU (x forward, y left, z up when it
    is mounted straight; a reader converts an FRD sensor), which `[mag] mount_rpy_deg` turns
    into the body's."""

    t: Array
    b: Array
    origin: Origin = field(default_factory=lambda: unknown_origin("mag"))

    def validate(self) -> None:
        o = self.origin
        check_time(self.t, o)
        check_finite(self.b, o, MAG_NAMES)
        MAG.check(self.b, o, MAG_NAMES)
        mag_median(np.linalg.norm(self.b, axis=1), o)


@dataclass(frozen=True)
class Log:
    """One recording: the streams the estimators use plus the settings that travel with it.

    `meta` is a configuration fragment (same sections and keys as `flowodom config`) describing
    the platform: flow-sensor mounting, site, noise, wheel layout.
    """

    imu: ImuStream
    flow: FlowStream
    wheels: WheelStream | None = None
    stationary: StationaryStream | None = None
    reference: ReferenceStream | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    source: str = "<memory>"
    orientation: OrientationStream | None = None
    mag: MagStream | None = None

    # Set once validate() has passed, so a log the readers validated is not checked again by
    # every run (a long log's check costs a quarter of its estimation). A changed copy
    # (`dataclasses.replace`) starts unchecked.
    _valid: bool = field(default=False, init=False, repr=False, compare=False)

    def validate(self, units: bool = True) -> Log:
        """Check every stream; raise `InputError` naming file, row and field. Returns self.
        `units=False` leaves out the unit checks of the IMU and flow (the head of a log read
        in chunks, whose streams are checked whole as they are read)."""
        if self._valid:
            return self
        self.imu.validate(units)
        self.flow.validate(units)
        for s in (self.wheels, self.stationary, self.reference):
            if s is not None:
                s.validate()
        for o in (self.orientation, self.mag):
            if o is not None:
                o.validate()
        if units:
            object.__setattr__(self, "_valid", True)
        return self

    def flow_shifted(self, offset_s: float) -> Log:
        """The log with each flow sample moved `offset_s` (s) earlier: `[flow] time_offset_s`,
        a sensor whose stamps come that late after the motion they show (0: this log)."""
        if offset_s == 0.0:
            return self
        return replace(self, flow=replace(self.flow, t=self.flow.t - offset_s))

    def after(self, t: float) -> Log:
        """The log from time t (s) on (NaN: the whole log), as a GPS outage begins: every
        stream's samples before t dropped but the reference's, which stays whole (the fix
        history a start may use; evaluation scores only where there are poses)."""
        if not math.isfinite(t):
            return self
        return self._select(lambda x: x >= t, f"no samples after initial.time_s = {t:g} s", True)

    def before(self, t: float) -> Log:
        """The log before time t (s), the reference's samples included: what there was before
        a GPS outage that begins at t (`initial.time_s`)."""
        cut = self._select(lambda x: x < t, f"no samples before initial.time_s = {t:g} s", False)
        ref = self.reference
        if ref is None:
            return cut
        keep = ref.t < t
        if keep.all():
            return cut
        if not keep.any():
            return replace(cut, reference=None)
        quat = ref.quat[keep] if ref.quat is not None else None
        return replace(
            cut, reference=replace(ref, t=ref.t[keep], position=ref.position[keep], quat=quat)
        )

    def _select(
        self, keep_at: Callable[[Array], NDArray[np.bool_]], empty: str, every: bool
    ) -> Log:
        """The log with each stream's samples where keep_at(its times) holds (the reference
        whole); `empty`: the error of the IMU or flow (`every`: any stream) left without
        any, an optional stream left without any is dropped."""

        def cut(s: Any, required: bool = every) -> Any:
            if s is None:
                return None
            keep = keep_at(s.t)
            if not keep.any():
                if not required:
                    return None
                raise s.origin.error(empty)
            arrays = {
                f.name: getattr(s, f.name)[keep]
                for f in fields(s)
                if isinstance(getattr(s, f.name), np.ndarray)
                and len(getattr(s, f.name)) == len(keep)
            }
            rows = s.origin.rows
            first = int(np.argmax(keep))
            o = replace(
                s.origin,
                rows=rows[keep] if rows is not None else None,
                first=s.origin.first + first,
            )
            return replace(s, origin=o, **arrays)

        return replace(
            self,
            imu=cut(self.imu, True),
            flow=cut(self.flow, True),
            wheels=cut(self.wheels),
            stationary=cut(self.stationary),
            orientation=cut(self.orientation),
            mag=cut(self.mag),
        )

    @property
    def t_start(self) -> float:
        return float(min(self.imu.t[0], self.flow.t[0]))

    @property
    def t_end(self) -> float:
        return float(max(self.imu.t[-1], self.flow.t[-1]))
