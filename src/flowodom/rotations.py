"""Rotation helpers shared by the estimator's compiled kernel and its set-up.

Quaternions are qw, qx, qy, qz (scalar first), body to world (ENU). Euler angles are roll,
pitch, yaw in radians, ZYX (yaw about world z, then pitch, then roll about body x). The
compiled functions (`@kernel`) work on flat arrays at offsets (a view costs more than their
arithmetic); the plain ones turn configuration angles into the same numbers.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ._kernel import kernel

Array = NDArray[np.float64]


@kernel()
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


@kernel()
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


@kernel()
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


@kernel()
def euler(st: Array, o: int) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad, ZYX) of the unit quaternion st[o:o+4]."""
    w, x, y, z = st[o], st[o + 1], st[o + 2], st[o + 3]
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


@kernel()
def set_euler(st: Array, o: int, roll: float, pitch: float, yaw: float) -> None:
    """st[o:o+4] = the quaternion of roll, pitch, yaw (rad, ZYX)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    st[o] = cr * cp * cy + sr * sp * sy
    st[o + 1] = sr * cp * cy - cr * sp * sy
    st[o + 2] = cr * sp * cy + sr * cp * sy
    st[o + 3] = cr * cp * sy - sr * sp * cy


@kernel()
def fast_atan2(y: float, x: float) -> float:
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


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> Array:
    """qw, qx, qy, qz of ZYX Euler angles (rad), by the kernel's own composition."""
    q = np.empty(4)
    set_euler(q, 0, float(roll), float(pitch), float(yaw))
    return q


def matrix_from_quat(q: Array) -> Array:
    """3x3 rotation matrix of a unit quaternion qw, qx, qy, qz, by the kernel's formula."""
    r = np.empty(9)
    rotation_matrix(np.asarray(q, dtype=np.float64), 0, r, 0)
    return r.reshape(3, 3)


def wrap_angle(a: Array, period: float = 2.0 * math.pi) -> Array:
    """Angles (rad) into [-period / 2, period / 2): headings by default, or modulo pi (a
    course that may be driven backwards)."""
    return (np.asarray(a) + 0.5 * period) % period - 0.5 * period
