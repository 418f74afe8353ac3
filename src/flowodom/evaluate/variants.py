"""The estimator variants the paper compares, as config overrides.

Full odometry; the reference (INS) attitude in place of the integrated one; wheel odometry;
each velocity-scale method; each section 2.2 improvement switched off. A variant is offered
when the log has what it needs; its keys are checked like any configuration (a renamed key is
an error, never a silently missing row).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from typing import Any

from ..config import Config
from ..log import Log
from .result import Metrics

Overrides = dict[str, dict[str, Any]]


@dataclass(frozen=True)
class Variant:
    name: str
    doc: str
    overrides: Overrides


def _has_ref_attitude(log: Log, cfg: Config) -> str | None:
    if log.reference is None:
        return "the log has no reference"
    return None if log.reference.quat is not None else "the log's reference has no attitude"


def _has_wheels(log: Log, cfg: Config) -> str | None:
    return None if log.wheels is not None else "the log has no wheel odometry"


def _has_wheels_or_reference(log: Log, cfg: Config) -> str | None:
    if log.wheels is not None or log.reference is not None:
        return None
    return "the log has no wheel odometry and no reference to learn against"


def _online_source(log: Log, cfg: Config, overrides: Overrides) -> tuple[Overrides, str]:
    """Without wheels the online calibration learns against the log's reference
    (`[online] source = reference`): the overrides (those keys that change the
    configuration) and the doc that says so."""
    if log.wheels is not None:
        return overrides, ""
    both = {**overrides, "online": {"source": "reference"}}
    changed = {s: {k: v for k, v in kv.items() if cfg[s][k] != v} for s, kv in both.items()}
    return {s: kv for s, kv in changed.items() if kv}, " against the reference"


def _has_calibration(log: Log, cfg: Config) -> str | None:
    if cfg["speed"]["calibration"]:
        return None
    return "no calibration file ([speed] calibration; see flowodom calibrate manual)"


# What a variant needs of the log or configuration: None when it has it, else why not.
Need = Callable[[Log, Config], str | None]

# (name, doc, overrides, what the log or config must provide). Order is the table's order.
_TABLE: tuple[tuple[str, str, Overrides, tuple[Need, ...]], ...] = (
    ("full", "every method as configured", {}, ()),
    (
        "ins-attitude",
        "reference (INS) attitude in place of the integrated attitude",
        {"reference": {"use_attitude": True}},
        (_has_ref_attitude,),
    ),
    (
        "wheels",
        "wheel odometry as the speed source",
        {"speed": {"source": "wheels"}},
        (_has_wheels,),
    ),
    ("scale-none", "flow speed unscaled", {"speed": {"scale": "none"}}, ()),
    (
        "scale-manual",
        "manual height calibration",
        {"speed": {"scale": "manual"}},
        (_has_calibration,),
    ),
    (
        "scale-online",
        "online auto-calibration",
        {"speed": {"scale": "online"}},
        (_has_wheels_or_reference,),
    ),
    ("scale-batch", "post-hoc batch calibration", {"speed": {"scale": "batch"}}, (_has_wheels,)),
    (
        "no-planet-rate",
        "planetary rotation not removed",
        {"attitude": {"remove_planet_rate": False}},
        (),
    ),
    ("no-gyro-bias", "gyro bias not estimated", {"attitude": {"estimate_gyro_bias": False}}, ()),
    ("no-gravity-tilt", "no gravity tilt filter", {"attitude": {"gravity_tilt": False}}, ()),
    (
        "no-rate-clamp",
        "angular rate not clamped while stationary",
        {"attitude": {"clamp_rate_when_stationary": False}},
        (),
    ),
    (
        "no-speed-clamp",
        "speed not clamped while stationary",
        {"speed": {"clamp_when_stationary": False}},
        (),
    ),
    ("no-gyrocompass", "no gyrocompassing", {"attitude": {"gyrocompass": False}}, ()),
)


def names() -> tuple[str, ...]:
    """Every variant's name, whether or not this build or a given log supports it."""
    return tuple(row[0] for row in _TABLE)


def _changes(cfg: Config, overrides: Overrides) -> bool:
    return any(cfg[s][k] != v for s, keys in overrides.items() for k, v in keys.items())


def offered(log: Log, cfg: Config) -> tuple[list[Variant], dict[str, str]]:
    """The variants this log and configuration support, and why each other one is not
    offered: what it needs is missing, or it would not change the configuration (a switch
    already off, the method already chosen; 'full' is always offered)."""
    out, why = [], {}
    for name, doc, overrides, needs in _TABLE:
        if name == "scale-online":
            overrides, against = _online_source(log, cfg, overrides)
            doc += against
        missing = [m for n in needs if (m := n(log, cfg)) is not None]
        if missing:
            why[name] = "; ".join(missing)
        elif overrides and not _changes(cfg, overrides):
            keys = ", ".join(
                f"{s}.{k} = {v!r}" for s, kv in overrides.items() for k, v in kv.items()
            )
            why[name] = f"the same as full (the configuration already has {keys})"
        else:
            out.append(Variant(name, doc, overrides))
    return out, why


def apply(cfg: Config, v: Variant) -> Config:
    """A copy of cfg with the variant's overrides."""
    return cfg.replace(v.overrides, where=f"variant {v.name}")


@dataclass(frozen=True)
class VariantRun:
    variant: Variant
    trajectory: Any  # Trajectory
    calibration: Any = None  # the batch fit of a `scale = "batch"` run (calibration.Calibration)


def run_variants(
    log: Log,
    cfg: Config,
    only: tuple[str, ...] | None = None,
    on_step: Callable[[str], None] | None = None,
    keep: Callable[[VariantRun], VariantRun] | None = None,
    fields: Collection[str] | None = None,
) -> tuple[list[VariantRun], list[str]]:
    """Run every available variant (or those in `only`: an unknown name is an error that lists
    the known ones) over a log. Returns the runs and, for every variant asked for (all by
    default) that was not run, one message saying why. `on_step` hears of each run. `keep`
    turns each run, as soon as it is made, into what is kept of it (the report evaluates it
    and keeps a thinned trajectory: a variant's full trajectory, about 130 MB an hour of
    100 Hz flow, is then never held past its own evaluation). `fields`: the trajectory's
    fields each run keeps (`batch.run`; default all)."""
    from ..batch import run
    from ..errors import ConfigError, FlowodomError

    unknown = [n for n in only or () if n not in names()]
    if unknown:
        asked = ", ".join(map(repr, unknown))
        raise ConfigError(
            "--only", f"unknown variant {asked}: the variants are {', '.join(names())}"
        )
    todo, why = offered(log, cfg)
    wanted = names() if only is None else only
    skipped = [f"{n}: {why[n]}" for n in wanted if n in why]
    todo = [v for v in todo if v.name in wanted]
    runs = []
    for i, v in enumerate(todo):
        if on_step is not None:
            on_step(f"variant {v.name} ({i + 1} of {len(todo)})")
        try:
            res = run(log, apply(cfg, v), progress=False, fields=fields)
        except FlowodomError as e:
            skipped.append(f"{v.name}: {e}")
            continue
        made = VariantRun(v, res.trajectory, res.calibration)
        del res  # the full trajectory goes with `made` when `keep` drops it
        runs.append(made if keep is None else keep(made))
        del made
    return runs, skipped


def table(
    runs: list[VariantRun],
    reference: Any,
    cfg: Config,
    evaluated: Mapping[str, Metrics] | None = None,
    series: Callable[[Any], Any] | None = None,
) -> list[dict[str, Any]]:
    """One row per run: its headline metrics against `reference` (a ReferenceStream) or,
    without one, its path length and final position. `evaluated` holds the metrics of runs
    (by variant name) already evaluated against the same reference and configuration;
    `series` is `evaluate`'s (what is kept of the error series while it goes on)."""
    from .metrics import evaluate, path_length

    known = evaluated or {}

    rows = []
    ev_cfg = cfg["evaluate"]
    for r in runs:
        tr = r.trajectory
        row: dict[str, Any] = {"variant": r.variant.name, "doc": r.variant.doc}
        if reference is None:
            s = path_length(tr.t, tr.position, ev_cfg["path_window_s"], ev_cfg["path_min_step_m"])
            row.update(path_length_m=float(s[-1]), final_position=tr.position[-1].tolist())
        else:
            name = r.variant.name
            m = known[name] if name in known else evaluate(tr, reference, cfg, series=series).result
            e, ate, drift = m.errors.axes, m.ate.translation, m.drift
            row.update(
                final_position_error_m=m.final_position_error_m,
                final_error_percent_of_distance=m.final_error_percent_of_distance,
                distance_error_percent=m.distance_error_percent,
                final_heading_error_deg=m.final_heading_error_deg,
                ate_rmse_m=None if ate is None else ate.rmse,
                drift_distance_m_per_sqrt_h=None if drift.distance is None else drift.distance.rate,
                drift_heading_deg_per_sqrt_h=None if drift.heading is None else drift.heading.rate,
                east_inside_3sigma=e["east"].fraction_inside_3sigma,
                north_inside_3sigma=e["north"].fraction_inside_3sigma,
            )
        rows.append(row)
    return rows


COLUMNS = (
    ("variant", "variant", "{}"),
    ("final_position_error_m", "final err (m)", "{:.3f}"),
    ("final_error_percent_of_distance", "% dist", "{:.2f}"),
    ("distance_error_percent", "dist err %", "{:+.2f}"),
    ("final_heading_error_deg", "heading (deg)", "{:+.2f}"),
    ("ate_rmse_m", "ATE (m)", "{:.3f}"),
    ("drift_distance_m_per_sqrt_h", "m/sqrt h", "{:.3f}"),
    ("drift_heading_deg_per_sqrt_h", "deg/sqrt h", "{:.3f}"),
    ("east_inside_3sigma", "E in 3s", "{:.1%}"),
    ("north_inside_3sigma", "N in 3s", "{:.1%}"),
    ("path_length_m", "path (m)", "{:.2f}"),
)


def format_rows(rows: list[dict[str, Any]]) -> list[list[str]]:
    """Header and formatted cells of the columns any row has."""
    cols = [c for c in COLUMNS if any(c[0] in r for r in rows)]
    out = [[c[1] for c in cols]]
    for r in rows:
        out.append(["-" if r.get(k) is None else fmt.format(r[k]) for k, _, fmt in cols])
    return out


def format_text(rows: list[dict[str, Any]]) -> str:
    """The table as aligned text."""
    cells = format_rows(rows)
    widths = [max(len(row[i]) for row in cells) for i in range(len(cells[0]))]
    return "\n".join(
        "  ".join(
            c.ljust(w) if i == 0 else c.rjust(w)
            for i, (c, w) in enumerate(zip(row, widths, strict=True))
        )
        for row in cells
    )
