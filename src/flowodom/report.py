"""One self-contained HTML report of a run: the paper's figures (embedded PNG), the metrics
tables, the variants compared, and the configuration used.

`write_report(log, traj, cfg, path, truth=None)` is what `flowodom report` and `flowodom demo`
call. With a reference in the log, the errors are taken against it as in the paper (its noise,
`[reference] sigma_*`, widens the predicted bounds); a `truth` (simulator) adds a second
evaluation against the exact truth.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import plots
from .atomic import write_atomic_text
from .calibration import load_calibration
from .config import Config, render_toml
from .evaluate import variants as var
from .evaluate.metrics import Evaluation, evaluate, jump_measure, summary_rows
from .evaluate.reference import exact_reference
from .log import Log, ReferenceStream
from .trajectory import Trajectory

if TYPE_CHECKING:
    from matplotlib.figure import Figure


# The variants drawn in the figures besides the full run (Figs. 6, 7, 10, 11, 12).
FIGURE_VARIANTS = (
    "ins-attitude",
    "wheels",
    "scale-none",
    "scale-manual",
    "scale-online",
    "scale-batch",
)
SCALE_VARIANTS = ("wheels", "scale-none", "scale-manual", "scale-online", "scale-batch")


@dataclass(frozen=True)
class ReportFigure:
    key: str  # stable id, e.g. "fig6-overhead"
    caption: str
    png: bytes


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


# Figures draw at most this many points per line: a PNG shows no more, and drawing 350k-point
# lines costs seconds each.
MAX_POINTS = 5000


def _thin(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    step = max(1, len(arrays[0]) // MAX_POINTS)
    return tuple(a[::step] for a in arrays)


def _peaks(t: np.ndarray, j: np.ndarray) -> plots.XY:
    """Thinned by the maximum of each block, so no jump disappears from the figure."""
    step = max(1, len(t) // MAX_POINTS)
    n = len(t) // step * step
    if step == 1 or n == 0:
        return t, j
    return t[:n:step], j[:n].reshape(-1, step).max(axis=1)


def _xy(t: Trajectory) -> plots.XY:
    x, y = _thin(t.position[:, 0], t.position[:, 1])
    return x, y


def _tz(t: Trajectory) -> plots.XY:
    tt, z = _thin(t.t, t.position[:, 2])
    return tt, z


def figures(
    traj: Trajectory,
    ev: Evaluation | None,
    runs: list[var.VariantRun],
    cfg: Config,
    reference: ReferenceStream | None,
) -> list[ReportFigure]:
    """Every figure the data allow, in the paper's order of figure numbers."""
    out: list[ReportFigure] = []
    by_name = {r.variant.name: r for r in runs}

    def add(key: str, caption: str, fig: Figure) -> None:
        out.append(ReportFigure(key, caption, _png(fig)))

    ref_xy = ref_z = None
    if reference is not None:
        rt, rx, ry, rz = _thin(reference.t, *reference.position.T)
        ref_xy, ref_z = (rx, ry), (rt, rz)
    if ev is not None:
        if ev.drift.distance is not None:
            add(
                "fig3-drift",
                "Fig. 3: difference between estimated and reference changes of distance "
                "travelled and heading over windows of increasing length, with the fitted "
                "random-walk rate.",
                plots.drift(ev.drift),
            )
        s = ev.errors
        if s.ref_yaw is not None:
            add(
                "fig4-yaw",
                "Fig. 4: integrated and reference yaw.",
                plots.yaw(*_thin(s.t, s.est_yaw, s.ref_yaw)),
            )
    tracks = {"odometry (integrated attitude)": _xy(traj)}
    heights = {"odometry (integrated attitude)": _tz(traj)}
    if "ins-attitude" in by_name:
        ins = by_name["ins-attitude"].trajectory
        tracks["odometry (reference attitude)"] = _xy(ins)
        heights["odometry (reference attitude)"] = _tz(ins)
    add(
        "fig6-overhead",
        "Fig. 6: overhead comparison of the odometry against the reference position, with "
        "integrated and with reference attitude.",
        plots.overhead(tracks, ref_xy),
    )
    add(
        "fig7-altitude",
        "Fig. 7: altitude of the odometry against the reference.",
        plots.altitude(heights, ref_z),
    )
    if reference is not None:
        add(
            "fig8-jumps",
            "Fig. 8: per-step jumps of the odometry and of the reference: the integrated "
            "solution is smooth where the reference jumps.",
            plots.jumps(
                {
                    "odometry": _peaks(traj.t, jump_measure(traj.t, traj.position)),
                    "reference": _peaks(reference.t, jump_measure(reference.t, reference.position)),
                }
            ),
        )
    manual = load_calibration(cfg)
    if manual is not None and manual.curves:
        add(
            "fig9-calibration",
            "Fig. 9: manual velocity-scale calibration points and fitted s(h) per class.",
            plots.calibration(manual.curves),
        )
    scale_tracks = {"full": _xy(traj)}
    scale_tracks.update({n: _xy(by_name[n].trajectory) for n in SCALE_VARIANTS if n in by_name})
    if len(scale_tracks) > 1:
        add(
            "fig10-scaling",
            "Fig. 10: overhead comparison of velocity scaling methods with wheel odometry "
            "and the reference.",
            plots.overhead(scale_tracks, ref_xy, "Scaling methods"),
        )
        span = float(np.ptp(traj.position[:, :2], axis=0).max())
        add(
            "fig11-scaling-end",
            "Fig. 11: the same, zoomed in to the end of the run.",
            plots.overhead(scale_tracks, ref_xy, "Scaling methods (end)", max(0.05 * span, 1.0)),
        )
    batch = by_name.get("scale-batch")
    if batch is not None and batch.calibration is not None and batch.calibration.curves:
        add(
            "fig12-batch-calibration",
            "Fig. 12: points used for the batch velocity-scale calibration and the fit.",
            plots.calibration(batch.calibration.curves, batch.calibration.segments),
        )
    if ev is not None:
        captions = {
            "east": ("fig13-east", "Fig. 13: easting error and its predicted 3-sigma bounds."),
            "north": ("fig14-north", "Fig. 14: northing error and its predicted 3-sigma bounds."),
            "heading": (
                "fig15-heading",
                "Figs. 5 and 15: heading error and its predicted 3-sigma bounds.",
            ),
        }
        s = ev.errors
        for name, (key, caption) in captions.items():
            if name in s.error:
                deg = name == "heading"
                t, e, sig = _thin(s.t, s.error[name], s.sigma[name])
                scale = math.degrees(1.0) if deg else 1.0
                add(
                    key,
                    caption,
                    plots.error_with_bounds(t, e, sig, name, "deg" if deg else "m", scale),
                )
    return out


def _table(rows: list[list[str]], header: bool = True) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in rows[0]) if header else ""
    body = rows[1:] if header else rows
    cells = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in body
    )
    return f"<table>{'<tr>' + h + '</tr>' if h else ''}{cells}</table>"


_CSS = (
    "body{font-family:sans-serif;max-width:1000px;margin:2em auto;color:#222}"
    "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;"
    "text-align:right}td:first-child,th:first-child{text-align:left}"
    "figure{margin:2em 0}img{max-width:100%}pre{background:#f6f6f6;padding:1em;overflow:auto}"
)


def render_html(
    title: str,
    summaries: Mapping[str, Mapping[str, Any]],
    variant_rows: list[dict[str, Any]],
    figs: list[ReportFigure],
    cfg: Config,
    notes: list[str],
) -> str:
    """The report page: summary tables, variants, figures (base64 PNG), config, metrics."""
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    if summaries:
        names = list(summaries)
        rows = [summary_rows(summaries[n]) for n in names]
        grid = [["metric", *[f"against {n}" for n in names]]]
        for i, (label, _) in enumerate(rows[0]):
            grid.append([label, *[r[i][1] for r in rows]])
        parts += ["<h2>Accuracy and consistency</h2>", _table(grid)]
    if variant_rows:
        parts += ["<h2>Variants compared</h2>", _table(var.format_rows(variant_rows))]
    for n in notes:
        parts.append(f"<p><em>{html.escape(n)}</em></p>")
    parts.append("<h2>Figures</h2>")
    for f in figs:
        data = base64.b64encode(f.png).decode("ascii")
        parts.append(
            f"<figure id='{f.key}'><img alt='{f.key}' src='data:image/png;base64,{data}'>"
            f"<figcaption>{html.escape(f.caption)}</figcaption></figure>"
        )
    parts += [
        "<h2>Configuration used</h2>",
        f"<pre>{html.escape(render_toml(cfg))}</pre>",
    ]
    for n, m in summaries.items():
        text = json.dumps(_finite(m), indent=1)
        parts.append(
            f"<details><summary>metrics.json against {html.escape(n)}</summary>"
            f"<pre>{html.escape(text)}</pre></details>"
        )
    parts.append("</body></html>")
    return "\n".join(parts)


def _finite(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


def write_report(
    log: Log,
    traj: Trajectory,
    cfg: Config,
    path: str | Path,
    truth: ReferenceStream | None = None,
    runs: list[var.VariantRun] | None = None,
) -> Path:
    """Write the HTML report of `traj` (the full run of `log` with `cfg`) to `path`.

    `runs` are variant runs already made (as by `flowodom compare`); by default the variants
    the figures need are run here. Returns the path written.
    """
    notes: list[str] = []
    if runs is None:
        runs, skipped = var.run_variants(log, cfg, FIGURE_VARIANTS)
        notes += [f"variant not run: {s}" for s in skipped]
    summaries: dict[str, dict[str, Any]] = {}
    primary: Evaluation | None = None
    reference = log.reference
    if reference is not None:
        primary = evaluate(traj, reference, cfg)
        summaries["reference"] = primary.metrics
    full = var.VariantRun(var.Variant("full", "every method as configured", {}), traj)
    if truth is not None:
        exact = exact_reference(cfg)
        ev_truth = evaluate(traj, truth, exact)
        summaries["truth"] = ev_truth.metrics
        if primary is None:
            primary, reference = ev_truth, truth
        variant_rows = var.table([full, *runs], truth, exact)
        notes.append("variants are evaluated against the simulator's truth")
    else:
        variant_rows = var.table([full, *runs], log.reference, cfg)
    figs = figures(traj, primary, runs, cfg, reference)
    page = render_html(f"flowodom report: {log.source}", summaries, variant_rows, figs, cfg, notes)
    write_atomic_text(path, lambda f: print(page, file=f))
    return Path(path)
