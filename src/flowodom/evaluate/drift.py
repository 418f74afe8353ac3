"""Drift rates as in the paper's Fig. 3: random-walk rates of distance travelled and heading.

For each window length T (multiples of `step_s`, 30 s by default), over every window of that
length, the difference between the estimate's and the reference's change of distance travelled
(and of heading) is taken; sigma(T) is the RMS of those differences. A random walk with rate k
has sigma(T)^2 = k^2 T. The reference's own noise adds a constant floor c^2 (its error at the
window's two ends), so by default sigma(T)^2 = k^2 T + c^2 is fitted by weighted least squares
and k is reported in m/sqrt(h) and deg/sqrt(h), the paper's units.

Distance travelled is sum(dp . f): displacement projected on the body forward axis f (the
reference's attitude when it has one, else the estimate's). Unlike a path length sum |dp| it is
not biased upward by the reference's position noise. Both series are averaged over bins of
`sample_s` seconds first, which also averages the reference's white noise down.

Confidence intervals: windows overlap and all window lengths reuse the same data, so the
intervals come from a delete-one-block jackknife over `blocks` contiguous time blocks (each
replicate drops every window that touches its block), with Student-t quantiles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import quat
from .associate import Associated
from .errors import t_ppf

Array = NDArray[np.float64]


@dataclass(frozen=True)
class DriftFit:
    """One quantity's drift: rate k (unit/sqrt(s)) with a 95% interval, the noise floor c,
    and per window length T (s) the RMS difference and the number of windows."""

    rate: float
    ci: tuple[float, float]
    floor: float
    floor_sq: float  # the fitted c^2, which may come out negative
    windows_s: Array
    rms: Array
    counts: NDArray[np.int64]
    # A thinned sample of (T, difference) pairs for plotting the ensembles (Fig. 3).
    scatter: tuple[Array, Array] = field(default_factory=lambda: (np.empty(0), np.empty(0)))

    def model(self, t: Array) -> Array:
        """Fitted sigma(T) = sqrt(k^2 T + c^2)."""
        return np.sqrt(np.maximum(self.rate**2 * np.asarray(t) + self.floor_sq, 0.0))


@dataclass(frozen=True)
class Drift:
    distance: DriftFit | None  # m
    heading: DriftFit | None  # rad

    def summary(self) -> dict[str, Any]:
        """The metrics.json `drift` block (m/sqrt(h), deg/sqrt(h))."""
        out: dict[str, Any] = {}
        per_h = math.sqrt(3600.0)
        for name, f, unit, scale in (
            ("distance", self.distance, "m", per_h),
            ("heading", self.heading, "deg", per_h * math.degrees(1.0)),
        ):
            if f is None:
                out[f"{name}_{unit}_per_sqrt_h"] = None
                continue
            floor_scale = 1.0 if unit == "m" else math.degrees(1.0)
            out[f"{name}_{unit}_per_sqrt_h"] = f.rate * scale
            out[f"{name}_ci95_{unit}_per_sqrt_h"] = [f.ci[0] * scale, f.ci[1] * scale]
            out[f"{name}_floor_{unit}"] = f.floor * floor_scale
            out[f"{name}_windows"] = int(len(f.windows_s))
        if self.distance is not None:
            out["windows_s"] = [float(x) for x in self.distance.windows_s]
        return out


def _bin_means(t: Array, values: Array, t0: float, dt: float, nbins: int) -> Array:
    """Mean of `values` (N, K) over time bins [t0 + i dt, t0 + (i+1) dt); NaN for empty bins."""
    b = np.minimum(((t - t0) / dt).astype(np.int64), nbins - 1)
    n = np.bincount(b, minlength=nbins).astype(np.float64)
    out = np.empty((nbins, values.shape[1]))
    for k in range(values.shape[1]):
        out[:, k] = np.bincount(b, weights=values[:, k], minlength=nbins)
    with np.errstate(invalid="ignore", divide="ignore"):
        return out / n[:, None]


# Rows per block of the forward axes and steps: no whole-length (N, 3) temporaries.
BLOCK = 1 << 16


def distance_travelled(pos: Array, q: Array) -> Array:
    """Cumulative sum of displacement projected on the forward axis of attitudes `q` (m), 0 at
    the start."""
    d = np.empty(max(len(pos) - 1, 0))
    for i in range(0, len(d), BLOCK):
        e = min(i + BLOCK, len(d))
        d[i:e] = np.einsum("ij,ij->i", pos[i + 1 : e + 1] - pos[i:e], quat.forward(q[i:e]))
    return np.concatenate([[0.0], np.cumsum(d)])


def _fit(t: Array, s2: Array, nu: Array, floor: bool) -> tuple[float, float]:
    """Weighted least squares of s2 = k2 T (+ c2 with `floor`), weights nu / model^2 (the
    variance of a sample variance with nu degrees of freedom is 2 model^2 / nu), iterated.

    c2 is not constrained to be >= 0: clipping it would bias k2 low on a pure random walk.
    """
    model = s2.copy()
    k2, c2 = 0.0, 0.0
    for _ in range(3):
        w = np.sqrt(nu) / np.maximum(model, 1e-300)
        if floor:
            a = np.column_stack([t, np.ones_like(t)]) * w[:, None]
            k2, c2 = (float(v) for v in np.linalg.lstsq(a, s2 * w, rcond=None)[0])
        else:
            k2 = float(np.sum(w * w * t * s2) / np.sum(w * w * t * t))
        model = np.maximum(k2 * t + c2, max(0.5 * float(s2.min()), 1e-300))
    return max(k2, 0.0), c2


def _drift_of(
    series: Array, sample_s: float, step_s: float, max_window_s: float, blocks: int, floor: bool
) -> DriftFit | None:
    """Drift fit of the difference series (estimate - reference cumulative change) on a
    uniform grid of step `sample_s` (NaN where a bin was empty)."""
    n = len(series)
    duration = n * sample_s
    lags = np.arange(1, int(max_window_s / step_s) + 1) * int(round(step_s / sample_s))
    lags = lags[(lags > 0) & (lags < n)]
    if len(lags) < 2:
        return None
    nb = max(2, blocks)
    edges = np.linspace(0, n, nb + 1).astype(np.int64)
    t_win = lags * sample_s
    nu = np.maximum(duration / t_win, 1.0)
    # Per lag and per jackknife replicate (index nb = all data): sum of d^2 and count.
    sums = np.zeros((nb + 1, len(lags)))
    counts = np.zeros((nb + 1, len(lags)), dtype=np.int64)
    rng = np.random.default_rng(0)
    sc_t: list[Array] = []
    sc_d: list[Array] = []
    for j, lag in enumerate(lags):
        d = series[lag:] - series[:-lag]
        start = np.arange(len(d))
        ok = np.isfinite(d)
        d2 = np.where(ok, d * d, 0.0)
        sums[nb, j] = d2.sum()
        counts[nb, j] = ok.sum()
        for b in range(nb):
            # The window [i, i + lag] touches block [edges[b], edges[b+1]) unless it ends
            # before it starts or starts after it ends.
            touch = (start < edges[b + 1]) & (start + lag >= edges[b])
            keep = ok & ~touch
            sums[b, j] = d2[keep].sum()
            counts[b, j] = keep.sum()
        pick = np.flatnonzero(ok)
        if len(pick) > 200:
            pick = rng.choice(pick, 200, replace=False)
        sc_t.append(np.full(len(pick), lag * sample_s))
        sc_d.append(d[pick])
    good = counts[nb] > 0
    if good.sum() < 2:
        return None
    s2 = sums[nb, good] / counts[nb, good]
    k2, c2 = _fit(t_win[good], s2, nu[good], floor)
    reps = []
    for b in range(nb):
        g = counts[b] > 0
        if g.sum() >= 2:
            kb2, _ = _fit(t_win[g], sums[b, g] / counts[b, g], nu[g], floor)
            reps.append(math.sqrt(kb2))
    k = math.sqrt(k2)
    if len(reps) >= 2:
        r = np.asarray(reps)
        se = math.sqrt((len(r) - 1) / len(r) * np.sum((r - r.mean()) ** 2))
        half = t_ppf(0.975, len(r) - 1) * se
        ci = (max(k - half, 0.0), k + half)
    else:
        ci = (math.nan, math.nan)
    return DriftFit(
        rate=k,
        ci=ci,
        floor=math.sqrt(max(c2, 0.0)),
        floor_sq=c2,
        windows_s=t_win[good],
        rms=np.sqrt(s2),
        counts=counts[nb, good],
        scatter=(np.concatenate(sc_t), np.concatenate(sc_d)),
    )


def drift(
    a: Associated,
    step_s: float = 30.0,
    max_window_s: float = 600.0,
    sample_s: float = 1.0,
    blocks: int = 10,
    floor: bool = True,
) -> Drift:
    """Distance and heading drift rates of an association (see the module docstring).

    Windows are multiples of `step_s` (of a quarter of the longest window when the run is too
    short for four of them) and reach `max_window_s`, at most a third of the duration (longer
    windows are few and only add variance). `floor` fits the reference-noise floor c (module
    docstring); without it sigma = k sqrt(T), about twice as efficient for an exact reference.
    """
    duration = float(a.t[-1] - a.t[0])
    max_w = min(max_window_s, duration / 3.0)
    # A short run still gets a curve: at least four window lengths, on a finer step.
    step = step_s if max_w >= 4.0 * step_s else max(max_w / 4.0, sample_s)
    nbins = max(int(duration / sample_s) + 1, 1)
    q_ref = a.est_quat if a.ref_quat is None else a.ref_quat
    cols = [distance_travelled(a.est_pos, a.est_quat) - distance_travelled(a.ref_pos, q_ref)]
    if a.ref_quat is not None:
        yaw_e = np.unwrap(quat.yaw(a.est_quat))
        yaw_r = np.unwrap(quat.yaw(a.ref_quat))
        cols.append(yaw_e - yaw_r)
    binned = _bin_means(a.t, np.column_stack(cols), float(a.t[0]), sample_s, nbins)
    dist = _drift_of(binned[:, 0], sample_s, step, max_w, blocks, floor)
    head = _drift_of(binned[:, 1], sample_s, step, max_w, blocks, floor) if len(cols) > 1 else None
    return Drift(dist, head)
