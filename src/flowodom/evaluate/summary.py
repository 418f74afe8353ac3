"""The words and rows a person reads of a metrics dict (`evaluate`'s metrics.json content):
figures in significant digits with their uncertainty where they have one, the NEES said as
below / inside / above its bounds with what that means, and the verdict of a run.

The command line prints these and the report shows them; neither formats on its own.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from ..numfmt import sig

Metrics = Mapping[str, Any]

# How each alignment of the estimate onto the reference reads (docs/metrics.md).
ALIGNMENTS = {
    "none": "none (dead reckoning starts at the reference's first pose)",
    "origin": "origin (start positions matched)",
    "yaw": "yaw (start matched, rotated about up to fit)",
    "se3": "se3 (rotation and translation fitted to the whole path)",
}


def with_interval(x: float | None, ci: Sequence[float] | None, digits: int = 3) -> str:
    """A value with its 95 % interval: `0.31 (95 %: 0.12 to 0.52)`."""
    if ci is None or len(ci) != 2 or any(c is None or not math.isfinite(c) for c in ci):
        return sig(x, digits)
    return f"{sig(x, digits)} (95 %: {sig(ci[0], digits)} to {sig(ci[1], digits)})"


# What the mean NEES below, inside or above its bounds (metrics' `verdict`) says.
NEES_MEANING = {
    "below": "covariance too pessimistic: the errors are smaller than it predicts",
    "inside": "covariance consistent with the errors",
    "above": "covariance too optimistic: the errors are larger than it predicts",
}


def nees_verdict(nees: Mapping[str, Any]) -> tuple[str, str] | None:
    """Where the mean NEES lies against its bounds ('below', 'inside', 'above') and what that
    means for the covariance; None without NEES samples."""
    if not nees.get("samples"):
        return None
    return nees["verdict"], NEES_MEANING[nees["verdict"]]


def nees_text(nees: Mapping[str, Any]) -> str:
    """`0.62, below [2.36, 3.71]: covariance too pessimistic (...); median 0.5 (chi-square
    2.37)`, or '-'."""
    v = nees_verdict(nees)
    if v is None:
        return "-"
    lo, hi = nees["mean_bounds"]
    text = f"{sig(nees['mean'])}, {v[0]} [{sig(lo)}, {sig(hi)}]: {v[1]}"
    if "median" in nees:
        text += f"; median {sig(nees['median'])} (chi-square {sig(nees['median_expected'])})"
    return text


def _stats_row(stats: Mapping[str, float], unit: str) -> str:
    keys = ("rmse", "mean", "median", "std", "min", "max")
    parts = [f"{k} {sig(stats[f'{k}_{unit}'])}" for k in keys if f"{k}_{unit}" in stats]
    return ", ".join(parts) if parts else "-"


def summary_rows(m: Metrics) -> list[tuple[str, str]]:
    """The headline numbers of a metrics dict as (name with unit, formatted value) rows."""
    e = m["errors"]
    d = m["drift"]
    rpe = m["rpe"]
    method = m["alignment"]["method"]
    pct = m["final_error_percent_of_distance"]
    final = sig(m["final_position_error_m"])
    rows = [
        ("alignment", ALIGNMENTS.get(method, method)),
        ("duration (s)", sig(m["duration_s"], 4)),
        ("path length (m)", sig(m["path_length_m"], 4)),
        ("estimate path length (m)", sig(m["estimate_path_length_m"], 4)),
        ("distance error (%)", _distance_error(m)),
        ("final position error (m)", final + ("" if pct is None else f" ({sig(pct)} % of path)")),
        (
            "final horizontal / vertical (m)",
            f"{sig(m['final_horizontal_error_m'])} / {sig(m['final_vertical_error_m'], sign=True)}",
        ),
        ("final heading error (deg)", sig(m.get("final_heading_error_deg"), sign=True)),
        ("heading error (deg/m)", sig(m.get("heading_error_deg_per_m"), 2)),
        ("ATE (m)", _stats_row(m["ate"]["translation"], "m")),
    ]
    if "time" in rpe:
        rows.append((f"RPE over {sig(rpe['time']['delta_s'])} s (m)", _stats_row(rpe["time"], "m")))
    if "distance" in rpe:
        rows.append(
            (
                f"RPE over {sig(rpe['distance']['delta_m'])} m (%)",
                sig(rpe["distance"]["rmse_percent"]),
            )
        )
    rows += [
        ("drift distance (m/sqrt h)", _drift(d, "distance", "m")),
        ("drift heading (deg/sqrt h)", _drift(d, "heading", "deg")),
    ]
    raw = ", unaligned" if e.get("consistency_unaligned") else ""
    for k in ("east", "north", "up", "heading", "along", "cross"):
        if k in e and e[k]["fraction_inside_3sigma"] is not None:
            rows.append(
                (f"{k} inside 3 sigma (%{raw})", sig(100.0 * e[k]["fraction_inside_3sigma"]))
            )
    nees = e["nees"]
    if nees.get("samples"):
        rows.append((f"mean NEES (dof {nees['dof']}{raw})", nees_text(nees)))
    else:
        rows.append(
            (
                "3 sigma and NEES",
                "- (the trajectory has no covariance: a TUM or KITTI file holds none; "
                "flowodom run's CSV or Parquet does)",
            )
        )
    sm = m["smoothness"]
    rows.append(("jumps est / ref", f"{sm['estimate']['jumps']} / {sm['reference']['jumps']}"))
    return rows


def _drift(d: Metrics, name: str, unit: str) -> str:
    """A drift rate with its interval; a rate of 0 says it is below the reference's floor
    (the fitted constant: the reference's own error at a window's two ends)."""
    rate = d.get(f"{name}_{unit}_per_sqrt_h")
    text = with_interval(rate, d.get(f"{name}_ci95_{unit}_per_sqrt_h"))
    floor = d.get(f"{name}_floor_{unit}")
    if rate == 0.0 and floor is not None:
        text += f": no drift above the reference's floor of {sig(floor, 2)} {unit}"
    return text


def format_table(rows: list[tuple[str, str]], title: str | None = None) -> str:
    """Two aligned columns."""
    w = max(len(k) for k, _ in rows)
    lines = [title] if title else []
    lines += [f"{k:<{w}}  {v}" for k, v in rows]
    return "\n".join(lines)


def _compared(m: Metrics) -> dict[str, float]:
    """The two lengths the distance error compares (both paths smoothed alike), not the path
    lengths (each smoothed over its own noise), whose ratio is not the distance error."""
    return m.get("distance_compared_m") or {
        "estimate": m["estimate_path_length_m"],
        "reference": m["path_length_m"],
    }


def _distance_error(m: Metrics) -> str:
    both = _compared(m)
    return (
        f"{sig(m['distance_error_percent'], sign=True)} ({sig(both['estimate'], 4)} m against "
        f"{sig(both['reference'], 4)} m, both smoothed alike)"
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
        dist = m["distance_error_percent"]
        both = _compared(m)
        acc = [
            f"distance travelled {sig(both['estimate'], 4)} m against "
            f"{sig(both['reference'], 4)} m ({sig(dist, sign=True)} %)",
            f"final position error {sig(m['final_position_error_m'])} m"
            + (
                ""
                if m["final_error_percent_of_distance"] is None
                else f" ({sig(m['final_error_percent_of_distance'])} % of the path)"
            ),
        ]
        if m.get("final_heading_error_deg") is not None:
            acc.append(f"final heading error {sig(m['final_heading_error_deg'], sign=True)} deg")
        out.append(f"Against {against}: " + ", ".join(acc) + ".")
        nees = m["errors"]["nees"]
        v = nees_verdict(nees)
        if v is not None:
            lo, hi = nees["mean_bounds"]
            out.append(
                f"{v[1][0].upper()}{v[1][1:]}: mean NEES {sig(nees['mean'])} is {v[0]} its "
                f"95 % bounds [{sig(lo)}, {sig(hi)}] (dof {nees['dof']})"
                + (
                    ", on the unaligned errors: the covariance is of the estimate as it ran, "
                    "from its start, which the alignment moves."
                    if m["errors"].get("consistency_unaligned")
                    else "."
                )
            )
    glitch = None if m is None else m.get("reference_glitches", {}).get("text")
    if glitch:
        out.append(f"Warning: {glitch}.")
    if warnings is not None:
        out += [f"Warning: {w}" for w in warnings] or ["The run gave no warnings."]
    return out
