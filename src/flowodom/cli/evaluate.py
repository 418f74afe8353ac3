"""`flowodom evaluate TRAJ --reference REF`: accuracy and consistency against a reference."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import InputError
from .common import (
    add_config_options,
    add_input_options,
    check_outputs,
    inputs,
    prefetch,
    reader_options,
)
from .progress import Steps


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Errors (east, north, up, heading, along/cross-track) with their predicted "
        "3-sigma bounds and NEES, drift rates (Fig. 3), ATE/RPE, final error and smoothness of "
        "a trajectory against a reference (docs/metrics.md)."
    )
    p.add_argument("trajectory", help="trajectory CSV/Parquet written by `flowodom run`")
    p.add_argument(
        "--reference",
        required=True,
        metavar="REF",
        help="log directory (its reference.csv), reference CSV (t,x,y,z or t,lat,lon,alt "
        "[,qw,qx,qy,qz]) or TUM file",
    )
    p.add_argument("-o", "--output", default=".", metavar="DIR", help="where metrics.json goes")
    p.add_argument(
        "--align",
        choices=("none", "origin", "yaw", "se3"),
        default=None,
        help="alignment before errors are taken (default: [evaluate] align, i.e. none)",
    )
    add_config_options(p)
    add_input_options(p)
    p.set_defaults(func=main)


def _not_a_directory(path: str, what: str, expected: str) -> None:
    if Path(path).is_dir():
        raise InputError(path, f"is a directory, but {what} is {expected}")


def main(args: argparse.Namespace) -> int:
    _not_a_directory(
        args.trajectory,
        "TRAJECTORY (the first argument)",
        "a trajectory file written by `flowodom run` (CSV, Parquet, TUM or KITTI); the log "
        "directory goes after --reference",
    )
    out = Path(args.output) / "metrics.json"
    check_outputs(inputs(args, args.trajectory, args.reference), [("-o", out)])
    # The NEES bounds' quantiles: scipy.special takes 0.4-0.6 s to import.
    prefetch("scipy.special")
    with Steps() as steps:
        # One step for both: bad input in either is one line, with nothing before it.
        steps.begin(f"reading {args.trajectory} and {args.reference}")
        # Imports here keep `flowodom evaluate` fast: no estimator or plotting code is loaded.
        from ..evaluate import (
            evaluate,
            format_table,
            reference_config,
            summary_rows,
            verdict,
            write_metrics,
        )
        from ..evaluate.reference import load_judge
        from ..io import read_trajectory

        traj = read_trajectory(args.trajectory)
        judge, meta = load_judge(args.reference, reader_options(args))
        assert judge.stream is not None
        where = f"{args.reference} (reference)"
        cfg = judge.config(reference_config(meta, args.config, args.set, where=where))
        steps.begin(f"evaluating {judge.words}")
        ev = evaluate(traj, judge.stream, cfg, args.align)
        write_metrics(out, ev.result)
    print(format_table(summary_rows(ev.result), f"{args.trajectory} {judge.words}"))
    if judge.exact:
        print(f"(the log's noisy reference: --reference {Path(args.reference) / 'reference.csv'})")
    print()
    print("\n".join(verdict(ev.result, judge.name)))
    print(f"-> {out}")
    return 0
