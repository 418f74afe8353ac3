"""Accuracy metrics of an estimate against a reference, and `evaluate`, which computes them all.

Definitions are in docs/metrics.md: ATE (absolute trajectory error), RPE over time and over
distance (relative pose error, as evo and KITTI define it), final error as a percentage of
distance travelled, heading error per metre, path length, and the per-step jump measure of the
smoothness argument (Fig. 8).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import quat
from ..atomic import write_atomic_text
from ..log import ReferenceStream
from ..robust import robust_sigma
from ..trajectory import Trajectory
from .align import align
from .associate import Associated, associate
from .drift import Drift, drift
from .errors import (
    READS,
    ErrorSeries,
    RefNoise,
    component_series,
    component_stats,
    components,
    consistency_summary,
    nees_series,
    yaw_series,
)
from .glitches import Glitches, find_glitches, without
from .pathsum import counted_sum
from .result import Metrics

Array = NDArray[np.float64]

# Rows per block where a whole-length temporary would be (N, 4) (errors.BLOCK's size).
BLOCK = 1 << 16
PATH_INFLATION = 0.005  # the path length's excess from noise left after smoothing, at most
SPEED_SPAN_S = 2.0
PATH_NOISE_GAIN = 96.0  # see path_window
# Real noise is not white (quantisation, jitter): no shorter a window, which a 1 rad/s turn
# passes unchanged (the filter is exact on quadratics; the turn's quartic term is 1e-4).
PATH_MIN_WINDOW_S = 0.25
Config = Mapping[str, Mapping[str, Any]]
# The trajectory's fields `evaluate` reads (`trajectory.keeping`, `batch.run`'s `fields`):
# its covariance's entries by `reads`.
EVALUATED = ("t", "position", "quat_wxyz", "cov_upper")


def reads(align_method: str) -> tuple[str, ...]:
    """The trajectory's fields and covariance entries `evaluate` reads with `align_method`:
    unaligned, the entries of the errors and the NEES (`errors.READS`, 7 of the 21); an
    alignment rotates the whole covariance."""
    return EVALUATED if align_method != "none" else (*EVALUATED[:-1], *READS)


def _stats(x: Array, unit: str) -> dict[str, float]:
    if len(x) == 0:
        return {}
    return {
        f"rmse_{unit}": float(np.sqrt(np.mean(x * x))),
        f"mean_{unit}": float(np.mean(x)),
        f"median_{unit}": float(np.median(x)),
        f"std_{unit}": float(np.std(x)),
        f"min_{unit}": float(np.min(x)),
        f"max_{unit}": float(np.max(x)),
    }


def ate(a: Associated) -> dict[str, Any]:
    """Absolute trajectory error of an aligned association: statistics of |p_est - p_ref|
    (3-D and horizontal, m) and, with a reference attitude, of the rotation angle of
    R_ref^T R_est (deg)."""
    e = a.est_pos - a.ref_pos
    out: dict[str, Any] = {
        "translation": _stats(np.linalg.norm(e, axis=1), "m"),
        "horizontal": _stats(np.linalg.norm(e[:, :2], axis=1), "m"),
        "vertical": _stats(np.abs(e[:, 2]), "m"),
    }
    del e
    if a.ref_quat is not None:
        # Block by block: the quaternion products' whole-length temporaries were 0.3 GB on a
        # 6 h log; the angles are the same, row for row.
        ang = np.empty(len(a))
        for i in range(0, len(a), BLOCK):
            b = slice(i, i + BLOCK)
            ang[b] = quat.angle(quat.mul(quat.conj(a.ref_quat[b]), a.est_quat[b]))
        out["rotation"] = _stats(np.degrees(ang), "deg")
    return out


def relative_errors(
    a: Associated, i: NDArray[np.int64], j: NDArray[np.int64]
) -> tuple[Array, Array | None]:
    """Relative pose errors of the pairs (i, j): E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j), P the
    estimate and Q the reference. Returns |translation of E| (m) and its rotation angle (rad);
    without a reference attitude, the world-frame displacement error and None."""
    dp_e = a.est_pos[j] - a.est_pos[i]
    dp_r = a.ref_pos[j] - a.ref_pos[i]
    if a.ref_quat is None:
        return np.linalg.norm(dp_e - dp_r, axis=1), None
    qe_i, qr_i = quat.conj(a.est_quat[i]), quat.conj(a.ref_quat[i])
    rel_e = quat.mul(qe_i, a.est_quat[j])
    rel_r = quat.mul(qr_i, a.ref_quat[j])
    rel_r_inv = quat.conj(rel_r)
    trans = quat.rotate(rel_r_inv, quat.rotate(qe_i, dp_e) - quat.rotate(qr_i, dp_r))
    rot = quat.angle(quat.mul(rel_r_inv, rel_e))
    return np.linalg.norm(trans, axis=1), rot


# RPE start samples: every one up to this many, else an even stride (the statistics of 20k
# pairs are as good as of all of them, and 100k-pose evaluations stay fast).
MAX_PAIRS = 20000


def _stride(n: int) -> int:
    return max(1, -(-n // MAX_PAIRS))


def pairs_by_time(t: Array, delta_s: float) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Each start i (every sample, or an even stride giving at most MAX_PAIRS) with j the first
    sample at least delta_s later, kept when t_j - t_i is within one median sample interval
    of delta_s (gaps make no pair)."""
    i = np.arange(0, len(t), _stride(len(t)))
    j = np.searchsorted(t, t[i] + delta_s - 1e-9, side="left")
    ok = j < len(t)
    i, j = i[ok], j[ok]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    ok = (t[j] - t[i]) <= delta_s + dt + 1e-9
    return i[ok], j[ok]


def pairs_by_distance(s: Array, delta_m: float) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Each start i (as `pairs_by_time`) with j the first sample whose distance travelled s is
    at least delta_m more."""
    i = np.arange(0, len(s), _stride(len(s)))
    j = np.searchsorted(s, s[i] + delta_m, side="left")
    ok = j < len(s)
    return i[ok], j[ok]


def rpe(a: Associated, delta_s: float, delta_m: float, s_ref: Array) -> dict[str, Any]:
    """RPE over `delta_s` seconds and over `delta_m` metres of reference distance travelled
    (`s_ref` at each sample): translation (m, and % of delta_m) and rotation (deg, and deg/m)."""
    out: dict[str, Any] = {}
    i, j = pairs_by_time(a.t, delta_s)
    if len(i):
        tr, rot = relative_errors(a, i, j)
        out["time"] = {"delta_s": delta_s, "pairs": int(len(i)), **_stats(tr, "m")}
        if rot is not None:
            out["time"].update(_stats(np.degrees(rot), "deg"))
    i, j = pairs_by_distance(s_ref, delta_m)
    if len(i):
        tr, rot = relative_errors(a, i, j)
        d = s_ref[j] - s_ref[i]
        out["distance"] = {
            "delta_m": delta_m,
            "pairs": int(len(i)),
            **_stats(tr, "m"),
            "rmse_percent": float(100.0 * np.sqrt(np.mean((tr / d) ** 2))),
            "mean_percent": float(100.0 * np.mean(tr / d)),
        }
        if rot is not None:
            out["distance"]["mean_deg_per_m"] = float(np.mean(np.degrees(rot) / d))
            out["distance"]["rmse_deg_per_m"] = float(np.sqrt(np.mean((np.degrees(rot) / d) ** 2)))
    return out


def position_noise(pos: Array) -> float:
    """The white noise of positions sampled densely along a smooth path (m, per axis): from
    their second differences, which motion hardly moves (its acceleration times dt^2) and
    noise of sigma spreads to sqrt(6) sigma; robust (median absolute deviation)."""
    if len(pos) < 3:
        return 0.0
    # Axis by axis (the same medians as over the columns at once, without (N, 3) temporaries).
    sigma = [
        robust_sigma(pos[2:, k] - 2.0 * pos[1:-1, k] + pos[:-2, k]) for k in range(pos.shape[1])
    ]
    return float(np.max(sigma)) / math.sqrt(6.0)  # np.max: a NaN column stays NaN


def path_window(t: Array, pos: Array, sigma: float | None = None) -> float:
    """The smoothing window (s) of `path_length` for positions with white noise sigma (m;
    None: `position_noise`): long enough that the noise left inflates the length by under
    PATH_INFLATION, and no shorter than five samples or PATH_MIN_WINDOW_S.

    A second-order Savitzky-Golay filter over w at rate f leaves velocity noise of variance
    about 12 sigma^2 / (f w^3) per axis; across the path at speed v its two axes lengthen
    each step by its variance over 2 v^2, 12 sigma^2 / (f w^3 v^2) in all. PATH_NOISE_GAIN
    is eight times that gain, measured on noisy circles and tracks (the noise left is not
    white)."""
    if len(t) < 3:
        return 0.0
    dt = float(np.median(np.diff(t)))
    s = position_noise(pos) if sigma is None else sigma
    # The speed while moving, from displacements SPEED_SPAN_S apart: short enough to follow a
    # tight turn (a 1 m turn at 1 m/s reads 16 % slow), long enough that noise hardly adds.
    j = np.searchsorted(t, t + SPEED_SPAN_S)
    start = np.flatnonzero(j < len(t))
    d = np.empty(len(start))
    for i in range(0, len(start), BLOCK):  # block by block: no (N, 3) temporaries
        k = start[i : i + BLOCK]
        d[i : i + BLOCK] = np.linalg.norm(pos[j[k]] - pos[k], axis=1)
    del j, start
    moving = d > 3.0 * math.sqrt(2.0) * s
    v = float(np.median(d[moving])) / SPEED_SPAN_S if moving.any() else 0.0
    w = (PATH_NOISE_GAIN * s * s * dt / (max(v, 1e-3) ** 2 * PATH_INFLATION)) ** (1.0 / 3.0)
    return max(w, 5.0 * dt, PATH_MIN_WINDOW_S)


def savgol2(y: Array, n: int) -> Array:
    """A second-order Savitzky-Golay smoothing of `y` (N, k) over n (odd) samples: the numbers
    of scipy.signal.savgol_filter(y, n, 2, axis=0, mode="interp") in numpy alone: scipy.signal
    imports scipy's stats, spatial, interpolate and optimize too (1 to 1.5 s of every process
    that evaluates: each fleet worker, `flowodom evaluate`), and scipy.ndimage parses its
    docstrings as it loads (0.3-0.5 s)."""
    from numpy.polynomial import polynomial as poly

    if n < 3 or n % 2 == 0 or len(y) < n:
        raise ValueError(f"savgol2: the window must be odd, >= 3 and <= {len(y)}, got {n}")
    m = n // 2
    # The fitted quadratic's value at the window's centre, as weights of its samples.
    weights = np.linalg.pinv(np.vander(np.arange(-m, m + 1.0), 3, increasing=True))[0]
    cols = y.reshape(len(y), -1)
    smooth = np.empty(cols.shape)
    for col in range(cols.shape[1]):  # column by column: no padded copy of the whole
        c = cols[:, col]
        padded = np.concatenate([np.repeat(c[:1], m), c, np.repeat(c[-1:], m)])
        smooth[:, col] = np.correlate(padded, weights, "valid")
    out = smooth.reshape(y.shape)
    # The first and last m samples: the quadratic fitted to the first (last) whole window.
    k = np.arange(float(n))
    out[:m] = poly.polyval(k[:m], poly.polyfit(k, y[:n], 2)).T
    out[-m:] = poly.polyval(k[-m:], poly.polyfit(k, y[-n:], 2)).T
    return out


def path_length(
    t: Array,
    pos: Array,
    window_s: float = 0.0,
    min_step_m: float = 0.0,
    sigma: float | None = None,
) -> Array:
    """Distance travelled (m) at each sample, converging on smooth paths and not inflated by
    position noise: positions resampled evenly and smoothed by a second-order Savitzky-Golay
    filter over `window_s` (0: `path_window`), then every step summed that leaves the last
    counted point by at least `min_step_m` (0: from the smoothed noise, so that a noisy fix
    at rest adds nothing). `sigma`: the positions' white noise (m; None: `position_noise`,
    which only positions at their own rate tell, not ones interpolated from a slower
    source). Interpolated to t."""
    if len(t) < 2:
        return np.zeros(len(t))
    noise = position_noise(pos) if sigma is None else sigma
    w = window_s if window_s > 0.0 else path_window(t, pos, noise)
    dt = float(np.median(np.diff(t)))
    grid = np.arange(t[0], t[-1] + 0.5 * dt, dt)
    g = np.column_stack([np.interp(grid, t, pos[:, k]) for k in range(pos.shape[1])])
    n = int(round(w / dt)) // 2 * 2 + 1
    if n >= 5 and len(grid) > n:
        g = savgol2(g, n)
    if min_step_m > 0.0:
        step_min = min_step_m
    else:
        # A second-order filter over n points keeps about 2.25 / n of the noise's variance; two
        # such points differ by more than 5 sqrt(2) of it in 3-D once in 10^4.
        step_min = 5.0 * math.sqrt(2.0) * noise * math.sqrt(2.25 / max(n, 1))
    if step_min <= 0.0:
        cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(g, axis=0), axis=1))]
        return np.interp(t, grid, cum)
    # The smoothed path is smooth over the window: a tenth of it apart, its chords fall short
    # of a 1 m turn at 1 m/s by under 0.2 %, and the sequential count stays short.
    every = max(1, n // 10)
    return np.interp(t, grid[::every], counted_sum(g[::every], step_min))


def jump_measure(t: Array, pos: Array) -> Array:
    """Per-sample jump (m): distance of each position from the line between its neighbours
    at its time. A smooth path gives ~ a dt^2 / 4; a pose jump of size J gives J / 2 at the two
    samples around it."""
    if len(t) < 3:
        return np.zeros(len(t))
    out = np.zeros(len(t))
    for i in range(1, len(t) - 1, BLOCK):  # block by block: no (N, 3) temporaries
        e = min(i + BLOCK, len(t) - 1)
        b, lo, hi = slice(i, e), slice(i - 1, e - 1), slice(i + 1, e + 1)
        w = ((t[b] - t[lo]) / (t[hi] - t[lo]))[:, None]
        mid = (1.0 - w) * pos[lo] + w * pos[hi]
        out[b] = np.linalg.norm(pos[b] - mid, axis=1)
    return out


# A jump counts only beyond this many times the stream's median per-step jump: white position
# noise of sigma per axis gives a median of 1.4 (2-D) to 1.9 (3-D) sigma, and 5 medians (6-8
# of the jump's own standard deviations, odds below 1e-7 per sample) are out of the noise's
# reach, so a noisy reference's fixes are not counted as jumps.
JUMP_NOISE_FACTOR = 5.0


def smoothness(t: Array, pos: Array, threshold_m: float) -> dict[str, Any]:
    """Summary of `jump_measure`: RMS, 99th percentile, max and median (m), and the jumps
    above `threshold_m` and above JUMP_NOISE_FACTOR times the median (the threshold used)."""
    j = jump_measure(t, pos)
    dur = max(float(t[-1] - t[0]), 1e-9)
    median = float(np.median(j[1:-1])) if len(j) > 2 else 0.0
    used = max(threshold_m, JUMP_NOISE_FACTOR * median)
    n = int(np.sum(j > used))
    return {
        "rms_m": float(np.sqrt(np.mean(j * j))),
        "p99_m": float(np.percentile(j, 99)),
        "max_m": float(np.max(j)),
        "median_m": median,
        "jumps": n,
        "jumps_per_hour": 3600.0 * n / dur,
        "threshold_m": used,
    }


@dataclass(frozen=True)
class Evaluation:
    """Everything `evaluate` computed: the aligned association, the error series, the drift
    fits, the reference distance travelled per sample, the reference as given and its glitches
    (left out of every statistic), and the metrics (`result`; `result.to_json()` is
    metrics.json's content)."""

    assoc: Associated
    errors: ErrorSeries
    drift: Drift
    s_ref: Array
    reference: ReferenceStream
    glitches: Glitches
    result: Metrics


def evaluate(
    traj: Trajectory,
    ref: ReferenceStream,
    cfg: Config,
    align_method: str | None = None,
    t_start: float | None = None,
    series: Callable[[Array], Array] | None = None,
) -> Evaluation:
    """Associate, align, and compute every metric of docs/metrics.md (settings `[evaluate]`,
    reference noise `[reference]`). The reference's glitches (`glitches`) are left out first;
    their times are said from `t_start` (s; default the first pose of either). `series` turns
    each error series (one component's errors or sigmas, the NEES, the yaws, the times) into
    what the Evaluation keeps of it (the report: the rows its figures draw) as soon as it is
    summed: one component is held at a time, not all of them (0.26 GB on a 6 h log) beside
    the association."""
    ev = cfg["evaluate"]
    method = align_method or ev["align"]
    noise = RefNoise.from_config(cfg)
    glitches = find_glitches(ref, noise.xy, noise.yaw)
    given, ref = ref, without(ref, glitches)
    raw = associate(traj, ref, ev["max_gap_s"])
    a, r, t = align(raw, method)
    keep = series if series is not None else (lambda x: x)
    # The covariance is of the estimate as it ran: consistency is judged unaligned.
    judged = a if method == "none" else raw
    errors: dict[str, Any] = {}
    error: dict[str, Array] = {}
    sigma: dict[str, Array] = {}
    heading = None
    for k in components(a):
        e, sig = component_series(a, k, noise)
        ce, cs = (e, sig) if judged is a else component_series(raw, k, noise)
        errors[k] = component_stats(k, e, sig, ce, cs)
        if k == "heading":
            heading = float(e[-1])
        error[k], sigma[k] = keep(e), keep(sig)
        del e, sig, ce, cs
    nees = nees_series(judged, noise)
    shown = nees if judged is a else nees_series(a, noise)
    est_yaw, ref_yaw = yaw_series(a)
    dof = 3 if a.ref_quat is not None else 2
    errs = ErrorSeries(
        keep(a.t), error, sigma, keep(shown), dof, keep(est_yaw),
        None if ref_yaw is None else keep(ref_yaw),
    )  # fmt: skip
    del shown, est_yaw, ref_yaw
    errors.update(consistency_summary(nees, dof, judged.t, ev["nees_skip_s"], method != "none"))
    del nees
    # Each side's noise from its own samples: the reference, interpolated to the estimate's
    # times, looks smoother than it is when it is the slower (a 5 Hz GPS against 10 Hz wheels).
    span = (ref.t >= a.t[0]) & (ref.t <= a.t[-1])
    n_ref = position_noise(ref.position[span]) if span.sum() >= 3 else None
    n_est = position_noise(a.est_pos)
    step = ev["path_min_step_m"]
    # Each window once (path_length would find the same one again), and a path smoothed over
    # the window it was already smoothed over is not smoothed again.
    w_ref = ev["path_window_s"] or path_window(a.t, a.ref_pos, n_ref)
    w_est = ev["path_window_s"] or path_window(a.t, a.est_pos, n_est)
    s_ref = path_length(a.t, a.ref_pos, w_ref, step, n_ref)
    s_est = path_length(a.t, a.est_pos, w_est, step, n_est)
    # The distance error compares both paths smoothed alike: the estimate's own jitter (and
    # the reference's) would otherwise weigh in, each differently.
    w_cmp = max(ev["distance_window_s"], ev["path_window_s"] or max(w_ref, w_est))
    d_ref = s_ref[-1] if w_cmp == w_ref else path_length(a.t, a.ref_pos, w_cmp, step, n_ref)[-1]
    d_est = s_est[-1] if w_cmp == w_est else path_length(a.t, a.est_pos, w_cmp, step, n_est)[-1]
    dr = drift(
        a,
        ev["drift_window_step_s"],
        ev["drift_max_window_s"],
        ev["drift_sample_s"],
        ev["drift_blocks"],
        ev["drift_floor"],
    )
    e_end = a.est_pos[-1] - a.ref_pos[-1]
    length = float(s_ref[-1])
    m: dict[str, Any] = {
        "poses": int(len(traj)),
        "associated": int(len(a)),
        "duration_s": float(a.t[-1] - a.t[0]),
        "alignment": {"method": method, "rotation": r.tolist(), "translation_m": t.tolist()},
        "path_length_m": length,
        "estimate_path_length_m": float(s_est[-1]),
        "final_position_error_m": float(np.linalg.norm(e_end)),
        "final_horizontal_error_m": float(np.linalg.norm(e_end[:2])),
        "final_vertical_error_m": float(e_end[2]),
        "final_error_percent_of_distance": 100.0 * float(np.linalg.norm(e_end)) / length
        if length > 0
        else None,
        "distance_error_percent": 100.0 * float(d_est - d_ref) / float(d_ref)
        if d_ref > 0
        else None,
        # The two lengths the distance error compares (both paths smoothed over w_cmp).
        "distance_compared_m": {"estimate": float(d_est), "reference": float(d_ref)},
        "ate": ate(a),
        "rpe": rpe(a, ev["rpe_delta_s"], ev["rpe_delta_m"], s_ref),
        "errors": errors,
        "drift": dr.summary(),
        "smoothness": {
            "estimate": smoothness(traj.t, traj.position, ev["jump_threshold_m"]),
            "reference": smoothness(given.t, given.position, ev["jump_threshold_m"]),
        },
        "reference_glitches": {
            **glitches.summary(),
            "text": glitches.text(min(traj.t[0], given.t[0]) if t_start is None else t_start),
        },
    }
    if heading is not None:
        fh = math.degrees(heading)
        m["final_heading_error_deg"] = fh
        m["heading_error_deg_per_m"] = abs(fh) / length if length > 0 else None
    return Evaluation(a, errs, dr, s_ref, given, glitches, Metrics.from_json(m))


def json_safe(x: Any) -> Any:
    """JSON-safe: NaN and inf become null."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    return x


def write_metrics(path: str | Path, metrics: Metrics) -> None:
    """metrics.json, written atomically."""
    text = json.dumps(json_safe(metrics.to_json()), indent=2)
    write_atomic_text(path, lambda f: print(text, file=f))
