"""Attitude (paper section 2.1, eq. 5, and section 2.2): the gyro integrated with the
mid-point rate, after removing the planet's rotation and the gyro bias, clamped while parked,
with roll and pitch merged with gravity (`tilt`) and the heading from gyrocompassing.

Quaternions are qw, qx, qy, qz (scalar first), body to world (ENU); Euler angles roll, pitch,
yaw in radians, ZYX (`rotations`). The compiled functions (`@kernel`) are the estimator's inner
loop; the plain ones set it up.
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
from ..config import key_error
from ..constants import PLANETS
from ..rotations import euler, matrix_from_quat, quat_from_rpy, quat_mul_rotvec, set_euler
from . import stationary, tilt

Array = NDArray[np.float64]


@kernel()
def imu_step(st: Array, o: int, t: float, wx: float, wy: float, wz: float) -> None:
    """Advance the quaternion at st[o:o+4] to time t with the mid-point of the previous and
    new corrected rates (eq. 5); remember the new rate and time."""
    if st[S.HAS_IMU] > 0.0:
        dt = t - st[S.T_IMU]
        quat_mul_rotvec(
            st,
            o,
            0.5 * (st[S.W] + wx) * dt,
            0.5 * (st[S.W + 1] + wy) * dt,
            0.5 * (st[S.W + 2] + wz) * dt,
            st,
            o,
        )
    st[S.W] = wx
    st[S.W + 1] = wy
    st[S.W + 2] = wz
    st[S.T_IMU] = t
    st[S.HAS_IMU] = 1.0


@kernel()
def attitude_at(st: Array, t: float, out: Array, p: int) -> None:
    """out[p:p+4] = attitude at time t >= the last IMU time, held at the last rate.

    Flow samples fall between IMU samples; the IMU runs at least as fast, so this carries
    the attitude at most one IMU period forward and needs no future sample (streaming).
    """
    if st[S.HAS_IMU] > 0.0:
        dt = t - st[S.T_IMU]
        quat_mul_rotvec(st, S.Q, st[S.W] * dt, st[S.W + 1] * dt, st[S.W + 2] * dt, out, p)
    else:
        for i in range(4):
            out[p + i] = st[S.Q + i]


def fill_imu_params(prm: Array, cfg: Mapping[str, Mapping[str, Any]]) -> None:
    """Write `[imu]` (the IMU's mounting) into the parameter vector."""
    imu = cfg["imu"]
    if any(imu["mount_rpy_deg"]) or any(imu["lever_arm_m"]):
        roll, pitch, yaw = np.radians(imu["mount_rpy_deg"])
        prm[P.IMU_ON] = 1.0
        prm[P.R_BI : P.R_BI + 9] = matrix_from_quat(quat_from_rpy(roll, pitch, yaw)).ravel()
        prm[P.IMU_LEVER : P.IMU_LEVER + 3] = imu["lever_arm_m"]


def body_accel(cfg: Mapping[str, Mapping[str, Any]], gyro: Array, accel: Array) -> Array:
    """IMU samples' specific force (N, 3) in the body frame, as the compiled step sees each
    (`imu_to_body`): for the start-up window's tilt."""
    prm = np.zeros(P.SIZE)
    fill_imu_params(prm, cfg)
    rows = np.column_stack([np.atleast_2d(gyro), np.atleast_2d(accel)])
    for row in rows:
        imu_to_body(prm, row)
    return rows[:, 3:]


@kernel()
def imu_to_body(prm: Array, d: Array) -> None:
    """An IMU payload d (gyro rad/s, accel m/s^2, IMU frame) into the body frame in place:
    rotated by the mounting, and the accelerometer's centripetal acceleration w x (w x r)
    at its lever arm r removed (its tangential part needs the angular acceleration, which a
    single sample does not have: a few mm/s^2 for a 0.1 m arm at 1 rad/s^2)."""
    if prm[P.IMU_ON] == 0.0:
        return
    r = P.R_BI
    g, a = S.IMU_GYRO, S.IMU_ACCEL
    for k in (g, a):
        x, y, z = d[k], d[k + 1], d[k + 2]
        d[k] = prm[r] * x + prm[r + 1] * y + prm[r + 2] * z
        d[k + 1] = prm[r + 3] * x + prm[r + 4] * y + prm[r + 5] * z
        d[k + 2] = prm[r + 6] * x + prm[r + 7] * y + prm[r + 8] * z
    wx, wy, wz = d[g], d[g + 1], d[g + 2]
    lx, ly, lz = prm[P.IMU_LEVER], prm[P.IMU_LEVER + 1], prm[P.IMU_LEVER + 2]
    cx, cy, cz = wy * lz - wz * ly, wz * lx - wx * lz, wx * ly - wy * lx  # w x r
    d[a] -= wy * cz - wz * cy
    d[a + 1] -= wz * cx - wx * cz
    d[a + 2] -= wx * cy - wy * cx


def tilt_from_accel(accel: Array) -> tuple[float, float]:
    """Roll and pitch (rad) from a mean specific force (m/s^2, body frame) at rest."""
    ax, ay, az = (float(v) for v in np.mean(np.atleast_2d(accel), axis=0))
    return math.atan2(ay, az), math.atan2(-ax, math.hypot(ay, az))


def planet(cfg: Mapping[str, Mapping[str, Any]]) -> tuple[float, float]:
    """Rotation rate (rad/s) and gravity (m/s^2) of `[site] planet`."""
    site = cfg["site"]
    if site["planet"] == "custom":
        return float(site["rotation_rate"]), float(site["gravity"])
    return PLANETS[site["planet"]]


def planet_removed(cfg: Mapping[str, Mapping[str, Any]]) -> Array:
    """The planet's rotation (rad/s, ENU) the step removes from every gyro sample: none without
    `[site] latitude_deg` or with `[attitude] remove_planet_rate` off."""
    rate, _ = planet(cfg)
    lat = math.radians(cfg["site"]["latitude_deg"])
    if not (cfg["attitude"]["remove_planet_rate"] and math.isfinite(lat)):
        return np.zeros(3)
    # ENU: the rotation axis points north and up, tilted by the latitude.
    return np.array([0.0, rate * math.cos(lat), rate * math.sin(lat)])


def fill_params(prm: Array, cfg: Mapping[str, Mapping[str, Any]], imu_rate_hz: float) -> None:
    """Write the `[attitude]` and `[site]` settings into the estimator's parameter vector.

    imu_rate_hz is the nominal IMU rate the tilt filter is designed for; needs P.GYRO_VAR.
    """
    a = cfg["attitude"]
    fill_imu_params(prm, cfg)
    rate, _ = planet(cfg)
    lat = math.radians(cfg["site"]["latitude_deg"])
    known = math.isfinite(lat)
    prm[P.PLANET_W : P.PLANET_W + 3] = planet_removed(cfg)
    prm[P.BIAS_ON] = 1.0 if a["estimate_gyro_bias"] else 0.0
    prm[P.BIAS_MIN_S] = a["bias_min_s"]
    prm[P.CLAMP_RATE] = 1.0 if a["clamp_rate_when_stationary"] else 0.0
    tilt.fill_params(prm, cfg, imu_rate_hz)
    if a["gyrocompass"]:
        if not known:
            message = "attitude.gyrocompass needs [site] latitude_deg"
            raise key_error(cfg, "attitude.gyrocompass", message)
        horiz = rate * math.cos(lat)
        if horiz < 1e-3 * rate:
            message = "attitude.gyrocompass: no horizontal planet rate at the pole"
            raise key_error(cfg, "attitude.gyrocompass", message)
        prm[P.GC_ON] = 1.0
        prm[P.GC_MIN_S] = a["gyrocompass_min_s"]
        prm[P.GC_HORIZ] = horiz
        prm[P.GC_BIAS_VAR] = cfg["noise"]["gyro_bias_sigma"] ** 2


@kernel()
def _gyrocompass(st: Array, prm: Array, t: float, gx: float, gy: float, gz: float) -> None:
    """Heading from the horizontal planet rate sensed while parked; sets yaw and its variance."""
    tilt.refresh(st, prm)
    roll, pitch, _ = euler(st, S.Q)
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    # Level frame = Ry(pitch) Rx(roll) body: there the planet rate is
    # (h sin(yaw), h cos(yaw), v) for the horizontal rate h (ENU yaw, 0 = east).
    y1 = cr * gy - sr * gz
    z1 = sr * gy + cr * gz
    st[S.GC_SUM] += cp * gx + sp * z1
    st[S.GC_SUM + 1] += y1
    st[S.GC_N] += 1.0
    parked = t - st[S.STAT_T0]
    if parked < prm[P.GC_MIN_S] or parked <= 0.0:
        return
    yaw = math.atan2(st[S.GC_SUM], st[S.GC_SUM + 1])
    for o in (S.QG, S.Q):
        r, p, y = euler(st, o)
        set_euler(st, o, r, p, yaw)
    var = (prm[P.GYRO_VAR] / parked + prm[P.GC_BIAS_VAR]) / prm[P.GC_HORIZ] ** 2
    for i in range(6):
        st[S.COV + 6 * 5 + i] = 0.0
        st[S.COV + 6 * i + 5] = 0.0
    st[S.COV + 35] = var


@kernel()
def imu_update(
    st: Array,
    prm: Array,
    t: float,
    gx: float,
    gy: float,
    gz: float,
    ax: float,
    ay: float,
    az: float,
) -> None:
    """One IMU sample through section 2.2: stationary verdict, planet rate, gyro bias,
    rate clamp, integration (eq. 5), gravity tilt and gyrocompassing, each behind its switch."""
    dt = t - st[S.T_IMU] if st[S.HAS_IMU] > 0.0 else 0.0
    stationary.imu_window(st, prm, dt, gx, gy, gz, ax, ay, az)
    stationary.update(st, prm, t)
    still = st[S.STATIONARY] > 0.0
    # The planet's rate seen in the body: R^T w_planet with the gyro attitude (its yaw is the
    # output's; a tilt error of a degree changes a 15 deg/h vector by a quarter deg/h).
    w, x, y, z = st[S.QG], st[S.QG + 1], st[S.QG + 2], st[S.QG + 3]
    px, py, pz = prm[P.PLANET_W], prm[P.PLANET_W + 1], prm[P.PLANET_W + 2]
    cx = gx - ((1 - 2 * (y * y + z * z)) * px + 2 * (x * y + w * z) * py + 2 * (x * z - w * y) * pz)
    cy = gy - (2 * (x * y - w * z) * px + (1 - 2 * (x * x + z * z)) * py + 2 * (y * z + w * x) * pz)
    cz = gz - (2 * (x * z + w * y) * px + 2 * (y * z - w * x) * py + (1 - 2 * (x * x + y * y)) * pz)
    if prm[P.BIAS_ON] > 0.0:
        if still:
            st[S.BIAS_SUM] += cx
            st[S.BIAS_SUM + 1] += cy
            st[S.BIAS_SUM + 2] += cz
            st[S.BIAS_N] += 1.0
            if t - st[S.STAT_T0] >= prm[P.BIAS_MIN_S]:
                for i in range(3):
                    st[S.BIAS + i] = st[S.BIAS_SUM + i] / st[S.BIAS_N]
                st[S.BIAS_LEARNED] = 1.0
        elif st[S.BIAS_N] > 0.0:
            st[S.BIAS_SUM] = st[S.BIAS_SUM + 1] = st[S.BIAS_SUM + 2] = st[S.BIAS_N] = 0.0
        cx -= st[S.BIAS]
        cy -= st[S.BIAS + 1]
        cz -= st[S.BIAS + 2]
    if still and prm[P.CLAMP_RATE] > 0.0:
        cx = cy = cz = 0.0
    imu_step(st, S.QG, t, cx, cy, cz)
    if prm[P.TILT_ON] > 0.0:
        tilt.update(st, prm, t, ax, ay, az, still)
    if prm[P.GC_ON] > 0.0 and still and st[S.MOVED] == 0.0:
        _gyrocompass(st, prm, t, gx, gy, gz)
