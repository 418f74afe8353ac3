"""`flowodom report LOG -o report.html`: run the odometry and write the one-file report."""

from __future__ import annotations

import argparse

from .common import add_config_options, add_input_options, check_outputs, inputs


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Dead-reckon a log, evaluate it against the log's reference (and against "
        "truth.csv when the log directory has one, as simulated logs do), run the variants the "
        "paper compares, and write one HTML file with the figures embedded, the tables and the "
        "configuration used."
    )
    p.add_argument("log", help="log directory or recording")
    p.add_argument("-o", "--output", default="report.html", help="(default report.html)")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="processes drawing the figures (default: one per core this process may use; "
        "1 draws them in this process)",
    )
    add_config_options(p)
    add_input_options(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ..evaluate.reference import judge_log
    from ..plots.render import Renderer, cores
    from ..report import run_report
    from .common import estimator_step, load, warn
    from .progress import Steps

    check_outputs(inputs(args, args.log), [("-o", args.output)])
    # The figures' processes start (and import matplotlib) while the log is read and run.
    workers = cores() if args.workers is None else args.workers
    with Renderer(workers) as renderer, Steps() as steps:
        steps.begin(f"reading {args.log}")
        log, cfg = load(args, args.log)
        judge = judge_log(args.log, log.reference)
        truth = judge.stream if judge.exact else None
        estimator_step(steps, "dead reckoning")
        result = run_report(
            log,
            cfg,
            args.output,
            truth=truth,
            on_step=lambda what: steps.begin(f"report: {what}"),
            command=args.argv,
            input_path=args.log,
            renderer=renderer,
        )
    for message in result.warnings:
        warn(f"dead reckoning: {message}")
    print(f"report, {judge.words} -> {args.output}")
    return 0
