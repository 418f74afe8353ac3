"""`flowodom run LOG -o traj.csv`: dead reckoning over a log."""

from __future__ import annotations

import argparse
import math
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config, build_config, for_log
from ..io import READS
from ..io.trajfile import FORMATS, format_for
from ..log import Log
from .common import (
    add_config_options,
    add_input_options,
    check_outputs,
    check_quality,
    estimator_step,
    inputs,
    load,
    no_poses,
    note,
    reader_options,
    require_poses,
    warn,
)
from .progress import Steps


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Dead-reckon a log (paper section 2.1) and write one pose with its "
        "covariance per flow sample."
    )
    p.add_argument("log", help=f"{READS} (docs/readers.md)")
    p.add_argument(
        "-o", "--output", required=True, help="output file (.csv, .parquet, TUM, .bag, .mcap)"
    )
    p.add_argument(
        "--format",
        choices=FORMATS,
        default=None,
        help="csv: every column with covariance; tum: 't tx ty tz qx qy qz qw' for evo; "
        "ros1, ros2 (a bag directory), mcap: nav_msgs/Odometry with covariance for rviz and "
        "Foxglove (default: ros1 for .bag, mcap for .mcap, else csv)",
    )
    p.add_argument(
        "--windows",
        metavar="CSV",
        help="where every calibration window's verdict goes when [speed] scale is online or "
        "batch (default: calibration_windows.csv beside the output)",
    )
    add_config_options(p)
    add_input_options(p)
    p.set_defaults(func=main)


def _load_compiled() -> None:
    from ..estimator.odometry import preload
    from ..io import csvfloat

    preload()
    csvfloat.preload()


def main(args: argparse.Namespace) -> int:
    fmt = args.format or format_for(args.output)
    windows = args.windows or str(Path(args.output).parent / "calibration_windows.csv")
    out = [("-o", args.output)]
    check_outputs(
        inputs(args, args.log),
        [
            *([] if fmt == "ros2" else out),
            ("--windows" if args.windows else "the default --windows", windows),
        ],
        out if fmt == "ros2" else [],
    )
    # Import the estimator (numba, scipy) and load its compiled kernel and the CSV formatter
    # while the files are parsed: pyarrow reads without the GIL; together they are a second.
    loader = threading.Thread(target=_load_compiled, daemon=True)
    loader.start()
    with Steps() as steps:
        steps.begin(f"reading {args.log}")
        chunked = _chunked(args, fmt)
        log = None if chunked is None else chunked[0]
        if chunked is None:
            log, cfg = load(args, args.log)
        # The notice is printed here, not by the loader: a thread's line could follow the
        # error line of a log that fails to read.
        estimator_step(steps, "loading the estimator")
        loader.join()
        if chunked is not None:
            steps.begin(f"dead reckoning {args.log} -> {args.output}")
            result = _run_chunked(args, *chunked)
            poses, t_first, t_last = result.rows, result.t_first, result.t_last
        else:
            from ..batch import run
            from ..io import write_trajectory

            assert log is not None
            steps.begin("dead reckoning")
            result = run(log, cfg)
            traj = result.trajectory
            require_poses(traj, log)
            steps.begin(f"writing {args.output}")
            noise = cfg["noise"]
            write_trajectory(
                traj,
                args.output,
                fmt,
                speed_density=noise["speed_density"],
                gyro_density=noise["gyro_density"],
            )
            poses, t_first, t_last = len(traj), traj.t[0], traj.t[-1]
    for message in result.warnings:
        warn(message)
    for message in result.notes:
        note(message)
    used = cfg if chunked is None else chunked[2]
    if used["speed"]["calibration"] and used["speed"]["scale"] != "none":
        sp = used["speed"]
        note(f"speed scale {sp['scale']}, calibration {sp['calibration']} [{sp['condition']}]")
    print(f"{poses} poses over {t_last - t_first:.1f} s -> {args.output}")
    # Without what the windows are judged against (wheels, or the reference) every window is
    # refused for want of data: nothing worth a file.
    if result.windows.source == "reference":
        has_source = log is not None and log.reference is not None
    elif chunked is not None:
        has_source = (Path(args.log) / "wheels.csv").is_file()
    else:
        has_source = log is not None and log.wheels is not None
    if len(result.windows) and (has_source or args.windows):
        from ..io.tables import write_table

        write_table(windows, result.windows.columns())
        n_ok = int(result.windows.accepted.sum())
        print(f"{n_ok} of {len(result.windows)} calibration windows accepted -> {windows}")
    return 0


def _chunked(args: argparse.Namespace, fmt: str) -> tuple[Log, list[Any], Config] | None:
    """A CSV log directory's head, chunks and configuration when the run can go chunk by
    chunk into a CSV trajectory (bounded memory on a day-long log), else None."""
    from ..io.logdir import chunkable, log_dir_meta, read_log_dir_chunks

    if fmt != "csv" or str(args.output).endswith(".parquet") or not chunkable(args.log):
        return None
    # Decided from meta.toml and the options before any table is read: what needs the whole
    # log is read whole, once.
    meta = log_dir_meta(args.log)
    cfg = build_config(meta, args.config, args.set, meta_source=f"{args.log}/meta.toml")
    if (
        cfg["speed"]["scale"] == "batch"
        or cfg["reference"]["use_attitude"]
        or math.isfinite(cfg["initial"]["time_s"])
    ):
        return None
    head, chunks = read_log_dir_chunks(args.log, flow_kind=reader_options(args).flow_kind)
    return head, chunks, for_log(head, args.config, args.set)


def _run_chunked(args: argparse.Namespace, head: Log, chunks: list[Any], cfg: Config) -> Any:
    from ..batch import run_chunks
    from ..estimator.odometry import rows_to_trajectory
    from ..io.trajfile import csv_writer

    # The flow's samples and best quality (-inf while none is rated), counted as it is read.
    seen = {"samples": 0, "best": -math.inf}

    def flow_chunks(it: Iterator[Any]) -> Iterator[Any]:
        for chunk in it:
            q = chunk[1][0][:, 3]
            seen["samples"] += len(q)
            if not np.isnan(q).all():
                seen["best"] = max(seen["best"], float(np.nanmax(q)))
            yield chunk

    chunks = [flow_chunks(c) if k == 1 else c for k, c in enumerate(chunks)]
    with csv_writer(args.output) as write:
        result = run_chunks(head, chunks, lambda rows: write(rows_to_trajectory(rows)), cfg)
        if not result.rows:
            if math.isfinite(seen["best"]):
                check_quality(head.flow.origin, cfg, float(seen["best"]))
            raise no_poses(head.flow.origin, int(seen["samples"]))
    return result
