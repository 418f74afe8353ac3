"""Errors over time with their predicted bounds, and covariance consistency (NEES).

Error = estimate - reference: east, north, up (m), heading (rad, wrapped to +-pi), along-track
and cross-track (m, along the reference heading and 90 degrees to its left). The predicted
variance of each is the estimate's covariance projected the same way plus the reference's own
noise (`[reference] sigma_*`), because the reference is not the truth.

NEES over (east, north[, heading]): e^T S^-1 e with S the predicted covariance of e; for a
consistent estimator each sample is chi-square with d = 2 or 3 degrees of freedom. Samples
close in time are strongly correlated (dead-reckoning errors are random walks), so the bounds
on the time-averaged NEES use the effective sample count M / tau, tau the integrated
autocorrelation time of the NEES series (Sokal's automatic window).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import quat
from ..rotations import wrap_angle
from ..trajectory import COV_COLUMNS, COV_PAIRS, cov_block, cov_index
from .associate import Associated

Array = NDArray[np.float64]

COMPONENTS = ("east", "north", "up", "heading", "along", "cross")
THREE_SIGMA_P = math.erf(3.0 / math.sqrt(2.0))  # 0.9973: P(|N(0,1)| <= 3)
# The covariance entries `error_series` reads: x, y, z and yaw, and the cross terms of x, y and
# yaw (the NEES's block). A trajectory evaluated unaligned need keep no others (a 6 h log's
# other 14 are 0.24 GB).
READS = tuple(
    COV_COLUMNS[COV_PAIRS.index(p)]
    for p in ((0, 0), (0, 1), (1, 1), (2, 2), (0, 5), (1, 5), (5, 5))
)


def chi2_ppf(q: float | Array, dof: float | Array) -> Array:
    """Chi-square quantile (the same function scipy.stats.chi2.ppf evaluates, without the
    import cost of scipy.stats)."""
    from scipy.special import gammaincinv

    return np.asarray(2.0 * gammaincinv(np.asarray(dof) / 2.0, q), dtype=np.float64)


def t_ppf(q: float, dof: float) -> float:
    """Student-t quantile (scipy.stats.t.ppf)."""
    from scipy.special import stdtrit

    return float(stdtrit(dof, q))


@dataclass(frozen=True)
class RefNoise:
    """The reference's own 1-sigma noise: horizontal, vertical (m), heading (rad)."""

    xy: float = 0.0
    z: float = 0.0
    yaw: float = 0.0

    @classmethod
    def from_config(cls, cfg: Any) -> RefNoise:
        r = cfg["reference"]
        return cls(r["sigma_xy_m"], r["sigma_z_m"], math.radians(r["sigma_yaw_deg"]))


@dataclass(frozen=True)
class ErrorSeries:
    """Per-sample errors `error[c]` and predicted 1-sigma `sigma[c]` for c in COMPONENTS
    (heading absent when the reference has no attitude), and the per-sample NEES."""

    t: Array
    error: dict[str, Array]
    sigma: dict[str, Array]
    nees: Array  # NaN where the predicted covariance is singular
    nees_dof: int
    est_yaw: Array
    ref_yaw: Array | None


def components(a: Associated) -> tuple[str, ...]:
    """The error components of an association, in the order of its series and metrics:
    heading only with a reference attitude."""
    return (
        "east",
        "north",
        "up",
        "along",
        "cross",
        *(("heading",) if a.ref_quat is not None else ()),
    )


def error_series(a: Associated, noise: RefNoise = RefNoise()) -> ErrorSeries:
    """Errors and predicted sigmas for an (aligned) association, every component with the
    NEES and the yaws (`_series`)."""
    err, sigma, nees, est_yaw, ref_yaw = _series(a, noise, components(a), True, True)
    assert nees is not None and est_yaw is not None
    return ErrorSeries(a.t, err, sigma, nees, 3 if a.ref_quat is not None else 2, est_yaw, ref_yaw)


def component_series(a: Associated, k: str, noise: RefNoise = RefNoise()) -> tuple[Array, Array]:
    """One component's errors and predicted sigmas (`error_series`'s, alone)."""
    err, sigma, *_ = _series(a, noise, (k,), False, False)
    return err[k], sigma[k]


def nees_series(a: Associated, noise: RefNoise = RefNoise()) -> Array:
    """The NEES alone (`error_series`'s)."""
    nees = _series(a, noise, (), True, False)[2]
    assert nees is not None
    return nees


def yaw_series(a: Associated) -> tuple[Array, Array | None]:
    """The estimate's and the reference's yaw alone (`error_series`'s)."""
    est_yaw, ref_yaw = _series(a, RefNoise(), (), False, True)[3:]
    assert est_yaw is not None
    return est_yaw, ref_yaw


def _series(
    a: Associated, noise: RefNoise, names: tuple[str, ...], nees: bool, yaws: bool
) -> tuple[dict[str, Array], dict[str, Array], Array | None, Array | None, Array | None]:
    """The errors and sigmas of the components `names`, the NEES and the yaws when asked,
    block by block into the arrays returned (the same numbers, row for row, as over the
    whole): so that the report's evaluation holds one component at a time (the position
    error, the track's cosine and sine and the variances beside all the series were 0.2 GB
    on a 6 h log, the series themselves 0.26 GB)."""
    n = len(a)
    err = {k: np.empty(n) for k in names}
    sigma = {k: np.empty(n) for k in names}
    out_nees = np.empty(n) if nees else None
    out_est = np.empty(n) if yaws else None
    out_ref = np.empty(n) if yaws and a.ref_quat is not None else None
    idx = (0, 1, 5) if a.ref_quat is not None else (0, 1)
    upper, kept = a.est_cov_upper, a.cov_kept
    for i in range(0, n, BLOCK):
        b = slice(i, i + BLOCK)
        e = a.est_pos[b] - a.ref_pos[b]
        est_yaw = quat.yaw(a.est_quat[b])
        ref_yaw = None if a.ref_quat is None else quat.yaw(a.ref_quat[b])

        def p(i: int, j: int, b: slice = b) -> Array:
            return upper[b, cov_index(kept, i, j)]

        for k in names:
            err[k][b], var = _component(k, e, est_yaw, ref_yaw, p, noise)
            sigma[k][b] = np.sqrt(np.maximum(var, 0.0))
        if out_nees is not None:
            parts = [e[:, 0], e[:, 1]] + (
                [wrap_angle(est_yaw - ref_yaw)] if ref_yaw is not None else []
            )
            out_nees[b] = _nees(upper[b], idx, parts, noise, kept)
        if out_est is not None:
            out_est[b] = est_yaw
        if out_ref is not None and ref_yaw is not None:
            out_ref[b] = ref_yaw
    return err, sigma, out_nees, out_est, out_ref


def _component(
    k: str,
    e: Array,
    est_yaw: Array,
    ref_yaw: Array | None,
    p: Callable[[int, int], Array],
    noise: RefNoise,
) -> tuple[Array, Array]:
    """Component k's error and predicted variance on a block of rows: e the position error,
    p(i, j) the covariance entry; along and cross along the reference's heading (the
    estimate's without a reference attitude)."""
    r2 = noise.xy**2
    if k == "east":
        return e[:, 0], p(0, 0) + r2
    if k == "north":
        return e[:, 1], p(1, 1) + r2
    if k == "up":
        return e[:, 2], p(2, 2) + noise.z**2
    if k == "heading" and ref_yaw is not None:
        return wrap_angle(est_yaw - ref_yaw), p(5, 5) + noise.yaw**2
    track = est_yaw if ref_yaw is None else ref_yaw
    c, s = np.cos(track), np.sin(track)
    pxx, pxy, pyy = p(0, 0), p(0, 1), p(1, 1)
    if k == "along":
        return c * e[:, 0] + s * e[:, 1], c * c * pxx + 2 * c * s * pxy + s * s * pyy + r2
    if k == "cross":
        return -s * e[:, 0] + c * e[:, 1], s * s * pxx - 2 * c * s * pxy + c * c * pyy + r2
    raise ValueError(f"no error component {k!r} (one of {', '.join(COMPONENTS)})")


# Rows per block of the NEES: its (rows, d, d) covariances and their solve stay a few MB, where
# a 6 h log's whole series of them took 0.5 GB.
BLOCK = 1 << 16


def _nees(
    upper: Array, idx: tuple[int, ...], parts: list[Array], noise: RefNoise, kept: tuple[int, ...]
) -> Array:
    """The NEES of one block of rows: e^T S^-1 e over (x, y[, yaw]) with S the covariance over
    `idx` (of the entries `kept`) plus the reference's noise; NaN where S is singular."""
    cov = cov_block(upper, idx, kept)
    cov[:, 0, 0] += noise.xy**2
    cov[:, 1, 1] += noise.xy**2
    if len(idx) == 3:
        cov[:, 2, 2] += noise.yaw**2
    ev = np.column_stack(parts)
    nees = np.full(len(ev), np.nan)
    ok = _positive_definite(cov)
    if ok.any():
        # Every sample, usually: then no boolean-indexed copies.
        rows = slice(None) if ok.all() else ok
        sol = np.linalg.solve(cov[rows], ev[rows][:, :, None])[:, :, 0]
        nees[rows] = np.einsum("ij,ij->i", ev[rows], sol)
    return nees


def _positive_definite(c: Array) -> NDArray[np.bool_]:
    """Sylvester's criterion on (N, d, d) matrices, d <= 3, relative to their trace: every
    leading minor clearly positive (cheaper than eigenvalues for 100k matrices)."""
    finite: NDArray[np.bool_] = np.asarray(np.isfinite(c).all(axis=(1, 2)))
    c = np.where(finite[:, None, None], c, 1.0)  # a trajectory without covariance: no NEES
    scale = np.maximum(np.trace(c, axis1=1, axis2=2), 1e-300)
    ok = finite & (c[:, 0, 0] > 1e-12 * scale)
    m2 = c[:, 0, 0] * c[:, 1, 1] - c[:, 0, 1] * c[:, 1, 0]
    ok &= m2 > 1e-12 * scale**2
    if c.shape[1] == 3:
        ok &= np.linalg.det(c) > 1e-12 * scale**3
    return ok


# Samples per block of the NEES's autocorrelation: a longer series is correlated block against
# block (transforms of 2 x ACF_BLOCK samples, 4 MB each), where the transform of the whole
# zero-padded series, its inverse and pocketfft's buffers took 0.27 GB on a 6 h log.
ACF_BLOCK = 1 << 18


def lagged_products(y: Array) -> Array:
    """sum_i y[i] y[i + k] for every lag 0 <= k < len(y): from one transform of the whole
    series zero-padded when it fits in ACF_BLOCK samples, else from the cross-correlations of
    its blocks (each pair of blocks d apart gives the lags from (d - 1) ACF_BLOCK to
    (d + 1) ACF_BLOCK), their spectra summed per d before one inverse transform: the same
    sums, rounded differently (within 1e-15 of the largest, tests)."""
    n = len(y)
    if n <= ACF_BLOCK:
        size = 1 << (2 * n - 1).bit_length()
        f = np.fft.rfft(y, size)
        # f * conj(f) in f's own memory, block by block: the same products (numpy's complex
        # multiply, whose rounding an |f|^2 of real and imaginary parts does not repeat)
        # without two temporaries of f's size.
        for i in range(0, len(f), BLOCK):
            f[i : i + BLOCK] = f[i : i + BLOCK] * np.conj(f[i : i + BLOCK])
        return np.fft.irfft(f, size)[:n].copy()
    b = ACF_BLOCK
    # Zero-padded to twice a block, so that no lag wraps around.
    spectra = [np.fft.rfft(y[i : i + b], 2 * b) for i in range(0, n, b)]
    out = np.zeros(n)
    for d in range(len(spectra)):
        acc = np.zeros(b + 1, dtype=np.complex128)
        for p in range(len(spectra) - d):
            acc += np.conj(spectra[p]) * spectra[p + d]
        # r[m] = sum over the pairs of sum_i y_p[i] y_p+d[i + m], at m for 0 <= m < b and at
        # 2 b + m for -b < m < 0: lags d b + m.
        r = np.fft.irfft(acc, 2 * b)
        lo = d * b
        out[lo : lo + b] += r[: min(b, n - lo)]
        if d > 0:
            out[lo - b + 1 : lo] += r[b + 1 :]
    return out


def autocorrelation_time(x: Array, c: float = 5.0) -> float:
    """Integrated autocorrelation time tau = 1 + 2 sum rho_k (in samples), summed up to the
    first lag W >= c tau(W) (Sokal's automatic window); 1 for white noise."""
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    if n < 4 or np.var(x) == 0.0:
        return 1.0
    acf = lagged_products(x - x.mean())
    acf /= acf[0]  # rho
    taus = np.cumsum(acf, out=acf)
    taus *= 2.0
    taus -= 1.0
    w = n - 1
    for i in range(0, n, BLOCK):
        lags = np.arange(i, min(i + BLOCK, n))
        window = np.flatnonzero(lags >= c * taus[lags])
        if window.size:
            w = i + int(window[0])
            break
    return float(max(taus[w], 1.0))


def nees_summary(
    nees: Array, dof: int, alpha: float = 0.05, t: Array | None = None, skip_s: float = 0.0
) -> dict[str, Any]:
    """Mean NEES with its chi-square bounds (effective sample count), its median against the
    chi-square median, the same mean after the first `skip_s` seconds of times t (the
    start-up, where a covariance that starts exact is tiny), and the fractions of samples
    inside the per-sample two-sided (1 - alpha) interval and below the 3-sigma equivalent
    quantile chi2.ppf(0.9973, dof)."""
    finite = np.isfinite(nees)
    v = nees[finite]
    if len(v) == 0:
        return {"dof": dof, "samples": 0}
    lo, hi = chi2_ppf(np.array([alpha / 2, 1 - alpha / 2]), dof)
    tau = autocorrelation_time(v)
    n_eff = max(len(v) / tau, 1.0)
    mlo, mhi = chi2_ppf(np.array([alpha / 2, 1 - alpha / 2]), n_eff * dof) / n_eff
    mean = float(v.mean())
    bound3 = float(chi2_ppf(THREE_SIGMA_P, dof))
    out = {
        "dof": dof,
        "samples": int(len(v)),
        "mean": mean,
        "mean_bounds": [float(mlo), float(mhi)],
        "mean_within_bounds": bool(mlo <= mean <= mhi),
        "verdict": "below" if mean < mlo else "above" if mean > mhi else "inside",
        "median": float(np.median(v)),
        "median_expected": float(chi2_ppf(np.array([0.5]), dof)[0]),
        "effective_samples": float(n_eff),
        "sample_bounds": [float(lo), float(hi)],
        "fraction_within_sample_bounds": float(np.mean((v >= lo) & (v <= hi))),
        "bound_3sigma": bound3,
        "fraction_below_3sigma_bound": float(np.mean(v <= bound3)),
    }
    if t is not None and skip_s > 0.0:
        late = nees[finite & (t >= t[0] + skip_s)]
        if len(late):
            out["after_skip"] = {
                "skip_s": skip_s,
                "samples": int(len(late)),
                "mean": float(late.mean()),
                "median": float(np.median(late)),
            }
    return out


def error_summary(
    s: ErrorSeries, nees_skip_s: float = 0.0, unaligned: ErrorSeries | None = None
) -> dict[str, Any]:
    """Per component: RMS, max |error|, final error, median |error| and 3-sigma bound, and the
    fraction of samples inside the predicted +-3 sigma (over samples with sigma > 0); plus
    the NEES summary (`nees_summary`, skipping the first `nees_skip_s` s for its late
    mean). The errors are those of `s`; the fractions and the NEES those of `unaligned` when
    given (an aligned estimate no longer starts where its covariance starts: its covariance
    speaks of the estimate as it ran)."""
    out = component_summary(s, unaligned)
    c = s if unaligned is None else unaligned
    out.update(consistency_summary(c.nees, c.nees_dof, c.t, nees_skip_s, unaligned is not None))
    return out


def consistency_summary(
    nees: Array, dof: int, t: Array, skip_s: float, unaligned: bool
) -> dict[str, Any]:
    """`error_summary`'s NEES part (`nees_summary`) and whether it judged the unaligned
    errors: from the NEES alone, so a caller can let the error series go before it."""
    return {
        "nees": nees_summary(nees, dof, t=t, skip_s=skip_s),
        "consistency_unaligned": unaligned,
    }


def component_summary(s: ErrorSeries, unaligned: ErrorSeries | None = None) -> dict[str, Any]:
    """`error_summary` of each component, without the NEES (`nees_summary`)."""
    c = s if unaligned is None else unaligned
    return {
        k: component_stats(k, e, s.sigma[k], c.error[k], c.sigma[k]) for k, e in s.error.items()
    }


def component_stats(k: str, e: Array, sig: Array, ce: Array, cs: Array) -> dict[str, Any]:
    """One component's part of `error_summary`: of its errors e and sigmas sig, and the
    fraction inside 3 sigma of ce and cs (the unaligned ones, else e and sig)."""
    has = cs > 0.0
    scale = math.degrees(1.0) if k == "heading" else 1.0
    unit = "deg" if k == "heading" else "m"
    return {
        f"rms_{unit}": float(np.sqrt(np.mean(e**2)) * scale),
        f"max_abs_{unit}": float(np.max(np.abs(e)) * scale),
        f"final_{unit}": float(e[-1] * scale),
        f"final_sigma_{unit}": float(sig[-1] * scale),
        f"median_abs_{unit}": float(np.median(np.abs(e)) * scale),
        f"median_3sigma_{unit}": float(np.median(3.0 * sig) * scale),
        "fraction_inside_3sigma": float(np.mean(np.abs(ce[has]) <= 3.0 * cs[has]))
        if has.any()
        else None,
    }
