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
    # Imports here keep `flowodom evaluate` fast: no estimator or plotting code is loaded.
    from ..evaluate import (
        evaluate,
        format_table,
        load_reference,
        reference_config,
        summary_rows,
        verdict,
        write_metrics,
    )
    from ..io import read_trajectory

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
    traj = read_trajectory(args.trajectory)
    ref, meta = load_reference(args.reference, reader_options(args))
    cfg = reference_config(meta, args.config, args.set, where=f"{args.reference} (reference)")
    ev = evaluate(traj, ref, cfg, args.align)
    write_metrics(out, ev.metrics)
    print(format_table(summary_rows(ev.metrics), f"{args.trajectory} vs {args.reference}"))
    print()
    print("\n".join(verdict(ev.metrics, args.reference)))
    print(f"-> {out}")
    return 0
