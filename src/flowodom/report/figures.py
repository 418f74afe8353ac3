"""The report's figures: the paper's (Figs. 3-15, in its order) and the raw-sensor panels, each
drawn only when the data allow it, with a caption that names only what it shows. Times are in
seconds from the log's start."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from .. import plots
from ..calibration import load_calibration
from ..config import Config
from ..evaluate import variants as var
from ..evaluate.drift import Drift
from ..evaluate.errors import ErrorSeries
from ..evaluate.metrics import Evaluation, jump_measure
from ..evaluate.result import Metrics
from ..log import Log, ReferenceStream
from ..plots.render import Drawing, Renderer
from ..trajectory import Trajectory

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
# More tracks than this go into small multiples: one overlay of more is unreadable.
MAX_OVERLAY = 3
# Figures draw at most this many points per line: a PNG shows no more, and drawing 350k-point
# lines costs seconds each.
MAX_POINTS = 5000
ERROR_CAPTIONS = {
    "east": ("fig13-east", "Fig. 13: easting error"),
    "north": ("fig14-north", "Fig. 14: northing error"),
    "up": ("error-up", "Up error"),
    "heading": ("fig15-heading", "Figs. 5 and 15: heading error"),
    "along": ("error-along", "Along-track error"),
    "cross": ("error-cross", "Cross-track error"),
}
# The paper's figures in the order of its figure numbers (the report's order).
PAPER_ORDER = (
    "fig3-drift",
    "fig4-yaw",
    "fig6-overhead",
    "fig7-altitude",
    "fig8-jumps",
    "fig9-calibration",
    "fig10-scaling",
    "fig11-scaling-end",
    "fig12-batch-calibration",
    *(key for key, _ in ERROR_CAPTIONS.values()),
    "nees",
)


@dataclass(frozen=True)
class ReportFigure:
    key: str  # stable id, e.g. "fig6-overhead"
    caption: str
    png: bytes
    section: str = "paper"  # "paper": the paper's figures; "sensors": raw-sensor panels


@dataclass(frozen=True)
class PlannedFigure:
    """A figure of the report before it is drawn: what `draw` turns into a ReportFigure."""

    key: str
    caption: str
    drawing: Drawing
    section: str = "paper"


F = TypeVar("F", ReportFigure, PlannedFigure)


class Planner(list[PlannedFigure]):
    """The figures of one section, in order."""

    def __init__(self, section: str) -> None:
        super().__init__()
        self.section = section

    def add(
        self, key: str, caption: str, draw: Callable[..., Figure], *args: Any, **kw: Any
    ) -> None:
        self.append(PlannedFigure(key, caption, Drawing(draw, args, kw), self.section))


def start_drawing(
    planned: Sequence[PlannedFigure], renderer: Renderer | None = None
) -> Callable[[], list[ReportFigure]]:
    """Start drawing the planned figures (on the renderer's processes; without one, here when
    asked): returns the function that waits for them."""
    pngs = (renderer or Renderer()).start([p.drawing for p in planned])
    return lambda: [
        ReportFigure(p.key, p.caption, b, p.section) for p, b in zip(planned, pngs(), strict=True)
    ]


def _step(n: int) -> int:
    """The stride that leaves at most 2 MAX_POINTS of n samples (and at least MAX_POINTS)."""
    return max(1, n // MAX_POINTS)


def _thin(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    # Copies, not strided views: a view would keep the whole series (a long log's error
    # series, its trajectory) alive for as long as the planned figure.
    step = _step(len(arrays[0]))
    return tuple(np.ascontiguousarray(a[::step]) for a in arrays)


def _peaks(t: np.ndarray, j: np.ndarray) -> plots.XY:
    """Thinned by the maximum of each block, so no jump disappears from the figure."""
    step = _step(len(t))
    n = len(t) // step * step
    if step == 1 or n == 0:
        return t, j
    return np.ascontiguousarray(t[:n:step]), j[:n].reshape(-1, step).max(axis=1)


def thin_trajectory(traj: Trajectory) -> Trajectory:
    """The rows of `traj` that the figures draw (every `_step`-th, as `_thin` takes them), as
    a trajectory of their own: what the report keeps of a variant once its table row is
    evaluated. `_thin` of these rows keeps them all (fewer than 2 MAX_POINTS), so the
    figures are the same as from the whole trajectory."""
    step = _step(len(traj))
    if step == 1:
        return traj

    def rows(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a[::step])

    return Trajectory(
        rows(traj.t),
        rows(traj.position),
        rows(traj.quat_wxyz),
        rows(traj.rpy),
        rows(traj.speed),
        rows(traj.cov_upper),
        {k: rows(v) for k, v in traj.extra.items()},
        traj.cov_kept,
    )


@dataclass(frozen=True)
class FullRun:
    """The full run as the paper's figures draw it: its trajectory and error series thinned
    (`thin_trajectory`, `_thin`), what the figures take of the whole (its per-step jumps, its
    span) taken before, and its evaluation's drift and metrics. The report keeps this, not the
    run: a 6 h log's trajectory is 0.8 GB, its evaluation as much again."""

    traj: Trajectory
    errors: ErrorSeries | None
    drift: Drift | None
    metrics: Metrics | None
    jumps: plots.XY  # block maxima (`_peaks`) of the per-step jumps, s from the log's start
    jump_median_m: float
    span_m: float  # the larger horizontal extent of the track


def thin_series(x: np.ndarray) -> np.ndarray:
    """One whole-length series at the rows the figures draw (`evaluate`'s `series`: each of
    an evaluation's error series, the same rows as `thin_errors` takes of them all)."""
    return _thin(x)[0]


def thin_errors(s: ErrorSeries) -> ErrorSeries:
    """The series at the rows the figures draw (thinning them again keeps them all)."""
    (t, nees, est_yaw, *rest) = _thin(
        s.t, s.nees, s.est_yaw, *s.error.values(), *s.sigma.values(),
        *(() if s.ref_yaw is None else (s.ref_yaw,)),
    )  # fmt: skip
    k = len(s.error)
    error = dict(zip(s.error, rest[:k], strict=True))
    sigma = dict(zip(s.sigma, rest[k : 2 * k], strict=True))
    ref_yaw = rest[2 * k] if s.ref_yaw is not None else None
    return ErrorSeries(t, error, sigma, nees, s.nees_dof, est_yaw, ref_yaw)


def full_run(traj: Trajectory, t0: float) -> FullRun:
    """What the figures need of the full run's trajectory `traj` (times from t0), taken
    before it is evaluated (`evaluated` adds the evaluation's part), so that only what the
    evaluation reads of it need be held through the evaluation."""
    jumps = jump_measure(traj.t, traj.position)
    return FullRun(
        thin_trajectory(traj),
        None,
        None,
        None,
        _peaks(traj.t - t0, jumps),
        float(np.median(jumps)) if len(jumps) else 0.0,
        float(np.ptp(traj.position[:, :2], axis=0).max()) if len(traj) else 0.0,
    )


def evaluated(run: FullRun, ev: Evaluation | None) -> FullRun:
    """The full run's figures' data with what they draw of its evaluation `ev`."""
    if ev is None:
        return run
    return replace(run, errors=thin_errors(ev.errors), drift=ev.drift, metrics=ev.result)


def _xy(t: Trajectory) -> plots.XY:
    x, y = _thin(t.position[:, 0], t.position[:, 1])
    return x, y


@dataclass(frozen=True)
class Against:
    """What the errors are taken against: its stream, its name in legends ('reference' or
    'truth') and in captions."""

    stream: ReferenceStream
    label: str
    caption: str


def _overhead(tracks: dict[str, plots.XY]) -> Callable[..., Figure]:
    """The overlay, or small multiples for more tracks than one overlay keeps readable;
    either takes (tracks, reference, title, reference label)."""
    return plots.overhead_grid if len(tracks) > MAX_OVERLAY else plots.overhead


def _reference(
    against: Against | None, t0: float
) -> tuple[str, str, plots.XY | None, plots.XY | None]:
    """What the captions say the errors are against, the legends' name of it, and its track
    (east, north) and height over time, thinned."""
    vs = f" against the {against.caption}" if against is not None else ""
    label = against.label if against is not None else "reference"
    if against is None:
        return vs, label, None, None
    r = against.stream
    rt, rx, ry, rz = _thin(r.t - t0, *r.position.T)
    return vs, label, (rx, ry), (rt, rz)


def in_paper_order(figs: Sequence[F]) -> list[F]:
    """The figures in the paper's order of figure numbers (PAPER_ORDER)."""
    return sorted(figs, key=lambda f: PAPER_ORDER.index(f.key))


def paper_figures(
    full: FullRun,
    against: Against | None,
    runs: list[var.VariantRun],
    cfg: Config,
    log: Log,
) -> list[PlannedFigure]:
    """Every paper figure the data allow, in the paper's order of figure numbers."""
    return in_paper_order(
        [*full_run_figures(full, against, cfg, log), *variant_figures(full, against, runs, log)]
    )


def full_run_figures(
    full: FullRun, against: Against | None, cfg: Config, log: Log
) -> list[PlannedFigure]:
    """The paper's figures of the full run alone (Figs. 3, 4, 8, 9, 13-15, the NEES): the
    report draws them while the variants run."""
    out = Planner("paper")
    add = out.add
    errors = full.errors
    t0 = log.t_start
    vs, label, _, _ = _reference(against, t0)
    if full.drift is not None and full.drift.distance is not None:
        add(
            "fig3-drift",
            "Fig. 3: difference between the estimated and the "
            f"{label}'s changes of distance travelled"
            + (" and heading" if full.drift.heading is not None else "")
            + " over windows of increasing length, with the fitted random-walk rate.",
            plots.drift,
            full.drift,
        )
    if errors is not None and errors.ref_yaw is not None:
        t, est, ref_yaw = _thin(errors.t - t0, errors.est_yaw, errors.ref_yaw)
        add(
            "fig4-yaw",
            f"Fig. 4: integrated yaw and the {label}'s.",
            plots.yaw,
            t,
            est,
            ref_yaw,
            label,
        )
    if log.reference is not None:
        ref = log.reference
        j_ref = jump_measure(ref.t, ref.position)
        smoother = full.jump_median_m <= float(np.median(j_ref))
        add(
            "fig8-jumps",
            "Fig. 8: per-step jumps of the odometry and of the log's reference: "
            + (
                "the integrated solution is smooth where the reference jumps."
                if smoother
                else "here the odometry's steps are the larger (a reference denser and "
                "steadier than the paper's GPS, such as motion capture)."
            ),
            plots.jumps,
            {
                "odometry": full.jumps,
                "reference": _peaks(ref.t - t0, j_ref),
            },
        )
    manual = load_calibration(cfg)
    if manual is not None and manual.curves:
        over = (
            "s(r) over the image rate"
            if any(c.variable == "rate" for c in manual.curves.values())
            else "s(h)"
        )
        add(
            "fig9-calibration",
            f"Fig. 9: manual velocity-scale calibration points and the fitted {over} per class "
            f"({cfg['speed']['calibration']}).",
            plots.calibration,
            manual.curves,
        )
    if errors is not None and full.metrics is not None:
        s = errors
        for name, (key, caption) in ERROR_CAPTIONS.items():
            if name in s.error:
                deg = name == "heading"
                t, e, sig = _thin(s.t - t0, s.error[name], s.sigma[name])
                add(
                    key,
                    f"{caption}{vs} and its predicted 3-sigma bounds.",
                    plots.error_with_bounds,
                    t,
                    e,
                    sig,
                    name,
                    "deg" if deg else "m",
                    math.degrees(1.0) if deg else 1.0,
                )
        nees = full.metrics.errors.nees
        if nees.samples:
            t, v = _thin(s.t - t0, s.nees)
            add(
                "nees",
                f"NEES{vs} over time with its 95 % bounds: the mean inside its band is a "
                "consistent covariance, below it too pessimistic, above it too optimistic.",
                plots.nees,
                t,
                v,
                nees.dof,
                nees.mean,
                nees.mean_bounds,
                nees.sample_bounds,
            )
    return out


def variant_figures(
    full: FullRun, against: Against | None, runs: list[var.VariantRun], log: Log
) -> list[PlannedFigure]:
    """The paper's figures that draw the variants beside the full run (Figs. 6, 7, 10-12)."""
    out = Planner("paper")
    add = out.add
    by_name = {r.variant.name: r for r in runs}
    traj = full.traj
    t0 = log.t_start
    vs, label, ref_xy, ref_z = _reference(against, t0)
    tracks = {"odometry (integrated attitude)": _xy(traj)}
    heights = {"odometry (integrated attitude)": _thin(traj.t - t0, traj.position[:, 2])}
    ins = by_name.get("ins-attitude")
    if ins is not None:
        tracks["odometry (reference attitude)"] = _xy(ins.trajectory)
        heights["odometry (reference attitude)"] = _thin(
            ins.trajectory.t - t0, ins.trajectory.position[:, 2]
        )
    attitude = " with integrated" + (" and with reference attitude" if ins else " attitude")
    add(
        "fig6-overhead",
        f"Fig. 6: overhead view of the odometry{attitude}{vs}; start o, end \u25a0.",
        plots.overhead,
        tracks,
        ref_xy,
        reference_label=label,
    )
    add(
        "fig7-altitude",
        f"Fig. 7: altitude of the odometry{attitude}{vs}.",
        plots.altitude,
        {k: (t, z) for k, (t, z) in heights.items()},
        ref_z,
        label,
    )
    scale_tracks = {"full": _xy(traj)}
    scale_tracks.update({n: _xy(by_name[n].trajectory) for n in SCALE_VARIANTS if n in by_name})
    if len(scale_tracks) > 1:
        what = ", ".join(n for n in scale_tracks if n != "wheels")
        wheels = " and wheel odometry" if "wheels" in scale_tracks else ""
        add(
            "fig10-scaling",
            f"Fig. 10: overhead view of the velocity scaling methods ({what}){wheels}{vs}.",
            _overhead(scale_tracks),
            scale_tracks,
            ref_xy,
            "Scaling methods",
            reference_label=label,
        )
        add(
            "fig11-scaling-end",
            "Fig. 11: the same, zoomed in to the end of the run.",
            plots.overhead,
            scale_tracks,
            ref_xy,
            "Scaling methods (end)",
            max(0.05 * full.span_m, 1.0),
            label,
        )
    batch = by_name.get("scale-batch")
    if batch is not None and batch.calibration is not None and batch.calibration.curves:
        add(
            "fig12-batch-calibration",
            "Fig. 12: the points of the batch velocity-scale calibration and the fit.",
            plots.calibration,
            batch.calibration.curves,
            batch.calibration.segments,
        )
    return out
