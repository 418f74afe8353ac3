"""`flowodom demo [-o DIR]`: simulate the paper's representative run, dead-reckon it with the
log's own settings and print how far the result is from the truth."""

from __future__ import annotations

import argparse

from ..io.logdir import LOG_FILES
from .common import add_config_options, add_scale_option, check_outputs, inputs
from .progress import Steps

WRITES = (
    *LOG_FILES,
    "truth.csv",
    "calibration.toml",
    "trajectory.csv",
    "metrics.json",
    "report.html",
)


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Simulate the moses-lake-night preset (about 700 m at night on sand), write "
        "its log directory, dead-reckon it with the log's meta.toml settings and print the "
        "distance travelled, final position error (also as % of distance) and final heading "
        "error against the simulator's truth. Writes trajectory.csv and metrics.json too."
    )
    p.add_argument("-o", "--output", default="demo-out", metavar="DIR", help="(default demo-out)")
    p.add_argument("--seed", type=int, default=0, help="simulator seed (default 0)")
    add_scale_option(p)
    add_config_options(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ..batch import run
    from ..calibration import curve_text, write_calibration
    from ..evaluate import evaluate, exact_reference, format_table, summary_rows, write_metrics
    from ..io import read_log, write_trajectory
    from ..log import ReferenceStream
    from ..report import write_report
    from ..sim import manual_calibration, output_dir, simulate, write_sim
    from .common import estimator_step, warn

    out = output_dir(args.output)
    check_outputs(inputs(args), [("-o", out / n) for n in WRITES])
    calibration = out / "calibration.toml"
    with Steps() as steps:
        steps.begin("simulating moses-lake-night")
        sim = simulate(
            "moses-lake-night", args.seed, scale=1.0 if args.scale is None else args.scale
        )
        write_sim(sim, out)
        # The paper's manual calibration trials: the online calibration falls back to its
        # curve. They are dead-reckoned, so the estimator is compiled here on a first run.
        estimator_step(steps, "manual calibration runs (simulated and dead-reckoned)")
        manual = manual_calibration(args.seed)
        write_calibration(calibration, manual)
        steps.begin("dead reckoning")
        log = read_log(out)
        sets = [f"speed.calibration={str(calibration)!r}", *args.set]
        result = run(log, args.config, sets=sets, progress=False)
        cfg = result.config
        traj = result.trajectory
        write_trajectory(traj, out / "trajectory.csv")
        steps.begin("evaluating against truth.csv")
        # Against the exact truth: the reference-noise terms of the bounds are zero.
        truth = sim.truth
        every = max(1, round(sim.params["imu"]["rate_hz"] / sim.params["truth"]["rate_hz"]))
        ref = ReferenceStream(truth.t[::every], truth.position[::every], truth.quat[::every])
        ev = evaluate(traj, ref, exact_reference(cfg))
        write_metrics(out / "metrics.json", ev.result)
        report = write_report(
            log,
            traj,
            cfg,
            out / "report.html",
            truth=ref,
            warnings=result.warnings,
            on_step=lambda what: steps.begin(f"report: {what}"),
            command=args.argv,
            input_path=out,
        )

    i = sim.info
    curve = manual.curves["night"]
    print(
        f"simulated moses-lake-night (seed {args.seed}): {i['duration_s']:.0f} s, "
        f"{i['distance_m']:.1f} m at night on {i['surfaces']}, true flow scale "
        f"{i['scale_true']:.3f} -> {out}/"
    )
    print(
        f"manual calibration (Fig. 9) from {curve.heights.size} simulated night runs at "
        f"{curve.height_range[0]:.2f}-{curve.height_range[1]:.2f} m: {curve_text(curve)} "
        f"-> {calibration}"
    )
    print(f"odometry: {len(traj)} poses -> {out / 'trajectory.csv'}")
    for message in result.warnings:
        warn(f"odometry: {message}")
    print()
    print(
        format_table(
            summary_rows(ev.result), "odometry against truth.csv (the simulator's exact truth)"
        )
    )
    print(f"-> {out / 'metrics.json'}")
    print(f"report (verdict, figures, variants, sensors, config) -> {report}")
    return 0
