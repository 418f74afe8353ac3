"""Speed from optical flow (paper section 2.1, text around eq. 3).

The sensor's 2-D velocity is rotated into the body frame by its mounting and the velocity its
lever arm picks up from body rotation is removed. The non-holonomic speed is the norm of the
horizontal body velocity, signed by the component along the sensor axis most nearly aligned
with body forward: the norm needs no precise calibration of a small rotational offset.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from .state import P_FWD, P_LEVER, P_R_BS, S_W

Array = NDArray[np.float64]


@njit(cache=True, inline="always")
def body_velocity(prm: Array, st: Array, vx: float, vy: float, out: Array) -> None:
    """out[0:3] = body-frame ground velocity (m/s) from sensor-frame flow (vx, vy) in m/s."""
    r = P_R_BS
    bx = prm[r] * vx + prm[r + 1] * vy
    by = prm[r + 3] * vx + prm[r + 4] * vy
    bz = prm[r + 6] * vx + prm[r + 7] * vy
    # The sensor sees the body's velocity plus w x lever; remove the rotational part.
    wx, wy, wz = st[S_W], st[S_W + 1], st[S_W + 2]
    lx, ly, lz = prm[P_LEVER], prm[P_LEVER + 1], prm[P_LEVER + 2]
    out[0] = bx - (wy * lz - wz * ly)
    out[1] = by - (wz * lx - wx * lz)
    out[2] = bz - (wx * ly - wy * lx)


@njit(cache=True, inline="always")
def signed_speed(prm: Array, v: Array) -> float:
    """Norm of the horizontal body velocity, signed by the forward-most sensor axis (m/s)."""
    s = math.sqrt(v[0] * v[0] + v[1] * v[1])
    along = v[0] * prm[P_FWD] + v[1] * prm[P_FWD + 1] + v[2] * prm[P_FWD + 2]
    return -s if along < 0.0 else s


def forward_axis(r_bs: Array) -> Array:
    """Body-frame direction of the sensor's x or y axis (with sign) nearest to body forward."""
    axes = np.array([r_bs[:, 0], -r_bs[:, 0], r_bs[:, 1], -r_bs[:, 1]])
    return axes[int(np.argmax(axes[:, 0]))].copy()
