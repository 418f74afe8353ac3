"""The magnetometer's hard iron refined while running (issue 30): a small Kalman filter of the
offset d (uT, body frame) left after the calibration's correction, b = A (m - o) - d.

A calibration fitted once (`flowodom calibrate mag`) or none at all leaves an offset that
turns every heading by up to |d_h| / B_h (B_h the field's horizontal strength: 20 uT at
mid-latitudes, so 5 uT is 15 deg) and, above the field checks' tolerances, has every sample
rejected. The site's field (the geomagnetic model's: strength B, inclination I) says what the
corrected field must be, whatever the heading: levelled by the estimator's tilt (M = Rz(-psi) R,
the attitude without its heading), l = M (b_c - d) has a horizontal norm B_h = B cos I and a
vertical part B_z = B sin I (up positive). Two scalar measurements per sample,

    g1 = |l_h| - B_h,   g2 = l_z - B_z,   dg/dd = -(u_h^T M_h), -M_z   (u_h = l_h / |l_h|),

update d and its covariance (each gated at `GATE2`: a motor's or steel's field is left out).
The heading does not enter them, so the filter cannot chase the heading it corrects. The
horizontal offset is observable only as the vehicle turns (the norm's gradient turns with the
field in the body): the norm is used once the vehicle's heading has turned through `MIN_ARC`
(before, the vertical part alone), from the centre of a circle fit of the levelled field over
that turn; until then its covariance stays the prior's, and
the heading it would turn
is carried by the heading measurement: its variance grows by j P j^T, j = d psi / d d, and so
does its floor (the offset is an error constant over minutes, as the floor's are). A random
walk of `[mag] iron_walk_uT` per sqrt(s) lets it follow a slowly changing iron (a battery
swapped, a payload moved).

`[mag] online_iron = auto` (the default) starts it only once AUTO_MISSES samples in a row
failed the field checks, i.e. once the iron is known to be off: on the shared quadrotor flights,
whose calibrated magnetometers pass them, refining anyway moved the offset by the motors'
fields and made the positions worse (docs/magnetometer.md); `on` always, `off` never. Off
without the site's field (nothing to hold the norm to).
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
from ..rotations import euler

Array = NDArray[np.float64]

GATE2 = 9.0  # a field's residual beyond 3 predicted sigmas is not the iron's
AUTO = 2.0  # IRON_ON's `auto`: refine once AUTO_MISSES samples in a row failed the field checks
AUTO_MISSES = 20
MIN_ARC = math.radians(120.0)  # the field's turn in the body before its norm holds the offset
UNSEEN_DEG = 10.0  # the heading's 1-sigma the offset's horizontal uncertainty may leave it
MAX_MISFIT = 0.2  # beyond this share of residuals left out, the offset does not fit
REJECTED_RUN = 40  # residuals in a row beyond the gate (20 samples) that restart the offset's
# A vehicle's hard iron is often 5-50 uT (steel, motors' magnets, the battery's wiring);
# what a fit leaves of it, a few.
UNCALIBRATED_PRIOR_UT = 20.0
CALIBRATED_PRIOR_UT = 2.0


@kernel()
def field_checked(st: Array, passed: bool) -> None:
    """Count the field checks' verdicts for `auto`: AUTO_MISSES failures in a row (the iron
    is off, not a passing disturbance) start the refinement, which then stays on."""
    if st[S.IRON_MISS] >= AUTO_MISSES:
        return
    st[S.IRON_MISS] = 0.0 if passed else st[S.IRON_MISS] + 1.0


@kernel()
def _level(st: Array) -> tuple[float, float, float, float, float, float, float, float, float]:
    """M = Rz(-psi) R of the estimated attitude st[S.Q] (row-major): the body turned into a
    world frame whose x is the body's heading (the tilt without the heading)."""
    w, x, y, z = st[S.Q], st[S.Q + 1], st[S.Q + 2], st[S.Q + 3]
    r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    n = math.hypot(r00, r10)
    c, s = (r00 / n, r10 / n) if n > 0.0 else (1.0, 0.0)
    return (
        c * r00 + s * r10,
        c * r01 + s * r11,
        c * r02 + s * r12,
        -s * r00 + c * r10,
        -s * r01 + c * r11,
        -s * r02 + c * r12,
        r20,
        r21,
        r22,
    )


@kernel()
def _update(st: Array, h0: float, h1: float, h2: float, nu: float, r: float) -> None:
    """One scalar measurement of the offset: innovation nu, gradient h, noise variance r."""
    c = S.IRON_COV
    p0 = st[c] * h0 + st[c + 1] * h1 + st[c + 2] * h2
    p1 = st[c + 3] * h0 + st[c + 4] * h1 + st[c + 5] * h2
    p2 = st[c + 6] * h0 + st[c + 7] * h1 + st[c + 8] * h2
    s = h0 * p0 + h1 * p1 + h2 * p2 + r
    if not s > 0.0 or nu * nu > GATE2 * s:
        st[S.IRON_NREJ] += 1.0
        st[S.IRON_REJ_RUN] += 1.0
        return
    st[S.IRON_REJ_RUN] = 0.0
    g = nu / s
    st[S.IRON] += p0 * g
    st[S.IRON + 1] += p1 * g
    st[S.IRON + 2] += p2 * g
    ph = (p0, p1, p2)
    for i in range(3):
        for j in range(i, 3):
            v = st[c + 3 * i + j] - ph[i] * ph[j] / s
            st[c + 3 * i + j] = v
            st[c + 3 * j + i] = v


@kernel()
def _turned(st: Array) -> bool:
    """Whether the vehicle's heading (the estimator's, st[S.Q]) has turned through MIN_ARC
    since the refinement began, and so the field through as much in the body. Before that the
    norm holds the offset only along the field, and a filter linearised on the circle of
    offsets it allows would settle on one point of it with a confidence it does not have. (The
    raw field's own direction would not do: beyond the horizontal field's strength an offset
    keeps it within a sector however far the vehicle turns.)"""
    _, _, a = euler(st, S.Q)
    if st[S.IRON_N] == 1.0:
        st[S.IRON_ARC] = a
        st[S.IRON_ARC + 1] = a
        st[S.IRON_ARC + 2] = a
    else:
        last = st[S.IRON_ARC]
        d = a - last
        last += math.atan2(math.sin(d), math.cos(d))
        st[S.IRON_ARC] = last
        st[S.IRON_ARC + 1] = min(st[S.IRON_ARC + 1], last)
        st[S.IRON_ARC + 2] = max(st[S.IRON_ARC + 2], last)
    return st[S.IRON_ARC + 2] - st[S.IRON_ARC + 1] >= MIN_ARC


@kernel()
def _circle(st: Array, lx: float, ly: float) -> None:
    """Add the levelled raw field (lx, ly: uT, no offset taken off) to the sums of the circle
    fit |l|^2 = 2 l . c + k, whose centre c starts the horizontal offset when the turn is seen
    (the filter's linearisation at 0 settled far off an offset near the field's strength)."""
    f = S.IRON_FIT
    q = lx * lx + ly * ly
    for k, v in enumerate((lx * lx, lx * ly, ly * ly, lx, ly, 1.0, q * lx, q * ly, q)):
        st[f + k] += v


@kernel()
def _start_from_circle(st: Array) -> None:
    """The horizontal offset set to the circle fit's centre (normal equations of [2 lx, 2 ly,
    1] against |l|^2, by Cramer's rule); left as it is where they are singular."""
    f = S.IRON_FIT
    sxx, sxy, syy, sx, sy, n = st[f], st[f + 1], st[f + 2], st[f + 3], st[f + 4], st[f + 5]
    qx, qy, q = st[f + 6], st[f + 7], st[f + 8]
    a00, a01, a02, a11, a12, a22 = 4 * sxx, 4 * sxy, 2 * sx, 4 * syy, 2 * sy, n
    b0, b1, b2 = 2 * qx, 2 * qy, q
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if not abs(det) > 1e-9 * (abs(a00 * a11 * a22) + 1e-300):
        return
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    st[S.IRON] = (c00 * b0 + c01 * b1 + c02 * b2) / det
    st[S.IRON + 1] = (c01 * b0 + c11 * b1 + c12 * b2) / det


@kernel()
def refine(st: Array, prm: Array, t: float, bx: float, by: float, bz: float) -> bool:
    """One corrected sample b_c (uT, body) refines the offset; returns whether it is on (the
    site's field known, `online_iron`). Call with the attitude refreshed."""
    mode = prm[P.IRON_ON]
    if mode == 0.0 or (mode == AUTO and st[S.IRON_MISS] < AUTO_MISSES):
        return False
    # No site field to hold it to; a non-finite sample (the readers drop them) would poison d.
    if math.isnan(prm[P.MAG_FIELD]) or not abs(bx) + abs(by) + abs(bz) < math.inf:
        return False
    c = S.IRON_COV
    if st[S.IRON_N] == 0.0:
        for i in range(3):
            st[c + 4 * i] = prm[P.IRON_PRIOR_VAR]
    else:
        walk = prm[P.IRON_WALK_VAR] * max(t - st[S.IRON_T], 0.0)
        for i in range(3):
            st[c + 4 * i] += walk
    if st[S.IRON_REJ_RUN] >= REJECTED_RUN:
        # Every residual beyond the gate for this long: the offset is further off than its
        # covariance says (a prior set too small, an iron changed at once). Start it afresh.
        for i in range(9):
            st[c + i] = UNCALIBRATED_PRIOR_UT**2 if i % 4 == 0 else 0.0
        st[S.IRON_REJ_RUN] = 0.0
    st[S.IRON_T] = t
    st[S.IRON_N] += 1.0
    strength, incl = prm[P.MAG_FIELD], prm[P.MAG_FIELD + 1]
    b_h, b_z = strength * math.cos(incl), strength * math.sin(incl)
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = _level(st)
    r = prm[P.IRON_NOISE_VAR]
    # The vertical part first: it needs no turn to be seen.
    x0, x1, x2 = bx - st[S.IRON], by - st[S.IRON + 1], bz - st[S.IRON + 2]
    lz = m20 * x0 + m21 * x1 + m22 * x2
    _update(st, -m20, -m21, -m22, -(lz - b_z), r)
    if st[S.IRON_FITTED] == 0.0:
        _circle(st, m00 * bx + m01 * by + m02 * bz, m10 * bx + m11 * by + m12 * bz)
        if not _turned(st):
            return True
        _start_from_circle(st)
        st[S.IRON_FITTED] = 1.0
    x0, x1, x2 = bx - st[S.IRON], by - st[S.IRON + 1], bz - st[S.IRON + 2]
    lx = m00 * x0 + m01 * x1 + m02 * x2
    ly = m10 * x0 + m11 * x1 + m12 * x2
    n = math.hypot(lx, ly)
    if n > 0.0:
        ux, uy = lx / n, ly / n
        h0 = -(ux * m00 + uy * m10)
        h1 = -(ux * m01 + uy * m11)
        h2 = -(ux * m02 + uy * m12)
        _update(st, h0, h1, h2, -(n - b_h), r)
    return True


@kernel()
def heading_var(st: Array, bx: float, by: float, bz: float) -> float:
    """The variance (rad^2) the offset's uncertainty gives the heading of the corrected
    sample b_c - d (uT, body): j P j^T, j the heading's gradient over d."""
    if st[S.IRON_N] == 0.0:
        return 0.0
    m00, m01, m02, m10, m11, m12, _, _, _ = _level(st)
    x0, x1, x2 = bx - st[S.IRON], by - st[S.IRON + 1], bz - st[S.IRON + 2]
    lx = m00 * x0 + m01 * x1 + m02 * x2
    ly = m10 * x0 + m11 * x1 + m12 * x2
    n2 = lx * lx + ly * ly
    if not n2 > 0.0:
        return 0.0
    # psi = atan2(ly, lx) of l = M (b_c - d): d psi / d l_h = (-ly, lx) / n2, d l / d d = -M.
    j0 = (ly * m00 - lx * m10) / n2
    j1 = (ly * m01 - lx * m11) / n2
    j2 = (ly * m02 - lx * m12) / n2
    c = S.IRON_COV
    v = 0.0
    for i, ji in enumerate((j0, j1, j2)):
        v += ji * (st[c + 3 * i] * j0 + st[c + 3 * i + 1] * j1 + st[c + 3 * i + 2] * j2)
    return v


def fill_params(prm: Array, mag: Mapping[str, Any], calibrated: bool) -> None:
    """`[mag] online_iron` (off, on, auto), `iron_prior_uT` (nan: 2 uT with a calibration's
    iron and `on`, else 20), `iron_noise_uT`, `iron_walk_uT`."""
    prior = float(mag["iron_prior_uT"])
    if math.isnan(prior):
        # `auto` starts only when the field checks fail: the calibration is off by more than
        # a calibration leaves (their tolerance, 15 %, is 7-9 uT), whatever it said.
        trusted = calibrated and mag["online_iron"] == "on"
        prior = CALIBRATED_PRIOR_UT if trusted else UNCALIBRATED_PRIOR_UT
    prm[P.IRON_ON] = {"off": 0.0, "on": 1.0, "auto": AUTO}[mag["online_iron"]]
    prm[P.IRON_PRIOR_VAR] = prior**2
    prm[P.IRON_NOISE_VAR] = float(mag["iron_noise_uT"]) ** 2
    prm[P.IRON_WALK_VAR] = float(mag["iron_walk_uT"]) ** 2


def warnings(st: Array, prm: Array) -> tuple[str, ...]:
    """What the refinement found worth saying: an offset the calibration left (over 3 sigma
    and 1 uT), or a horizontal offset never seen (the vehicle did not turn enough) whose
    uncertainty still weakens the headings by more than 10 deg."""
    if prm[P.IRON_ON] == 0.0 or st[S.IRON_N] == 0.0:
        return ()
    d = st[S.IRON : S.IRON + 3]
    cov = st[S.IRON_COV : S.IRON_COV + 9].reshape(3, 3)
    sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
    vals = ", ".join(f"{a:+.1f} +- {s:.1f}" for a, s in zip(d, sig, strict=True))
    n = f"{int(st[S.IRON_N])} samples" + (
        f", {int(st[S.IRON_NREJ])} residuals beyond 3 sigma left out" if st[S.IRON_NREJ] else ""
    )
    out = []
    b_h = prm[P.MAG_FIELD] * math.cos(prm[P.MAG_FIELD + 1])
    if math.degrees(float(sig[:2].max()) / b_h) > UNSEEN_DEG:
        out.append(
            f"magnetometer: its hard iron was not seen while running (the vehicle turned "
            f"less than {math.degrees(MIN_ARC):.0f} deg while it ran; [{vals}] uT, body x, y, "
            f"z, from {n}), so its headings stayed weak: "
            "`flowodom calibrate mag` on a log that turns through every heading fits it"
        )
    elif st[S.IRON_NREJ] > MAX_MISFIT * 2.0 * st[S.IRON_N]:
        out.append(
            f"magnetometer: the hard iron refined while running ([{vals}] uT, body x, y, z, "
            f"from {n}) does not fit the site's field (a disturbance, or a soft iron it does "
            "not model): the headings it corrects are weak or rejected; `flowodom calibrate "
            "mag` fits the soft iron too"
        )
    elif np.any((np.abs(d) > 3.0 * sig) & (np.abs(d) > 1.0)):
        out.append(
            f"magnetometer: the run found a hard iron of [{vals}] uT (body x, y, z, from {n}) "
            "left after the calibration's correction, and corrected for it"
        )
    return tuple(out)
