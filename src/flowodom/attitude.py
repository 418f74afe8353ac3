"""Attitude (paper section 2.1, eq. 5): quaternion integration of the gyro with the mid-point rate.

Quaternions here are qw, qx, qy, qz (scalar first), body to world (ENU). Euler angles are
roll, pitch, yaw in radians, ZYX (yaw about world z, then pitch, then roll about body x).
The compiled functions (`@kernel`) are the estimator's inner loop; the plain ones set it up.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import stationary
from ._kernel import cached_design, kernel
from .errors import ConfigError
from .state import (
    P_BIAS_MIN_S,
    P_BIAS_ON,
    P_CLAMP_RATE,
    P_GC_BIAS_VAR,
    P_GC_HORIZ,
    P_GC_MIN_S,
    P_GC_ON,
    P_GYRO_VAR,
    P_PLANET_W,
    P_TILT_NSEC,
    P_TILT_ON,
    P_TILT_RESET_S,
    P_TILT_SOS,
    P_TILT_VAR,
    P_TILT_ZI,
    S_BIAS,
    S_BIAS_N,
    S_BIAS_SUM,
    S_COV,
    S_GC_N,
    S_GC_SUM,
    S_HAS_IMU,
    S_MOVED,
    S_Q,
    S_QG,
    S_STAT_T0,
    S_STATIONARY,
    S_T_IMU,
    S_TILT_D,
    S_TILT_N,
    S_TILT_SUM,
    S_TILT_Z,
    S_W,
)

Array = NDArray[np.float64]


@kernel(inline=True)
def quat_mul_rotvec(q: Array, o: int, rx: float, ry: float, rz: float, out: Array, p: int) -> None:
    """out[p:p+4] = q[o:o+4] * exp(r) for a body-frame rotation vector r (rad), renormalised.

    The exponential map is exact for a constant rate over the step; for small steps it equals
    eq. 5's first-order rule q + dt * q * [0, w] / 2.
    """
    a2 = rx * rx + ry * ry + rz * rz
    if a2 < 0.01:
        # A step under 0.1 rad (any IMU above 20 Hz short of 2 rad/s): the series of cos(a/2)
        # and sin(a/2)/a to a^8; the first term left out is below 3e-20. No sqrt, sin or cos
        # on the chain that carries the attitude from sample to sample.
        c = 1.0 - a2 * (1 / 8 - a2 * (1 / 384 - a2 * (1 / 46080 - a2 / 10321920)))
        s = 0.5 - a2 * (1 / 48 - a2 * (1 / 3840 - a2 * (1 / 645120 - a2 / 185794560)))
    else:
        a = math.sqrt(a2)
        c = math.cos(0.5 * a)
        s = math.sin(0.5 * a) / a
    bw, bx, by, bz = c, s * rx, s * ry, s * rz
    w, x, y, z = q[o], q[o + 1], q[o + 2], q[o + 3]
    nw = w * bw - x * bx - y * by - z * bz
    nx = w * bx + x * bw + y * bz - z * by
    ny = w * by - x * bz + y * bw + z * bx
    nz = w * bz + x * by - y * bx + z * bw
    n2 = nw * nw + nx * nx + ny * ny + nz * nz
    # Renormalise: near unit norm one Newton step for 1/sqrt (error (3/8)(n2 - 1)^2; a unit
    # quaternion stays within 1e-15 of norm 1, where that is far below double precision).
    n = 1.5 - 0.5 * n2 if abs(n2 - 1.0) < 1e-6 else 1.0 / math.sqrt(n2)
    out[p] = nw * n
    out[p + 1] = nx * n
    out[p + 2] = ny * n
    out[p + 3] = nz * n


@kernel(inline=True)
def rotation_matrix(q: Array, o: int, r: Array, p: int) -> None:
    """r[p:p+9] = rotation matrix (row-major) of the unit quaternion q[o:o+4] (qw first).

    Flat offsets rather than a 3x3 view: a view costs more than the arithmetic here."""
    w, x, y, z = q[o], q[o + 1], q[o + 2], q[o + 3]
    r[p] = 1.0 - 2.0 * (y * y + z * z)
    r[p + 1] = 2.0 * (x * y - w * z)
    r[p + 2] = 2.0 * (x * z + w * y)
    r[p + 3] = 2.0 * (x * y + w * z)
    r[p + 4] = 1.0 - 2.0 * (x * x + z * z)
    r[p + 5] = 2.0 * (y * z - w * x)
    r[p + 6] = 2.0 * (x * z - w * y)
    r[p + 7] = 2.0 * (y * z + w * x)
    r[p + 8] = 1.0 - 2.0 * (x * x + y * y)


@kernel(inline=True)
def euler_jacobian(
    r00: float, r10: float, r20: float
) -> tuple[float, float, float, float, float, float]:
    """d(roll, pitch, yaw) / d(world-frame small rotation), ZYX, as its first two columns
    (j00, j01, j10, j11, j20, j21); the third column is (0, 0, 1). From the rotation matrix's
    first column (cos yaw cos pitch, sin yaw cos pitch, -sin pitch): no trigonometry.

    The world angular velocity is E @ [roll', pitch', yaw'] with E's columns the world-frame
    roll, pitch and yaw axes; J is E's inverse (singular only at pitch = +-90 deg).
    """
    cp = math.sqrt(r00 * r00 + r10 * r10)
    cy, sy = (r00 / cp, r10 / cp) if cp > 0.0 else (1.0, 0.0)
    cp = max(cp, 1e-9)
    tp = -r20 / cp
    return cy / cp, sy / cp, -sy, cy, cy * tp, sy * tp


@kernel(inline=True)
def imu_step(st: Array, o: int, t: float, wx: float, wy: float, wz: float) -> None:
    """Advance the quaternion at st[o:o+4] to time t with the mid-point of the previous and
    new corrected rates (eq. 5); remember the new rate and time."""
    if st[S_HAS_IMU] > 0.0:
        dt = t - st[S_T_IMU]
        quat_mul_rotvec(
            st,
            o,
            0.5 * (st[S_W] + wx) * dt,
            0.5 * (st[S_W + 1] + wy) * dt,
            0.5 * (st[S_W + 2] + wz) * dt,
            st,
            o,
        )
    st[S_W] = wx
    st[S_W + 1] = wy
    st[S_W + 2] = wz
    st[S_T_IMU] = t
    st[S_HAS_IMU] = 1.0


@kernel(inline=True)
def attitude_at(st: Array, t: float, out: Array, p: int) -> None:
    """out[p:p+4] = attitude at time t >= the last IMU time, held at the last rate.

    Flow samples fall between IMU samples; the IMU runs at least as fast, so this carries
    the attitude at most one IMU period forward and needs no future sample (streaming).
    """
    if st[S_HAS_IMU] > 0.0:
        dt = t - st[S_T_IMU]
        quat_mul_rotvec(st, S_Q, st[S_W] * dt, st[S_W + 1] * dt, st[S_W + 2] * dt, out, p)
    else:
        for i in range(4):
            out[p + i] = st[S_Q + i]


def tilt_from_accel(accel: Array) -> tuple[float, float]:
    """Roll and pitch (rad) from a mean specific force (m/s^2, body frame) at rest."""
    ax, ay, az = (float(v) for v in np.mean(np.atleast_2d(accel), axis=0))
    return math.atan2(ay, az), math.atan2(-ax, math.hypot(ay, az))


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> Array:
    """qw, qx, qy, qz of ZYX Euler angles (rad), by the kernel's own composition."""
    q = np.empty(4)
    _set_euler(q, 0, float(roll), float(pitch), float(yaw))
    return q


def matrix_from_quat(q: Array) -> Array:
    """3x3 rotation matrix of a unit quaternion qw, qx, qy, qz, by the kernel's formula."""
    r = np.empty(9)
    rotation_matrix(np.asarray(q, dtype=np.float64), 0, r, 0)
    return r.reshape(3, 3)


def rpy_from_quat(q: Array) -> Array:
    """(N, 3) roll, pitch, yaw (rad, ZYX) of (N, 4) qw-first quaternions."""
    from scipy.spatial.transform import Rotation  # here: its import costs ~0.4 s per command

    q = np.atleast_2d(q)
    ypr = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler("ZYX")
    return ypr[:, ::-1]


# ---- section 2.2: planet rate, gyro bias, gravity tilt, stationary clamp, gyrocompass ------

PLANETS = {"earth": (7.292115e-5, 9.80665), "moon": (2.6617e-6, 1.62)}


def planet(cfg: Mapping[str, Mapping[str, Any]]) -> tuple[float, float]:
    """Rotation rate (rad/s) and gravity (m/s^2) of `[site] planet`."""
    site = cfg["site"]
    if site["planet"] == "custom":
        return float(site["rotation_rate"]), float(site["gravity"])
    return PLANETS[site["planet"]]


def tilt_filter(
    cutoff_hz: float, order: int, rate_hz: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The low-pass half of the matched complementary pair: Butterworth second-order sections
    (scipy's sos layout) and their steady-state initial conditions per unit input
    (`sosfilt_zi`). The high-pass half is exactly 1 - low-pass."""
    # The rate to 6 significant digits (an IMU clock's own error is larger), so every log of
    # one IMU shares the design and its cache entry.
    rate = float(f"{rate_hz:.6g}")
    if not 0.0 < cutoff_hz < 0.5 * rate:
        raise ConfigError(
            f"attitude.tilt_cutoff_hz = {cutoff_hz} must lie in (0, {0.5 * rate:g}) Hz "
            f"for an IMU at {rate:g} Hz"
        )
    if not 1 <= order <= 8:
        raise ConfigError(f"attitude.tilt_order = {order} must be 1 to 8")

    def design() -> list[list[float]]:
        from scipy import signal

        sos = signal.butter(order, cutoff_hz, fs=rate, output="sos")
        zi = signal.sosfilt_zi(sos)
        return [[float(x) for x in row] for row in np.column_stack([sos, zi])]

    key = f"butter order {order} cutoff {cutoff_hz!r} Hz at {rate!r} Hz, with zi"
    table = np.array(cached_design(key, design))
    return table[:, :6], table[:, 6:]


def fill_params(prm: Array, cfg: Mapping[str, Mapping[str, Any]], imu_rate_hz: float) -> None:
    """Write the `[attitude]` and `[site]` settings into the estimator's parameter vector.

    imu_rate_hz is the nominal IMU rate the tilt filter is designed for.
    """
    a = cfg["attitude"]
    rate, _ = planet(cfg)
    lat = math.radians(cfg["site"]["latitude_deg"])
    known = math.isfinite(lat)
    if a["remove_planet_rate"] and known:
        # ENU: the rotation axis points north and up, tilted by the latitude.
        prm[P_PLANET_W : P_PLANET_W + 3] = (0.0, rate * math.cos(lat), rate * math.sin(lat))
    prm[P_BIAS_ON] = 1.0 if a["estimate_gyro_bias"] else 0.0
    prm[P_BIAS_MIN_S] = a["bias_min_s"]
    prm[P_CLAMP_RATE] = 1.0 if a["clamp_rate_when_stationary"] else 0.0
    if a["gravity_tilt"]:
        sos, zi = tilt_filter(a["tilt_cutoff_hz"], a["tilt_order"], imu_rate_hz)
        prm[P_TILT_ON] = 1.0
        prm[P_TILT_NSEC] = len(sos)
        prm[P_TILT_SOS : P_TILT_SOS + sos.size] = sos.ravel()
        prm[P_TILT_ZI : P_TILT_ZI + zi.size] = zi.ravel()
        prm[P_TILT_RESET_S] = a["tilt_reset_s"]
        # Roll/pitch error: the high-passed gyro random walk (variance about
        # sigma_w^2 / (2 pi fc), one filter time constant) plus the accelerometer's floor.
        prm[P_TILT_VAR] = (
            prm[P_GYRO_VAR] / (2.0 * math.pi * a["tilt_cutoff_hz"])
            + math.radians(a["tilt_sigma_deg"]) ** 2
        )
    if a["gyrocompass"]:
        if not known:
            raise ConfigError("attitude.gyrocompass needs [site] latitude_deg")
        horiz = rate * math.cos(lat)
        if horiz < 1e-3 * rate:
            raise ConfigError("attitude.gyrocompass: no horizontal planet rate at the pole")
        prm[P_GC_ON] = 1.0
        prm[P_GC_MIN_S] = a["gyrocompass_min_s"]
        prm[P_GC_HORIZ] = horiz
        prm[P_GC_BIAS_VAR] = cfg["noise"]["gyro_bias_sigma"] ** 2


@kernel(inline=True)
def _euler(st: Array, o: int) -> tuple[float, float, float]:
    w, x, y, z = st[o], st[o + 1], st[o + 2], st[o + 3]
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


@kernel(inline=True)
def _set_euler(st: Array, o: int, roll: float, pitch: float, yaw: float) -> None:
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    st[o] = cr * cp * cy + sr * sp * sy
    st[o + 1] = sr * cp * cy - cr * sp * sy
    st[o + 2] = cr * sp * cy + sr * cp * sy
    st[o + 3] = cr * cp * sy - sr * sp * cy


@kernel(inline=True)
def _sos_step(st: Array, prm: Array, channel: int, x: float) -> float:
    # Transposed direct form II per section, states (z1, z2) at S_TILT_Z + 8 channel + 2 k.
    for k in range(int(prm[P_TILT_NSEC])):
        c = P_TILT_SOS + 6 * k
        z = S_TILT_Z + 8 * channel + 2 * k
        y = prm[c] * x + st[z]
        st[z] = prm[c + 1] * x - prm[c + 4] * y + st[z + 1]
        st[z + 1] = prm[c + 2] * x - prm[c + 5] * y
        x = y
    return x


@kernel(inline=True)
def _sos_hold(st: Array, prm: Array, channel: int, x: float) -> None:
    # Steady state for a constant input x: the output is then x exactly.
    for k in range(int(prm[P_TILT_NSEC])):
        z = S_TILT_Z + 8 * channel + 2 * k
        st[z] = prm[P_TILT_ZI + 2 * k] * x
        st[z + 1] = prm[P_TILT_ZI + 2 * k + 1] * x


@kernel(inline=True)
def angle(y: float, x: float) -> float:
    """atan2(y, x), twice as fast as libm's within 14 degrees of the x axis (|y| < x / 4),
    where the kernel's angles mostly are (tilt differences, roll and pitch): there one
    half-angle step and the odd series of atan to h^17 (|h| < 0.124, so the first term left
    out is below 1e-17 relative)."""
    if x > 0.0 and abs(y) < 0.25 * x:
        u = y / x
        h = u / (1.0 + math.sqrt(1.0 + u * u))
        h2 = h * h
        p = 1.0 / 17.0
        for k in (15.0, 13.0, 11.0, 9.0, 7.0, 5.0, 3.0):
            p = 1.0 / k - h2 * p
        return 2.0 * h * (1.0 - h2 * p)
    return math.atan2(y, x)


@kernel(inline=True)
def _tilt(st: Array, prm: Array, t: float, ax: float, ay: float, az: float, still: bool) -> None:
    """Low-pass the accelerometer-minus-gyro roll and pitch (the complementary pair's shared
    filter): the fused angles are gyro + LP(accel - gyro) = LP(accel) + (1 - LP)(gyro)."""
    # Gravity's direction in the gyro frame, g_b = R_g^T e_z; each difference of angles is one
    # atan2 of the cross and dot products, wrapped to [-pi, pi] by construction.
    w, x, y, z = st[S_QG], st[S_QG + 1], st[S_QG + 2], st[S_QG + 3]
    gx = 2.0 * (x * z - w * y)
    gy = 2.0 * (y * z + w * x)
    gz = 1.0 - 2.0 * (x * x + y * y)
    dr = angle(ay * gz - az * gy, az * gz + ay * gy)
    ha = math.sqrt(ay * ay + az * az)
    hg = math.sqrt(gy * gy + gz * gz)
    dp = angle(gx * ha - ax * hg, ha * hg + ax * gx)
    if still:
        st[S_TILT_SUM] += dr
        st[S_TILT_SUM + 1] += dp
        st[S_TILT_N] += 1.0
    elif st[S_TILT_N] > 0.0:
        st[S_TILT_SUM] = st[S_TILT_SUM + 1] = st[S_TILT_N] = 0.0
    if still and t - st[S_STAT_T0] >= prm[P_TILT_RESET_S]:
        # Parked long enough: trust gravity (the paper's stationary reset).
        lr = st[S_TILT_SUM] / st[S_TILT_N]
        lp = st[S_TILT_SUM + 1] / st[S_TILT_N]
        _sos_hold(st, prm, 0, lr)
        _sos_hold(st, prm, 1, lp)
    else:
        lr = _sos_step(st, prm, 0, dr)
        lp = _sos_step(st, prm, 1, dp)
    st[S_TILT_D] = lr
    st[S_TILT_D + 1] = lp


@kernel(inline=True)
def refresh(st: Array, prm: Array) -> None:
    """Bring the output attitude st[S_Q] up to date with the last IMU sample: the gyro attitude
    with roll and pitch moved by the tilt filter (yaw stays the gyro's). Done only where the
    attitude is used (flow samples, gyrocompass): the filter itself runs at every sample."""
    if prm[P_TILT_ON] == 0.0:
        for i in range(4):
            st[S_Q + i] = st[S_QG + i]
        return
    dr, dp = st[S_TILT_D], st[S_TILT_D + 1]
    # Rz(yaw) Ry(pitch + dp) Rx(roll + dr) = R_g Ry'(dp) Rx(dr), where Ry' turns about
    # Rx(-roll) e_y = (0, cos roll, -sin roll): two small rotations instead of Euler angles.
    w, x, y, z = st[S_QG], st[S_QG + 1], st[S_QG + 2], st[S_QG + 3]
    sr = 2.0 * (w * x + y * z)
    cr = 1.0 - 2.0 * (x * x + y * y)
    n = math.sqrt(sr * sr + cr * cr)  # cos(pitch): zero only at gimbal lock
    if n > 1e-9:
        quat_mul_rotvec(st, S_QG, 0.0, dp * cr / n, -dp * sr / n, st, S_Q)
        quat_mul_rotvec(st, S_Q, dr, 0.0, 0.0, st, S_Q)
    else:
        rg, pg, yg = _euler(st, S_QG)
        _set_euler(st, S_Q, rg + dr, pg + dp, yg)


@kernel(inline=True)
def _gyrocompass(st: Array, prm: Array, t: float, gx: float, gy: float, gz: float) -> None:
    """Heading from the horizontal planet rate sensed while parked; sets yaw and its variance."""
    refresh(st, prm)
    roll, pitch, _ = _euler(st, S_Q)
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    # Level frame = Ry(pitch) Rx(roll) body: there the planet rate is
    # (h sin(yaw), h cos(yaw), v) for the horizontal rate h (ENU yaw, 0 = east).
    y1 = cr * gy - sr * gz
    z1 = sr * gy + cr * gz
    st[S_GC_SUM] += cp * gx + sp * z1
    st[S_GC_SUM + 1] += y1
    st[S_GC_N] += 1.0
    parked = t - st[S_STAT_T0]
    if parked < prm[P_GC_MIN_S] or parked <= 0.0:
        return
    yaw = math.atan2(st[S_GC_SUM], st[S_GC_SUM + 1])
    for o in (S_QG, S_Q):
        r, p, y = _euler(st, o)
        _set_euler(st, o, r, p, yaw)
    var = (prm[P_GYRO_VAR] / parked + prm[P_GC_BIAS_VAR]) / prm[P_GC_HORIZ] ** 2
    for i in range(6):
        st[S_COV + 6 * 5 + i] = 0.0
        st[S_COV + 6 * i + 5] = 0.0
    st[S_COV + 35] = var


@kernel(inline=True)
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
    dt = t - st[S_T_IMU] if st[S_HAS_IMU] > 0.0 else 0.0
    stationary.imu_window(st, prm, dt, gx, gy, gz, ax, ay, az)
    stationary.update(st, prm, t)
    still = st[S_STATIONARY] > 0.0
    # The planet's rate seen in the body: R^T w_planet with the gyro attitude (its yaw is the
    # output's; a tilt error of a degree changes a 15 deg/h vector by a quarter deg/h).
    w, x, y, z = st[S_QG], st[S_QG + 1], st[S_QG + 2], st[S_QG + 3]
    px, py, pz = prm[P_PLANET_W], prm[P_PLANET_W + 1], prm[P_PLANET_W + 2]
    cx = gx - ((1 - 2 * (y * y + z * z)) * px + 2 * (x * y + w * z) * py + 2 * (x * z - w * y) * pz)
    cy = gy - (2 * (x * y - w * z) * px + (1 - 2 * (x * x + z * z)) * py + 2 * (y * z + w * x) * pz)
    cz = gz - (2 * (x * z + w * y) * px + 2 * (y * z - w * x) * py + (1 - 2 * (x * x + y * y)) * pz)
    if prm[P_BIAS_ON] > 0.0:
        if still:
            st[S_BIAS_SUM] += cx
            st[S_BIAS_SUM + 1] += cy
            st[S_BIAS_SUM + 2] += cz
            st[S_BIAS_N] += 1.0
            if t - st[S_STAT_T0] >= prm[P_BIAS_MIN_S]:
                for i in range(3):
                    st[S_BIAS + i] = st[S_BIAS_SUM + i] / st[S_BIAS_N]
        elif st[S_BIAS_N] > 0.0:
            st[S_BIAS_SUM] = st[S_BIAS_SUM + 1] = st[S_BIAS_SUM + 2] = st[S_BIAS_N] = 0.0
        cx -= st[S_BIAS]
        cy -= st[S_BIAS + 1]
        cz -= st[S_BIAS + 2]
    if still and prm[P_CLAMP_RATE] > 0.0:
        cx = cy = cz = 0.0
    imu_step(st, S_QG, t, cx, cy, cz)
    if prm[P_TILT_ON] > 0.0:
        _tilt(st, prm, t, ax, ay, az, still)
    if prm[P_GC_ON] > 0.0 and still and st[S_MOVED] == 0.0:
        _gyrocompass(st, prm, t, gx, gy, gz)


@kernel(inline=True)
def bound_tilt_covariance(st: Array, prm: Array) -> None:
    """With the tilt filter on, roll/pitch variance cannot exceed its steady-state bound:
    scale the horizontal attitude rows and columns (a congruence, so the matrix stays PSD)."""
    if prm[P_TILT_ON] == 0.0:
        return
    worst = max(st[S_COV + 6 * 3 + 3], st[S_COV + 6 * 4 + 4])
    if worst <= prm[P_TILT_VAR]:
        return
    f = math.sqrt(prm[P_TILT_VAR] / worst)
    for i in (3, 4):
        for j in range(6):
            st[S_COV + 6 * i + j] *= f
            st[S_COV + 6 * j + i] *= f
