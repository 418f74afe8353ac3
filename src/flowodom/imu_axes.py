"""Which way the IMU is mounted: `flowodom check-axes --imu` (docs/readers.md, frames).

Gravity says which IMU axis points up: at rest the accelerometer reads +g along the body's up
(specific force), so the mean over the log's still moments is the up axis in the IMU frame,
and its angle off the nearest axis the mounting's residual tilt. The forward axis needs motion:
along it the accelerometer reads the speed's derivative, across it (to the left) the speed
times the yaw rate (centripetal), with the yaw rate the gyro about the up axis. Each of the
four signed axes square to up is scored by the correlation of both with the speed source's
prediction (metric flow or wheel odometry, body forward speed), smoothed alike. The result is
the `[imu] mount_rpy_deg` (IMU to body) of the best, axis-aligned and levelled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import uniform_filter1d

from .axes import correlation, mount_rpy_deg, signed_axis
from .errors import InputError
from .log import Log

Array = NDArray[np.float64]

STILL_RATE = 0.03  # rad/s: below this the gyro says the vehicle is still
STILL_FORCE = 0.03  # the accelerometer's norm within this fraction of its median when still
STILL_SPEED = 0.02  # m/s: and the speed source (its half-second mean) says stopped
MIN_STILL_S = 1.0  # s of stillness for the mean specific force to be gravity
SMOOTH_S = 0.5  # both sides of the forward test are averaged over this long (s)


@dataclass(frozen=True)
class ForwardCandidate:
    """One signed IMU axis as body forward: the correlation of the accelerometer along it
    with the speed's derivative, and across it (left) with speed x yaw rate (NaN when the
    log does not turn or speed up)."""

    vector: Array  # the IMU axis, a signed unit vector
    along: float
    across: float

    @property
    def axis(self) -> str:
        return signed_axis(self.vector)

    @property
    def score(self) -> float:
        vals = [c for c in (self.along, self.across) if math.isfinite(c)]
        return float(np.mean(vals)) if vals else math.nan


@dataclass(frozen=True)
class ImuAxes:
    """The IMU's mounting as the log shows it. `up_imu`: the unit up vector in the IMU frame
    (the mean still specific force); `tilt_deg`: its angle off the nearest axis; `still_s`:
    how long the log was still (s; 0: never, the median direction was used); `candidates`: forward
    axes best first (empty without a speed source); `r_bi`: the IMU-to-body rotation of the
    best, levelled by gravity when the log was still (`r_bi_axes`: axis-aligned)."""

    up: str
    up_imu: Array
    tilt_deg: float
    still_s: float
    candidates: tuple[ForwardCandidate, ...]
    r_bi: Array
    r_bi_axes: Array

    @property
    def forward(self) -> str | None:
        if not self.candidates or not math.isfinite(self.candidates[0].score):
            return None
        return self.candidates[0].axis

    @property
    def mount_rpy_deg(self) -> tuple[float, float, float]:
        """`[imu] mount_rpy_deg` of the axis-aligned best (roll, pitch, yaw deg)."""
        return mount_rpy_deg(self.r_bi_axes)

    @property
    def refined_mount_rpy_deg(self) -> tuple[float, float, float]:
        """The same, levelled by the measured up vector."""
        return mount_rpy_deg(self.r_bi)

    @property
    def margin(self) -> float:
        """Best forward score minus the runner-up's (near 0: undecided)."""
        if len(self.candidates) < 2:
            return math.nan
        return self.candidates[0].score - self.candidates[1].score


_AXES = np.eye(3)


def _unit_axis(v: Array) -> Array:
    i = int(np.argmax(np.abs(v)))
    return np.sign(v[i]) * _AXES[i]


def _frame(forward: Array, up: Array) -> Array:
    """The IMU-to-body rotation whose body x is `forward` and body z is `up` (IMU vectors),
    forward made square to up."""
    z = up / np.linalg.norm(up)
    x = forward - (forward @ z) * z
    x /= np.linalg.norm(x)
    return np.vstack([x, np.cross(z, x), z])


def still_mask(log: Log) -> NDArray[np.bool_]:
    """IMU samples when the vehicle is still: the gyro quiet, the specific force steady and
    (metric flow or wheels) the speed near zero, over at least a quarter second either side."""
    imu = log.imu
    rate = np.linalg.norm(imu.gyro, axis=1)
    force = np.linalg.norm(imu.accel, axis=1)
    quiet = (rate < STILL_RATE) & (np.abs(force / np.median(force) - 1.0) < STILL_FORCE)
    dt = float(np.median(np.diff(imu.t))) if len(imu.t) > 1 else 1.0
    n = max(1, round(0.5 / dt))
    if (speed := _speed(log)) is not None:
        v = uniform_filter1d(np.interp(imu.t, *speed), size=n, mode="nearest")
        quiet &= np.abs(v) < STILL_SPEED
    return uniform_filter1d(quiet.astype(np.float64), size=n, mode="nearest") > 0.999


def imu_axes(log: Log) -> ImuAxes:
    """The IMU's up and forward axes from gravity and the speed source (see the module doc).
    InputError when the log has too few IMU samples."""
    imu = log.imu
    if len(imu.t) < 10:
        raise InputError(log.source, "too few IMU samples to find the IMU's axes")
    still = still_mask(log)
    dt = np.diff(imu.t, prepend=imu.t[0])
    still_s = float(dt[still].sum())
    if still_s >= MIN_STILL_S:
        g = imu.accel[still].mean(axis=0)
    else:
        # Never still (a flyer logged from take-off): a multirotor's accelerometer reads its
        # thrust, along body up, whatever it does; a ground vehicle's averages to gravity.
        g = np.median(imu.accel / np.linalg.norm(imu.accel, axis=1, keepdims=True), axis=0)
    up_imu = g / np.linalg.norm(g)
    up_axis = _unit_axis(up_imu)
    tilt = math.degrees(math.acos(min(1.0, abs(float(up_imu @ up_axis)))))
    candidates = _forward_candidates(log, up_imu, up_axis)
    if candidates and math.isfinite(candidates[0].score):
        fwd = candidates[0].vector
    else:  # no evidence: the IMU axis nearest to body x that is square to up
        fwd = next(a for a in (_AXES[0], _AXES[1], -_AXES[0]) if abs(a @ up_axis) < 0.5)
    still_s = still_s if still_s >= MIN_STILL_S else 0.0
    # Only gravity measures a tilt; a flyer's thrust leans with its drag.
    levelled = _frame(fwd, up_imu) if still_s else _frame(fwd, up_axis)
    return ImuAxes(
        signed_axis(up_imu),
        up_imu,
        tilt,
        still_s,
        tuple(candidates),
        levelled,
        _frame(fwd, up_axis),
    )


def _speed(log: Log) -> tuple[Array, Array] | None:
    """Body forward speed (times s, m/s) from metric flow or else the wheels; None for an
    angular flow sensor alone (its rate needs the height and the gyro to become a speed)."""
    if log.flow.kind == "metric":
        return log.flow.t, log.flow.v[:, 0]
    if log.wheels is not None:
        return log.wheels.t, log.wheels.speed.mean(axis=1)
    return None


def _forward_candidates(log: Log, up_imu: Array, up_axis: Array) -> list[ForwardCandidate]:
    got = _speed(log)
    if got is None:
        return []
    ts, speed = got
    imu = log.imu
    # On the IMU's clock, smoothed alike: the speed's derivative against the accelerometer.
    v = np.interp(imu.t, ts, speed)
    dt = float(np.median(np.diff(imu.t)))
    n = max(3, round(SMOOTH_S / dt))

    def smooth(x: Array) -> Array:
        return uniform_filter1d(x, size=n, axis=0, mode="nearest")

    vs = smooth(v)
    dv = np.gradient(vs, imu.t)
    accel = smooth(imu.accel - np.outer(imu.accel @ up_imu, up_imu))
    yaw_rate = smooth(imu.gyro @ up_imu)
    centripetal = vs * yaw_rate
    moving = np.abs(vs) > 0.05
    out = []
    for axis in (a for a in np.vstack([_AXES, -_AXES]) if abs(a @ up_axis) < 0.5):
        left = np.cross(up_axis, axis)
        along = correlation(accel @ axis, dv) if np.std(dv) > 1e-3 else math.nan
        across = (
            correlation(accel[moving] @ left, centripetal[moving])
            if moving.sum() > n and np.std(centripetal[moving]) > 1e-3
            else math.nan
        )
        out.append(ForwardCandidate(axis, along, across))
    out.sort(key=lambda c: -c.score if math.isfinite(c.score) else math.inf)
    return out
