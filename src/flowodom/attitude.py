"""Attitude (paper section 2.1, eq. 5): quaternion integration of the gyro with the mid-point rate.

Quaternions here are qw, qx, qy, qz (scalar first), body to world (ENU). Euler angles are
roll, pitch, yaw in radians, ZYX (yaw about world z, then pitch, then roll about body x).
The compiled functions (`@njit`) are the estimator's inner loop; the plain ones set it up.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from .state import S_HAS_IMU, S_Q, S_T_IMU, S_W

Array = NDArray[np.float64]


@njit(cache=True, inline="always")
def quat_mul_rotvec(q: Array, o: int, rx: float, ry: float, rz: float, out: Array, p: int) -> None:
    """out[p:p+4] = q[o:o+4] * exp(r) for a body-frame rotation vector r (rad), renormalised.

    The exponential map is exact for a constant rate over the step; for small steps it equals
    eq. 5's first-order rule q + dt * q * [0, w] / 2.
    """
    a = math.sqrt(rx * rx + ry * ry + rz * rz)
    if a < 1e-9:
        c = 1.0 - a * a / 8.0
        s = 0.5 - a * a / 48.0
    else:
        c = math.cos(0.5 * a)
        s = math.sin(0.5 * a) / a
    bw, bx, by, bz = c, s * rx, s * ry, s * rz
    w, x, y, z = q[o], q[o + 1], q[o + 2], q[o + 3]
    nw = w * bw - x * bx - y * by - z * bz
    nx = w * bx + x * bw + y * bz - z * by
    ny = w * by - x * bz + y * bw + z * bx
    nz = w * bz + x * by - y * bx + z * bw
    n = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    out[p] = nw * n
    out[p + 1] = nx * n
    out[p + 2] = ny * n
    out[p + 3] = nz * n


@njit(cache=True, inline="always")
def rotation_matrix(q: Array, o: int, r: Array) -> None:
    """r (3x3) = rotation matrix of the unit quaternion q[o:o+4] (qw first)."""
    w, x, y, z = q[o], q[o + 1], q[o + 2], q[o + 3]
    r[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    r[0, 1] = 2.0 * (x * y - w * z)
    r[0, 2] = 2.0 * (x * z + w * y)
    r[1, 0] = 2.0 * (x * y + w * z)
    r[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    r[1, 2] = 2.0 * (y * z - w * x)
    r[2, 0] = 2.0 * (x * z - w * y)
    r[2, 1] = 2.0 * (y * z + w * x)
    r[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True, inline="always")
def euler_from_matrix(r: Array, out: Array, p: int) -> None:
    """out[p:p+3] = roll, pitch, yaw (rad, ZYX) of rotation matrix r."""
    out[p] = math.atan2(r[2, 1], r[2, 2])
    out[p + 1] = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    out[p + 2] = math.atan2(r[1, 0], r[0, 0])


@njit(cache=True, inline="always")
def euler_jacobian(roll: float, pitch: float, yaw: float, j: Array) -> None:
    """j (3x3): d(roll, pitch, yaw) / d(world-frame small rotation), ZYX.

    The world angular velocity is E @ [roll', pitch', yaw'] with E's columns the world-frame
    roll, pitch and yaw axes; j is E's inverse (singular only at pitch = +-90 deg).
    """
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp = max(math.cos(pitch), 1e-9)
    tp = math.sin(pitch) / cp
    j[0, 0] = cy / cp
    j[0, 1] = sy / cp
    j[0, 2] = 0.0
    j[1, 0] = -sy
    j[1, 1] = cy
    j[1, 2] = 0.0
    j[2, 0] = cy * tp
    j[2, 1] = sy * tp
    j[2, 2] = 1.0


@njit(cache=True, inline="always")
def imu_step(st: Array, t: float, wx: float, wy: float, wz: float) -> None:
    """Advance the attitude to time t with the mid-point of the previous and new rates (eq. 5)."""
    if st[S_HAS_IMU] > 0.0:
        dt = t - st[S_T_IMU]
        quat_mul_rotvec(
            st,
            S_Q,
            0.5 * (st[S_W] + wx) * dt,
            0.5 * (st[S_W + 1] + wy) * dt,
            0.5 * (st[S_W + 2] + wz) * dt,
            st,
            S_Q,
        )
    st[S_W] = wx
    st[S_W + 1] = wy
    st[S_W + 2] = wz
    st[S_T_IMU] = t
    st[S_HAS_IMU] = 1.0


@njit(cache=True, inline="always")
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
    """qw, qx, qy, qz of ZYX Euler angles (rad)."""
    q = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()  # scipy: qx qy qz qw
    return np.array([q[3], q[0], q[1], q[2]])


def rpy_from_quat(q: Array) -> Array:
    """(N, 3) roll, pitch, yaw (rad, ZYX) of (N, 4) qw-first quaternions."""
    q = np.atleast_2d(q)
    ypr = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler("ZYX")
    return ypr[:, ::-1]
