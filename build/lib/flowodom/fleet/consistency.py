"""Monte Carlo consistency statistics (Bar-Shalom, Li and Kirubarajan, ch. 5), accumulated run
by run so that a study of any size keeps only these sums.

Each run contributes its NEES and its errors with predicted sigmas on a common grid of times
since the start, and its drift ensembles (Fig. 3: RMS difference per window length). At each
time the average NEES over the N runs that reach it is chi-square with N d degrees of freedom
divided by N for a consistent estimator (d = 2 or 3), which gives the two-sided bounds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..evaluate.errors import THREE_SIGMA_P, chi2_ppf, t_ppf

Array = NDArray[np.float64]
AXES = ("east", "north", "heading")


def sample(evaluation: Any, step_s: float) -> dict[str, Any]:
    """What one run sends back: NEES and east, north, heading errors and sigmas at every
    `step_s` seconds since its first associated pose (nearest sample), and its drift
    ensembles (window lengths in s, RMS differences in m and rad)."""
    es = evaluation.errors
    t = es.t - es.t[0]
    grid = np.arange(0.0, float(t[-1]) + 1e-9, step_s)
    i = np.clip(np.searchsorted(t, grid), 0, len(t) - 1)
    out: dict[str, Any] = {"dof": int(es.nees_dof), "nees": es.nees[i].tolist()}
    for a in AXES:
        if a in es.error:
            out[f"{a}_error"] = es.error[a][i].tolist()
            out[f"{a}_sigma"] = es.sigma[a][i].tolist()
    dr = evaluation.drift
    for name in ("distance", "heading"):
        f = getattr(dr, name)
        if f is not None:
            out[f"drift_{name}"] = [f.windows_s.tolist(), f.rms.tolist()]
    return out


def _grow(a: Array, n: int) -> Array:
    return a if len(a) >= n else np.concatenate([a, np.zeros((n - len(a), *a.shape[1:]))])


@dataclass
class Accumulator:
    """Running sums over runs, per grid time (index k: t = k step_s) and per drift window."""

    step_s: float
    dof: int = 0
    runs: int = 0
    n: Array = field(default_factory=lambda: np.zeros(0))  # runs with a finite NEES at k
    nees: Array = field(default_factory=lambda: np.zeros(0))  # their NEES summed
    axis_n: dict[str, Array] = field(default_factory=dict)  # runs with sigma > 0 at k
    inside: dict[str, Array] = field(default_factory=dict)  # runs with |e| <= 3 sigma
    err2: dict[str, Array] = field(default_factory=dict)  # sum of e^2
    var: dict[str, Array] = field(default_factory=dict)  # sum of sigma^2
    drift: dict[str, dict[float, list[float]]] = field(default_factory=dict)  # T: [n, s1, s2]
    rates: dict[str, list[float]] = field(default_factory=dict)  # per-run drift rates

    def add(self, s: Mapping[str, Any], rates: Mapping[str, float | None]) -> None:
        """One run's `sample` and its drift rates (m/sqrt(h), deg/sqrt(h))."""
        self.runs += 1
        self.dof = max(self.dof, int(s["dof"]))
        nees = np.asarray(s["nees"], dtype=np.float64)
        k = len(nees)
        self.n, self.nees = _grow(self.n, k), _grow(self.nees, k)
        ok = np.isfinite(nees)
        self.n[:k] += ok
        self.nees[:k] += np.where(ok, nees, 0.0)
        for a in AXES:
            if f"{a}_error" not in s:
                continue
            e = np.asarray(s[f"{a}_error"], dtype=np.float64)
            sig = np.asarray(s[f"{a}_sigma"], dtype=np.float64)
            has = sig > 0.0
            for store, v in (
                (self.axis_n, has),
                (self.inside, has & (np.abs(e) <= 3.0 * sig)),
                (self.err2, np.where(has, e * e, 0.0)),
                (self.var, np.where(has, sig * sig, 0.0)),
            ):
                store[a] = _grow(store.get(a, np.zeros(0)), k)
                store[a][:k] += v
        for name in ("distance", "heading"):
            if f"drift_{name}" in s:
                windows, rms = s[f"drift_{name}"]
                d = self.drift.setdefault(name, {})
                for w, r in zip(windows, rms, strict=True):
                    if math.isfinite(r):
                        acc = d.setdefault(round(float(w), 6), [0.0, 0.0, 0.0])
                        acc[0] += 1.0
                        acc[1] += r * r
                        acc[2] += r**4
        for name, rate in rates.items():
            if rate is not None and math.isfinite(rate):
                self.rates.setdefault(name, []).append(float(rate))

    def result(self, alpha: float = 0.05) -> dict[str, Any]:
        """The consistency test and its companions, JSON-able (see `summarise`)."""
        return summarise(self, alpha)


def mean_interval(x: Sequence[float], alpha: float = 0.05) -> dict[str, Any]:
    """Mean, standard deviation and the Student-t (1 - alpha) interval of the mean."""
    v = np.asarray(x, dtype=np.float64)
    if len(v) == 0:
        return {"runs": 0}
    m = float(v.mean())
    s = float(v.std(ddof=1)) if len(v) > 1 else math.nan
    half = t_ppf(1 - alpha / 2, len(v) - 1) * s / math.sqrt(len(v)) if len(v) > 1 else math.nan
    return {"runs": len(v), "mean": m, "std": s, "ci95": [m - half, m + half]}


def summarise(acc: Accumulator, alpha: float = 0.05) -> dict[str, Any]:
    """Per grid time: the average NEES over runs with its chi-square bounds for that many
    runs, the fraction of runs inside 3 sigma per axis, RMS error and RMS predicted sigma;
    the share of times the average NEES is inside, above and below its bounds (the verdict:
    consistent, optimistic = covariance too small, pessimistic = too large); the pooled drift
    ensembles with intervals over runs (Fig. 3) and the drift rates' mean and interval."""
    have = acc.n > 0
    k = np.flatnonzero(have)
    n = acc.n[k]
    anees = acc.nees[k] / n
    lo = chi2_ppf(alpha / 2, n * acc.dof) / n
    hi = chi2_ppf(1 - alpha / 2, n * acc.dof) / n
    inside = (anees >= lo) & (anees <= hi)
    above = anees > hi
    frac = {
        "inside": float(inside.mean()) if len(k) else math.nan,
        "above": float(above.mean()) if len(k) else math.nan,
        "below": float((anees < lo).mean()) if len(k) else math.nan,
    }
    verdict = "consistent"
    if frac["inside"] < 0.9:
        verdict = "optimistic" if frac["above"] >= frac["below"] else "pessimistic"
    axes: dict[str, Any] = {}
    for a, m in acc.axis_n.items():
        ok = m[k] > 0
        axes[a] = {
            "fraction_inside_3sigma": np.where(ok, acc.inside[a][k] / np.maximum(m[k], 1), np.nan),
            "overall_inside_3sigma": float(acc.inside[a].sum() / max(m.sum(), 1.0)),
            "rms_error": np.sqrt(acc.err2[a][k] / np.maximum(m[k], 1)),
            "rms_sigma": np.sqrt(acc.var[a][k] / np.maximum(m[k], 1)),
        }
    drift: dict[str, Any] = {}
    for name, d in acc.drift.items():
        ws = sorted(d)
        cnt = np.array([d[w][0] for w in ws])
        m2 = np.array([d[w][1] for w in ws]) / cnt
        var2 = np.maximum(np.array([d[w][2] for w in ws]) / cnt - m2**2, 0.0)
        half = np.array(
            [t_ppf(1 - alpha / 2, c - 1) if c > 1 else math.nan for c in cnt]
        ) * np.sqrt(var2 * cnt / np.maximum(cnt - 1, 1) / cnt)
        drift[name] = {
            "windows_s": ws,
            "runs": cnt,
            "rms": np.sqrt(m2),
            "rms_ci95": [np.sqrt(np.maximum(m2 - half, 0.0)), np.sqrt(m2 + half)],
        }
    return _jsonable(
        {
            "runs": acc.runs,
            "dof": acc.dof,
            "step_s": acc.step_s,
            "alpha": alpha,
            "t_s": k * acc.step_s,
            "runs_at_t": n,
            "average_nees": anees,
            "bounds": [lo, hi],
            "fraction_of_times": frac,
            "verdict": verdict,
            "three_sigma_expected": THREE_SIGMA_P,
            "axes": axes,
            "drift_ensembles": drift,
            "drift_rates": {name: mean_interval(v, alpha) for name, v in acc.rates.items()},
        }
    )


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x
