"""Vectorised qw-first quaternion operations on (N, 4) arrays, and interpolation in time.

scipy's Rotation does the same, but its composition costs about 0.1 s per 100k rotations here;
evaluation composes several times per run and must stay well under a second, and the run's
set-up should not pay scipy.spatial's import for one interpolation.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def mul(a: Array, b: Array) -> Array:
    """Hamilton products a * b (broadcast over rows)."""
    aw, ax, ay, az = np.moveaxis(np.atleast_2d(a), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.atleast_2d(b), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def conj(q: Array) -> Array:
    """Inverse of unit quaternions."""
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def rotate(q: Array, v: Array) -> Array:
    """Vectors v (N, 3) rotated by unit quaternions q: v' = q v q^-1."""
    w = q[:, :1]
    u = q[:, 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def angle(q: Array) -> Array:
    """Rotation angle (rad, in [0, pi]) of unit quaternions."""
    vec = np.linalg.norm(q[:, 1:], axis=1)
    return 2.0 * np.arctan2(vec, np.abs(q[:, 0]))


def yaw(q: Array) -> Array:
    """ZYX yaw (rad) of unit quaternions: the heading of the body x axis."""
    w, x, y, z = q.T
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def forward(q: Array) -> Array:
    """The body x axis in the world frame (N, 3)."""
    w, x, y, z = q.T
    return np.column_stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])


def slerp(q0: Array, q1: Array, w: Array) -> Array:
    """Spherical interpolation from q0 to q1 (rows) at fractions w in [0, 1], shortest arc."""
    d = np.einsum("ij,ij->i", q0, q1)
    q1 = np.where(d[:, None] < 0.0, -q1, q1)
    d = np.abs(d)
    th = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(th)
    small = s < 1e-9
    safe = np.where(small, 1.0, s)
    a = np.where(small, 1.0 - w, np.sin((1.0 - w) * th) / safe)
    b = np.where(small, w, np.sin(w * th) / safe)
    q = a[:, None] * q0 + b[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def slerp_at(t_ref: Array, q_ref: Array, t: Array | float) -> Array:
    """The attitudes q_ref (N, 4) at increasing times t_ref (s) slerped to times t (clamped
    into [t_ref[0], t_ref[-1]]): (M, 4), or (4,) for a scalar t."""
    scalar = np.ndim(t) == 0
    tc = np.clip(np.atleast_1d(np.asarray(t, dtype=np.float64)), t_ref[0], t_ref[-1])
    if len(t_ref) == 1:
        q = np.repeat(q_ref[:1] / np.linalg.norm(q_ref[0]), len(tc), axis=0)
    else:
        i = np.clip(np.searchsorted(t_ref, tc, side="right") - 1, 0, len(t_ref) - 2)
        w = (tc - t_ref[i]) / (t_ref[i + 1] - t_ref[i])
        q = slerp(q_ref[i], q_ref[i + 1], w)
    return q[0] if scalar else q


def rpy_from_quat(q: Array) -> Array:
    """(N, 3) roll, pitch, yaw (rad, ZYX) of (N, 4) qw-first quaternions."""
    from scipy.spatial.transform import Rotation  # here: its import costs ~0.4 s per command

    q = np.atleast_2d(q)
    ypr = Rotation.from_quat(q, scalar_first=True).as_euler("ZYX")
    return ypr[:, ::-1]
