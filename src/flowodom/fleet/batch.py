"""`flowodom batch`: every (log, variant) pair as one Dask task.

A task reads its log on the worker (path or URL), runs the estimator, evaluates against the
simulator's truth.csv beside the log, the `--reference-from` source or the log's own reference,
writes `<out>/<log>/<variant>/traj.csv` and `metrics.json`, and returns one row of metrics.
The client collects the rows into `metrics.parquet` and `summary.html`. A task's `task.json`
records the hash of its inputs; a later batch with the same inputs skips it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import ConfigError, InputError
from . import engine, inputs
from .engine import Fragment
from .inputs import Loaded, LogSource

if TYPE_CHECKING:
    from distributed import Client

# Bumped when a task's outputs change meaning, so older results are not taken as current.
FORMAT = 2  # 2: task.json records its outputs' content hashes
# What a batch writes in its results directory, and in each task's directory in it.
ROWS, SUMMARY = "metrics.parquet", "summary.html"
TRAJ, METRICS, REPORT = "traj.csv", "metrics.json", "report.html"
WRITES = (ROWS, SUMMARY)
TASK_WRITES = (TRAJ, METRICS, REPORT, engine.DONE)
# The metric that ranks the worst logs in the summary, with the fallback without distance.
WORST_BY = ("final_error_percent_of_distance", "ate.translation.rmse_m")


@dataclass(frozen=True)
class Variant:
    """One configuration to run every log with: a named `compare` variant (or None for the
    configuration as given) and `--grid` values on top of it."""

    named: str | None
    grid: tuple[Fragment, ...] = ()

    @property
    def name(self) -> str:
        parts = [self.named] if self.named else []
        parts += [engine.fragment_label(f) for f in self.grid]
        return engine.path_name("+".join(parts) or "full")


@dataclass(frozen=True)
class LogTask:
    """What a worker needs for one (log, variant): all of it small and picklable."""

    source: LogSource
    variant: Variant
    out: str  # the results directory (shared with the workers)

    @property
    def directory(self) -> Path:
        return Path(self.out) / self.source.name / self.variant.name


def variants(named: Sequence[str] | None, grid: Sequence[str]) -> list[Variant]:
    """The cross product of the named variants (default: the configuration as given) and the
    `--grid` combinations. Unknown variant names are a ConfigError."""
    from ..evaluate.variants import names

    known = names()
    for n in named or ():
        if n not in known:
            raise ConfigError("--variants", f"unknown variant {n!r} (known: {', '.join(known)})")
    combos = engine.parse_grid(grid)
    heads: list[str | None] = list(named) if named else [None]
    return [Variant(None if h == "full" else h, tuple(c)) for h in heads for c in combos]


def plan(
    srcs: Sequence[LogSource],
    out: str | Path,
    named: Sequence[str] | None = None,
    grid: Sequence[str] = (),
) -> list[LogTask]:
    """Every task of a batch, checked before anything runs: the variants' names and grid
    values must be valid on top of the sources' configuration."""
    out_p = Path(out)
    if out_p.exists() and not out_p.is_dir():
        raise InputError(str(out_p), "exists and is not a directory")
    vs = variants(named, grid)
    for v in vs:
        engine.check_fragments([*(srcs[0].fragments if srcs else ()), *v.grid])
    return [LogTask(s, v, str(out_p)) for s in srcs for v in vs]


def _configured(task: LogTask, loaded: Loaded) -> engine.Config | None:
    """The task's configuration: the log's, then the named variant's overrides (None when it
    does not apply to this log), then the grid values."""
    cfg = loaded.cfg
    if task.variant.named is not None:
        from ..evaluate.variants import offered

        match = [v for v in offered(loaded.log, cfg)[0] if v.name == task.variant.named]
        if not match:
            return None
        cfg = engine.derive(cfg, Fragment(f"variant {match[0].name}", match[0].overrides))
    for f in task.variant.grid:
        cfg = engine.derive(cfg, f)
    return cfg


def _row(task: LogTask) -> dict[str, Any]:
    return {
        "log": task.source.name,
        "source": task.source.url,
        "variant": task.variant.name,
        "status": "failed",
        "error": None,
        "resumed": False,
    }


def run_task(task: LogTask) -> dict[str, Any]:
    """One (log, variant) on a worker: the row of metrics.parquet. Never raises: a failure is
    a row with status 'failed' and its one-line error."""
    return engine.guarded(_row(task), lambda: _run_task(task))


def _run_task(task: LogTask) -> dict[str, Any]:
    from ..evaluate import evaluate, write_metrics
    from ..io import write_trajectory

    d = task.directory
    src = task.source
    with engine.fetched(src.url) as path:
        log_digest, ref_digest = inputs.digests(src, path)
        fragments = [*src.fragments, *task.variant.grid]
        key = engine.task_hash(
            FORMAT,
            log_digest,
            ref_digest,
            [f.body for f in fragments],
            task.variant.named,
            src.allow_truncated,
            engine.calibrations_digest(fragments, inputs.meta(path)),
        )
        done = engine.finished(d, key)
        if done is not None:
            return {**done, "resumed": True}
        (d / REPORT).unlink(missing_ok=True)  # a report of older results
        loaded = inputs.load(src, path)
        cfg = _configured(task, loaded)
        out: dict[str, Any] = {"hash": key, "resumed": False}
        if cfg is None:
            out.update(status="skipped", error="variant does not apply to this log")
            engine.mark_finished(d, out)
            return out
        t0 = time.perf_counter()
        result = engine.run(loaded.log, cfg)
        run_time = time.perf_counter() - t0
        traj = result.trajectory
        write_trajectory(traj, d / TRAJ)
        if loaded.reference is None:
            metrics: dict[str, Any] = {"poses": len(traj), "duration_s": traj.t[-1] - traj.t[0]}
        else:
            scored = evaluate(traj, loaded.reference, loaded.evaluation_config(cfg)).result
            write_metrics(d / METRICS, scored)
            metrics = scored.to_json()
        out.update(
            status="ok",
            reference=loaded.against,
            warnings=" | ".join(result.warnings) or None,
            run_time_s=run_time,
            **engine.flatten(metrics),
        )
        engine.mark_finished(d, out, [TRAJ] if loaded.reference is None else [TRAJ, METRICS])
        return out


@dataclass(frozen=True)
class BatchResult:
    rows: list[dict[str, Any]]
    failed: int
    metrics: Path
    summary: Path


def _failure_row(task: LogTask, e: BaseException) -> dict[str, Any]:
    return {**_row(task), "error": f"worker lost: {engine.error_line(e)}"}


def worst(rows: Sequence[dict[str, Any]], n: int) -> list[dict[str, Any]]:
    """The n finished rows with the largest error (WORST_BY, the first metric they have)."""

    def score(r: dict[str, Any]) -> float | None:
        return next((float(r[k]) for k in WORST_BY if r.get(k) is not None), None)

    ok = [r for r in rows if r.get("status") == "ok" and score(r) is not None]
    return sorted(ok, key=lambda r: -(score(r) or 0.0))[:n]


@dataclass(frozen=True)
class ReportTask:
    task: LogTask


def report_task(rt: ReportTask) -> str | None:
    """The HTML report of a finished task beside its trajectory; its one-line error if not."""
    from ..io import read_trajectory
    from ..report import write_report

    task = rt.task
    try:
        target = task.directory / REPORT
        if target.is_file():
            return None
        with engine.fetched(task.source.url) as path:
            loaded = inputs.load(task.source, path)
            cfg = _configured(task, loaded)
            if cfg is None:
                return "variant does not apply to this log"
            truth = loaded.reference if loaded.exact else None
            with engine.quiet():
                # Read in the call, no name held here: the report lets it go before the
                # variants run.
                write_report(
                    loaded.log, read_trajectory(task.directory / TRAJ), cfg, target, truth=truth
                )
        return None
    except Exception as e:  # a report that cannot be made is noted, not fatal
        return engine.error_line(e)


def batch(
    tasks: Sequence[LogTask],
    client: Client,
    reports: int = 10,
    progress: bool = True,
    on_note: Callable[[str], None] | None = None,
) -> BatchResult:
    """Run every task on the cluster; write metrics.parquet, the worst `reports` logs' HTML
    reports and summary.html into the results directory."""
    from . import cluster, summary

    note = on_note or (lambda _m: None)
    rows: dict[int, dict[str, Any]] = {}
    index = {id(t): i for i, t in enumerate(tasks)}

    def done(task: LogTask, result: dict[str, Any] | BaseException) -> bool:
        row = _failure_row(task, result) if isinstance(result, BaseException) else result
        rows[index[id(task)]] = row
        return row["status"] == "failed"

    failed = cluster.execute(
        client,
        iter(tasks),
        run_task,
        done,
        len(tasks),
        progress,
        "batch",
        on_idle=summary.prefetch_plotting,
    )
    ordered = [rows[i] for i in range(len(tasks))]
    resumed = sum(1 for r in ordered if r.get("resumed"))
    if resumed:
        note(f"{resumed} of {len(tasks)} tasks already done with the same inputs: not run again")
    out = Path(tasks[0].out)
    by_key = {(t.source.name, t.variant.name): t for t in tasks}
    chosen = worst(ordered, reports)
    if chosen:
        work = [ReportTask(by_key[(r["log"], r["variant"])]) for r in chosen]

        def reported(rt: ReportTask, result: str | None | BaseException) -> bool:
            if result is not None:
                note(f"no report for {rt.task.source.name}/{rt.task.variant.name}: {result}")
            return result is not None

        cluster.execute(client, work, report_task, reported, len(work), progress, "reports")
    cluster.release_workers(client)
    # Seconds of box plots (3-5 s on 2 busy cores): said, so a pipe is not left silent.
    note(f"writing {ROWS} and {SUMMARY}")
    metrics = summary.write_rows(ordered, out / ROWS)
    page = summary.write_batch_summary(ordered, chosen, out / SUMMARY)
    return BatchResult(ordered, failed, metrics, page)
