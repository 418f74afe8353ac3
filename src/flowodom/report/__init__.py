"""One self-contained HTML report of a run: a verdict in words first (accuracy, covariance
consistency, every warning of the run), where it came from, the metrics tables, the variants
compared, the paper's figures (embedded PNG), raw-sensor panels, and the configuration used.

`write_report(log, traj, cfg, path, truth=None, warnings=...)` is what `flowodom report`,
`flowodom demo` and the fleet's batch call. With a reference in the log, the errors are taken
against it as in the paper (its noise, `[reference] sigma_*`, widens the predicted bounds); a
`truth` (simulator) adds an evaluation against the exact truth, which then leads the verdict,
the figures and the variants table.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import write_atomic_text
from ..config import Config
from ..evaluate import variants as var
from ..evaluate.metrics import Evaluation, evaluate
from ..evaluate.reference import exact_reference
from ..evaluate.result import Metrics
from ..evaluate.summary import verdict
from ..log import Log, ReferenceStream
from ..numfmt import sig
from ..plots.render import Renderer
from ..trajectory import Trajectory
from .figures import (
    FIGURE_VARIANTS,
    Against,
    ReportFigure,
    paper_figures,
    start_drawing,
    thin_trajectory,
)
from .page import render_html
from .provenance import provenance
from .sensors import sensor_figures

__all__ = ["FIGURE_VARIANTS", "ReportFigure", "altitude_warning", "write_report"]

# Seconds at each end of a log over which its height and altitude are taken (medians: a
# spike at take-off or landing is not the level).
END_S = 2.0
# The range must change by this much (m) for the vehicle to have climbed or descended: a
# rover's sensor stays at its mounting height, over hills too.
CLIMB_M = 0.5


def _ends(t: np.ndarray, x: np.ndarray) -> float:
    """Median of x over the last END_S seconds minus that over the first."""
    first, last = t <= t[0] + END_S, t >= t[-1] - END_S
    return float(np.median(x[last]) - np.median(x[first]))


def altitude_warning(log: Log, traj: Trajectory) -> str | None:
    """A warning when the odometry's altitude change disagrees with the flow sensor's range
    change over a climb or descent (an aircraft over level ground: the flow measures no
    vertical motion, so the estimate's up comes from its tilt alone), else None."""
    if len(traj) < 2:
        return None
    climb = _ends(log.flow.t, log.flow.height)
    if abs(climb) < CLIMB_M:
        return None
    up = _ends(traj.t, traj.position[:, 2])
    if abs(up - climb) <= max(1.0, 0.5 * abs(climb)):
        return None
    return (
        f"the odometry's altitude changes by {sig(up, 2, sign=True)} m from start to end "
        f"while the flow sensor's range changes by {sig(climb, 2, sign=True)} m: over level "
        "ground they would agree; the flow measures no vertical motion, so the estimate's up "
        "(from its tilt alone) is not to be trusted"
    )


def write_report(
    log: Log,
    traj: Trajectory,
    cfg: Config,
    path: str | Path,
    truth: ReferenceStream | None = None,
    runs: list[var.VariantRun] | None = None,
    warnings: Sequence[str] | None = None,
    on_step: Callable[[str], None] | None = None,
    command: Sequence[str] | None = None,
    input_path: str | Path | None = None,
    renderer: Renderer | None = None,
) -> Path:
    """Write the HTML report of `traj` (the full run of `log` with `cfg`) to `path`.

    `runs` are variant runs already made (as by `flowodom compare`); by default the variants
    the figures need are run here. `warnings` are the run's (`RunResult.warnings`; None: not
    known, as for a trajectory read from a file), said in the verdict. `on_step(what)` hears
    of each stage; `command` (the arguments after `flowodom`) and `input_path` (the file or
    directory read, for its size and hash) go into the provenance. `renderer` draws the
    figures (on its worker processes, started before this call so that their start overlaps
    the caller's work); without one they are drawn here. Returns the path written.
    """
    step = on_step if on_step is not None else (lambda what: None)
    notes: list[str] = []
    against: Against | None = None
    if truth is not None:
        against = Against(truth, "truth", "simulator's truth")
    elif log.reference is not None:
        against = Against(log.reference, "reference", "log's reference")
    # The raw-sensor panels need no evaluation: drawn while the variants run.
    sensor_pngs = start_drawing(sensor_figures(log, traj, against), renderer)
    # Variants are evaluated against the truth when there is one, else the log's reference.
    row_ref, row_cfg = (truth, exact_reference(cfg)) if truth is not None else (log.reference, cfg)
    variant_rows: list[dict[str, Any]] = []  # the full run's row goes first, once evaluated

    def keep(run: var.VariantRun) -> var.VariantRun:
        # A variant's row is evaluated on its whole trajectory as soon as it is run; only the
        # rows the figures draw are kept (a 6 h log's variant trajectories are 0.8 GB each).
        variant_rows.extend(var.table([run], row_ref, row_cfg))
        return var.VariantRun(run.variant, thin_trajectory(run.trajectory), run.calibration)

    if runs is None:
        runs, skipped = var.run_variants(log, cfg, FIGURE_VARIANTS, on_step=step, keep=keep)
        notes += [f"variant not run: {s}" for s in skipped]
    else:
        runs = [keep(r) for r in runs]
    step("evaluating")
    summaries: dict[str, Metrics] = {}
    primary: Evaluation | None = None
    if log.reference is not None:
        primary = evaluate(traj, log.reference, cfg, t_start=log.t_start)
        summaries["reference"] = primary.result
    full = var.VariantRun(var.Variant("full", "every method as configured", {}), traj)
    if truth is not None:
        primary = None  # only its metrics are kept: the two evaluations are not held at once
        primary = evaluate(traj, truth, row_cfg, t_start=log.t_start)
        summaries["truth"] = primary.result
        notes.append("variants are evaluated against the simulator's truth")
    evaluated = {} if primary is None else {"full": primary.result}
    variant_rows[:0] = var.table([full], row_ref, row_cfg, evaluated)
    altitude = altitude_warning(log, traj)
    words = verdict(
        None if primary is None else primary.result,
        "nothing" if against is None else f"the {against.caption}",
        None if warnings is None else [*warnings, *([altitude] if altitude else [])],
    )
    step("drawing the figures")
    paper = start_drawing(paper_figures(traj, primary, against, runs, cfg, log), renderer)
    # The planned figures hold thinned copies: the evaluation's full series can go.
    del primary, runs
    figs = paper() + sensor_pngs()
    step("writing the page")
    page = render_html(
        f"flowodom report: {log.source}",
        words,
        provenance(log, command, input_path),
        summaries,
        variant_rows,
        figs,
        cfg,
        notes,
    )
    write_atomic_text(path, lambda f: print(page, file=f))
    return Path(path)
