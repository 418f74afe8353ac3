"""`flowodom report LOG -o report.html`: run the odometry and write the one-file report."""

from __future__ import annotations

import argparse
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


def main(args: argparse.Namespace) -> int:
    from ..batch import run
    from ..report import write_report
    from ..sim import truth_reference
    from .common import load

    log, cfg = load(args, args.log)
    traj = run(log, cfg).trajectory
    path = write_report(log, traj, cfg, args.output, truth=truth_reference(args.log))
    print(f"report -> {path}")
    return 0
