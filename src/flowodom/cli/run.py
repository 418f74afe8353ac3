"""`flowodom run LOG -o traj.csv`: dead reckoning over a log."""

from __future__ import annotations

import argparse
import threading
from pathlib import Path

from ..io import READS
from ..io.trajfile import FORMATS, format_for
from .common import (
    add_config_options,
    add_input_options,
    check_outputs,
    estimator_step,
    inputs,
    load,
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
    from ..io import csvfloat
    from ..odometry import preload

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
        log, cfg = load(args, args.log)
        # The notice is printed here, not by the loader: a thread's line could follow the
        # error line of a log that fails to read.
        estimator_step(steps, "loading the estimator")
        loader.join()
        from ..batch import run
        from ..io import write_trajectory
        from ..io.tables import write_table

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
    for message in result.warnings:
        warn(message)
    print(f"{len(traj)} poses over {traj.t[-1] - traj.t[0]:.1f} s -> {args.output}")
    # Without wheels every window is refused for want of data: nothing worth a file.
    if len(result.windows) and (log.wheels is not None or args.windows):
        write_table(windows, result.windows.columns())
        n_ok = int(result.windows.accepted.sum())
        print(f"{n_ok} of {len(result.windows)} calibration windows accepted -> {windows}")
    return 0
