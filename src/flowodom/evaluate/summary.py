"""The words and rows a person reads of an evaluation's metrics (`result.Metrics`): figures
in significant digits with their uncertainty where they have one, the NEES said as below /
inside / above its bounds with what that means, and the verdict of a run.

The command line prints these and the report shows them; neither formats on its own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ..numfmt import sig
from .result import DriftRate, Metrics, Nees, Stats

# How each alignment of the estimate onto the reference reads (docs/metrics.md).
ALIGNMENTS = {
    "none": "none (dead reckoning starts at the reference's first pose)",
    "origin": "origin (start positions matched)",
    "yaw": "yaw (start matched, rotated about up to fit)",
    "se3": "se3 (rotation and translation fitted to the whole path)",
}


def with_interval(x: float | None, ci: Sequence[float | None] | None, digits: int = 3) -> str:
    """A value with its 95 % interval: `0.31 (95 %: 0.12 to 0.52)`."""
    if ci is None or len(ci) != 2 or any(c is None or not math.isfinite(c) for c in ci):
        return sig(x, digits)
    return f"{sig(x, digits)} (95 %: {sig(ci[0], digits)} to {sig(ci[1], digits)})"


# What the mean NEES below, inside or above its bounds (the NEES's `verdict`) says.
NEES_MEANING = {
    "below": "covariance too pessimistic: the errors are smaller than it predicts",
    "inside": "covariance consistent with the errors",
    "above": "covariance too optimistic: the errors are larger than it predicts",
}


def nees_verdict(nees: Nees) -> tuple[str, str] | None:
    """Where the mean NEES lies against its bounds ('below', 'inside', 'above') and what that
    means for the covariance; None without NEES samples."""
    if not nees.samples or nees.verdict is None:
        return None
    return nees.verdict, NEES_MEANING[nees.verdict]


def _bounds(nees: Nees) -> tuple[float | None, float | None]:
    lo, hi = nees.mean_bounds or (None, None)
    return lo, hi


def nees_text(nees: Nees) -> str:
    """`0.62, below [2.36, 3.71]: covariance too pessimistic (...); median 0.5 (chi-square
    2.37)`, or '-'."""
    v = nees_verdict(nees)
    if v is None:
        return "-"
    lo, hi = _bounds(nees)
    text = f"{sig(nees.mean)}, {v[0]} [{sig(lo)}, {sig(hi)}]: {v[1]}"
    if nees.median is not None:
        text += f"; median {sig(nees.median)} (chi-square {sig(nees.median_expected)})"
    return text


def _stats_row(stats: Stats | None) -> str:
    if stats is None:
        return "-"
    keys = ("rmse", "mean", "median", "std", "min", "max")
    return ", ".join(f"{k} {sig(getattr(stats, k))}" for k in keys)


def summary_rows(m: Metrics) -> list[tuple[str, str]]:
    """The headline numbers of an evaluation as (name with unit, formatted value) rows."""
    e = m.errors
    pct = m.final_error_percent_of_distance
    final = sig(m.final_position_error_m)
    rows = [
        ("alignment", ALIGNMENTS.get(m.alignment_method, m.alignment_method)),
        ("duration (s)", sig(m.duration_s, 4)),
        ("path length (m)", sig(m.path_length_m, 4)),
        ("estimate path length (m)", sig(m.estimate_path_length_m, 4)),
        ("distance error (%)", _distance_error(m)),
        ("final position error (m)", final + ("" if pct is None else f" ({sig(pct)} % of path)")),
        (
            "final horizontal / vertical (m)",
            f"{sig(m.final_horizontal_error_m)} / {sig(m.final_vertical_error_m, sign=True)}",
        ),
        ("final heading error (deg)", sig(m.final_heading_error_deg, sign=True)),
        ("heading error (deg/m)", sig(m.heading_error_deg_per_m, 2)),
        ("ATE (m)", _stats_row(m.ate.translation)),
    ]
    if m.rpe.time is not None:
        rows.append(
            (f"RPE over {sig(m.rpe.time.delta_s)} s (m)", _stats_row(m.rpe.time.translation))
        )
    if m.rpe.distance is not None:
        rows.append(
            (f"RPE over {sig(m.rpe.distance.delta_m)} m (%)", sig(m.rpe.distance.rmse_percent))
        )
    rows += [
        ("drift distance (m/sqrt h)", _drift(m.drift.distance, "m")),
        ("drift heading (deg/sqrt h)", _drift(m.drift.heading, "deg")),
    ]
    raw = ", unaligned" if e.consistency_unaligned else ""
    for k in ("east", "north", "up", "heading", "along", "cross"):
        axis = e.axes.get(k)
        if axis is not None and axis.fraction_inside_3sigma is not None:
            rows.append((f"{k} inside 3 sigma (%{raw})", sig(100.0 * axis.fraction_inside_3sigma)))
    if e.nees.samples:
        rows.append((f"mean NEES (dof {e.nees.dof}{raw})", nees_text(e.nees)))
    else:
        rows.append(
            (
                "3 sigma and NEES",
                "- (the trajectory has no covariance: a TUM or KITTI file holds none; "
                "flowodom run's CSV or Parquet does)",
            )
        )
    jumps = f"{m.smoothness_estimate.jumps} / {m.smoothness_reference.jumps}"
    rows.append(("jumps est / ref", jumps))
    return rows


def _drift(d: DriftRate | None, unit: str) -> str:
    """A drift rate with its interval; a rate of 0 says it is below the reference's floor
    (the fitted constant: the reference's own error at a window's two ends)."""
    if d is None:
        return sig(None)
    text = with_interval(d.rate, d.ci95)
    if d.rate == 0.0 and d.floor is not None:
        text += f": no drift above the reference's floor of {sig(d.floor, 2)} {unit}"
    return text


def format_table(rows: list[tuple[str, str]], title: str | None = None) -> str:
    """Two aligned columns."""
    w = max(len(k) for k, _ in rows)
    lines = [title] if title else []
    lines += [f"{k:<{w}}  {v}" for k, v in rows]
    return "\n".join(lines)


def _distance_error(m: Metrics) -> str:
    # The two lengths the distance error compares (both paths smoothed alike), not the path
    # lengths (each smoothed over its own noise), whose ratio is not the distance error.
    return (
        f"{sig(m.distance_error_percent, sign=True)} ({sig(m.compared_estimate_m, 4)} m against "
        f"{sig(m.compared_reference_m, 4)} m, both smoothed alike)"
    )


def verdict(m: Metrics | None, against: str, warnings: Sequence[str] | None = None) -> list[str]:
    """The verdict of a run in sentences: its accuracy and whether its covariance is
    consistent against `against` (e.g. "the simulator's truth"; `m` None: nothing to judge
    against), the reference's glitches left out of it, then every warning the run gave (None:
    the run is not known here)."""
    out = []
    if m is None:
        out.append("No reference or truth: the accuracy and the covariance cannot be judged.")
    else:
        pct = m.final_error_percent_of_distance
        acc = [
            f"distance travelled {sig(m.compared_estimate_m, 4)} m against "
            f"{sig(m.compared_reference_m, 4)} m ({sig(m.distance_error_percent, sign=True)} %)",
            f"final position error {sig(m.final_position_error_m)} m"
            + ("" if pct is None else f" ({sig(pct)} % of the path)"),
        ]
        if m.final_heading_error_deg is not None:
            acc.append(f"final heading error {sig(m.final_heading_error_deg, sign=True)} deg")
        out.append(f"Against {against}: " + ", ".join(acc) + ".")
        nees = m.errors.nees
        v = nees_verdict(nees)
        if v is not None:
            lo, hi = _bounds(nees)
            out.append(
                f"{v[1][0].upper()}{v[1][1:]}: mean NEES {sig(nees.mean)} is {v[0]} its "
                f"95 % bounds [{sig(lo)}, {sig(hi)}] (dof {nees.dof})"
                + (
                    ", on the unaligned errors: the covariance is of the estimate as it ran, "
                    "from its start, which the alignment moves."
                    if m.errors.consistency_unaligned
                    else "."
                )
            )
    glitch = None if m is None else m.reference_glitches.text
    if glitch:
        out.append(f"Warning: {glitch}.")
    if warnings is not None:
        out += [f"Warning: {w}" for w in warnings] or ["The run gave no warnings."]
    return out
