"""`flowodom compare LOG`: the variants the paper compares, one table and one overlay figure."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..errors import ConfigError
from ..evaluate.variants import names
from .common import add_config_options, add_input_options, check_outputs, inputs
from .progress import Steps


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Run full odometry, reference (INS) attitude in place of the integrated "
        "attitude, wheel odometry, each velocity-scale method and each section 2.2 improvement "
        "switched off (those this build and this log support), evaluate each against the "
        "log's reference (or truth.csv) and print one table; write compare.png (overhead "
        "overlay) and compare.json."
    )
    p.add_argument("log", help="log directory or recording")
    p.add_argument("-o", "--output", default=".", metavar="DIR", help="(default .)")
    p.add_argument(
        "--only",
        action="append",
        metavar="VARIANT",
        choices=names(),
        help="run only these variants (repeatable): " + ", ".join(names()),
    )
    add_config_options(p)
    add_input_options(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from .. import plots
    from ..atomic import write_atomic_text
    from ..evaluate import variants as var
    from ..evaluate.reference import judge_log
    from .common import estimator_step, load, note, require_poses

    out = Path(args.output)
    check_outputs(
        inputs(args, args.log), [("-o", out / "compare.png"), ("-o", out / "compare.json")]
    )
    with Steps() as steps:
        steps.begin(f"reading {args.log}")
        log, cfg = load(args, args.log)
        judge = judge_log(args.log, log.reference)
        estimator_step(steps, "variants")
        runs, skipped = var.run_variants(
            log, cfg, tuple(args.only) if args.only else None, on_step=steps.begin
        )
        steps.end()
        for s in skipped:
            note(f"variant not run: {s}")
        if not runs:
            raise ConfigError(args.log, "none of the variants asked for can run on this log")
        for r in runs:
            require_poses(r.trajectory, log, r.variant.name)
        steps.begin(f"evaluating {judge.words}")
        reference = judge.stream
        rows = var.table(runs, reference, judge.config(cfg))
        steps.begin("drawing compare.png")
        label = "truth" if judge.exact else "reference"
        ref_xy = None if reference is None else (reference.position[:, 0], reference.position[:, 1])
        tracks = {
            r.variant.name: (r.trajectory.position[:, 0], r.trajectory.position[:, 1]) for r in runs
        }
        plots.save(
            plots.overhead_grid(tracks, ref_xy, "Variants compared", label), out / "compare.png"
        )
    print(f"{log.source}: variants {judge.words}")
    print(var.format_text(rows))
    text = json.dumps(rows, indent=2)
    write_atomic_text(out / "compare.json", lambda f: print(text, file=f))
    print(f"-> {out / 'compare.png'}, {out / 'compare.json'}")
    return 0
