"""One self-contained HTML report of a run: a verdict in words first (accuracy, covariance
consistency, every warning of the run), where it came from, the metrics tables, the variants
compared, the paper's figures (embedded PNG), raw-sensor panels, and the configuration used.

`run_report(log, cfg, path, truth=None)` runs the log and reports it (`flowodom report`);
`write_report(log, traj, cfg, path, truth=None, warnings=...)` reports a trajectory already
made (`flowodom demo`, the fleet's batch). With a reference in the log, the errors are taken
against it as in the paper (its noise, `[reference] sigma_*`, widens the predicted bounds); a
`truth` (simulator) adds an evaluation against the exact truth, which then leads the verdict,
the figures and the variants table.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..atomic import write_atomic_text
from ..checks import no_poses
from ..config import Config, for_log
from ..evaluate import variants as var
from ..evaluate.metrics import Evaluation, evaluate, reads
from ..evaluate.reference import exact_reference
from ..evaluate.result import Metrics
from ..evaluate.summary import verdict
from ..log import Log, ReferenceStream
from ..numfmt import sig
from ..plots.render import Renderer
from ..trajectory import Trajectory, keeping
from .figures import (
    FIGURE_VARIANTS,
    Against,
    ReportFigure,
    evaluated,
    full_run,
    full_run_figures,
    in_paper_order,
    start_drawing,
    thin_series,
    thin_trajectory,
    variant_figures,
)
from .page import render_html
from .provenance import provenance
from .sensors import log_figures, run_figures

if TYPE_CHECKING:
    from ..batch import RunResult

__all__ = ["FIGURE_VARIANTS", "ReportFigure", "altitude_warning", "run_report", "write_report"]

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
    `run_report` runs the log itself and so never holds the full trajectory past its
    evaluation.
    """
    held = [traj]
    del traj
    return _write(
        log, held, cfg, path, truth, runs, warnings, on_step, command, input_path, renderer
    )


def run_report(
    log: Log,
    cfg: Config,
    path: str | Path,
    truth: ReferenceStream | None = None,
    on_step: Callable[[str], None] | None = None,
    command: Sequence[str] | None = None,
    input_path: str | Path | None = None,
    renderer: Renderer | None = None,
) -> RunResult:
    """Dead-reckon `log` with `cfg` and write the report of that run to `path` (as
    `write_report`). The full trajectory is let go once it is evaluated and the figures have
    taken what they draw of it, before the variants run: on a 6 h log of 100 Hz flow it is
    0.8 GB. Returns the run's result with its trajectory thinned as the figures draw it (of
    its covariance, the entries the evaluation reads: `evaluate.metrics.reads`); an
    InputError (before anything is written) when no flow sample gave a pose."""
    from ..batch import run

    # The panels of the log alone are drawn while it is dead-reckoned.
    log_pngs = start_drawing(log_figures(log), renderer)
    # The figures draw the attitude angles, speed and extras; of the covariance only what the
    # evaluation reads is kept (unaligned, 14 of its 21 entries are 0.24 GB on a 6 h log).
    fields = ("rpy", "speed", "extra", *reads(for_log(log, cfg)["evaluate"]["align"]))
    result = run(log, cfg, progress=False, fields=fields)
    if len(result.trajectory) == 0:
        raise no_poses(log.flow.origin, len(log.flow.t))
    held = [result.trajectory]
    result = replace(result, trajectory=thin_trajectory(held[0]))
    _write(
        log, held, result.config, path, truth, None, result.warnings, on_step, command,
        input_path, renderer, log_pngs,
    )  # fmt: skip
    return result


def _write(
    log: Log,
    held: list[Trajectory],
    cfg: Config,
    path: str | Path,
    truth: ReferenceStream | None,
    runs: list[var.VariantRun] | None,
    warnings: Sequence[str] | None,
    on_step: Callable[[str], None] | None,
    command: Sequence[str] | None,
    input_path: str | Path | None,
    renderer: Renderer | None,
    log_pngs: Callable[[], list[ReportFigure]] | None = None,
) -> Path:
    """`write_report`, taking the full run's trajectory out of `held`: what the page needs of
    it is taken first, the variants are run after it is let go. `log_pngs`: the log's own
    panels (`log_figures`), when their drawing was started already."""
    step = on_step if on_step is not None else (lambda what: None)
    traj = held.pop()
    notes: list[str] = []
    against: Against | None = None
    if truth is not None:
        against = Against(truth, "truth", "simulator's truth")
    elif log.reference is not None:
        against = Against(log.reference, "reference", "log's reference")
    # The raw-sensor panels need no evaluation: drawn while the rest is made.
    if log_pngs is None:
        log_pngs = start_drawing(log_figures(log), renderer)
    sensor_pngs = start_drawing(run_figures(log, traj, against), renderer)
    altitude = altitude_warning(log, traj)
    track = full_run(traj, log.t_start)
    # The figures have taken what they draw of the trajectory: what the evaluation reads of it
    # is all that is held from here (a 6 h log's attitude angles and extras are 0.26 GB, and
    # unaligned 14 of the covariance's 21 entries 0.24 GB).
    fields = reads(cfg["evaluate"]["align"])
    traj = keeping(traj, fields)
    # Variants are evaluated against the truth when there is one, else the log's reference.
    row_ref, row_cfg = (truth, exact_reference(cfg)) if truth is not None else (log.reference, cfg)
    step("evaluating")
    summaries: dict[str, Metrics] = {}
    primary: Evaluation | None = None
    if log.reference is not None:
        primary = evaluate(traj, log.reference, cfg, t_start=log.t_start, series=thin_series)
        summaries["reference"] = primary.result
    if truth is not None:
        primary = None  # only its metrics are kept: the two evaluations are not held at once
        primary = evaluate(traj, truth, row_cfg, t_start=log.t_start, series=thin_series)
        summaries["truth"] = primary.result
    metrics = None if primary is None else primary.result
    full = var.VariantRun(var.Variant("full", "every method as configured", {}), traj)
    variant_rows = var.table([full], row_ref, row_cfg, {} if metrics is None else {"full": metrics})
    drawn = evaluated(track, primary)
    # All that is needed of the full run is taken: its trajectory and evaluation can go.
    del primary, full, traj, track
    # The figures of the full run alone are drawn while the variants run.
    early = start_drawing(full_run_figures(drawn, against, cfg, log), renderer)

    def keep(run: var.VariantRun) -> var.VariantRun:
        # A variant's row is evaluated on its whole trajectory as soon as it is run; only the
        # rows the figures draw are kept (a 6 h log's variant trajectories are 0.8 GB each).
        variant_rows.extend(var.table([run], row_ref, row_cfg, series=thin_series))
        return var.VariantRun(run.variant, thin_trajectory(run.trajectory), run.calibration)

    if runs is None:
        # Each variant's run keeps only what its evaluation reads (its figures draw its track).
        runs, skipped = var.run_variants(
            log, cfg, FIGURE_VARIANTS, on_step=step, keep=keep, fields=fields
        )
        notes += [f"variant not run: {s}" for s in skipped]
    else:
        runs = [keep(r) for r in runs]
    if truth is not None:
        notes.append("variants are evaluated against the simulator's truth")
    words = verdict(
        metrics,
        "nothing" if against is None else f"the {against.caption}",
        None if warnings is None else [*warnings, *([altitude] if altitude else [])],
    )
    step("drawing the figures")
    late = start_drawing(variant_figures(drawn, against, runs, log), renderer)
    del runs
    figs = in_paper_order(early() + late()) + log_pngs() + sensor_pngs()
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
