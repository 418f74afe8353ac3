"""`flowodom run LOG -o traj.csv`: dead reckoning over a log."""

from __future__ import annotations

import argparse
import threading
from pathlib import Path
from typing import TYPE_CHECKING

from ..chunked import open_log_dir, run_opened
from ..io import READS
from ..io.trajfile import FORMATS, format_for
from .common import (
    add_config_options,
    add_input_options,
    check_outputs,
    estimator_step,
    inputs,
    load,
    note,
    reader_options,
    require_poses,
    warn,
)
from .progress import Steps

if TYPE_CHECKING:
    from ..batch import ChunkedRun, RunResult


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
        chunked = open_log_dir(
            args.log,
            args.output,
            args.config,
            args.set,
            fmt=fmt,
            flow_kind=reader_options(args).flow_kind,
        )
        log = None if chunked is None else chunked.head
        if chunked is None:
            log, cfg = load(args, args.log)
        # The notice is printed here, not by the loader: a thread's line could follow the
        # error line of a log that fails to read.
        estimator_step(steps, "loading the estimator")
        loader.join()
        if chunked is not None:
            steps.begin(f"dead reckoning {args.log} -> {args.output}")
            pieces = run_opened(chunked, args.output)
            result: ChunkedRun | RunResult = pieces
            poses, t_first, t_last = pieces.rows, pieces.t_first, pieces.t_last
        else:
            from ..batch import run
            from ..io import write_trajectory

            assert log is not None
            steps.begin("dead reckoning")
            result = whole = run(log, cfg)
            traj = whole.trajectory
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
    used = cfg if chunked is None else chunked.config
    if used["speed"]["calibration"] and used["speed"]["scale"] != "none":
        from ..calibration import load_calibration
        from ..calibration.scale import scale_note

        note(scale_note(used, load_calibration(used)))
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
