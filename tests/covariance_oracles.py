"""Test oracles for the covariance (paper eq. 6 and 7): the planar step as the paper prints it
(with its typesetting slips corrected) and the straight-line closed form, against which the
estimator's 6-D propagation is checked."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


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
