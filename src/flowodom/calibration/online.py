"""Online scale calibration (paper section 2.3): learn s(h) while driving.

Every window (3 s), a battery of trust heuristics decides whether the wheel odometry was good
(all wheels agree with the mean and on direction, speed above the noise floor, small yaw rate,
level enough, adequate flow quality, not stationary). An accepted window adds a point (mean
height, flow speed / wheel speed). With `[online] source = reference` the trusted source is the
log's reference (motion capture, a GPS before an outage) while its samples come: a window's
point is the flow's horizontal displacement with scale 1 over the reference's between the
window's first and last reference samples, judged by `reference_verdict` (the verdict of
`calibrate reference`'s windows) and by the flow's quality. Against a noisy reference a window
`grows` 3 s at a time until the flow has moved WINDOW_MARGIN times the displacement the verdict
needs against that noise (`noise_travel`), to MAX_WINDOW_S at most. A recursive locally weighted
linear least squares over height gives the scale at the current height: fixed-memory
sufficient statistics per height bin (1 cm), forgotten exponentially over moving time so the
scale follows surface changes, and a Gaussian kernel over bins at query time, cached per bin
centre until the data change. Where
the kernel-weighted count of local points is too small there is no local fit (NaN) and
`scale` falls back to the manual curve.

Compiled per-sample code called from `odometry.step`, so streaming and batch replay give
identical numbers; its state is the `ONLINE_*` fields of the state vector (`state`), the open
window's accumulators at `WIN_*` offsets and each closed window's verdict at `REC_*` offsets
(`verdicts`: the reasons, and the table of a run's verdicts).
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
from .verdicts import (
    MAX_WINDOW_S,
    PLAUSIBLE,
    R_DIRECTION,
    R_FLOW_DIRECTION,
    R_IMPLAUSIBLE,
    R_NO_DATA,
    R_NO_REFERENCE,
    R_NOISE_FLOOR,
    R_OK,
    R_QUALITY,
    R_SHORT,
    R_SLOPE,
    R_STATIONARY,
    R_WHEELS,
    R_YAW,
    SOURCE_REFERENCE,
    SOURCES,
    WINDOW_MARGIN,
    grows,
    noise_travel,
    reference_verdict,
)
from .verdicts import REASONS as REASONS
from .verdicts import Windows as Windows
from .verdicts import empty_windows as empty_windows
from .verdicts import windows_of as windows_of

Array = NDArray[np.float64]

YAW_LOWPASS_S = 0.2  # time constant of the yaw-rate low-pass: gyro noise off, a 1 s turn on
RIDGE = 0.2  # slope prior: heights spread much less than RIDGE * bandwidth fit a local constant
KERNEL_REACH = 4.0  # bandwidths: bins farther than this carry under exp(-8) of the weight
WINDOW_S = 3.0  # [online] window_s = nan: the paper's windows, the shortest against a reference


@kernel()
def _reset_window(st: Array, t0: float, stationary: float) -> None:
    w = S.ONLINE_WIN
    for i in range(S.WIN_SIZE):
        st[w + i] = 0.0
    st[w + S.WIN_STARTED] = 1.0
    st[w + S.WIN_T0] = t0
    st[w + S.WIN_PERIODS] = 1.0
    st[w + S.WIN_QMIN] = np.inf
    st[w + S.WIN_WMIN] = np.inf
    st[w + S.WIN_STAT] = stationary


@kernel()
def _forget(st: Array, prm: Array, dt: float) -> None:
    lam = math.exp(-dt / prm[P.ONLINE_MEMORY])
    if lam >= 1.0:
        return
    for j in range(S.ONLINE_BINS):
        b = S.ONLINE_STATS + S.BIN_SIZE * j
        if st[b + S.BIN_W] == 0.0:
            continue
        for i in range(S.BIN_N):
            st[b + i] *= lam * lam if i == S.BIN_W2 else lam
    st[S.ONLINE_VER] += 1.0


@kernel()
def _learn(st: Array, prm: Array, h: float, s: float) -> None:
    # Above the grid a point is filed at its top (`scale_at` asks there for any height above
    # it): filed at its own height, the top bin's centre would weigh it at exp(-40) and more.
    h = min(h, prm[P.ONLINE_BIN] * S.ONLINE_BINS)
    j = min(max(int(h / prm[P.ONLINE_BIN]), 0), S.ONLINE_BINS - 1)
    b = S.ONLINE_STATS + S.BIN_SIZE * j
    st[b + S.BIN_W] += 1.0
    st[b + S.BIN_W2] += 1.0
    st[b + S.BIN_H] += h
    st[b + S.BIN_HH] += h * h
    st[b + S.BIN_S] += s
    st[b + S.BIN_HS] += h * s
    st[b + S.BIN_SS] += s * s
    st[b + S.BIN_N] += 1.0
    st[S.ONLINE_VER] += 1.0


@kernel()
def _wheel_verdict(st: Array, prm: Array) -> tuple[int, float, float, float]:
    """The open window against the wheels: (reason, wheel speed m/s, flow speed m/s, scale)."""
    w = S.ONLINE_WIN
    nf, nw = st[w + S.WIN_NF], st[w + S.WIN_NW]
    vf = st[w + S.WIN_SF] / nf if nf > 0 else np.nan
    vw = st[w + S.WIN_SW] / nw if nw > 0 else np.nan
    s = vf / vw if nf > 0 and nw > 0 and vw != 0.0 else np.nan
    floor = prm[P.ONLINE_NOISE_FLOOR]
    if nf == 0 or nw == 0:
        reason = R_NO_DATA
    elif st[w + S.WIN_STAT] > 0.0:
        reason = R_STATIONARY
    elif st[w + S.WIN_WMIN] < floor:
        reason = R_NOISE_FLOOR
    elif st[w + S.WIN_NMIX] > 0 or (st[w + S.WIN_NPOS] > 0 and st[w + S.WIN_NNEG] > 0):
        reason = R_DIRECTION
    elif st[w + S.WIN_DEV] > prm[P.ONLINE_WHEEL_TOL]:
        reason = R_WHEELS
    elif st[w + S.WIN_YAW] > prm[P.ONLINE_MAX_YAW]:
        reason = R_YAW
    elif st[w + S.WIN_PITCH] > prm[P.ONLINE_MAX_PITCH]:
        reason = R_SLOPE
    elif st[w + S.WIN_QMIN] < prm[P.ONLINE_MIN_QUALITY]:
        reason = R_QUALITY
    elif not s > 0.0:
        reason = R_FLOW_DIRECTION
    elif s < PLAUSIBLE[0] or s > PLAUSIBLE[1]:
        reason = R_IMPLAUSIBLE
    else:
        reason = R_OK
    return reason, vw, vf, s


@kernel()
def _reference_verdict(st: Array, prm: Array) -> tuple[int, float, float, float]:
    """The open window against the reference, between its first and last reference sample:
    (reason, reference speed m/s, flow speed m/s, scale)."""
    w = S.ONLINE_WIN
    span = st[w + S.WIN_TR1] - st[w + S.WIN_TR0]
    covered = st[w + S.WIN_NR] >= 2.0 and span > 0.0
    if not covered:
        span = np.nan
    d_ref = math.hypot(
        st[w + S.WIN_R1] - st[w + S.WIN_R0], st[w + S.WIN_R1 + 1] - st[w + S.WIN_R0 + 1]
    )
    d_flow = math.hypot(
        st[w + S.WIN_D1] - st[w + S.WIN_D0], st[w + S.WIN_D1 + 1] - st[w + S.WIN_D0 + 1]
    )
    s = d_flow / d_ref if covered and d_ref > 0.0 else np.nan
    if st[w + S.WIN_NF] == 0:
        return R_NO_DATA, np.nan, np.nan, np.nan
    reason = reference_verdict(
        covered,
        st[w + S.WIN_STAT] > 0.0,
        d_ref,
        s,
        math.sqrt(st[w + S.WIN_SPIN]),
        prm[P.ONLINE_REF_SIGMA],
        prm[P.ONLINE_MIN_DIST],
        prm[P.ONLINE_MAX_SPIN],
    )
    if reason == R_OK and st[w + S.WIN_QMIN] < prm[P.ONLINE_MIN_QUALITY]:
        reason = R_QUALITY
    if covered:
        st[S.ONLINE_NREF] += 1.0
        st[S.ONLINE_NSHORT] += 1.0 if reason == R_SHORT else 0.0
    return reason, d_ref / span, d_flow / span, s


@kernel()
def _close_window(st: Array, prm: Array, t0: float, t1: float) -> None:
    w = S.ONLINE_WIN
    nf = st[w + S.WIN_NF]
    h = st[w + S.WIN_SH] / nf if nf > 0 else np.nan
    if prm[P.ONLINE_SOURCE] == SOURCE_REFERENCE:
        reason, vw, vf, s = _reference_verdict(st, prm)
    else:
        reason, vw, vf, s = _wheel_verdict(st, prm)
    # Forget over moving time only (a parked vehicle keeps its calibration), and only when a
    # new point arrives: without new evidence the old points remain the best estimate.
    # Without the reference the window's motion is unknown but for the stationary verdict.
    unseen = reason == R_NO_REFERENCE and st[w + S.WIN_STAT] > 0.0
    if reason != R_NO_DATA and reason != R_STATIONARY and reason != R_NOISE_FLOOR and not unseen:
        st[S.ONLINE_FORGET_DT] += t1 - t0
    if reason == R_OK:
        _forget(st, prm, st[S.ONLINE_FORGET_DT])
        st[S.ONLINE_FORGET_DT] = 0.0
        _learn(st, prm, h, s)
    r = S.ONLINE_LAST
    st[r + S.REC_T_START] = t0
    st[r + S.REC_T_END] = t1
    st[r + S.REC_HEIGHT] = h
    st[r + S.REC_WHEEL_SPEED] = vw
    st[r + S.REC_FLOW_SPEED] = vf
    st[r + S.REC_SCALE] = s
    st[r + S.REC_ACCEPTED] = 1.0 if reason == R_OK else 0.0
    st[r + S.REC_REASON] = reason
    st[S.ONLINE_NWIN] += 1.0


@kernel()
def advance(st: Array, prm: Array, t: float) -> None:
    """Before a sample at time t (s) is processed: close the open window when t is past its end.

    The window's verdict goes to st[S.ONLINE_LAST:] and st[S.ONLINE_NWIN] counts up; windows are
    consecutive [t0, t0 + n window) from the first sample on (n = 1 unless it `grows`), empty
    ones are skipped.
    """
    if prm[P.ONLINE_ON] <= 0.0:
        return
    w = S.ONLINE_WIN
    stationary = st[S.STATIONARY]
    if st[w + S.WIN_STARTED] == 0.0:
        _reset_window(st, t, stationary)
        return
    # The verdict held since the previous sample belongs to the window that is ending.
    st[w + S.WIN_STAT] = max(st[w + S.WIN_STAT], stationary)
    t0 = st[w + S.WIN_T0]
    length = prm[P.ONLINE_WINDOW]
    n = st[w + S.WIN_PERIODS]
    if t < t0 + length * n:
        return
    # A window grows only into the period t is in: not across a silence of a whole period.
    if t < t0 + length * (n + 1.0) and grows(st, prm, length * n):
        st[w + S.WIN_PERIODS] = n + 1.0
        return
    _close_window(st, prm, t0, t0 + length * n)
    # At least one window on: t0 + n length may round to t while (t - t0) / length is under n
    # (t0 = 126.7 s, 6 s windows), and the same window would close again at every sample.
    _reset_window(st, t0 + length * max(math.floor((t - t0) / length), n), stationary)


@kernel()
def on_imu(st: Array, prm: Array, t: float, wx: float, wy: float, wz: float) -> None:
    """IMU sample at t (s), body rotation rate wx wy wz (rad/s); call before the attitude
    update."""
    if prm[P.ONLINE_ON] <= 0.0:
        return
    # Squared (the root taken once per window, and only where a verdict reads it).
    a = S.ONLINE_WIN + S.WIN_SPIN
    st[a] = max(st[a], wx * wx + wy * wy + wz * wz)
    if st[S.HAS_IMU] > 0.0:
        dt = t - st[S.T_IMU]
        st[S.ONLINE_YAW_LP] += dt / (YAW_LOWPASS_S + dt) * (wz - st[S.ONLINE_YAW_LP])
    else:
        st[S.ONLINE_YAW_LP] = wz
    a = S.ONLINE_WIN + S.WIN_YAW
    st[a] = max(st[a], abs(st[S.ONLINE_YAW_LP]))
    # sin(pitch) = -R[2, 0] of the body-to-world rotation.
    r20 = 2.0 * (st[S.Q + 1] * st[S.Q + 3] - st[S.Q] * st[S.Q + 2])
    a = S.ONLINE_WIN + S.WIN_PITCH
    st[a] = max(st[a], abs(r20))


@kernel()
def on_wheels(st: Array, prm: Array, d: Array) -> None:
    """Wheel sample: speeds d (m/s, NaN-padded); st[S.WHEEL_SPEED] already holds their mean
    over the ground (divided by 1 + base slip)."""
    if prm[P.ONLINE_ON] <= 0.0:
        return
    w = S.ONLINE_WIN
    m = st[S.WHEEL_SPEED]  # ground speed: the wheels' mean corrected for their base slip
    raw = m * (1.0 + prm[P.WHEEL_SLIP])
    scale = max(abs(raw), prm[P.ONLINE_NOISE_FLOOR], 1e-9)
    dev = 0.0
    npos = 0
    nneg = 0
    n = 0
    for i in range(S.EVENT_WIDTH):
        if math.isnan(d[i]):
            continue
        n += 1
        dev = max(dev, abs(d[i] - raw) / scale)
        if d[i] > 0.0:
            npos += 1
        elif d[i] < 0.0:
            nneg += 1
    if npos == n:
        st[w + S.WIN_NPOS] += 1.0
    elif nneg == n:
        st[w + S.WIN_NNEG] += 1.0
    else:
        st[w + S.WIN_NMIX] += 1.0
    st[w + S.WIN_NW] += 1.0
    st[w + S.WIN_SW] += m
    st[w + S.WIN_DEV] = max(st[w + S.WIN_DEV], dev)
    st[w + S.WIN_WMIN] = min(st[w + S.WIN_WMIN], abs(m))


@kernel()
def on_flow(st: Array, prm: Array, raw_speed: float, height: float, quality: float) -> None:
    """Flow sample used by the estimator: its unscaled signed speed (m/s), height (m), quality."""
    if prm[P.ONLINE_ON] <= 0.0:
        return
    w = S.ONLINE_WIN
    st[w + S.WIN_NF] += 1.0
    st[w + S.WIN_SF] += raw_speed
    st[w + S.WIN_SH] += height
    if not math.isnan(quality):
        st[w + S.WIN_QMIN] = min(st[w + S.WIN_QMIN], quality)


@kernel()
def on_motion(
    st: Array, prm: Array, t: float, vx: float, vy: float, hold: bool, prev: float
) -> None:
    """Against a reference: the flow sample at t (s) whose horizontal world velocity with scale
    1 is (vx, vy) m/s extends the flow's displacement as the position is extended, the
    previous sample's velocity weighing `prev` of the interval (`odometry`: [flow]
    integration), not across a split (`hold`)."""
    if prm[P.ONLINE_ON] <= 0.0 or prm[P.ONLINE_SOURCE] != SOURCE_REFERENCE:
        return
    dt = t - st[S.ONLINE_T_DISP]
    if dt > 0.0 and not hold:
        st[S.ONLINE_DISP] += dt * ((1.0 - prev) * vx + prev * st[S.ONLINE_VRAW])
        st[S.ONLINE_DISP + 1] += dt * ((1.0 - prev) * vy + prev * st[S.ONLINE_VRAW + 1])
    st[S.ONLINE_VRAW] = vx
    st[S.ONLINE_VRAW + 1] = vy
    st[S.ONLINE_T_DISP] = t


@kernel()
def on_reference(st: Array, prm: Array, t: float, d: Array) -> None:
    """A reference sample at t (s), position d[0:3] (ENU m): the window's first or latest,
    paired with the flow's displacement carried on to t at its last velocity."""
    if prm[P.ONLINE_ON] <= 0.0 or prm[P.ONLINE_SOURCE] != SOURCE_REFERENCE:
        return
    dt = t - st[S.ONLINE_T_DISP]
    if not dt >= 0.0:  # no flow yet (nan): nothing to pair it with
        return
    w = S.ONLINE_WIN
    dx = st[S.ONLINE_DISP] + dt * st[S.ONLINE_VRAW]
    dy = st[S.ONLINE_DISP + 1] + dt * st[S.ONLINE_VRAW + 1]
    if st[w + S.WIN_NR] == 0.0:
        st[w + S.WIN_TR0] = t
        st[w + S.WIN_R0] = d[0]
        st[w + S.WIN_R0 + 1] = d[1]
        st[w + S.WIN_D0] = dx
        st[w + S.WIN_D0 + 1] = dy
    st[w + S.WIN_TR1] = t
    st[w + S.WIN_R1] = d[0]
    st[w + S.WIN_R1 + 1] = d[1]
    st[w + S.WIN_D1] = dx
    st[w + S.WIN_D1 + 1] = dy
    st[w + S.WIN_NR] += 1.0


@kernel()
def on_flow_dropped(st: Array, prm: Array, quality: float) -> None:
    """A flow sample dropped for low quality still counts against its window's quality."""
    if prm[P.ONLINE_ON] > 0.0:
        st[S.ONLINE_WIN + S.WIN_QMIN] = min(st[S.ONLINE_WIN + S.WIN_QMIN], quality)


@kernel()
def local_fit(st: Array, prm: Array, h0: float) -> tuple[float, float, float]:
    """Locally weighted linear least squares of the learned points at height h0 (m).

    Returns (scale, its variance, kernel-weighted count of local points); scale is NaN when
    the count is below P.ONLINE_MIN_POINTS. The count ignores forgetting (it says whether the
    height is covered); the fit weighs each point by its decayed memory times the kernel, and
    its variance is the sandwich estimate of the intercept with the local residual variance.
    """
    bw = prm[P.ONLINE_BW]
    dh = prm[P.ONLINE_BIN]
    jc = int(h0 / dh)
    reach = int(KERNEL_REACH * bw / dh) + 1
    count = sk = s1 = s2 = ss = s1s = sss = sk2 = 0.0
    for j in range(max(jc - reach, 0), min(jc + reach, S.ONLINE_BINS - 1) + 1):
        b = S.ONLINE_STATS + S.BIN_SIZE * j
        wj = st[b + S.BIN_W]
        if st[b + S.BIN_N] == 0.0 or wj < 1e-250:
            continue
        hj = st[b + S.BIN_H]
        u = (hj / wj - h0) / bw
        k = math.exp(-0.5 * u * u)
        count += k * st[b + S.BIN_N]
        sk += k * wj
        s1 += k * (hj - h0 * wj)
        s2 += k * (st[b + S.BIN_HH] - 2.0 * h0 * hj + h0 * h0 * wj)
        ss += k * st[b + S.BIN_S]
        s1s += k * (st[b + S.BIN_HS] - h0 * st[b + S.BIN_S])
        sss += k * st[b + S.BIN_SS]
        sk2 += k * k * st[b + S.BIN_W2]
    if not count >= prm[P.ONLINE_MIN_POINTS] or not sk > 1e-250 * count:
        return np.nan, np.nan, count
    s2r = s2 + sk * (RIDGE * bw) ** 2
    det = sk * s2r - s1 * s1
    a = (s2r * ss - s1 * s1s) / det
    b1 = (sk * s1s - s1 * ss) / det
    rss = sss - 2.0 * a * ss - 2.0 * b1 * s1s + a * a * sk + 2.0 * a * b1 * s1 + b1 * b1 * s2
    neff = sk * sk / sk2
    sigma2 = max(rss, 0.0) / sk * neff / max(neff - 2.0, 1.0)
    return a, sigma2 * (s2r / det) * (sk2 / sk), count


@kernel()
def centre_fit(st: Array, prm: Array, j: int) -> tuple[float, float]:
    """`local_fit` at the centre of height bin j, cached until the learned data change:
    (scale, variance), scale NaN where the centre has too few local points."""
    c = S.ONLINE_CACHE + 3 * j
    if st[c] != st[S.ONLINE_VER] + 1.0:
        s, var, _ = local_fit(st, prm, (j + 0.5) * prm[P.ONLINE_BIN])
        st[c] = st[S.ONLINE_VER] + 1.0
        st[c + 1] = s
        st[c + 2] = var
    return st[c + 1], st[c + 2]


def carry(learned: Array, st: Array) -> None:
    """What a run learned (its state vector `learned`: the fit's sums and the counts its
    warnings use) into the state st of a run that goes on from there."""
    for a, n in (
        (S.ONLINE_VER, 2),
        (S.ONLINE_NREF, 2),
        (S.ONLINE_STATS, S.ONLINE_BINS * S.BIN_SIZE),
        (S.ONLINE_CACHE, S.ONLINE_BINS * 3),
    ):
        st[a : a + n] = learned[a : a + n]


def learns(cfg: Mapping[str, Mapping[str, Any]]) -> bool:
    """Whether the run collects windows: the flow is the speed source and the scale is online
    or batch."""
    sp = cfg["speed"]
    return bool(sp["scale"] in ("online", "batch") and sp["source"] == "flow")


def uses_reference(cfg: Mapping[str, Mapping[str, Any]]) -> bool:
    """Whether the run learns against the reference ([online] source = reference), which it
    then needs as a stream."""
    return learns(cfg) and cfg["online"]["source"] == "reference"


def fill_params(prm: Array, cfg: Mapping[str, Mapping[str, Any]]) -> None:
    """Write the `[online]` settings into the parameter vector (windows are collected when
    `learns`); against a reference, `[calibrate]`'s window rules and `[reference]`'s noise."""
    on, cal, sigma = cfg["online"], cfg["calibrate"], cfg["reference"]["sigma_xy_m"]
    prm[P.ONLINE_ON] = 1.0 if learns(cfg) else 0.0
    prm[P.ONLINE_SOURCE] = SOURCES.index(on["source"])
    prm[P.ONLINE_REF_SIGMA] = sigma
    prm[P.ONLINE_MIN_DIST] = cal["min_distance_m"]
    prm[P.ONLINE_MAX_SPIN] = cal["max_rotation_rate"]
    # nan: the paper's windows, grown against a noisy reference until the flow's travel is
    # long against its noise (`grows`); a length the user gave: windows of that length.
    window = on["window_s"]
    prm[P.ONLINE_WINDOW] = WINDOW_S if math.isnan(window) else window
    sized = math.isnan(window) and on["source"] == "reference"
    prm[P.ONLINE_TRAVEL] = WINDOW_MARGIN * noise_travel(sigma) if sized else 0.0
    prm[P.ONLINE_WHEEL_TOL] = on["wheel_tolerance"]
    prm[P.ONLINE_NOISE_FLOOR] = on["noise_floor"]
    prm[P.ONLINE_MAX_YAW] = on["max_yaw_rate"]
    prm[P.ONLINE_MAX_PITCH] = math.sin(min(on["max_pitch"], math.pi / 2))
    prm[P.ONLINE_BW] = on["bandwidth_m"]
    prm[P.ONLINE_MIN_POINTS] = on["min_points"]
    prm[P.ONLINE_MIN_QUALITY] = on["min_quality"]
    prm[P.ONLINE_MEMORY] = on["memory_s"]
    prm[P.ONLINE_BIN] = on["height_max_m"] / S.ONLINE_BINS


def warnings(st: Array, prm: Array) -> tuple[str, ...]:
    """Against a reference: most windows it covered too short for its noise means the windows
    are too short for it (each needs 28 sigma_xy_m of travel)."""
    n, short = int(st[S.ONLINE_NREF]), int(st[S.ONLINE_NSHORT])
    if prm[P.ONLINE_ON] <= 0.0 or not short > n // 2:
        return ()
    how = (
        f"windows grow to {MAX_WINDOW_S:g} s at most: set online.window_s longer"
        if prm[P.ONLINE_TRAVEL] > 0.0
        else "lengthen online.window_s, or leave it nan to size them from the noise"
    )
    return (
        f"online calibration: {short} of {n} windows the reference covered were too short for "
        f"its noise (reference.sigma_xy_m = {prm[P.ONLINE_REF_SIGMA]:.3g} m: each needs "
        f"{noise_travel(prm[P.ONLINE_REF_SIGMA]):.3g} m of travel); {how}",
    )
