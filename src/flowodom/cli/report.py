"""`flowodom report LOG -o report.html`: run the odometry and write the one-file report."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from .common import add_config_options, add_input_options


def register(sub: Any) -> None:
    p = sub.add_parser(
        "report",
        help="run the odometry on a log and write a self-contained HTML report",
        description="Dead-reckon a log, evaluate it against the log's reference (and against "
        "truth.csv when the log directory has one, as simulated logs do), run the variants the "
        "paper compares, and write one HTML file with the figures embedded, the tables and the "
        "configuration used.",
    )
    p.add_argument("log", help="log directory or recording")
    p.add_argument("-o", "--output", default="report.html", help="(default report.html)")
    add_config_options(p)
    add_input_options(p)
    p.set_defaults(func=main)


def read_truth_reference(log_path: str) -> Any:
    """The simulator's truth.csv in a log directory as a ReferenceStream, or None."""
    p = Path(log_path) / "truth.csv"
    if not p.is_file():
        return None
    import numpy as np

    from ..log import Origin, ReferenceStream
    from ..sim import read_truth

    c = read_truth(p)
    ref = ReferenceStream(
        c["t"],
        np.column_stack([c["x"], c["y"], c["z"]]),
        np.column_stack([c["qw"], c["qx"], c["qy"], c["qz"]]),
        origin=Origin(str(p)),
    )
    ref.validate()
    return ref


def main(args: argparse.Namespace) -> int:
    from ..odometry import run
    from ..report import write_report
    from .common import load

    log, cfg = load(args, args.log)
    traj = run(log, cfg)
    path = write_report(log, traj, cfg, args.output, truth=read_truth_reference(args.log))
    print(f"report -> {path}")
    return 0
