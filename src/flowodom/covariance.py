"""Dead-reckoning uncertainty (paper eq. 6 and 7), planar and full 6-D.

State error e = [position (3, ENU m), attitude (3, world-frame small angles, rad)], with
R_true = Exp(dtheta) R_est. Over a step of length dt with world velocity v held constant:

    d(dp)/dt = -[v]x dtheta + N n_V,    d(dtheta)/dt = n_w,

n_V the speed noise (density sigma_V) along the velocity directions N, n_w the gyro noise
(density sigma_w). Its exact discretisation is F = [[I, -[v]x dt], [0, I]] and

    Q_pp = sigma_V^2 dt N N^T + sigma_w^2 dt^3/3 [v]x [v]x^T,
    Q_pt = -sigma_w^2 dt^2/2 [v]x,   Q_tt = sigma_w^2 dt I,

which is eq. 6's G Q G^T with its typesetting slips corrected. Exact discretisations compose, so
stepping at flow times equals stepping at every IMU sample; on straight constant-speed motion the
planar block is eq. 7 exactly.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

Array = NDArray[np.float64]


@njit(cache=True)
def propagate(
    p: Array,
    o: int,
    v: Array,
    axes: Array,
    holonomic: bool,
    dt: float,
    sv2: float,
    sw2: float,
    work: Array,
) -> None:
    """Propagate the 6x6 covariance stored row-major at p[o:o+36] over dt (s), in place.

    v: world velocity (m/s, 3); axes: world directions of body x and y (6), along which
    (x only when not holonomic) the speed noise acts; sv2, sw2: speed and gyro noise
    densities squared;
    work: 27 floats of scratch.
    """
    if dt <= 0.0:
        return
    # a = -[v]x, the sensitivity of the position rate to an attitude error. Written out
    # element by element: 3x3 products through BLAS cost more than the arithmetic.
    a = work[0:9].reshape((3, 3))
    m = work[9:18].reshape((3, 3))  # a P_tt
    apt = work[18:27].reshape((3, 3))  # a P_tp
    a[0, 0] = a[1, 1] = a[2, 2] = 0.0
    a[0, 1] = v[2]
    a[0, 2] = -v[1]
    a[1, 0] = -v[2]
    a[1, 2] = v[0]
    a[2, 0] = v[1]
    a[2, 1] = -v[0]
    for i in range(3):
        for j in range(3):
            sm = 0.0
            sp = 0.0
            for k in range(3):
                sm += a[i, k] * p[o + 6 * (k + 3) + j + 3]
                sp += a[i, k] * p[o + 6 * j + k + 3]
            m[i, j] = sm
            apt[i, j] = sp
    dt2 = dt * dt
    q_pp_w = sw2 * dt2 * dt / 3.0
    q_pt_w = sw2 * dt2 / 2.0
    for i in range(3):
        for j in range(i, 3):
            mat = 0.0
            aat = 0.0
            for k in range(3):
                mat += m[i, k] * a[j, k]
                aat += a[i, k] * a[j, k]
            nn = axes[i] * axes[j]
            if holonomic:
                nn += axes[3 + i] * axes[3 + j]
            new_pp = (
                p[o + 6 * i + j]
                + dt * (apt[i, j] + apt[j, i])
                + dt2 * mat
                + sv2 * dt * nn
                + q_pp_w * aat
            )
            p[o + 6 * i + j] = new_pp
            p[o + 6 * j + i] = new_pp
    for i in range(3):
        for j in range(3):
            new_pt = p[o + 6 * i + j + 3] + dt * m[i, j] + q_pt_w * a[i, j]
            p[o + 6 * i + j + 3] = new_pt
            p[o + 6 * (j + 3) + i] = new_pt
        p[o + 6 * (i + 3) + i + 3] += sw2 * dt


def propagate_planar(
    p: Array, speed: float, yaw: float, dt: float, sigma_v: float, sigma_w: float
) -> Array:
    """Eq. 6 for the planar state (x, y, yaw): one step of length dt (s), returns the new 3x3.

    speed in m/s, yaw in rad, sigma_v and sigma_w noise densities (m/s and rad/s per sqrt(Hz)).
    """
    c, s = math.cos(yaw), math.sin(yaw)
    vd = speed * dt
    f = np.array([[1.0, 0.0, -s * vd], [0.0, 1.0, c * vd], [0.0, 0.0, 1.0]])
    sv2, sw2 = sigma_v**2, sigma_w**2
    cross = speed**2 * sw2 * dt**3 / 3.0
    gqg = np.array(
        [
            [
                c * c * sv2 * dt + s * s * cross,
                c * s * (sv2 * dt - cross),
                -0.5 * speed * s * sw2 * dt**2,
            ],
            [
                c * s * (sv2 * dt - cross),
                s * s * sv2 * dt + c * c * cross,
                0.5 * speed * c * sw2 * dt**2,
            ],
            [-0.5 * speed * s * sw2 * dt**2, 0.5 * speed * c * sw2 * dt**2, sw2 * dt],
        ]
    )
    return f @ p @ f.T + gqg


def straight_line_closed_form(
    p0: Array, speed: float, t: float, sigma_v: float, sigma_w: float
) -> Array:
    """Eq. 7: planar covariance after time t (s) of x-aligned motion at constant speed (m/s),
    from p0 = diag(P_x, P_y, P_yaw)."""
    px, py, pyaw = float(p0[0, 0]), float(p0[1, 1]), float(p0[2, 2])
    sv2, sw2 = sigma_v**2, sigma_w**2
    v = speed
    return np.array(
        [
            [px + t * sv2, 0.0, 0.0],
            [
                0.0,
                py + v**2 * t**2 * pyaw + v**2 * t**3 * sw2 / 3.0,
                v * t * pyaw + v * t**2 * sw2 / 2.0,
            ],
            [0.0, v * t * pyaw + v * t**2 * sw2 / 2.0, pyaw + t * sw2],
        ]
    )
