"""`flowodom batch LOG... -o DIR`: many logs and variants as Dask tasks, one table and summary."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from .common import add_config_options, check_results, inputs

if TYPE_CHECKING:
    from pathlib import Path

    from ..fleet.inputs import LogSource


def add_cluster_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="an existing Dask scheduler, e.g. tcp://host:8786 (default: $DASK_SCHEDULER_"
        "ADDRESS, else a local cluster)",
    )
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="worker processes of the local cluster (default: one per core)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def add_log_options(p: argparse.ArgumentParser) -> None:
    """The logs of `batch` and `tune` and where their reference comes from."""
    p.add_argument("logs", nargs="+", metavar="LOG", help="log directories, recordings or URLs")
    p.add_argument(
        "--reference-from",
        metavar="LOG|FILE",
        help="evaluate against this log's reference or this reference file; {log} and {name} "
        "stand for each log's path and name, e.g. '{log}/mocap.tum'",
    )
    p.add_argument("--allow-truncated", action="store_true", help="as for `run`")


def add_grid_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="NAME=V1,V2,...",
        help="run every value (repeatable: the cross product of all grids)",
    )


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        "One Dask task per (log, variant): read the log on the worker (a path or "
        "any URL fsspec opens), run, evaluate against truth.csv beside the log, the "
        "--reference-from source or the log's reference; write DIR/<log>/<variant>/traj.csv "
        "and metrics.json, DIR/metrics.parquet (one row per task) and DIR/summary.html. Tasks "
        "whose results exist for the same inputs are skipped, so a killed batch resumes. The "
        "exit status is the number of failed tasks (at most 125)."
    )
    add_log_options(p)
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="results directory")
    add_grid_option(p)
    p.add_argument(
        "--variants",
        metavar="NAME,...",
        help="compare's named variants, e.g. full,ins-attitude,no-gyro-bias (crossed with --grid)",
    )
    p.add_argument(
        "--reports",
        type=int,
        default=10,
        metavar="N",
        help="write the HTML report of the N worst logs (default 10; 0: none)",
    )
    add_config_options(p)
    add_cluster_options(p)
    p.set_defaults(func=main)


def fleet_inputs(args: argparse.Namespace, srcs: list[LogSource]) -> list[str | Path]:
    """What a fleet command reads on this machine: the logs and --reference-from sources
    that are local paths, the --config files and the calibration file they name."""
    from ..fleet import engine

    urls = [u for s in srcs for u in (s.url, s.reference_url()) if u is not None]
    return inputs(args, *(engine.local_path(u) for u in urls if not engine.is_url(u)))


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..fleet import batch, cluster, engine
    from ..fleet import inputs as fleet_sources
    from .common import note, plural

    fragments = engine.user_fragments(args.config, args.set)
    srcs = fleet_sources.sources(args.logs, fragments, args.reference_from, args.allow_truncated)
    named = [v.strip() for v in args.variants.split(",") if v.strip()] if args.variants else None
    tasks = batch.plan(srcs, args.output, named, args.grid)
    task_files = [Path(t.source.name, t.variant.name, f) for t in tasks for f in batch.TASK_WRITES]
    check_results(fleet_inputs(args, srcs), "-o", args.output, [*batch.WRITES, *task_files])
    n_logs = len(srcs)
    per_log = len(tasks) // n_logs
    print(f"{len(tasks)} tasks: {plural(n_logs, 'log')} x {plural(per_log, 'variant')}")
    with cluster.connect(args.scheduler, args.workers, note) as client:
        result = batch.batch(tasks, client, args.reports, not args.quiet, note)
    for r in result.rows:
        if r["status"] == "failed":
            print(f"failed: {r['log']} / {r['variant']}: {r['error']}")
    ok = sum(1 for r in result.rows if r["status"] == "ok")
    print(f"{ok} ok, {result.failed} failed of {len(result.rows)} -> {result.metrics}")
    print(f"summary -> {result.summary}")
    return min(result.failed, 125)
