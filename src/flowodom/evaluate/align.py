"""Alignment of the estimate to the reference before errors are taken.

- `none`: the estimate as it is (dead reckoning already starts at the reference's first pose).
- `origin`: the rigid motion that puts the estimate's first pose on the reference's first pose
  (position and attitude; position only when the reference has no attitude).
- `yaw`: the rotation about the vertical and the translation that minimise the squared position
  error (Umeyama restricted to yaw: the only rotation dead reckoning cannot observe).
- `se3`: the rotation and translation that minimise the squared position error (Umeyama 1991,
  without scale).

The estimate's covariance is rotated with it: position block R P R^T, position-attitude block
R P_pa. The attitude block (Euler angles) is kept, which is exact for `yaw` and for small
rotations otherwise.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .. import quat as q
from ..trajectory import pairs_from_cov
from .associate import Associated

Array = NDArray[np.float64]

METHODS = ("none", "origin", "yaw", "se3")


def umeyama(src: Array, dst: Array, yaw_only: bool = False) -> tuple[Array, Array]:
    """Rotation R (3x3) and translation t minimising sum |dst - (R src + t)|^2.

    `yaw_only` restricts R to a rotation about z (closed form of the 2-D Procrustes problem).
    """
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mu_s, dst - mu_d
    if yaw_only:
        # Minimising over the angle: tan(th) = sum(a x b)_z / sum(a . b) in the horizontal plane.
        th = np.arctan2(
            np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]),
            np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]),
        )
        c, s = np.cos(th), np.sin(th)
        r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    else:
        u, _, vt = np.linalg.svd(b.T @ a / len(src))
        d = np.eye(3)
        if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
            d[2, 2] = -1.0
        r = u @ d @ vt
    return r, mu_d - r @ mu_s


def _quat_of_matrix(r: Array) -> Array:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(r).as_quat()
    return np.array([q[3], q[0], q[1], q[2]])


def transform(a: Associated, r: Array, t: Array) -> Associated:
    """The association with the estimate moved by x -> R x + t (attitude and covariance too)."""
    pos = a.est_pos @ r.T + t
    quat = q.mul(_quat_of_matrix(r), a.est_quat)
    cov = a.est_cov
    cov[:, :3, :3] = r @ cov[:, :3, :3] @ r.T
    cov[:, :3, 3:] = r @ cov[:, :3, 3:]
    return a.with_estimate(pos, quat, pairs_from_cov(cov))


def fit(a: Associated, method: str) -> tuple[Array, Array]:
    """The (R, t) of an alignment method (see the module docstring)."""
    if method == "none":
        return np.eye(3), np.zeros(3)
    if method == "origin":
        if a.ref_quat is None:
            return np.eye(3), a.ref_pos[0] - a.est_pos[0]
        from scipy.spatial.transform import Rotation

        q_r, q_e = a.ref_quat[0], a.est_quat[0]
        r = (
            Rotation.from_quat(q_r, scalar_first=True)
            * Rotation.from_quat(q_e, scalar_first=True).inv()
        ).as_matrix()
        return r, a.ref_pos[0] - r @ a.est_pos[0]
    if method in ("yaw", "se3"):
        return umeyama(a.est_pos, a.ref_pos, yaw_only=method == "yaw")
    raise ValueError(f"unknown alignment {method!r} (one of {', '.join(METHODS)})")


def align(a: Associated, method: str = "none") -> tuple[Associated, Array, Array]:
    """Apply an alignment; returns the aligned association and its (R, t)."""
    r, t = fit(a, method)
    return (a if method == "none" else transform(a, r, t)), r, t
