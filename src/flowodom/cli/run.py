"""`flowodom run LOG -o traj.csv`: dead reckoning over a log."""

from __future__ import annotations

import argparse
from typing import Any

from ..odometry import run
from .common import add_config_options, load


def register(sub: Any) -> None:
    p = sub.add_parser(
        "run",
        help="dead-reckon a log into a trajectory",
        description="Dead-reckon a log (paper section 2.1) and write one pose with its "
        "covariance per flow sample.",
    )
    p.add_argument("log", help="log directory (see docs/log-format.md)")
    p.add_argument("-o", "--output", required=True, help="output file (.csv, .parquet or TUM)")
    p.add_argument(
        "--format",
        choices=("csv", "tum"),
        default="csv",
        help="csv: every column with covariance; tum: 't tx ty tz qx qy qz qw' for evo",
    )
    add_config_options(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    log, cfg = load(args, args.log)
    traj = run(log, cfg)
    if args.format == "tum":
        traj.write_tum(args.output)
    else:
        traj.write_csv(args.output)
    print(f"{len(traj)} poses over {traj.t[-1] - traj.t[0]:.1f} s -> {args.output}")
    return 0
