"""What `flowodom study` writes besides runs.parquet: study.json (every statistic of
`consistency.summarise`, per variant), one PNG per check and study.html with them embedded."""

from __future__ import annotations

import html
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..atomic import atomic_path, write_atomic_text
from ..plots import plain_log_y
from . import summary

if TYPE_CHECKING:
    from matplotlib.figure import Figure

Results = Mapping[str, Mapping[str, Any]]
DEG = math.degrees(1.0)
# What `write` writes in the study directory.
JSON, PAGE = "study.json", "study.html"
FIGURES = ("nees.png", "axes.png", "fig3-drift.png", "drift-rates.png")
WRITES = (JSON, *FIGURES, PAGE)


def _arr(x: Any) -> np.ndarray:
    return np.array([math.nan if v is None else v for v in x], dtype=np.float64)


def _fig(rows: int, cols: int, size: tuple[float, float]) -> tuple[Figure, np.ndarray]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    return fig, fig.subplots(rows, cols, squeeze=False).ravel()


def declared(rows: Sequence[Mapping[str, Any]], variant: str) -> dict[str, float]:
    """Mean over a variant's runs of the densities the estimator used and the simulator's
    honest ones (m/s and rad/s per sqrt(Hz))."""
    keys = ("speed_density", "gyro_density", "true_speed_density", "true_gyro_density")
    mine = [r for r in rows if r["variant"] == variant and r["status"] == "ok"]
    return {k: sum(float(r[k]) for r in mine) / len(mine) for k in keys} if mine else {}


def nees_figure(results: Results) -> Figure:
    """Average NEES over runs against time, with its chi-square bounds for that many runs."""
    fig, (ax,) = _fig(1, 1, (8, 4))
    for i, (name, r) in enumerate(results.items()):
        t = _arr(r["t_s"])
        lo, hi = (_arr(b) for b in r["bounds"])
        colour = f"C{i}"
        ax.fill_between(t, lo, hi, color=colour, alpha=0.15, lw=0)
        ax.plot(t, _arr(r["average_nees"]), color=colour, label=f"{name} ({r['runs']} runs)")
    dof = max(int(r["dof"]) for r in results.values())
    ax.axhline(dof, color="k", lw=0.8, ls="--", label=f"dof = {dof}")
    plain_log_y(ax)
    ax.set_xlabel("time since start (s)")
    ax.set_ylabel("average NEES over runs")
    ax.set_title("Consistency: average NEES and its 95 % bounds (shaded)")
    ax.legend(fontsize=8)
    return fig


def axes_figure(results: Results) -> Figure:
    """Per axis: the fraction of runs inside 3 sigma, and the RMS error over runs against
    the RMS predicted sigma."""
    axes_names = ("east", "north", "heading")
    fig, axs = _fig(2, 3, (12, 6))
    for i, (name, r) in enumerate(results.items()):
        t = _arr(r["t_s"])
        for j, a in enumerate(axes_names):
            if a not in r["axes"]:
                continue
            d = r["axes"][a]
            scale = DEG if a == "heading" else 1.0
            axs[j].plot(t, _arr(d["fraction_inside_3sigma"]), color=f"C{i}", label=name)
            axs[3 + j].plot(t, _arr(d["rms_error"]) * scale, color=f"C{i}", label=f"{name} error")
            axs[3 + j].plot(t, _arr(d["rms_sigma"]) * scale, color=f"C{i}", ls="--", label="sigma")
    for j, a in enumerate(axes_names):
        axs[j].axhline(0.9973, color="k", lw=0.8, ls="--")
        axs[j].set_title(f"{a}: fraction of runs inside 3 sigma", fontsize=9)
        axs[j].set_ylim(0.0, 1.05)
        axs[3 + j].set_title(f"{a}: RMS error (solid), RMS sigma (dashed)", fontsize=9)
        axs[3 + j].set_xlabel("time since start (s)")
        axs[3 + j].set_ylabel("deg" if a == "heading" else "m")
    axs[0].legend(fontsize=8)
    return fig


def drift_figure(results: Results, declared: Mapping[str, Mapping[str, float]]) -> Figure:
    """Fig. 3 with error bars: RMS change difference per window length, pooled over runs with
    its 95 % interval, and the random walk the estimator's densities predict."""
    fig, axs = _fig(1, 2, (11, 4))
    for i, (name, r) in enumerate(results.items()):
        for ax, q, unit, key in (
            (axs[0], "distance", "m", "speed_density"),
            (axs[1], "heading", "deg", "gyro_density"),
        ):
            d = r["drift_ensembles"].get(q)
            if not d:
                continue
            scale = DEG if q == "heading" else 1.0
            w = _arr(d["windows_s"])
            rms = _arr(d["rms"]) * scale
            lo, hi = (_arr(b) * scale for b in d["rms_ci95"])
            err = np.vstack([np.maximum(rms - lo, 0.0), np.maximum(hi - rms, 0.0)])
            ax.errorbar(w, rms, yerr=err, fmt="o", ms=3, color=f"C{i}", capsize=2, label=name)
            density = declared.get(name, {}).get(key)
            if density:
                ax.plot(w, density * np.sqrt(w) * scale, color=f"C{i}", ls="--", lw=0.8)
            ax.set_xlabel("ensemble length (s)")
            ax.set_ylabel(f"RMS {q} change difference ({unit})")
            ax.set_title(f"{q} drift (dashed: declared density)", fontsize=9)
    axs[0].legend(fontsize=8)
    return fig


def rates_figure(rows: Sequence[Mapping[str, Any]], variants: Sequence[str]) -> Figure:
    """Histograms of the per-run drift rates."""
    fig, axs = _fig(1, 2, (11, 3.5))
    for ax, col, label in (
        (axs[0], "drift.distance_m_per_sqrt_h", "distance drift (m/sqrt h)"),
        (axs[1], "drift.heading_deg_per_sqrt_h", "heading drift (deg/sqrt h)"),
    ):
        for i, v in enumerate(variants):
            x = summary.values([r for r in rows if r["variant"] == v], col)
            if len(x):
                ax.hist(x, bins=max(5, min(40, len(x) // 3)), alpha=0.5, color=f"C{i}", label=v)
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
    axs[0].legend(fontsize=8)
    return fig


def _save(data: bytes, path: Path) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return path


def verdict_rows(results: Results) -> list[list[str]]:
    out = []
    for name, r in results.items():
        f = r["fraction_of_times"]
        rates = r["drift_rates"]
        cells = [html.escape(name), str(r["runs"]), str(r["dof"])]
        cells += [summary.fmt(f[k], "{:.0%}") for k in ("inside", "above", "below")]
        cells.append(html.escape(r["verdict"]))
        for a in ("east", "north", "heading"):
            cells.append(summary.fmt(r["axes"].get(a, {}).get("overall_inside_3sigma"), "{:.2%}"))
        for k in ("distance_m_per_sqrt_h", "heading_deg_per_sqrt_h"):
            m = rates.get(k, {})
            ci = m.get("ci95") or [None, None]
            cells.append(
                f"{summary.fmt(m.get('mean'))} [{summary.fmt(ci[0])}, {summary.fmt(ci[1])}]"
            )
        out.append(cells)
    return out


HEADER = [
    "variant",
    "runs",
    "dof",
    "ANEES inside",
    "above",
    "below",
    "verdict",
    "east in 3s",
    "north in 3s",
    "heading in 3s",
    "m/sqrt h [95 %]",
    "deg/sqrt h [95 %]",
]


def write(
    results: Results, rows: Sequence[Mapping[str, Any]], out: Path, preset: str
) -> list[Path]:
    """study.json, nees.png, axes.png, fig3-drift.png, drift-rates.png and study.html."""
    variants = list(results)
    dens = {v: declared(rows, v) for v in variants}
    text = json.dumps({v: {**results[v], "densities": dens[v]} for v in variants}, indent=1)
    files = [out / JSON]
    write_atomic_text(files[0], lambda f: print(text, file=f))
    sections = [("Consistency test", summary.table(HEADER, verdict_rows(results)))]
    if results:
        figs = [
            ("Average NEES over runs", nees_figure(results)),
            ("Inside 3 sigma, per axis", axes_figure(results)),
            ("Drift ensembles (Fig. 3)", drift_figure(results, dens)),
            ("Drift rates per run", rates_figure(rows, variants)),
        ]
        for name, (title, fig) in zip(FIGURES, figs, strict=True):
            data = summary.png(fig)
            files.append(_save(data, out / name))
            sections.append((title, summary.png_tag(data, title)))
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        cells = [
            [html.escape(r["variant"]), str(r["seed"]), summary.fmt(r.get("error"))] for r in failed
        ]
        sections.append(("Failed runs", summary.table(["variant", "seed", "error"], cells)))
    files.append(summary.write_page(out / PAGE, f"flowodom study: {preset}", sections))
    return files
