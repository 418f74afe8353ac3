"""The validated `Log`: one array-backed stream per sensor, in SI units and the project's frames.

Frames: body x forward, y left, z up; world ENU. Time `t` in seconds (float64), strictly increasing.
Every reader builds these streams and calls `Log.validate()`; estimators only ever see a valid Log.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import InputError

Array = NDArray[np.float64]

# Seconds since 1970 are 1.7e9 and since boot far fewer; beyond 1e10 s (the year 2286) a time
# is in ms, us or ns, or corrupt.
MAX_TIME_S = 1e10
MAX_HEIGHT_M = 1000.0
# No flow sensor ranges the ground from closer than 0.1 mm; a height of 5e-324 m would make
# the image-motion rate (speed over height) infinite.
MIN_HEIGHT_M = 1e-4
MAX_ACCEL = 2000.0  # m/s^2, 200 g
MAX_IMAGE_RATE = 100.0  # rad/s
MAX_DISTANCE_M = 1e7


@dataclass(frozen=True)
class Bound:
    """A plausibility bound on a stream's values: |value| <= `limit` `unit`; beyond it the
    value is in a wrong unit or corrupt (`why`). The readers' streams and the streaming
    `Odometer`'s samples are held to the same bounds."""

    limit: float
    what: str
    unit: str
    why: str

    def message(self, v: float) -> str:
        return f"{self.what} {float(v):.6g} exceeds {self.limit:g} {self.unit}: {self.why}"

    def check(self, a: Array, o: Origin, names: Sequence[str]) -> None:
        """Every value of the (N, k) array `a`; an error at the first beyond the bound."""
        high = np.argwhere(np.abs(a) > self.limit)
        if high.size:
            i, j = high[0]
            raise o.error(self.message(a[i, j]), int(i), names[j])

    def check_sample(self, values: Sequence[float], names: Sequence[str], where: str) -> None:
        """One sample's values (plain floats: a streaming sample costs no array)."""
        if max(map(abs, values)) <= self.limit:  # the usual case, without a Python loop
            return
        for v, name in zip(values, names, strict=False):
            if abs(v) > self.limit:
                raise InputError(where, self.message(v), field=name)


TIME = Bound(
    MAX_TIME_S,
    "time",
    "s",
    "beyond the year 2286 in UNIX time: looks like ms, us or ns, or a corrupt value (the log "
    "format wants seconds)",
)
# A gyro in deg/s reads tens to hundreds during ordinary turns; no ground vehicle or hobby
# drone spins at 40 rad/s (2300 deg/s), and commodity gyros saturate below that.
GYRO = Bound(40.0, "gyro value", "rad/s", "looks like deg/s (the log format wants rad/s)")
# Commodity accelerometers saturate at 16 g, high-g ones at 200 g.
ACCEL = Bound(
    MAX_ACCEL, "accelerometer value", "m/s^2", "no accelerometer reads 200 g: a corrupt value"
)
HEIGHT = Bound(
    MAX_HEIGHT_M,
    "height",
    "m",
    "no optical-flow sensor tracks the ground from there: a corrupt reading",
)
METRIC_FLOW = Bound(
    20.0, "flow velocity", "m/s", "looks like mm/s or counts (the log format wants m/s)"
)
ANGULAR_FLOW = Bound(
    MAX_IMAGE_RATE,
    "image-motion rate",
    "rad/s",
    "no flow sensor tracks that (a PMW3901 tops out near 7 rad/s): looks like counts",
)
WHEEL_SPEED = Bound(
    50.0,
    "wheel speed",
    "m/s",
    "looks like rad/s, rpm or mm/s (the log format wants surface speed in m/s)",
)
POSITION = Bound(
    MAX_DISTANCE_M,
    "position",
    "m",
    "farther from the origin than the Earth's radius: a corrupt value",
)
IMU_NAMES = ("gx", "gy", "gz", "ax", "ay", "az")
QUAT_NAMES = ("qw", "qx", "qy", "qz")


def quality_problem(q: float) -> str | None:
    """Why a reported flow quality cannot be used (None when it can): it runs from 0 to 1."""
    if 0.0 <= q <= 1.0:
        return None
    return f"quality {float(q):.4g} is outside 0..1 (0: no tracking, 1: best)"


def height_problem(h: float) -> str:
    """Why a height (m) below `MIN_HEIGHT_M` cannot be used."""
    return f"height {float(h):.4g} must be > 0 m (at least {MIN_HEIGHT_M:g} m: no range is closer)"


@dataclass(frozen=True)
class Origin:
    """Where a stream came from, so an error can name the file and the row or message.

    `rows[i]` is the row (CSV line) or message number of sample i; when absent it is `first + i`.
    """

    source: str
    row_name: str = "row"
    first: int = 2
    rows: NDArray[np.int64] | None = None
    # One value given in code (the Odometer's start pose), not a table: no row to name.
    single: bool = False

    def row(self, i: int) -> int:
        return int(self.rows[i]) if self.rows is not None else self.first + int(i)

    def error(self, message: str, i: int | None = None, field: str | None = None) -> InputError:
        row = None if i is None or self.single else self.row(i)
        return InputError(self.source, message, row=row, field=field, row_name=self.row_name)


def _unknown(name: str) -> Origin:
    return Origin(source=f"<{name}>", row_name="sample", first=0)


@dataclass(frozen=True)
class ImuStream:
    """Gyro `gyro` (N, 3) rad/s and accelerometer `accel` (N, 3) m/s^2 (specific force),
    body frame."""

    t: Array
    gyro: Array
    accel: Array
    origin: Origin = field(default_factory=lambda: _unknown("imu"))

    def validate(self, units: bool = True) -> None:
        """Every check; `units=False` leaves out the unit check (`accel_check`), for a
        stream read in chunks that makes it over the whole stream."""
        o = self.origin
        _check_time(self.t, o)
        check_finite(self.gyro, o, ("gx", "gy", "gz"))
        check_finite(self.accel, o, ("ax", "ay", "az"))
        GYRO.check(self.gyro, o, IMU_NAMES[:3])
        ACCEL.check(self.accel, o, IMU_NAMES[3:])
        if units:
            _check_blocks(accel_check(o), np.linalg.norm(self.accel, axis=1))


def check_accel_scale(accel: Array, o: Origin) -> None:
    """The median specific force of (N, 3) `accel` is about 1 g: in m/s^2, not g or mg."""
    if len(accel):
        _accel_median(np.linalg.norm(accel, axis=1), o)


def _accel_median(norm: Array, o: Origin, i: int | None = None) -> None:
    """The unit check of accelerometer magnitudes (m/s^2) `norm`: their median is about 1 g
    (the error at sample i when given)."""
    median = float(np.median(norm))
    if median < 1.3:
        raise o.error(
            f"median accelerometer magnitude {median:.3g} is below 1.3: looks like g "
            "(the log format wants m/s^2; the Moon's gravity is 1.62 m/s^2)",
            i,
            "ax",
        )
    if median > 50.0:
        raise o.error(
            f"median accelerometer magnitude {median:.4g} is above 50 (5 g): looks like mg "
            "or counts (the log format wants m/s^2)",
            i,
            "ax",
        )


def _height_median(height: Array, o: Origin, i: int | None = None) -> None:
    """The unit check of heights (m): their median is no more than 100 m, not mm."""
    median = float(np.median(height))
    if median > 100.0:
        raise o.error(
            f"median height {median:.4g} m is implausible: looks like mm (the log format "
            "wants metres)",
            i,
            "height",
        )


# The unit checks look at the medians of blocks of this many samples of a stream, the last
# block taking the remainder (up to twice as many): a stretch in the wrong unit shows in any
# log, and a log read in chunks is checked on the same blocks as read whole.
UNIT_BLOCK = 1 << 14


class UnitCheck:
    """A stream's unit check (`check(values, origin, index)`, `_accel_median` or
    `_height_median`) over its blocks of `UNIT_BLOCK` values as they come in pieces (`add`,
    then `finish`): the blocks, and so the verdict, of the whole stream's check whatever the
    pieces. `blocks` limits it to the first blocks (None: all). Holds at most two blocks'
    values."""

    def __init__(
        self,
        check: Callable[[Array, Origin, int | None], None],
        o: Origin,
        blocks: int | None = None,
    ) -> None:
        self._check, self._origin = check, o
        self._left = blocks  # blocks still to check (None: every one)
        self._held: list[Array] = []
        self._n = 0  # values held
        self._first = 0  # index in the stream of the first held value

    def add(self, values: Array) -> None:
        if self._left == 0:
            return
        self._held.append(values)
        self._n += len(values)
        if self._n >= 2 * UNIT_BLOCK:
            held = np.concatenate(self._held)
            while len(held) >= 2 * UNIT_BLOCK and self._left != 0:
                self._check(held[:UNIT_BLOCK], self._origin, self._first)
                held, self._first = held[UNIT_BLOCK:], self._first + UNIT_BLOCK
                self._left = None if self._left is None else self._left - 1
            self._held, self._n = ([held], len(held)) if self._left != 0 else ([], 0)

    def finish(self) -> None:
        """The last block's check: the whole stream's when it is the only one (no row)."""
        if self._n and self._left != 0:
            held = np.concatenate(self._held)
            self._check(held, self._origin, None if self._first == 0 else self._first)


def accel_check(o: Origin) -> UnitCheck:
    """The accelerometer's unit check; `add` takes specific-force magnitudes (m/s^2). About
    1 g holds all along, so every block is checked."""
    return UnitCheck(_accel_median, o)


def height_check(o: Origin) -> UnitCheck:
    """The flow's unit check; `add` takes heights (m). Only the first block: a log starts near
    the ground, where heights in mm stand out, while a drone may later cruise above 100 m."""
    return UnitCheck(_height_median, o, blocks=1)


def _check_blocks(check: UnitCheck, values: Array) -> None:
    check.add(values)
    check.finish()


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
    origin: Origin = field(default_factory=lambda: _unknown("flow"))

    def validate(self, units: bool = True) -> None:
        """Every check; `units=False` leaves out the unit check (`height_check`), for a
        stream read in chunks that makes it over the whole stream."""
        o = self.origin
        _check_time(self.t, o)
        check_finite(self.v, o, ("vx", "vy") if self.kind == "metric" else ("wx", "wy"))
        check_finite(self.height[:, None], o, ("height",))
        bad = np.flatnonzero(self.height < MIN_HEIGHT_M)
        if bad.size:
            raise o.error(height_problem(self.height[bad[0]]), int(bad[0]), "height")
        if units:
            _check_blocks(height_check(o), self.height)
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
    origin: Origin = field(default_factory=lambda: _unknown("wheels"))

    def validate(self) -> None:
        o = self.origin
        _check_time(self.t, o)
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
    origin: Origin = field(default_factory=lambda: _unknown("stationary"))

    def validate(self) -> None:
        _check_time(self.t, self.origin)


@dataclass(frozen=True)
class ReferenceStream:
    """Reference pose (GPS-INS, motion capture): `position` (N, 3) ENU m, `quat` (N, 4) qw qx qy qz
    body-to-world or None. `geodetic_origin` is (lat deg, lon deg, alt m) when converted from
    geodetic coordinates."""

    t: Array
    position: Array
    quat: Array | None = None
    geodetic_origin: tuple[float, float, float] | None = None
    origin: Origin = field(default_factory=lambda: _unknown("reference"))

    def validate(self) -> None:
        o = self.origin
        _check_time(self.t, o)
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
    origin: Origin = field(default_factory=lambda: _unknown("orientation"))

    def validate(self) -> None:
        o = self.origin
        _check_time(self.t, o)
        check_quaternions(self.quat, o)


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
        if self.orientation is not None:
            self.orientation.validate()
        if units:
            object.__setattr__(self, "_valid", True)
        return self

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
        )

    @property
    def t_start(self) -> float:
        return float(min(self.imu.t[0], self.flow.t[0]))

    @property
    def t_end(self) -> float:
        return float(max(self.imu.t[-1], self.flow.t[-1]))


def _check_time(t: Array, o: Origin) -> None:
    if t.ndim != 1 or len(t) == 0:
        raise o.error("stream is empty (no data rows)")
    check_finite(t[:, None], o, ("t",))
    TIME.check(t[:, None], o, ("t",))
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0.0)
    if bad.size:
        i = int(bad[0]) + 1
        what = "duplicated" if dt[bad[0]] == 0.0 else "decreasing"
        raise o.error(
            f"time {float(t[i])!r} s is {what} (previous {float(t[i - 1])!r} s): time must "
            "strictly increase",
            i,
            "t",
        )


def is_rotation(q: Array) -> NDArray[np.bool_]:
    """Which of (N, 4) quaternions are unit ones, to 1 % (a unit quaternion rounded in a log);
    False for NaN."""
    return np.abs(np.linalg.norm(q, axis=1) - 1.0) <= 1e-2


def check_quaternions(q: Array, o: Origin) -> None:
    """(N, 4) qw qx qy qz, each finite and a rotation (`is_rotation`)."""
    check_finite(q, o, QUAT_NAMES)
    n = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(~is_rotation(q))
    if bad.size:
        raise o.error(
            f"quaternion norm {n[bad[0]]:.4g} is not 1 (order qw, qx, qy, qz)", int(bad[0]), "qw"
        )


def check_finite(a: Array, o: Origin, names: tuple[str, ...]) -> None:
    ok = np.isfinite(a)
    if not ok.all():
        i, j = np.argwhere(~ok)[0]
        raise o.error(f"value {a[i, j]} is not finite", int(i), names[int(j)])
