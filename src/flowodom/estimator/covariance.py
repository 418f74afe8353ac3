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

The velocity scale (eq. 8) is known only to its calibration's uncertainty, and that error
persists: it is a seventh error state s (relative scale error), first-order Gauss-Markov with
correlation time tau, d(dp)/dt = ... + v s, ds/dt = -s / tau + n_s. Over a short drive it is a
constant error (position error s times the displacement, which stays bounded on a loop); over
a long one a random walk in distance of density 2 tau sigma_s^2 V^2. `propagate_scale` adds its
terms: with u = P_ps - dt [v]x P_ts, P_pp += dt (u v^T + v u^T) + dt^2 P_ss v v^T,
P_pt += dt v P_ts^T, then P_ps = phi (u + dt P_ss v), P_ts = phi P_ts and
P_ss = phi^2 P_ss + sigma_s^2 (1 - phi^2), phi = exp(-dt / tau).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .._kernel import kernel

Array = NDArray[np.float64]


@kernel()
def propagate(
    p: Array,
    o: int,
    ov: int,
    oa: int,
    holonomic: bool,
    dt: float,
    sv2: float,
    sw2: float,
) -> None:
    """Propagate the 6x6 covariance stored row-major at p[o:o+36] over dt (s), in place.

    p[ov:ov+3]: world velocity (m/s); p[oa:oa+6]: world directions of body x and y, along
    which (x only when not holonomic) the speed noise acts; sv2, sw2: speed and gyro noise
    densities squared. (Offsets, not slices: a view per call costs more than the arithmetic.)
    """
    if dt <= 0.0:
        return
    vx, vy, vz = p[ov], p[ov + 1], p[ov + 2]
    dt2 = dt * dt
    q_pp_w = sw2 * dt2 * dt / 3.0
    q_pt_w = sw2 * dt2 / 2.0
    vv = vx * vx + vy * vy + vz * vz
    # a = -[v]x maps an attitude error to a position-rate error; (a M)[:, j] for a column M
    # is (vz M1 - vy M2, vx M2 - vz M0, vy M0 - vx M1). Written out so nothing is allocated.
    # m = a P_tt and apt = a P_tp, row-major 3x3 each, as 18 locals via two small tuples.
    t = o + 21  # P_tt[0, 0]
    m00 = vz * p[t + 6] - vy * p[t + 12]
    m01 = vz * p[t + 7] - vy * p[t + 13]
    m02 = vz * p[t + 8] - vy * p[t + 14]
    m10 = vx * p[t + 12] - vz * p[t]
    m11 = vx * p[t + 13] - vz * p[t + 1]
    m12 = vx * p[t + 14] - vz * p[t + 2]
    m20 = vy * p[t] - vx * p[t + 6]
    m21 = vy * p[t + 1] - vx * p[t + 7]
    m22 = vy * p[t + 2] - vx * p[t + 8]
    d = o + 18  # P_tp[0, 0] = P[3, 0]
    a00 = vz * p[d + 6] - vy * p[d + 12]
    a01 = vz * p[d + 7] - vy * p[d + 13]
    a02 = vz * p[d + 8] - vy * p[d + 14]
    a10 = vx * p[d + 12] - vz * p[d]
    a11 = vx * p[d + 13] - vz * p[d + 1]
    a12 = vx * p[d + 14] - vz * p[d + 2]
    a20 = vy * p[d] - vx * p[d + 6]
    a21 = vy * p[d + 1] - vx * p[d + 7]
    a22 = vy * p[d + 2] - vx * p[d + 8]
    # m a^T, row by row (the same rule applied to the rows of m).
    mat00 = vz * m01 - vy * m02
    mat01 = vx * m02 - vz * m00
    mat02 = vy * m00 - vx * m01
    mat11 = vx * m12 - vz * m10
    mat12 = vy * m10 - vx * m11
    mat22 = vy * m20 - vx * m21
    ax0, ax1, ax2 = p[oa], p[oa + 1], p[oa + 2]
    ay0, ay1, ay2 = p[oa + 3], p[oa + 4], p[oa + 5]
    h = 1.0 if holonomic else 0.0
    # Position block (upper triangle, then mirrored): P + dt (apt + apt^T) + dt^2 m a^T + Q.
    # a a^T = |v|^2 I - v v^T.
    _pp(
        p,
        o,
        0,
        0,
        dt * 2.0 * a00
        + dt2 * mat00
        + sv2 * dt * (ax0 * ax0 + h * ay0 * ay0)
        + q_pp_w * (vv - vx * vx),
    )
    _pp(
        p,
        o,
        0,
        1,
        dt * (a01 + a10) + dt2 * mat01 + sv2 * dt * (ax0 * ax1 + h * ay0 * ay1) - q_pp_w * vx * vy,
    )
    _pp(
        p,
        o,
        0,
        2,
        dt * (a02 + a20) + dt2 * mat02 + sv2 * dt * (ax0 * ax2 + h * ay0 * ay2) - q_pp_w * vx * vz,
    )
    _pp(
        p,
        o,
        1,
        1,
        dt * 2.0 * a11
        + dt2 * mat11
        + sv2 * dt * (ax1 * ax1 + h * ay1 * ay1)
        + q_pp_w * (vv - vy * vy),
    )
    _pp(
        p,
        o,
        1,
        2,
        dt * (a12 + a21) + dt2 * mat12 + sv2 * dt * (ax1 * ax2 + h * ay1 * ay2) - q_pp_w * vy * vz,
    )
    _pp(
        p,
        o,
        2,
        2,
        dt * 2.0 * a22
        + dt2 * mat22
        + sv2 * dt * (ax2 * ax2 + h * ay2 * ay2)
        + q_pp_w * (vv - vz * vz),
    )
    # Position x attitude: P_pt + dt m + sigma_w^2 dt^2 / 2 a, with a's elements from v.
    _pt(p, o, 0, 0, dt * m00)
    _pt(p, o, 0, 1, dt * m01 + q_pt_w * vz)
    _pt(p, o, 0, 2, dt * m02 - q_pt_w * vy)
    _pt(p, o, 1, 0, dt * m10 - q_pt_w * vz)
    _pt(p, o, 1, 1, dt * m11)
    _pt(p, o, 1, 2, dt * m12 + q_pt_w * vx)
    _pt(p, o, 2, 0, dt * m20 + q_pt_w * vy)
    _pt(p, o, 2, 1, dt * m21 - q_pt_w * vx)
    _pt(p, o, 2, 2, dt * m22)
    for i in range(3):
        p[o + 6 * (i + 3) + i + 3] += sw2 * dt


@kernel()
def _pp(p: Array, o: int, i: int, j: int, inc: float) -> None:
    v = p[o + 6 * i + j] + inc
    p[o + 6 * i + j] = v
    p[o + 6 * j + i] = v


@kernel()
def _pt(p: Array, o: int, i: int, j: int, inc: float) -> None:
    v = p[o + 6 * i + j + 3] + inc
    p[o + 6 * i + j + 3] = v
    p[o + 6 * (j + 3) + i] = v


@kernel()
def propagate_scale(p: Array, o: int, c: int, ov: int, dt: float, phi: float, q_ss: float) -> None:
    """Add the scale error's terms to the 6x6 covariance at p[o:o+36] over dt (s), and
    propagate its covariance p[c:c+7] (with position, with attitude, its variance): see the
    module doc. p[ov:ov+3] is the world velocity (m/s), phi the Gauss-Markov decay over dt,
    q_ss the variance it gains. Call after `propagate` (the terms use the old p[c:])."""
    if dt <= 0.0:
        return
    vx, vy, vz = p[ov], p[ov + 1], p[ov + 2]
    t0, t1, t2 = p[c + 3], p[c + 4], p[c + 5]
    sss = p[c + 6]
    u0 = p[c] - dt * (vy * t2 - vz * t1)
    u1 = p[c + 1] - dt * (vz * t0 - vx * t2)
    u2 = p[c + 2] - dt * (vx * t1 - vy * t0)
    d2s = dt * dt * sss
    _pp(p, o, 0, 0, dt * 2.0 * u0 * vx + d2s * vx * vx)
    _pp(p, o, 0, 1, dt * (u0 * vy + vx * u1) + d2s * vx * vy)
    _pp(p, o, 0, 2, dt * (u0 * vz + vx * u2) + d2s * vx * vz)
    _pp(p, o, 1, 1, dt * 2.0 * u1 * vy + d2s * vy * vy)
    _pp(p, o, 1, 2, dt * (u1 * vz + vy * u2) + d2s * vy * vz)
    _pp(p, o, 2, 2, dt * 2.0 * u2 * vz + d2s * vz * vz)
    _pt(p, o, 0, 0, dt * vx * t0)
    _pt(p, o, 0, 1, dt * vx * t1)
    _pt(p, o, 0, 2, dt * vx * t2)
    _pt(p, o, 1, 0, dt * vy * t0)
    _pt(p, o, 1, 1, dt * vy * t1)
    _pt(p, o, 1, 2, dt * vy * t2)
    _pt(p, o, 2, 0, dt * vz * t0)
    _pt(p, o, 2, 1, dt * vz * t1)
    _pt(p, o, 2, 2, dt * vz * t2)
    p[c] = phi * (u0 + dt * sss * vx)
    p[c + 1] = phi * (u1 + dt * sss * vy)
    p[c + 2] = phi * (u2 + dt * sss * vz)
    p[c + 3] = phi * t0
    p[c + 4] = phi * t1
    p[c + 5] = phi * t2
    p[c + 6] = phi * phi * sss + q_ss


@kernel()
def fix_altitude(p: Array, o: int, c: int, var: float) -> None:
    """The altitude is set, not propagated ([motion] vertical = hold or range): its row and
    column of the covariance at p[o:o+36] (and its covariance with the scale error at p[c:])
    become 0 but for its variance `var` (m^2). The result is the marginal of the other states
    beside an independent altitude: still symmetric positive semi-definite."""
    for j in range(6):
        p[o + 12 + j] = 0.0
        p[o + 6 * j + 2] = 0.0
    p[o + 14] = var
    p[c + 2] = 0.0
