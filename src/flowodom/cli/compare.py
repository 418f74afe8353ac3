"""`flowodom compare LOG`: the variants the paper compares, one table and one overlay figure."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from .common import add_config_options, add_input_options


def register(sub: Any) -> None:
    p = sub.add_parser(
        "compare",
        help="run the paper's variants on a log; print one table, write one overlay figure",
        description="Run full odometry, reference (INS) attitude in place of the integrated "
        "attitude, wheel odometry, each velocity-scale method and each section 2.2 improvement "
        "switched off (those this build and this log support), evaluate each against the "
        "log's reference (or truth.csv) and print one table; write compare.png (overhead "
        "overlay) and compare.json.",
    )
    p.add_argument("log", help="log directory or recording")
    p.add_argument("-o", "--output", default=".", metavar="DIR", help="(default .)")
    p.add_argument(
        "--only", action="append", metavar="VARIANT", help="run only these variants (repeatable)"
    )
    add_config_options(p)
    add_input_options(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from .. import plots
    from ..atomic import write_atomic_text
    from ..evaluate import exact_reference
    from ..evaluate import variants as var
    from ..sim import truth_reference
    from .common import load, note

    log, cfg = load(args, args.log)
    runs, skipped = var.run_variants(log, cfg, tuple(args.only) if args.only else None)
    for s in skipped:
        note(f"variant not run: {s}")
    truth = truth_reference(args.log)
    reference = truth if truth is not None else log.reference
    rows = var.table(runs, reference, exact_reference(cfg) if truth is not None else cfg)
    against = "truth.csv" if truth is not None else "the log's reference"
    print(f"{log.source}: variants against {against if reference is not None else 'nothing'}")
    print(var.format_text(rows))
    out = Path(args.output)
    ref_xy = None if reference is None else (reference.position[:, 0], reference.position[:, 1])
    tracks = {
        r.variant.name: (r.trajectory.position[:, 0], r.trajectory.position[:, 1]) for r in runs
    }
    plots.save(plots.overhead(tracks, ref_xy, "Variants compared"), out / "compare.png")
    text = json.dumps(rows, indent=2)
    write_atomic_text(out / "compare.json", lambda f: print(text, file=f))
    print(f"-> {out / 'compare.png'}, {out / 'compare.json'}")
    return 0
