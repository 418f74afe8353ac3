"""Velocity scale calibration (paper section 2.3, eq. 8: v_measured = s(h) v_actual + b + noise).

Three ways to know s(h), the flow sensor's scale as a function of its height above the ground:

- manual: per calibration run (a log with a reference, or a known distance) the scale at the
  run's mean height; a quadratic s(h) per condition class (day, night, ...) with its coefficient
  covariance and residuals (`fit_curve`, `run_scale`), stored in a calibration TOML file.
- online: while driving, every window (3 s) a battery of trust heuristics decides whether the
  wheel odometry was good (all wheels agree with the mean and on direction, speed above the
  noise floor, small yaw rate, adequate flow quality, not stationary). An accepted window adds a
  point (mean height, flow speed / wheel speed). A recursive locally weighted linear least
  squares over height gives the scale at the current height: fixed-memory sufficient statistics
  per 1 cm height bin, forgotten exponentially over moving time so the scale follows surface
  changes, and a Gaussian kernel over bins at query time (cached per bin centre until the data
  change). Where the kernel-weighted count of local points is too small the manual curve is the
  fallback, and without one the scale is 1 (counted, so the caller can warn).
- batch: all accepted windows of a log at once, split where the scale changes (surfaces) and a
  curve per piece (`fit_batch`); `run` with `scale = "batch"` uses it and re-runs.

The online part is compiled per-sample code called from `odometry.step`, so streaming and batch
replay give identical numbers. Its state lives in the `S_CAL_*` fields of the state vector.
"""

from __future__ import annotations

import math
import warnings as _warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from ._kernel import kernel
from .errors import InputError
from .log import Log
from .state import (
    CAL_BIN_STATS,
    CAL_BINS,
    CAL_RECORD,
    CAL_WINDOW,
    EVENT_WIDTH,
    P_AC_BIN,
    P_AC_BW,
    P_AC_MAX_PITCH,
    P_AC_MAX_YAW,
    P_AC_MEMORY,
    P_AC_MIN_POINTS,
    P_AC_MIN_QUALITY,
    P_AC_NOISE_FLOOR,
    P_AC_ON,
    P_AC_WHEEL_TOL,
    P_AC_WINDOW,
    P_CLAMP_STATIONARY,
    P_MAN_C,
    P_MAN_COV,
    P_MAN_H,
    P_MAN_OK,
    P_MAN_VAR0,
    P_SCALE_MODE,
    P_SCALE_TAU,
    P_SPEED_SOURCE,
    P_UNIT_VAR,
    P_WHEEL_SLIP,
    S_CAL_CACHE,
    S_CAL_FORGET_DT,
    S_CAL_LAST,
    S_CAL_N_FALLBACK,
    S_CAL_N_UNIT,
    S_CAL_NWIN,
    S_CAL_STATS,
    S_CAL_VER,
    S_CAL_WIN,
    S_CAL_YAW_LP,
    S_HAS_IMU,
    S_Q,
    S_SCALE,
    S_SCALE_VAR,
    S_SPEED,
    S_STATIONARY,
    S_T_IMU,
    S_WHEEL_SPEED,
    W_VB,
)

Array = NDArray[np.float64]
Config = Mapping[str, Mapping[str, Any]]

MODES = ("none", "manual", "online", "batch")
MODE_NONE, MODE_MANUAL, MODE_ONLINE, MODE_BATCH = range(4)
# Where a flow sample's scale came from (trajectory column `scale_source`).
SOURCES = ("none", "manual", "online", "batch", "unit", "wheels")
SRC_NONE, SRC_MANUAL, SRC_ONLINE, SRC_BATCH, SRC_UNIT, SRC_WHEELS = range(6)
# Window verdicts, in the order the heuristics are tested (the first failing one is reported).
REASONS = (
    "accepted",
    "no flow or wheel data",
    "stationary",
    "below noise floor",
    "wheels disagree on direction",
    "wheel speeds disagree",
    "yaw rate",
    "slope",
    "flow quality",
    "flow and wheels disagree on direction",
    "implausible scale",
)
(
    R_OK,
    R_NO_DATA,
    R_STATIONARY,
    R_NOISE_FLOOR,
    R_DIRECTION,
    R_WHEELS,
    R_YAW,
    R_SLOPE,
    R_QUALITY,
    R_FLOW_DIRECTION,
    R_IMPLAUSIBLE,
) = range(len(REASONS))
WINDOW_COLUMNS = (
    "t_start",
    "t_end",
    "height",
    "wheel_speed",
    "flow_speed",
    "scale",
    "accepted",
    "reason",
)

# Open-window accumulators, offsets into st[S_CAL_WIN:].
(
    A_STARTED,
    A_T0,
    A_NF,  # flow samples
    A_SF,  # sum of raw (unscaled) signed flow speed
    A_SH,  # sum of height
    A_QMIN,  # lowest flow quality
    A_NW,  # wheel samples
    A_SW,  # sum of mean wheel speed
    A_DEV,  # largest |wheel - mean| / |mean|
    A_WMIN,  # smallest |mean wheel speed|
    A_NPOS,  # wheel samples with every wheel forward
    A_NNEG,  # ... every wheel backward
    A_NMIX,  # ... wheels disagreeing on direction
    A_YAW,  # largest |low-passed yaw rate|
    A_STAT,  # 1 if stationary at any time
    A_PITCH,  # largest |sin pitch|
) = range(16)
assert A_PITCH < CAL_WINDOW
# Per-bin sufficient statistics, offsets into a bin's CAL_BIN_STATS slots.
B_W, B_W2, B_H, B_HH, B_S, B_HS, B_SS, B_N = range(CAL_BIN_STATS)
YAW_LOWPASS_S = 0.2  # time constant of the yaw-rate low-pass: gyro noise off, a 1 s turn on
RIDGE = 0.2  # slope prior: heights spread much less than RIDGE * bandwidth fit a local constant
SEGMENT_LAG = 8  # windows: ~30 s of driving apart
WINSOR_SIGMA = 3.0  # a window is pulled to this many robust sigma of its neighbours' median
CLIP_SIGMA = 4.0  # a window this many robust sigma off its piece's curve is a fault
SCALE_FLOOR = 1e-4  # smallest scatter of window scales the batch fit believes (resolution)
CHI2_1_MEDIAN = 0.4549  # median of a chi-square variable of one degree of freedom
# Moving windows whose flow/wheel ratio still follows the surface: refused as turns or hills,
# not for want of motion or as a fault. The batch fit finds surface changes in them.
SEGMENT_REASONS = (R_OK, R_WHEELS, R_YAW, R_SLOPE)
UNTRUSTED_SIGMA = 0.02  # bias of refused windows' ratio when the log cannot measure it
PLAUSIBLE = (1.0 / 3.0, 3.0)  # a window's flow/wheel ratio outside this is a fault, not a scale
MAX_WHEEL_SLIP = 0.3  # a calibration run's wheel/true distance beyond 1 +- this is a fault


# ---- compiled per-sample code (called from odometry.step) ---------------------------------


@kernel()
def _reset_window(st: Array, t0: float, stationary: float) -> None:
    w = S_CAL_WIN
    for i in range(CAL_WINDOW):
        st[w + i] = 0.0
    st[w + A_STARTED] = 1.0
    st[w + A_T0] = t0
    st[w + A_QMIN] = np.inf
    st[w + A_WMIN] = np.inf
    st[w + A_STAT] = stationary


@kernel()
def _forget(st: Array, prm: Array, dt: float) -> None:
    lam = math.exp(-dt / prm[P_AC_MEMORY])
    if lam >= 1.0:
        return
    for j in range(CAL_BINS):
        b = S_CAL_STATS + CAL_BIN_STATS * j
        if st[b + B_W] == 0.0:
            continue
        for i in range(B_N):
            st[b + i] *= lam * lam if i == B_W2 else lam
    st[S_CAL_VER] += 1.0


@kernel()
def _learn(st: Array, prm: Array, h: float, s: float) -> None:
    j = min(max(int(h / prm[P_AC_BIN]), 0), CAL_BINS - 1)
    b = S_CAL_STATS + CAL_BIN_STATS * j
    st[b + B_W] += 1.0
    st[b + B_W2] += 1.0
    st[b + B_H] += h
    st[b + B_HH] += h * h
    st[b + B_S] += s
    st[b + B_HS] += h * s
    st[b + B_SS] += s * s
    st[b + B_N] += 1.0
    st[S_CAL_VER] += 1.0


@kernel()
def _close_window(st: Array, prm: Array, t0: float, t1: float) -> None:
    w = S_CAL_WIN
    nf, nw = st[w + A_NF], st[w + A_NW]
    h = st[w + A_SH] / nf if nf > 0 else np.nan
    vf = st[w + A_SF] / nf if nf > 0 else np.nan
    vw = st[w + A_SW] / nw if nw > 0 else np.nan
    s = vf / vw if nf > 0 and nw > 0 and vw != 0.0 else np.nan
    floor = prm[P_AC_NOISE_FLOOR]
    if nf == 0 or nw == 0:
        reason = R_NO_DATA
    elif st[w + A_STAT] > 0.0:
        reason = R_STATIONARY
    elif st[w + A_WMIN] < floor:
        reason = R_NOISE_FLOOR
    elif st[w + A_NMIX] > 0 or (st[w + A_NPOS] > 0 and st[w + A_NNEG] > 0):
        reason = R_DIRECTION
    elif st[w + A_DEV] > prm[P_AC_WHEEL_TOL]:
        reason = R_WHEELS
    elif st[w + A_YAW] > prm[P_AC_MAX_YAW]:
        reason = R_YAW
    elif st[w + A_PITCH] > prm[P_AC_MAX_PITCH]:
        reason = R_SLOPE
    elif st[w + A_QMIN] < prm[P_AC_MIN_QUALITY]:
        reason = R_QUALITY
    elif not s > 0.0:
        reason = R_FLOW_DIRECTION
    elif s < PLAUSIBLE[0] or s > PLAUSIBLE[1]:
        reason = R_IMPLAUSIBLE
    else:
        reason = R_OK
    # Forget over moving time only (a parked vehicle keeps its calibration), and only when a
    # new point arrives: without new evidence the old points remain the best estimate.
    if reason != R_NO_DATA and reason != R_STATIONARY and reason != R_NOISE_FLOOR:
        st[S_CAL_FORGET_DT] += t1 - t0
    if reason == R_OK:
        _forget(st, prm, st[S_CAL_FORGET_DT])
        st[S_CAL_FORGET_DT] = 0.0
        _learn(st, prm, h, s)
    r = S_CAL_LAST
    st[r] = t0
    st[r + 1] = t1
    st[r + 2] = h
    st[r + 3] = vw
    st[r + 4] = vf
    st[r + 5] = s
    st[r + 6] = 1.0 if reason == R_OK else 0.0
    st[r + 7] = reason
    st[S_CAL_NWIN] += 1.0


@kernel(inline=True)
def advance(st: Array, prm: Array, t: float) -> None:
    """Before a sample at time t (s) is processed: close the open window when t is past its end.

    The window's verdict goes to st[S_CAL_LAST] and st[S_CAL_NWIN] counts up; windows are
    consecutive [t0, t0 + window) from the first sample on, empty ones are skipped.
    """
    if prm[P_AC_ON] <= 0.0:
        return
    w = S_CAL_WIN
    stationary = st[S_STATIONARY]
    if st[w + A_STARTED] == 0.0:
        _reset_window(st, t, stationary)
        return
    # The verdict held since the previous sample belongs to the window that is ending.
    st[w + A_STAT] = max(st[w + A_STAT], stationary)
    t0 = st[w + A_T0]
    length = prm[P_AC_WINDOW]
    if t < t0 + length:
        return
    _close_window(st, prm, t0, t0 + length)
    _reset_window(st, t0 + length * math.floor((t - t0) / length), stationary)


@kernel(inline=True)
def on_imu(st: Array, prm: Array, t: float, wz: float) -> None:
    """IMU sample at t (s), body yaw rate wz (rad/s); call before the attitude update."""
    if prm[P_AC_ON] <= 0.0:
        return
    if st[S_HAS_IMU] > 0.0:
        dt = t - st[S_T_IMU]
        st[S_CAL_YAW_LP] += dt / (YAW_LOWPASS_S + dt) * (wz - st[S_CAL_YAW_LP])
    else:
        st[S_CAL_YAW_LP] = wz
    a = S_CAL_WIN + A_YAW
    st[a] = max(st[a], abs(st[S_CAL_YAW_LP]))
    # sin(pitch) = -R[2, 0] of the body-to-world rotation.
    r20 = 2.0 * (st[S_Q + 1] * st[S_Q + 3] - st[S_Q] * st[S_Q + 2])
    a = S_CAL_WIN + A_PITCH
    st[a] = max(st[a], abs(r20))


@kernel()
def on_wheels(st: Array, prm: Array, d: Array) -> None:
    """Wheel sample: speeds d (m/s, NaN-padded); st[S_WHEEL_SPEED] already holds their mean
    over the ground (divided by 1 + base slip)."""
    if prm[P_AC_ON] <= 0.0:
        return
    w = S_CAL_WIN
    m = st[S_WHEEL_SPEED]  # ground speed: the wheels' mean corrected for their base slip
    raw = m * (1.0 + prm[P_WHEEL_SLIP])
    scale = max(abs(raw), prm[P_AC_NOISE_FLOOR], 1e-9)
    dev = 0.0
    npos = 0
    nneg = 0
    n = 0
    for i in range(EVENT_WIDTH):
        if math.isnan(d[i]):
            continue
        n += 1
        dev = max(dev, abs(d[i] - raw) / scale)
        if d[i] > 0.0:
            npos += 1
        elif d[i] < 0.0:
            nneg += 1
    if npos == n:
        st[w + A_NPOS] += 1.0
    elif nneg == n:
        st[w + A_NNEG] += 1.0
    else:
        st[w + A_NMIX] += 1.0
    st[w + A_NW] += 1.0
    st[w + A_SW] += m
    st[w + A_DEV] = max(st[w + A_DEV], dev)
    st[w + A_WMIN] = min(st[w + A_WMIN], abs(m))


@kernel(inline=True)
def on_flow(st: Array, prm: Array, raw_speed: float, height: float, quality: float) -> None:
    """Flow sample used by the estimator: its unscaled signed speed (m/s), height (m), quality."""
    if prm[P_AC_ON] <= 0.0:
        return
    w = S_CAL_WIN
    st[w + A_NF] += 1.0
    st[w + A_SF] += raw_speed
    st[w + A_SH] += height
    if not math.isnan(quality):
        st[w + A_QMIN] = min(st[w + A_QMIN], quality)


@kernel(inline=True)
def on_flow_dropped(st: Array, prm: Array, quality: float) -> None:
    """A flow sample dropped for low quality still counts against its window's quality."""
    if prm[P_AC_ON] > 0.0:
        st[S_CAL_WIN + A_QMIN] = min(st[S_CAL_WIN + A_QMIN], quality)


@kernel()
def local_fit(st: Array, prm: Array, h0: float) -> tuple[float, float, float]:
    """Locally weighted linear least squares of the learned points at height h0 (m).

    Returns (scale, its variance, kernel-weighted count of local points); scale is NaN when
    the count is below P_AC_MIN_POINTS. The count ignores forgetting (it says whether the
    height is covered); the fit weighs each point by its decayed memory times the kernel, and
    its variance is the sandwich estimate of the intercept with the local residual variance.
    """
    bw = prm[P_AC_BW]
    dh = prm[P_AC_BIN]
    jc = int(h0 / dh)
    reach = int(4.0 * bw / dh) + 1
    count = sk = s1 = s2 = ss = s1s = sss = sk2 = 0.0
    for j in range(max(jc - reach, 0), min(jc + reach, CAL_BINS - 1) + 1):
        b = S_CAL_STATS + CAL_BIN_STATS * j
        wj = st[b + B_W]
        if st[b + B_N] == 0.0 or wj < 1e-250:
            continue
        hj = st[b + B_H]
        u = (hj / wj - h0) / bw
        k = math.exp(-0.5 * u * u)
        count += k * st[b + B_N]
        sk += k * wj
        s1 += k * (hj - h0 * wj)
        s2 += k * (st[b + B_HH] - 2.0 * h0 * hj + h0 * h0 * wj)
        ss += k * st[b + B_S]
        s1s += k * (st[b + B_HS] - h0 * st[b + B_S])
        sss += k * st[b + B_SS]
        sk2 += k * k * st[b + B_W2]
    if not count >= prm[P_AC_MIN_POINTS] or not sk > 1e-250 * count:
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
def manual_scale(prm: Array, h: float) -> tuple[float, float]:
    """The manual curve at height h (m), clamped into its height range: (scale, variance).

    The variance is the prediction variance of a new run: coefficient covariance plus the
    run-to-run residual variance.
    """
    hc = min(max(h, prm[P_MAN_H]), prm[P_MAN_H + 1])
    g0, g1, g2 = 1.0, hc, hc * hc
    s = prm[P_MAN_C] + prm[P_MAN_C + 1] * g1 + prm[P_MAN_C + 2] * g2
    c = P_MAN_COV
    var = (
        g0 * (prm[c] * g0 + prm[c + 1] * g1 + prm[c + 2] * g2)
        + g1 * (prm[c + 3] * g0 + prm[c + 4] * g1 + prm[c + 5] * g2)
        + g2 * (prm[c + 6] * g0 + prm[c + 7] * g1 + prm[c + 8] * g2)
    )
    return s, var + prm[P_MAN_VAR0]


@kernel()
def fallback_scale(prm: Array, h: float) -> tuple[float, float, float]:
    """The manual curve if one is loaded, else scale 1: (scale, variance, source)."""
    if prm[P_MAN_OK] > 0.0:
        s, var = manual_scale(prm, h)
        return s, var, float(SRC_MANUAL)
    return 1.0, prm[P_UNIT_VAR], float(SRC_UNIT)


@kernel()
def fallback_scales(prm: Array, heights: Array, scale: Array, var: Array, src: Array) -> None:
    """`fallback_scale` at every height (m), into the output arrays."""
    for i in range(len(heights)):
        scale[i], var[i], src[i] = fallback_scale(prm, heights[i])


@kernel()
def _centre(st: Array, prm: Array, j: int) -> tuple[float, float, float]:
    c = S_CAL_CACHE + 4 * j
    if st[c] != st[S_CAL_VER] + 1.0:
        h = (j + 0.5) * prm[P_AC_BIN]
        s, var, _ = local_fit(st, prm, h)
        if math.isnan(s):
            s, var, src = fallback_scale(prm, h)
        else:
            src = float(SRC_ONLINE)
        st[c] = st[S_CAL_VER] + 1.0
        st[c + 1] = s
        st[c + 2] = var
        st[c + 3] = src
    return st[c + 1], st[c + 2], st[c + 3]


@kernel()
def scale_at(st: Array, prm: Array, height: float) -> tuple[float, float, float]:
    """Scale at `height` (m) by the configured mode: (scale, variance, source SRC_*).

    Online: linear interpolation between the cached fits at the two nearest bin centres (each
    the local fit or its fallback), source that of the nearer centre.
    """
    mode = int(prm[P_SCALE_MODE])
    if mode == MODE_NONE:
        return 1.0, 0.0, float(SRC_NONE)
    if mode != MODE_ONLINE:
        return fallback_scale(prm, height)
    u = height / prm[P_AC_BIN] - 0.5
    j0 = min(max(int(math.floor(u)), 0), CAL_BINS - 2)
    f = min(max(u - j0, 0.0), 1.0)
    s0, v0, src0 = _centre(st, prm, j0)
    s1, v1, src1 = _centre(st, prm, j0 + 1)
    return s0 + f * (s1 - s0), v0 + f * (v1 - v0), src0 if f < 0.5 else src1


@kernel()
def flow_scale(st: Array, prm: Array, d: Array) -> tuple[float, float, float]:
    """The scale for flow payload d (vx vy height quality [scale variance source]); counts
    fallbacks. Batch mode reads the scale precomputed per sample from d[4:7]."""
    if prm[P_SPEED_SOURCE] > 0.0:
        return 1.0, 0.0, float(SRC_WHEELS)
    mode = int(prm[P_SCALE_MODE])
    if mode == MODE_BATCH:
        s, var, src = d[4], d[5], d[6]
    else:
        s, var, src = scale_at(st, prm, d[2])
    if src == SRC_UNIT:
        st[S_CAL_N_UNIT] += 1.0
    elif src == SRC_MANUAL and mode != MODE_MANUAL:
        st[S_CAL_N_FALLBACK] += 1.0
    return s, var, src


@kernel(inline=True)
def measured_speed(st: Array, prm: Array, spd: float) -> float:
    """The speed (m/s) the estimator integrates, and the body velocity st[W_VB:] in place: the
    wheels' mean speed when they are the source; zero while stationary when clamping."""
    if prm[P_SPEED_SOURCE] > 0.0:
        spd = st[S_WHEEL_SPEED]
        st[W_VB] = spd
        st[W_VB + 1] = 0.0
        st[W_VB + 2] = 0.0
    if prm[P_CLAMP_STATIONARY] > 0.0 and st[S_STATIONARY] > 0.0:
        spd = 0.0
        st[W_VB] = st[W_VB + 1] = st[W_VB + 2] = 0.0
    return spd


@kernel(inline=True)
def scale_noise(st: Array, prm: Array) -> float:
    """Speed noise density squared (m^2/s^2 per Hz) added by the scale's uncertainty over the
    interval since the last flow sample: 2 tau var(s)/s^2 V^2 (docs/calibration.md)."""
    var = st[S_SCALE_VAR]
    s = st[S_SCALE]
    if not var > 0.0 or not s > 0.0:
        return 0.0
    v = st[S_SPEED]
    return 2.0 * prm[P_SCALE_TAU] * var / (s * s) * v * v


# ---- calibration curves and files ---------------------------------------------------------


@dataclass(frozen=True)
class ScaleCurve:
    """s(h) = c0 + c1 h + c2 h^2 fitted to points (height m, scale), valid over height_range.

    `covariance` is the coefficients' (3x3, zero rows for unused degrees), `residual_std` the
    scatter of the points about the curve.
    """

    coefficients: Array
    covariance: Array
    residual_std: float
    height_range: tuple[float, float]
    heights: Array
    scales: Array
    labels: tuple[str, ...] = ()

    def __call__(self, h: Array | float) -> Array:
        """Scale at heights h (m), clamped into the fitted range."""
        hc = np.clip(np.asarray(h, dtype=np.float64), *self.height_range)
        c = self.coefficients
        return np.asarray(c[0] + c[1] * hc + c[2] * hc * hc)

    def design(self, h: Array | float) -> Array:
        """(N, 3) derivatives of s at heights h (m) by the coefficients: 1, h, h^2 clamped."""
        hc = np.clip(np.atleast_1d(np.asarray(h, dtype=np.float64)), *self.height_range)
        return np.column_stack([np.ones_like(hc), hc, hc * hc])

    def std(self, h: Array | float) -> Array:
        """Standard deviation of the curve itself at heights h (m) (coefficient covariance)."""
        g = self.design(h)
        return np.sqrt(np.einsum("ni,ij,nj->n", g, self.covariance, g))

    @property
    def residuals(self) -> Array:
        return self.scales - self(self.heights)


def fit_curve(
    heights: Sequence[float] | Array,
    scales: Sequence[float] | Array,
    labels: Sequence[str] = (),
    degree: int = 2,
) -> ScaleCurve:
    """Least-squares polynomial s(h) of at most `degree` (lower when the points cannot support
    it: degree + 2 points at degree + 1 distinct heights are needed so a residual variance
    remains), with covariance sigma^2 (X^T X)^-1."""
    h = np.asarray(heights, dtype=np.float64)
    s = np.asarray(scales, dtype=np.float64)
    if h.size == 0:
        raise InputError("calibration", "no calibration points to fit")
    distinct = len(np.unique(np.round(h, 4)))
    deg = max(0, min(degree, distinct - 1, h.size - 2))
    x = np.vander(h, deg + 1, increasing=True)
    coef, *_ = np.linalg.lstsq(x, s, rcond=None)
    resid = s - x @ coef
    dof = h.size - deg - 1
    sigma2 = float(resid @ resid) / dof if dof > 0 else 0.0
    cov = np.zeros((3, 3))
    cov[: deg + 1, : deg + 1] = sigma2 * np.linalg.inv(x.T @ x)
    c3 = np.zeros(3)
    c3[: deg + 1] = coef
    return ScaleCurve(
        coefficients=c3,
        covariance=cov,
        residual_std=math.sqrt(sigma2),
        height_range=(float(h.min()), float(h.max())),
        heights=h,
        scales=s,
        labels=tuple(labels),
    )


@dataclass(frozen=True)
class Segment:
    """A piece of a log (t_start..t_end s) with its own batch-fitted curve (a surface)."""

    t_start: float
    t_end: float
    curve: ScaleCurve
    trusted: bool = True  # False: too few accepted windows, fitted to refused moving ones


@dataclass(frozen=True)
class WheelSlip:
    """The wheels' base slip on the calibration runs' terrain: wheel distance over true
    distance, minus 1; mean over the runs, its standard error, and each run's value."""

    slip: float
    std: float
    runs: Array
    labels: tuple[str, ...] = ()
    left_out: tuple[str, ...] = ()  # runs whose wheel distance is implausible (not saved)


@dataclass(frozen=True)
class Calibration:
    """What a calibration file holds: a curve per condition class, the wheels' base slip when
    the runs had wheels, and for a batch fit the log's segments."""

    curves: dict[str, ScaleCurve] = field(default_factory=dict)
    segments: tuple[Segment, ...] = ()
    source: str = "<memory>"
    wheels: WheelSlip | None = None

    def curve(self, condition: str) -> ScaleCurve:
        if condition not in self.curves:
            known = ", ".join(self.curves) or "none"
            raise InputError(self.source, f"no curve for condition '{condition}' (has: {known})")
        return self.curves[condition]


def _curve_table(c: ScaleCurve) -> dict[str, Any]:
    return {
        "coefficients": [float(x) for x in c.coefficients],
        "covariance": [[float(x) for x in row] for row in c.covariance],
        "residual_std": float(c.residual_std),
        "height_range_m": [float(c.height_range[0]), float(c.height_range[1])],
        "n_points": int(c.heights.size),
        "points_height_m": [float(x) for x in c.heights],
        "points_scale": [float(x) for x in c.scales],
        "points_residual": [float(x) for x in c.residuals],
        "points_label": list(c.labels),
    }


def _curve_from_table(t: Any, where: str) -> ScaleCurve:
    try:
        coef = np.asarray(t["coefficients"], dtype=np.float64)
        cov = np.asarray(t["covariance"], dtype=np.float64)
        lo, hi = (float(x) for x in t["height_range_m"])
        heights = np.asarray(t.get("points_height_m", []), dtype=np.float64)
        scales = np.asarray(t.get("points_scale", []), dtype=np.float64)
        labels = tuple(str(x) for x in t.get("points_label", []))
        resid = float(t.get("residual_std", 0.0))
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(where, f"not a valid scale curve: {e!r}") from None
    if coef.shape != (3,) or cov.shape != (3, 3) or heights.shape != scales.shape:
        raise InputError(where, "coefficients need 3 numbers and covariance 3x3")
    if not (np.all(np.isfinite(coef)) and np.all(np.isfinite(cov)) and lo <= hi):
        raise InputError(where, "coefficients, covariance and height range must be finite")
    return ScaleCurve(coef, cov, resid, (lo, hi), heights, scales, labels)


def calibration_to_toml(cal: Calibration) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "format": "flowodom-calibration",
        "version": 1,
        "model": "s(h) = c0 + c1 h + c2 h^2, h in m, clamped into height_range_m",
        "condition": {name: _curve_table(c) for name, c in cal.curves.items()},
    }
    if cal.wheels is not None:
        w = cal.wheels
        doc["wheels"] = {
            "slip": float(w.slip),
            "slip_std": float(w.std),
            "points_slip": [float(x) for x in w.runs],
            "points_label": list(w.labels),
        }
    if cal.segments:
        doc["segment"] = [
            {"t_start": s.t_start, "t_end": s.t_end, "trusted": s.trusted, **_curve_table(s.curve)}
            for s in cal.segments
        ]
    return doc


def write_calibration(path: str | Path, cal: Calibration) -> None:
    """Write a calibration TOML file atomically."""
    import tomli_w

    from .atomic import write_atomic_text

    text = tomli_w.dumps(calibration_to_toml(cal))

    def write(f: IO[str]) -> None:
        f.write(text)

    write_atomic_text(path, write)


def read_calibration(path: str | Path) -> Calibration:
    """Read a calibration file written by `flowodom calibrate`."""
    import tomllib

    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(str(p), "calibration file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(str(p), f"not valid TOML: {e}") from None
    if doc.get("format") != "flowodom-calibration":
        raise InputError(str(p), "not a flowodom calibration file (format key missing)")
    curves = {
        str(k): _curve_from_table(v, f"{p} [condition.{k}]")
        for k, v in doc.get("condition", {}).items()
    }
    segments = []
    for i, s in enumerate(doc.get("segment", [])):
        where = f"{p} [[segment]] {i + 1}"
        try:
            t0, t1 = float(s["t_start"]), float(s["t_end"])
        except (KeyError, TypeError, ValueError):
            raise InputError(where, "needs numeric t_start and t_end") from None
        trusted = s.get("trusted", True)
        if not isinstance(trusted, bool):
            raise InputError(where, f"trusted must be true or false, not {trusted!r}")
        segments.append(Segment(t0, t1, _curve_from_table(s, where), trusted))
    wheels = None
    if "wheels" in doc:
        w = doc["wheels"]
        try:
            slip, std = float(w["slip"]), float(w.get("slip_std", "nan"))
            runs = np.asarray(w.get("points_slip", []), dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{p} [wheels]", "needs a numeric slip") from None
        if not -1.0 < slip < 1.0:
            raise InputError(f"{p} [wheels]", f"slip {slip!r} must lie in (-1, 1)")
        labels = tuple(str(x) for x in w.get("points_label", []))
        wheels = WheelSlip(slip, std, runs, labels)
    return Calibration(curves, tuple(segments), str(p), wheels)


# ---- parameters from the configuration ----------------------------------------------------


def load_calibration(cfg: Config) -> Calibration | None:
    """The calibration file named by `[speed] calibration`, or None."""
    path = cfg["speed"]["calibration"]
    return read_calibration(path) if path else None


def set_params(prm: Array, cfg: Config, cal: Calibration | None) -> None:
    """Fill the [speed] / [autocal] fields of the parameter vector."""
    sp, ac = cfg["speed"], cfg["autocal"]
    mode = MODES.index(sp["scale"])
    prm[P_SPEED_SOURCE] = 1.0 if sp["source"] == "wheels" else 0.0
    prm[P_SCALE_MODE] = mode
    prm[P_CLAMP_STATIONARY] = 1.0 if sp["clamp_when_stationary"] else 0.0
    prm[P_SCALE_TAU] = sp["scale_correlation_s"]
    prm[P_UNIT_VAR] = sp["uncalibrated_sigma"] ** 2
    slip = ac["wheel_slip"]
    if math.isnan(slip):
        slip = cal.wheels.slip if cal is not None and cal.wheels is not None else 0.0
    if not -1.0 < slip < 1.0:
        raise InputError("[autocal] wheel_slip", f"{slip!r} must lie in (-1, 1)")
    prm[P_WHEEL_SLIP] = slip
    if mode == MODE_MANUAL and cal is None:
        raise InputError("[speed] scale", "'manual' needs a [speed] calibration file")
    # A file with only the wheels' slip (no curves) leaves the scale to the online fit.
    has_curve = cal is not None and (cal.curves or cal.wheels is None or mode == MODE_MANUAL)
    if cal is not None and has_curve and mode != MODE_NONE:
        curve = cal.curve(sp["condition"])
        prm[P_MAN_OK] = 1.0
        prm[P_MAN_C : P_MAN_C + 3] = curve.coefficients
        prm[P_MAN_COV : P_MAN_COV + 9] = curve.covariance.ravel()
        prm[P_MAN_VAR0] = curve.residual_std**2
        prm[P_MAN_H : P_MAN_H + 2] = curve.height_range
    for key in ("window_s", "bandwidth_m", "height_max_m", "memory_s"):
        if not ac[key] > 0.0:
            raise InputError(f"[autocal] {key}", f"must be > 0, got {ac[key]!r}")
    prm[P_AC_ON] = 1.0 if mode in (MODE_ONLINE, MODE_BATCH) and sp["source"] == "flow" else 0.0
    prm[P_AC_WINDOW] = ac["window_s"]
    prm[P_AC_WHEEL_TOL] = ac["wheel_tolerance"]
    prm[P_AC_NOISE_FLOOR] = ac["noise_floor"]
    prm[P_AC_MAX_YAW] = ac["max_yaw_rate"]
    prm[P_AC_MAX_PITCH] = math.sin(min(ac["max_pitch"], math.pi / 2))
    prm[P_AC_BW] = ac["bandwidth_m"]
    prm[P_AC_MIN_POINTS] = ac["min_points"]
    prm[P_AC_MIN_QUALITY] = ac["min_quality"]
    prm[P_AC_MEMORY] = ac["memory_s"]
    prm[P_AC_BIN] = ac["height_max_m"] / CAL_BINS


# ---- window verdicts ----------------------------------------------------------------------


@dataclass(frozen=True)
class Windows:
    """Every closed window's verdict: columns of WINDOW_COLUMNS (reason as a REASONS index)."""

    records: Array  # (N, CAL_RECORD)

    def __len__(self) -> int:
        return len(self.records)

    def column(self, name: str) -> Array:
        return self.records[:, WINDOW_COLUMNS.index(name)]

    @property
    def accepted(self) -> NDArray[np.bool_]:
        return self.column("accepted") > 0.5

    @property
    def reasons(self) -> list[str]:
        return [REASONS[int(r)] for r in self.column("reason")]

    def columns(self) -> dict[str, Any]:
        cols: dict[str, Any] = {n: self.column(n) for n in WINDOW_COLUMNS[:-2]}
        cols["accepted"] = self.accepted.astype(np.int64)
        cols["reason"] = np.array(self.reasons, dtype=object)
        return cols

    def write_csv(self, path: str | Path) -> None:
        """`calibration_windows.csv`: t_start, t_end, height, wheel_speed, flow_speed, scale,
        accepted (0/1), reason; written atomically."""
        from .io.tables import write_table

        write_table(path, self.columns())


def empty_windows() -> Windows:
    return Windows(np.empty((0, CAL_RECORD)))


def warnings(st: Array, n_flow: int) -> tuple[str, ...]:
    """The calibration fallbacks counted in state `st` over `n_flow` flow samples, as messages
    for the user (empty when none)."""
    out = []
    unit, manual = int(st[S_CAL_N_UNIT]), int(st[S_CAL_N_FALLBACK])
    if unit:
        out.append(
            f"speed scale: no calibration for {unit} of {n_flow} flow samples (no learned points "
            "at their height and no manual curve): used scale 1"
        )
    if manual:
        out.append(
            f"speed scale: {manual} of {n_flow} flow samples fell back to the manual curve "
            "(too few learned points at their height)"
        )
    return tuple(out)


# ---- batch fit ----------------------------------------------------------------------------


def _robust_sigma(x: Array) -> float:
    """Standard deviation of Gaussian x from its median absolute deviation."""
    return 1.4826 * float(np.median(np.abs(x - np.median(x)))) if len(x) else 0.0


def _running_median(s: Array, half: int) -> Array:
    """Median of the 2 half + 1 points about each point (edges repeated): follows steps."""
    if len(s) < 2 * half + 1:
        return np.full(len(s), np.median(s)) if len(s) else s.copy()
    window = np.lib.stride_tricks.sliding_window_view(np.pad(s, half, mode="edge"), 2 * half + 1)
    return np.asarray(np.median(window, axis=1))


def _winsorized(s: Array, half: int = 4) -> Array:
    """s with each point pulled to within WINSOR_SIGMA robust sigma of its running median (2 half
    + 1 points): a burst of slip that spoils a few windows cannot pose as a change of surface."""
    med = _running_median(s, half)
    lim = WINSOR_SIGMA * max(_robust_sigma(s - med), SCALE_FLOOR)
    return med + np.clip(s - med, -lim, lim)


@dataclass(frozen=True)
class Wander:
    """The windows' scale residuals as white noise plus a first-order Gauss-Markov wander (the
    texture): variances (scale^2) and the wander's correlation time (s)."""

    white_var: float
    var: float
    tau: float

    def level_var(self, sampled: Array, span: Array) -> float:
        """Variance of the mean wander at times `sampled` (s) about its mean over times `span`
        (s): how far a piece's fitted level can sit from the scale it is applied over."""
        x, y = _thin(sampled), _thin(span)
        k = _kernel_mean(x, x, self.tau) + _kernel_mean(y, y, self.tau)
        return max(self.var * (k - 2.0 * _kernel_mean(x, y, self.tau)), 0.0)


def _kernel_mean(p: Array, q: Array, tau: float) -> float:
    # The Gauss-Markov correlation exp(-|dt| / tau) averaged over all pairs.
    return float(np.mean(np.exp(-np.abs(p[:, None] - q[None, :]) / tau)))


def _thin(t: Array, most: int = 1500) -> Array:
    # Evenly spaced in index: a mean over pairs needs no more points than this.
    return t if len(t) <= most else t[np.linspace(0, len(t) - 1, most).astype(np.int64)]


def _fit_wander(t: Array, r: Array, most_lag: int = 40) -> Wander:
    """Fit gamma(d) = white + var (1 - exp(-d / tau)) to the binned robust variogram of
    residuals r at increasing times t (s), over pairs up to `most_lag` points apart (and a
    quarter of the points, so that every lag has pairs enough)."""
    lags = range(1, min(most_lag, len(r) // 4) + 1)
    floor = Wander(SCALE_FLOOR**2, 0.0, 1.0)
    if not lags:
        return floor
    dd = np.concatenate([t[k:] - t[:-k] for k in lags])
    gg = np.concatenate([0.5 * (r[k:] - r[:-k]) ** 2 for k in lags])
    dd, gg = dd[dd > 0.0], gg[dd > 0.0]
    if len(dd) < 15:
        return floor
    edges = np.geomspace(dd.min(), dd.max() * (1 + 1e-9), 25)
    which = np.searchsorted(edges, dd, side="right") - 1
    bins = [m for m in (which == i for i in np.unique(which)) if m.sum() >= 20]
    if len(bins) < 3:
        return floor
    from scipy.optimize import nnls

    lag = np.array([np.median(dd[m]) for m in bins])
    # Per bin, half squared differences are var * chi-square(1): their median, over the
    # chi-square's median, is robust to bursts.
    gamma = np.array([np.median(gg[m]) for m in bins]) / CHI2_1_MEDIAN
    wt = np.sqrt([m.sum() for m in bins])
    # White noise alone, against white plus wander, chosen by AIC (3 parameters against 1): a
    # handful of bins cannot tell a slow wander from scatter.
    white = float(np.sum(wt**2 * gamma) / np.sum(wt**2))
    err = float(np.sum((wt * (gamma - white)) ** 2))
    best = (len(lag) * math.log(max(err, 1e-300)) + 2.0, Wander(white, 0.0, 1.0))
    # The variances are linear given tau: non-negative least squares on a grid of tau, no
    # longer than the longest lag seen allows to tell.
    for tau in np.geomspace(lag[0], 2.0 * lag[-1], 60):
        x = np.column_stack([np.ones_like(lag), 1.0 - np.exp(-lag / tau)])
        coef, res = nnls(x * wt[:, None], gamma * wt)
        aic = len(lag) * math.log(max(res * res, 1e-300)) + 6.0
        if aic < best[0]:
            best = (aic, Wander(float(coef[0]), float(coef[1]), float(tau)))
    w = best[1]
    return replace(w, white_var=max(w.white_var, SCALE_FLOOR**2))


def _noise(s: Array) -> tuple[float, float]:
    """(variance of a point, variance inflation of a mean) of a slowly wandering sequence.

    The variance comes from differences SEGMENT_LAG points apart, so the texture's wander
    counts as noise; the inflation (1 + rho) / (1 - rho) from the lag-1 correlation rho says
    how many times fewer independent points the sequence holds than it has.
    """
    lag = min(SEGMENT_LAG, len(s) - 1)
    var = max(_robust_sigma(s[lag:] - s[:-lag]) ** 2 / 2.0, SCALE_FLOOR**2)
    rho = min(max(1.0 - _robust_sigma(s[1:] - s[:-1]) ** 2 / 2.0 / var, 0.0), 0.95)
    return var, (1.0 + rho) / (1.0 - rho)


def _split_points(h: Array, s: Array, degree: int, min_size: int) -> list[int]:
    """Change points of s over time by binary segmentation with a BIC penalty: a split is kept
    when it lowers the residual sum of squares (per piece a fit of `degree` <= 1 in height h)
    by more than (degree + 2) sigma^2 F log(n / F), sigma^2 and F from `_noise`, and leaves
    pieces of at least `min_size` points.

    The penalty is the one for independent points spaced as the correlated ones are worth; it
    counts the wander's variance short (measured: about 0.6 false splits per 400 windows of
    an unchanging surface with a 1 %, 20 s wander), which is chosen: a missed change biases a
    whole surface, a false split costs only the precision that each piece's variance reports.
    """
    n = len(s)
    if n < 3 * min_size:  # too few to tell their own noise from a change
        return []
    var, inflation = _noise(s)
    penalty = (degree + 2) * var * inflation * math.log(max(n / inflation, 2.0))
    # Prefix sums of the centred points make every piece's residual sum of squares O(1).
    hc, sc = h - h.mean(), s - s.mean()
    c = np.zeros((6, n + 1))
    for row, v in enumerate((np.ones(n), hc, hc * hc, sc, hc * sc, sc * sc)):
        np.cumsum(v, out=c[row, 1:])

    def rss(a: NDArray[np.intp] | int, b: NDArray[np.intp] | int) -> Array:
        m, sh, shh, ss, shs, sss = (c[:, b] - c[:, a]).reshape(6, -1)
        out = sss - ss * ss / m
        if degree:
            vh = shh - sh * sh / m
            ok = vh > 1e-12 * m
            out = out - np.where(ok, (shs - sh * ss / m) ** 2 / np.where(ok, vh, 1.0), 0.0)
        return np.maximum(out, 0.0)

    cuts: list[int] = []
    stack = [(0, n)]
    while stack:
        a, b = stack.pop()
        if b - a < 2 * min_size:
            continue
        k = np.arange(a + min_size, b - min_size + 1)
        gain = rss(a, b)[0] - rss(np.full_like(k, a), k) - rss(k, np.full_like(k, b))
        j = int(k[np.argmax(gain)])
        if float(np.max(gain)) > penalty:
            cuts.append(j)
            stack += [(a, j), (j, b)]
    return sorted(cuts)


def _height_degree(h: Array, bandwidth: float, most: int = 1) -> int:
    """Polynomial degree in height the points at heights h (m) support: up to `most`, and
    one less than the groups of heights they sit at (in sorted order, a height more than
    half a bandwidth above its group's first starts a new one); 0 when they spread over less
    than half the bandwidth."""
    if len(h) < 3 or not np.std(h) > 0.5 * bandwidth:
        return 0
    groups, first = 0, -math.inf
    for x in np.sort(h):
        if x > first + 0.5 * bandwidth:
            groups, first = groups + 1, x
            if groups > most:
                break
    return max(0, min(most, groups - 1))


def _robust_curve(h: Array, s: Array, degree: int) -> ScaleCurve:
    """fit_curve without the points more than CLIP_SIGMA robust sigma off the curve (a slip
    burst the heuristics let through), refitted until none is left out anew."""
    keep = np.ones(len(s), dtype=bool)
    for _ in range(10):  # converges in two or three; the cap stops a two-state cycle
        c = fit_curve(h[keep], s[keep], degree=degree)
        r = s - c(h)
        # The residuals' own scale about the curve (they are centred on it by the fit).
        sigma = 1.4826 * float(np.median(np.abs(r[keep])))
        new = np.abs(r) <= CLIP_SIGMA * max(sigma, SCALE_FLOOR)
        if new.sum() < degree + 2 or np.array_equal(new, keep):
            break
        keep = new
    return c


def _with_level_var(c: ScaleCurve, level_var: float) -> ScaleCurve:
    """c with level_var (scale^2) added to its covariance as a shift of the whole curve."""
    cov = c.covariance.copy()
    cov[0, 0] += level_var
    return replace(c, covariance=cov)


def _residuals(h: Array, s: Array, cuts: list[int], bandwidth: float) -> Array:
    """s about each piece's own least-squares curve in height h (pieces between `cuts`)."""
    return np.concatenate(
        [
            s[a:b] - fit_curve(h[a:b], s[a:b], degree=_height_degree(h[a:b], bandwidth))(h[a:b])
            for a, b in zip(cuts[:-1], cuts[1:], strict=True)
        ]
    )


def fit_batch(windows: Windows, condition: str, bandwidth: float, min_size: int = 5) -> Calibration:
    """Post-hoc calibration from all windows of a log at once (Fig. 12).

    Where the surface changes is found in the flow/wheel ratio of every moving window (those
    refused only as turns, yaw or hills as well as the accepted ones: the ratio still follows
    the surface, and they fill the gaps between accepted windows); each piece between changes
    gets its own curve from its accepted windows (linear in height when their heights spread
    over more than half the kernel bandwidth, else constant). A piece with fewer than
    `min_size` accepted windows is marked untrusted and fitted to all its moving windows,
    the refused windows' offset from the accepted ones elsewhere in the log in its variance;
    where that offset was measured and the piece agrees with the curve over all accepted
    points within it, that curve instead. Each piece's variance includes the texture's wander
    between the windows fitted and the moving time it stands for. The curve over all
    accepted points is the condition's curve, reusable as a manual calibration.
    """
    ok = windows.accepted
    if not ok.any():
        from collections import Counter

        common = ", ".join(f"{r}: {n}" for r, n in Counter(windows.reasons).most_common(3))
        raise InputError(
            "batch calibration",
            f"none of {len(windows)} windows accepted ({common or 'the log has no wheels?'})",
        )
    scale = windows.column("scale")
    plausible = (scale > PLAUSIBLE[0]) & (scale < PLAUSIBLE[1])
    moving = np.flatnonzero(np.isin(windows.column("reason"), SEGMENT_REASONS) & plausible)
    moving = moving[np.argsort(windows.column("t_start")[moving], kind="stable")]
    t0, t1 = windows.column("t_start")[moving], windows.column("t_end")[moving]
    h, s, trusted = windows.column("height")[moving], scale[moving], ok[moving]
    mid = 0.5 * (t0 + t1)
    n, deg = len(s), _height_degree(h, bandwidth)
    # Winsorize about the height curve, so that driving higher is not taken for a burst.
    trend = fit_curve(h, s, degree=deg)(h)
    s_robust = _winsorized(s - trend) + trend
    # The noise is judged about the height curve: driving higher is no scatter.
    cuts = [0, *_split_points(h, s_robust - trend, deg, 2 * min_size), n]
    noise = _fit_wander(mid, _residuals(h, s_robust, cuts, bandwidth))
    pieces = list(zip(cuts[:-1], cuts[1:], strict=True))
    # How far refused windows read from the accepted ones, where a piece has both.
    offsets = []
    for a, b in pieces:
        is_acc = trusted[a:b]
        if is_acc.sum() >= min_size and (~is_acc).sum() >= min_size:
            offsets.append(float(np.median(s_robust[a:b][~is_acc]) - np.median(s[a:b][is_acc])))
    # Not subtracted: it differs with the reason and the surface (turns read closer to the
    # accepted windows than hills); what it has been counts as the untrusted level's error.
    bias_var = float(np.mean(np.square(offsets))) if offsets else UNTRUSTED_SIGMA**2
    # A change happened in the gap between two pieces' windows (stops, slow driving): its
    # middle, which leaves the least time wrongly assigned.
    edges = [-math.inf, *(0.5 * (t1[a - 1] + t0[a]) for a in cuts[1:-1]), math.inf]
    hs = windows.column("height")[ok]
    overall = _robust_curve(hs, scale[ok], degree=_height_degree(hs, bandwidth, most=2))
    segments = []
    for i, (a, b) in enumerate(pieces):
        acc = np.flatnonzero(trusted[a:b]) + a
        good = len(acc) >= min_size or len(acc) == b - a
        use = acc if good else np.arange(a, b)
        curve = _with_level_var(
            _robust_curve(
                h[use], (s if good else s_robust)[use], _height_degree(h[use], bandwidth)
            ),
            noise.level_var(mid[use], mid[a:b]) + (0.0 if good else bias_var),
        )
        if not good and offsets:
            # Refused windows that agree with the accepted ones of the whole log within their
            # measured bias say no more than a hill would: keep the trusted curve, uncertain
            # by the gap too (it may still be another surface).
            hp = h[a:b]
            gap = float(np.mean(curve(hp) - overall(hp)))
            spread = float(np.mean(curve.std(hp)) ** 2 + np.mean(overall.std(hp)) ** 2)
            if gap * gap <= 4.0 * spread:
                level = noise.level_var(mid[trusted], mid[a:b])
                curve = _with_level_var(overall, level + gap * gap)
        segments.append(Segment(edges[i], edges[i + 1], curve, trusted=good))
    return Calibration({condition: overall}, tuple(segments), "batch")


def batch_scales(
    cal: Calibration, t: Array, height: Array, prm: Array, condition: str
) -> tuple[Array, Array, Array]:
    """Scale, variance and source per flow sample (times t s, heights m) from a batch fit.

    Within a segment's heights its curve applies (variance: the curve's coefficient
    covariance). Beyond them, within the heights of the fit's curve over all accepted points
    (of `condition`, widened by the kernel bandwidth), the segment's level at its nearest
    height carried along that curve's shape: this project's model of a surface is a factor
    on the condition's s(h) of eq. 8. Else within the segment's heights widened by the
    bandwidth its curve, held; elsewhere the manual fallback or 1.
    """
    scale = np.empty(len(t))
    var = np.empty(len(t))
    src = np.full(len(t), float(SRC_BATCH))
    bw = prm[P_AC_BW]
    overall = cal.curves.get(condition)
    segments = cal.segments
    if not segments and overall is not None:
        segments = (Segment(-math.inf, math.inf, overall),)
    starts = np.array([seg.t_start for seg in segments])
    idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, max(len(starts) - 1, 0))
    done = np.zeros(len(t), dtype=bool)
    for i, seg in enumerate(segments):
        m = idx == i
        c = seg.curve
        lo, hi = c.height_range
        # The segment's own curve, held beyond its heights by up to the bandwidth ...
        own = m & (height >= lo - bw) & (height <= hi + bw)
        scale[own], var[own] = c(height[own]), c.std(height[own]) ** 2
        done |= own
        if overall is not None:
            # ... unless the log's curve carries it beyond them.
            o_lo, o_hi = overall.height_range
            beyond = (height < lo) | (height > hi)
            cand = np.flatnonzero(m & beyond & (height >= o_lo - bw) & (height <= o_hi + bw))
            carried = _carry(c, overall, height[cand])
            ok = np.isfinite(carried[0])
            scale[cand[ok]], var[cand[ok]] = carried[0][ok], carried[1][ok]
            done[cand[ok]] = True
    rest = np.flatnonzero(~done)
    fb = np.empty((3, len(rest)))
    fallback_scales(prm, np.ascontiguousarray(height[rest]), fb[0], fb[1], fb[2])
    scale[rest], var[rest], src[rest] = fb
    return scale, var, src


def _carry(c: ScaleCurve, overall: ScaleCurve, h: Array) -> tuple[Array, Array]:
    """(scale, variance) at heights h (m) outside c's: c at its nearest height times the
    ratio of `overall` between h and there; NaN where that ratio is not a plausible scale."""
    near = np.clip(h, *c.height_range)
    o_h, o_near = overall(h), overall(near)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = o_h / o_near
    level = c(near)
    good = (o_near > 0.0) & (ratio > PLAUSIBLE[0]) & (ratio < PLAUSIBLE[1])
    # First order in both curves' coefficients; the overall curve enters twice, correlated.
    slope = overall.design(h) - ratio[:, None] * overall.design(near)
    g = (level / np.where(good, o_near, 1.0))[:, None] * slope
    v = (ratio * c.std(near)) ** 2 + np.einsum("ni,ij,nj->n", g, overall.covariance, g)
    return np.where(good, level * ratio, np.nan), np.where(good, v, np.nan)


# ---- manual calibration runs --------------------------------------------------------------


@dataclass(frozen=True)
class RunScale:
    """One calibration run: the scale at its mean height while moving."""

    label: str
    condition: str
    height: float  # m
    scale: float
    flow_distance: float  # m, integrated unscaled flow speed
    true_distance: float  # m, from the reference or the command line
    wheel_distance: float = math.nan  # m, integrated mean wheel speed (nan: no wheels)


def _similarity_scale(p: Array, q: Array) -> float:
    """c minimising |q - (c R p + t)| over rotations R and translations t (Umeyama), with two
    rounds of dropping reference outliers (position jumps) beyond 5 robust sigmas."""
    from scipy.spatial.transform import Rotation

    keep = np.ones(len(p), dtype=bool)
    c = 1.0
    for _ in range(3):
        pc = p[keep] - p[keep].mean(axis=0)
        qc = q[keep] - q[keep].mean(axis=0)
        with _warnings.catch_warnings():
            # A straight run leaves the rotation about its own line undefined; the scale is not.
            _warnings.simplefilter("ignore", UserWarning)
            rot, _ = Rotation.align_vectors(qc, pc)
        rp = rot.apply(pc)
        c = float(np.sum(qc * rp) / np.sum(pc * pc))
        resid = np.linalg.norm(
            q - q[keep].mean(axis=0) - c * rot.apply(p - p[keep].mean(axis=0)), axis=1
        )
        mad = float(np.median(resid[keep]))
        keep = resid <= 5.0 * 1.4826 * max(mad, 1e-9)
    return c


def run_scale(
    log: Log,
    cfg: Config,
    distance: float | None = None,
    label: str | None = None,
) -> RunScale:
    """The scale of one calibration run (paper Fig. 9): flow distance over true distance.

    With `distance` (m) the flow speed integrated over the log is compared with it; otherwise
    the dead-reckoned path with scale 1 is fitted to the reference by a similarity transform,
    whose scale factor is 1/s (robust to reference noise, which is in the fitted target only).
    The height is the mean flow height while moving.
    """
    from .odometry import run

    base = {k: dict(v) for k, v in cfg.items()}
    base["speed"].update(scale="none", source="flow", calibration="")
    traj = run(log, base)
    name = label if label is not None else log.source
    moving = np.abs(traj.speed) > cfg["autocal"]["noise_floor"]
    if not moving.any():
        raise InputError(name, "the vehicle never moves: no calibration run")
    height = float(np.mean(traj.extra["height"][moving]))
    flow_dist = float(np.trapezoid(np.abs(traj.speed), traj.t))
    if distance is not None:
        if not distance > 0.0:
            raise InputError(name, f"--distance {distance!r} must be > 0 m")
        true = float(distance)
        scale = flow_dist / true
    else:
        ref = log.reference
        if ref is None:
            raise InputError(name, "needs a reference (reference.csv) or --distance")
        inside = (traj.t >= ref.t[0]) & (traj.t <= ref.t[-1])
        if inside.sum() < 10:
            raise InputError(name, "the reference does not overlap the flow samples")
        q = np.column_stack(
            [np.interp(traj.t[inside], ref.t, ref.position[:, i]) for i in range(3)]
        )
        c = _similarity_scale(traj.position[inside], q)
        scale = 1.0 / c
        true = flow_dist / scale
    wheels = math.nan
    if log.wheels is not None:
        # Signed: a calibration run drives one way, and the encoders' noise while parked then
        # averages out instead of adding up as its magnitude would.
        mean = np.nanmean(log.wheels.speed, axis=1)
        wheels = abs(float(np.trapezoid(mean, log.wheels.t)))
    return RunScale(name, cfg["speed"]["condition"], height, scale, flow_dist, true, wheels)


def fit_manual(runs: Sequence[RunScale]) -> dict[str, ScaleCurve]:
    """A quadratic s(h) per condition class from calibration runs."""
    out: dict[str, ScaleCurve] = {}
    for cond in sorted({r.condition for r in runs}):
        rs = [r for r in runs if r.condition == cond]
        out[cond] = fit_curve([r.height for r in rs], [r.scale for r in rs], [r.label for r in rs])
    return out


def fit_wheel_slip(runs: Sequence[RunScale]) -> WheelSlip | None:
    """The wheels' base slip from the calibration runs that had wheels (None without any):
    the mean of wheel distance over true distance minus 1, with its standard error. One
    value for all the runs given: calibrate each terrain into its own file."""
    measured = [
        (r.label, r.wheel_distance / r.true_distance - 1.0)
        for r in runs
        if math.isfinite(r.wheel_distance)
    ]
    # A wheel that reads nothing, or a run out and back (the wheel distance is signed), is
    # no slip: such runs are left out and named.
    good = [(label, x) for label, x in measured if abs(x) < MAX_WHEEL_SLIP]
    bad = tuple(label for label, x in measured if abs(x) >= MAX_WHEEL_SLIP)
    if not good:
        return None
    slips = np.array([x for _, x in good])
    n = len(slips)
    std = float(np.std(slips, ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    return WheelSlip(float(np.mean(slips)), std, slips, tuple(label for label, _ in good), bad)


def with_curves(
    cal: Calibration | None, curves: Mapping[str, ScaleCurve], wheels: WheelSlip | None = None
) -> Calibration:
    """`cal` with `curves` added or replacing its curves of the same conditions, and with
    `wheels` when given."""
    base = cal if cal is not None else Calibration()
    return replace(
        base, curves={**base.curves, **curves}, wheels=wheels if wheels is not None else base.wheels
    )
