"""Speed from optical flow (paper section 2.1, text around eq. 3), and the speed measured.

The sensor's 2-D velocity is rotated into the body frame by its mounting and the velocity its
lever arm picks up from body rotation is removed. The non-holonomic speed is the norm of the
horizontal body velocity, signed by the component along the sensor axis most nearly aligned
with body forward: the norm needs no precise calibration of a small rotational offset. The
speed the estimator integrates is that, or the wheels' (`[speed] source`), clamped to zero
while the vehicle is stationary (eq. 8's bias b).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import parameters as P
from .. import state as S
from .._kernel import kernel
from .attitude import attitude_at

Array = NDArray[np.float64]
# The optical axis must be within acos(0.1) = 84 deg of the vertical: beyond that the ground is
# out of sight, and the velocity along the axis cannot be set from the height's rate.
MIN_AXIS_COS = 0.1
# [motion] vertical: how the altitude is known.
VERTICAL_INTEGRATE, VERTICAL_HOLD, VERTICAL_RANGE = 0.0, 1.0, 2.0
VERTICAL = {"integrate": VERTICAL_INTEGRATE, "hold": VERTICAL_HOLD, "range": VERTICAL_RANGE}
# The image-motion rate a calibration curve may be a function of, low-passed over this (s): a
# count of PMW3901 motion jitters from sample to sample; the scale it shows does not.
RATE_LOWPASS_S = 1.0


@kernel()
def body_velocity(prm: Array, st: Array, vx: float, vy: float) -> None:
    """st[S.W_VB:] = body-frame ground velocity (m/s) from sensor-frame flow (vx, vy) m/s."""
    r = P.R_BS
    bx = prm[r] * vx + prm[r + 1] * vy
    by = prm[r + 3] * vx + prm[r + 4] * vy
    bz = prm[r + 6] * vx + prm[r + 7] * vy
    # The sensor sees the body's velocity plus w x lever; remove the rotational part.
    wx, wy, wz = st[S.W], st[S.W + 1], st[S.W + 2]
    lx, ly, lz = prm[P.LEVER], prm[P.LEVER + 1], prm[P.LEVER + 2]
    st[S.W_VB] = bx - (wy * lz - wz * ly)
    st[S.W_VB + 1] = by - (wz * lx - wx * lz)
    st[S.W_VB + 2] = bz - (wx * ly - wy * lx)


@kernel()
def signed_speed(prm: Array, st: Array) -> float:
    """Norm of the horizontal body velocity st[S.W_VB:], signed by the forward-most sensor axis
    (m/s)."""
    v0, v1, v2 = st[S.W_VB], st[S.W_VB + 1], st[S.W_VB + 2]
    s = math.sqrt(v0 * v0 + v1 * v1)
    along = v0 * prm[P.FWD] + v1 * prm[P.FWD + 1] + v2 * prm[P.FWD + 2]
    return -s if along < 0.0 else s


def forward_axis(r_bs: Array) -> Array:
    """Body-frame direction of the sensor's x or y axis (with sign) nearest to body forward."""
    axes = np.array([r_bs[:, 0], -r_bs[:, 0], r_bs[:, 1], -r_bs[:, 1]])
    return axes[int(np.argmax(axes[:, 0]))].copy()


@kernel()
def flow_attitude(st: Array, t: float, d: Array) -> None:
    """st[S.W_Q:S.W_Q+4] = the attitude a flow sample uses: the reference's, when the payload
    carries one (`[reference] use_attitude`), else the integrated one carried to time t."""
    if math.isnan(d[S.FLOW_REF_Q]):
        attitude_at(st, t, st, S.W_Q)
    else:
        for i in range(4):
            st[S.W_Q + i] = d[S.FLOW_REF_Q + i]


@kernel()
def angular_to_metric(prm: Array, st: Array, t: float, d: Array) -> bool:
    """Angular-flow sensor model (docs/angular-flow.md): turn the flow payload d = (wx, wy,
    range, quality), image-motion rate in rad/s about the sensor's x and y axes, into the
    paper's payload (vx, vy, range, quality), sensor-frame ground velocity in m/s, in place.
    False: drop the sample.

    Convention (PX4's and MAVLink's): a rotation of the sensor about its x axis at rate w reads
    wx = w; translation at v along y at range r reads wx = -s v / r and along x reads
    wy = +s v / r, where s = +1 when the sensor's z axis (the optical axis line) points to the
    ground. So v_x = s r (wy - gyro_y) and v_y = -s r (wx - gyro_x): the body rotation rate
    about the same sensor axes is removed (gyro compensation), using the last corrected rate.
    Also keeps the height above ground (range times the optical axis' tilt cosine) and its
    rate of change for `along_axis_velocity`.
    """
    r = P.R_BS
    # Optical axis in the body frame: the sensor's z column, flipped to face the ground.
    s = 1.0 if prm[r + 8] <= 0.0 else -1.0
    px = prm[P.ANG_SCALE] * d[0]
    py = prm[P.ANG_SCALE] * d[1]
    if prm[P.ANG_GYRO] > 0.0:
        wx, wy, wz = st[S.W], st[S.W + 1], st[S.W + 2]
        px -= prm[r] * wx + prm[r + 3] * wy + prm[r + 6] * wz
        py -= prm[r + 1] * wx + prm[r + 4] * wy + prm[r + 7] * wz
    # cos(tilt) of the optical axis = -(its world z) at the flow time.
    flow_attitude(st, t, d)
    qw, qx, qy, qz = st[S.W_Q], st[S.W_Q + 1], st[S.W_Q + 2], st[S.W_Q + 3]
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    c = axis_cos(prm, r20, r21, r22)
    if c < MIN_AXIS_COS:  # looking nearly sideways: the ground is out of sight
        return False
    # Range along the tilted optical axis <-> height above flat ground: h = range * cos(tilt).
    rng = prm[P.FIXED_HEIGHT] / c if prm[P.FIXED_HEIGHT] > 0.0 else d[2]
    # The first reading places the ground, even one too close to focus (on the pad).
    place_ground(prm, st, rng, c, r20, r21, r22)
    if not rng >= prm[P.MIN_HEIGHT]:
        return False
    h = rng * c
    st[S.ANG_VZ] = 0.0 if math.isnan(st[S.ANG_H]) else (h - st[S.ANG_H]) / (t - st[S.ANG_T])
    st[S.ANG_H] = h
    st[S.ANG_T] = t
    d[0] = s * rng * py
    d[1] = -s * rng * px
    d[2] = rng
    return True


@kernel()
def along_axis_velocity(prm: Array, st: Array) -> None:
    """Set the world velocity's (st[S.W_VW:]) component along the optical axis, which flow cannot
    see, from the rate of change of the height above ground (flat ground), in place.

    The pipeline puts the velocity in the body's x-y plane (a ground vehicle); a flying vehicle
    tilts out of its direction of motion, which would add a false climb or sink rate of
    speed * sin(tilt). st[S.W_R:]: body-to-world rotation at the flow time, row-major.
    """
    p = P.R_BS
    r = S.W_R
    s = 1.0 if prm[p + 8] <= 0.0 else -1.0
    dx = s * (st[r] * prm[p + 2] + st[r + 1] * prm[p + 5] + st[r + 2] * prm[p + 8])
    dy = s * (st[r + 3] * prm[p + 2] + st[r + 4] * prm[p + 5] + st[r + 5] * prm[p + 8])
    dz = s * (st[r + 6] * prm[p + 2] + st[r + 7] * prm[p + 5] + st[r + 8] * prm[p + 8])
    if dz > -MIN_AXIS_COS:
        return
    lam = (st[S.ANG_VZ] - st[S.W_VW + 2]) / dz
    st[S.W_VW] += lam * dx
    st[S.W_VW + 1] += lam * dy
    st[S.W_VW + 2] += lam * dz


@kernel()
def measured_speed(st: Array, prm: Array, spd: float) -> float:
    """The speed (m/s) the estimator integrates, and the body velocity st[S.W_VB:] in place: the
    wheels' mean speed when they are the source; zero while stationary when clamping."""
    if prm[P.SPEED_SOURCE] > 0.0:
        spd = st[S.WHEEL_SPEED]
        st[S.W_VB] = spd
        st[S.W_VB + 1] = 0.0
        st[S.W_VB + 2] = 0.0
    if prm[P.CLAMP_STATIONARY] > 0.0 and st[S.STATIONARY] > 0.0:
        spd = 0.0
        st[S.W_VB] = st[S.W_VB + 1] = st[S.W_VB + 2] = 0.0
    return spd


def fill_params(prm: Array, cfg: Mapping[str, Mapping[str, Any]], wheel_slip: float) -> None:
    """Write where the speed comes from, the stationary clamp and the wheels' base slip (the
    `[wheels] slip`, or `wheel_slip` from a calibration file when that is NaN, else 0)."""
    sp = cfg["speed"]
    prm[P.SPEED_SOURCE] = 1.0 if sp["source"] == "wheels" else 0.0
    prm[P.CLAMP_STATIONARY] = 1.0 if sp["clamp_when_stationary"] else 0.0
    slip = cfg["wheels"]["slip"]
    if math.isnan(slip):
        slip = wheel_slip if math.isfinite(wheel_slip) else 0.0
    prm[P.WHEEL_SLIP] = slip


@kernel()
def axis_cos(prm: Array, r20: float, r21: float, r22: float) -> float:
    """cos(tilt) of the optical axis (facing the ground) for the body-to-world rotation whose
    bottom row is (r20, r21, r22)."""
    r = P.R_BS
    s = 1.0 if prm[r + 8] <= 0.0 else -1.0
    return -s * (r20 * prm[r + 2] + r21 * prm[r + 5] + r22 * prm[r + 8])


@kernel()
def place_ground(
    prm: Array, st: Array, rng: float, c: float, r20: float, r21: float, r22: float
) -> None:
    """[motion] vertical = range: the flat ground's height from the first range reading (m,
    along the optical axis, cos(tilt) c) at the current position, once; its variance is the
    altitude's there plus one reading's."""
    if prm[P.VERTICAL] != VERTICAL_RANGE or not math.isnan(st[S.GROUND_Z]):
        return
    if not c >= MIN_AXIS_COS or not math.isfinite(rng):
        return
    lz = r20 * prm[P.LEVER] + r21 * prm[P.LEVER + 1] + r22 * prm[P.LEVER + 2]
    st[S.GROUND_Z] = st[S.POS + 2] + lz - rng * c
    st[S.GROUND_VAR] = st[S.COV + 14] + prm[P.RANGE_VAR] * c * c


@kernel()
def altitude(prm: Array, st: Array, rng: float) -> tuple[float, float]:
    """The altitude (m) and its variance (m^2) the flow sample sets by `[motion] vertical`
    (after its position step, st[S.W_R:] its attitude): hold keeps the altitude (NaN) at its
    start variance; range puts the body over the ground by the range (m, along the optical
    axis); NaN where nothing is set (integrate, or no ground in sight)."""
    mode = prm[P.VERTICAL]
    if mode == VERTICAL_HOLD:
        return math.nan, st[S.Z_VAR0]
    if mode != VERTICAL_RANGE:
        return math.nan, math.nan
    r = S.W_R
    r20, r21, r22 = st[r + 6], st[r + 7], st[r + 8]
    c = axis_cos(prm, r20, r21, r22)
    place_ground(prm, st, rng, c, r20, r21, r22)
    if not c >= MIN_AXIS_COS or math.isnan(st[S.GROUND_Z]):
        return math.nan, math.nan
    lz = r20 * prm[P.LEVER] + r21 * prm[P.LEVER + 1] + r22 * prm[P.LEVER + 2]
    return st[S.GROUND_Z] + rng * c - lz, st[S.GROUND_VAR] + prm[P.RANGE_VAR] * c * c


@kernel()
def image_rate(st: Array, t: float, vx: float, vy: float, rng: float) -> float:
    """The image-motion rate |v| / range (rad/s) of a flow sample (sensor-frame velocity m/s,
    range m), low-passed over RATE_LOWPASS_S; kept in st[S.RATE_LP]."""
    rate = math.sqrt(vx * vx + vy * vy) / rng
    if math.isnan(st[S.RATE_LP]):
        st[S.RATE_LP] = rate
    else:
        dt = t - st[S.T_RATE]
        st[S.RATE_LP] += dt / (RATE_LOWPASS_S + dt) * (rate - st[S.RATE_LP])
    st[S.T_RATE] = t
    return st[S.RATE_LP]
