"""The batch scale fit (paper Fig. 12): all windows of a log at once, post hoc.

In phases (`fit_batch`): the moving windows whose flow/wheel ratio still follows the surface
(`_moving_windows`); a robust trend over height and winsorizing against slip bursts; change
points of the surface by binary segmentation (`_split_points`); the texture's wander as a
Gauss-Markov process from the residuals' variogram (`_fit_wander`); per piece a robust curve
with the wander's level uncertainty (`_piece_curve`). `batch_scales` turns the fit into a
scale, variance and source per flow sample for the second run.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from .. import parameters as P
from ..errors import InputError
from ..robust import robust_sigma
from .curves import Calibration, ScaleCurve, Segment, fit_curve
from .online import PLAUSIBLE, R_OK, R_SLOPE, R_WHEELS, R_YAW, Windows
from .scale import SRC_BATCH, fallback_scales
from .verdicts import R_ROTATING

Array = NDArray[np.float64]

SEGMENT_LAG = 8  # windows: ~30 s of driving apart
WINSOR_HALF = 4  # the running median of a window is over 2 WINSOR_HALF + 1 windows
WINSOR_SIGMA = 3.0  # a window is pulled to this many robust sigma of its neighbours' median
CLIP_SIGMA = 4.0  # a window this many robust sigma off its piece's curve is a fault
AGREE_SIGMA = 2.0  # an untrusted piece within this many sigma of the log's curve keeps it
SCALE_FLOOR = 1e-4  # smallest scatter of window scales the batch fit believes (resolution)
CHI2_1_MEDIAN = 0.4549  # median of a chi-square variable of one degree of freedom
# Moving windows whose flow/wheel (or flow/reference) ratio still follows the surface: refused
# as turns or hills, not for want of motion or as a fault. The batch fit finds surface
# changes in them.
SEGMENT_REASONS = (R_OK, R_WHEELS, R_YAW, R_SLOPE, R_ROTATING)
UNTRUSTED_SIGMA = 0.02  # bias of refused windows' ratio when the log cannot measure it
# The variogram of the wander: pairs up to this many windows apart, log-spaced lag bins, the
# pairs a bin needs, and the grid of correlation times tried.
VARIOGRAM_MAX_LAG = 40
VARIOGRAM_BINS = 25
VARIOGRAM_MIN_PAIRS = 20
VARIOGRAM_TAUS = 60
THIN_POINTS = 1500  # a mean over pairs of times needs no more points than this


def _running_median(s: Array, half: int) -> Array:
    """Median of the 2 half + 1 points about each point (edges repeated): follows steps."""
    if len(s) < 2 * half + 1:
        return np.full(len(s), np.median(s)) if len(s) else s.copy()
    window = np.lib.stride_tricks.sliding_window_view(np.pad(s, half, mode="edge"), 2 * half + 1)
    return np.asarray(np.median(window, axis=1))


def _winsorized(s: Array, half: int = WINSOR_HALF) -> Array:
    """s with each point pulled to within WINSOR_SIGMA robust sigma of its running median (2 half
    + 1 points): a burst of slip that spoils a few windows cannot pose as a change of surface."""
    med = _running_median(s, half)
    lim = WINSOR_SIGMA * max(robust_sigma(s - med), SCALE_FLOOR)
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


def _thin(t: Array, most: int = THIN_POINTS) -> Array:
    # Evenly spaced in index: a mean over pairs needs no more points than this.
    return t if len(t) <= most else t[np.linspace(0, len(t) - 1, most).astype(np.int64)]


def _fit_wander(t: Array, r: Array, most_lag: int = VARIOGRAM_MAX_LAG) -> Wander:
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
    if len(dd) < 15:  # too few pairs to bin
        return floor
    edges = np.geomspace(dd.min(), dd.max() * (1 + 1e-9), VARIOGRAM_BINS)
    which = np.searchsorted(edges, dd, side="right") - 1
    bins = [m for m in (which == i for i in np.unique(which)) if m.sum() >= VARIOGRAM_MIN_PAIRS]
    if len(bins) < 3:  # a wander needs three lags to tell it from scatter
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
    for tau in np.geomspace(lag[0], 2.0 * lag[-1], VARIOGRAM_TAUS):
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
    var = max(robust_sigma(s[lag:] - s[:-lag]) ** 2 / 2.0, SCALE_FLOOR**2)
    rho = min(max(1.0 - robust_sigma(s[1:] - s[:-1]) ** 2 / 2.0 / var, 0.0), 0.95)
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


def height_degree(h: Array, bandwidth: float, most: int = 1) -> int:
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


def robust_curve(h: Array, s: Array, degree: int, variable: str = "height") -> ScaleCurve:
    """fit_curve without the points more than CLIP_SIGMA robust sigma off the curve (a slip
    burst the heuristics let through), refitted until none is left out anew."""
    keep = np.ones(len(s), dtype=bool)
    for _ in range(10):  # converges in two or three; the cap stops a two-state cycle
        c = fit_curve(h[keep], s[keep], degree=degree, variable=variable)
        r = s - c(h)
        # The residuals' own scale about the curve (they are centred on it by the fit).
        sigma = robust_sigma(r[keep], centre=0.0)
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
            s[a:b] - fit_curve(h[a:b], s[a:b], degree=height_degree(h[a:b], bandwidth))(h[a:b])
            for a, b in zip(cuts[:-1], cuts[1:], strict=True)
        ]
    )


@dataclass(frozen=True)
class _Moving:
    """The moving windows of a log in time order: start, end and middle times (s), heights
    (m), flow/wheel scales raw and winsorized about the height trend, the trend itself, and
    which were accepted."""

    t0: Array
    t1: Array
    mid: Array
    h: Array
    s: Array
    s_robust: Array
    trend: Array
    trusted: NDArray[np.bool_]


def _moving_windows(windows: Windows, bandwidth: float) -> tuple[_Moving, int]:
    """Phase 1: the windows whose ratio follows the surface (accepted, or refused only as
    turns, yaw or hills, with a plausible ratio), winsorized against slip bursts about their
    height curve (so that driving higher is not taken for a burst); and that curve's degree."""
    scale = windows.column("scale")
    plausible = (scale > PLAUSIBLE[0]) & (scale < PLAUSIBLE[1])
    idx = np.flatnonzero(np.isin(windows.column("reason"), SEGMENT_REASONS) & plausible)
    idx = idx[np.argsort(windows.column("t_start")[idx], kind="stable")]
    t0, t1 = windows.column("t_start")[idx], windows.column("t_end")[idx]
    h, s = windows.column("height")[idx], scale[idx]
    deg = height_degree(h, bandwidth)
    trend = fit_curve(h, s, degree=deg)(h)
    s_robust = _winsorized(s - trend) + trend
    trusted = windows.accepted[idx]
    return _Moving(t0, t1, 0.5 * (t0 + t1), h, s, s_robust, trend, trusted), deg


def _refused_bias(mv: _Moving, pieces: list[tuple[int, int]], min_windows: int) -> list[float]:
    """Phase 3: how far refused windows read from the accepted ones, in each piece that has
    enough of both (median against median)."""
    offsets = []
    for a, b in pieces:
        is_acc = mv.trusted[a:b]
        if is_acc.sum() >= min_windows and (~is_acc).sum() >= min_windows:
            offsets.append(
                float(np.median(mv.s_robust[a:b][~is_acc]) - np.median(mv.s[a:b][is_acc]))
            )
    return offsets


def _piece_curve(
    mv: _Moving,
    a: int,
    b: int,
    noise: Wander,
    overall: ScaleCurve,
    offsets: list[float],
    bandwidth: float,
    min_windows: int,
) -> tuple[ScaleCurve, bool]:
    """Phase 4: one piece's curve and whether it is trusted. Its accepted windows, robustly,
    with the wander's level uncertainty over the span; with too few, its moving windows and
    the refused windows' bias, or the log's curve where the piece agrees with it."""
    acc = np.flatnonzero(mv.trusted[a:b]) + a
    good = len(acc) >= min_windows or len(acc) == b - a
    use = acc if good else np.arange(a, b)
    # Not subtracted: the bias differs with the reason and the surface (turns read closer to
    # the accepted windows than hills); what it has been counts as the untrusted level's error.
    bias_var = float(np.mean(np.square(offsets))) if offsets else UNTRUSTED_SIGMA**2
    curve = _with_level_var(
        robust_curve(
            mv.h[use], (mv.s if good else mv.s_robust)[use], height_degree(mv.h[use], bandwidth)
        ),
        noise.level_var(mv.mid[use], mv.mid[a:b]) + (0.0 if good else bias_var),
    )
    if not good and offsets:
        # Refused windows that agree with the accepted ones of the whole log within their
        # measured bias say no more than a hill would: keep the trusted curve, uncertain by the
        # gap too (it may still be another surface).
        hp = mv.h[a:b]
        gap = float(np.mean(curve(hp) - overall(hp)))
        spread = float(np.mean(curve.std(hp)) ** 2 + np.mean(overall.std(hp)) ** 2)
        if gap * gap <= AGREE_SIGMA**2 * spread:
            level = noise.level_var(mv.mid[mv.trusted], mv.mid[a:b])
            curve = _with_level_var(overall, level + gap * gap)
    return curve, good


def with_slip_uncertainty(cal: Calibration, slip_std: float) -> Calibration:
    """cal with each segment's level uncertain by the wheels' base slip too (`slip_std`, the
    standard error of the slip the windows' wheels were corrected by, a fraction): a window's
    scale is the flow over the wheels' ground speed, so an error d in that slip moves every
    window's scale, and the level fitted to them, by d times itself. The condition's curve
    keeps the windows' scatter only."""
    segments = []
    for seg in cal.segments:
        level = float(seg.curve(np.array([np.mean(seg.curve.height_range)]))[0])
        segments.append(replace(seg, curve=_with_level_var(seg.curve, (level * slip_std) ** 2)))
    return replace(cal, segments=tuple(segments))


def nothing_accepted(windows: Windows, log_source: str) -> InputError:
    """The error of a log (`log_source`) with no accepted window, with the commonest reasons."""
    common = ", ".join(f"{r}: {n}" for r, n in Counter(windows.reasons).most_common(3))
    missing = f"the log has no {'reference' if windows.source == 'reference' else 'wheels'}?"
    return InputError(
        log_source,
        f"batch calibration: none of {len(windows)} windows accepted ({common or missing})",
    )


def fit_batch(
    windows: Windows,
    condition: str,
    bandwidth: float,
    min_windows: int = 5,
    *,
    log_source: str = "the log",
) -> Calibration:
    """Post-hoc calibration from all windows of a log at once (Fig. 12).

    Where the surface changes is found in the flow/wheel ratio of every moving window (those
    refused only as turns, yaw or hills as well as the accepted ones: the ratio still follows
    the surface, and they fill the gaps between accepted windows); each piece between changes
    gets its own curve from its accepted windows (linear in height when their heights spread
    over more than half the kernel `bandwidth` (m), else constant). A piece with fewer than
    `min_windows` accepted windows is marked untrusted and fitted to all its moving windows,
    the refused windows' offset from the accepted ones elsewhere in the log in its variance;
    where that offset was measured and the piece agrees with the curve over all accepted
    points within it, that curve instead. Each piece's variance includes the texture's wander
    between the windows fitted and the moving time it stands for. The curve over all
    accepted points is the condition's curve, reusable as a manual calibration.
    """
    ok = windows.accepted
    if not ok.any():
        raise nothing_accepted(windows, log_source)
    mv, deg = _moving_windows(windows, bandwidth)
    # Phase 2: the surface's change points, the noise judged about the height curve (driving
    # higher is no scatter), and the wander of the residuals about each piece's curve.
    cuts = [0, *_split_points(mv.h, mv.s_robust - mv.trend, deg, 2 * min_windows), len(mv.s)]
    noise = _fit_wander(mv.mid, _residuals(mv.h, mv.s_robust, cuts, bandwidth))
    pieces = list(zip(cuts[:-1], cuts[1:], strict=True))
    offsets = _refused_bias(mv, pieces, min_windows)
    # A change happened in the gap between two pieces' windows (stops, slow driving): its
    # middle, which leaves the least time wrongly assigned.
    edges = [-math.inf, *(0.5 * (mv.t1[a - 1] + mv.t0[a]) for a in cuts[1:-1]), math.inf]
    hs = windows.column("height")[ok]
    overall = robust_curve(
        hs, windows.column("scale")[ok], degree=height_degree(hs, bandwidth, most=2)
    )
    segments = []
    for i, (a, b) in enumerate(pieces):
        curve, good = _piece_curve(mv, a, b, noise, overall, offsets, bandwidth, min_windows)
        segments.append(Segment(edges[i], edges[i + 1], curve, trusted=good))
    return Calibration({condition: overall}, tuple(segments), "batch")


def batch_scales(
    cal: Calibration, t: Array, height: Array, prm: Array, condition: str, rate: Array | None = None
) -> tuple[Array, Array, Array]:
    """Scale, variance and source per flow sample (times t s, heights m, image rates rad/s for
    a manual fallback over rate) from a batch fit.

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
    bw = prm[P.ONLINE_BW]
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
    rates = np.zeros(len(t)) if rate is None else rate
    fallback_scales(
        prm,
        np.ascontiguousarray(height[rest]),
        np.ascontiguousarray(rates[rest]),
        fb[0],
        fb[1],
        fb[2],
    )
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
