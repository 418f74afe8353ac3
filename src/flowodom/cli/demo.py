"""`flowodom demo [-o DIR]`: simulate the paper's representative run, dead-reckon it with the
log's own settings and print how far the result is from the truth."""

from __future__ import annotations

import argparse
import time
from typing import Any

from .common import add_config_options


def register(sub: Any) -> None:
    p = sub.add_parser(
        "demo",
        help="simulate moses-lake-night, run the odometry, print its error against the truth",
        description="Simulate the moses-lake-night preset (about 700 m at night on sand), write "
        "its log directory, dead-reckon it with the log's meta.toml settings and print the "
        "distance travelled, final position error (also as % of distance) and final heading "
        "error against the simulator's truth. Writes trajectory.csv and metrics.json too.",
    )
    p.add_argument("-o", "--output", default="demo-out", metavar="DIR", help="(default demo-out)")
    p.add_argument("--seed", type=int, default=0, help="simulator seed (default 0)")
    p.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="shorten the simulated drive by this factor (e.g. 0.1 for a quick look)",
    )
    add_config_options(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ..batch import run
    from ..calibration import write_calibration
    from ..evaluate import evaluate, exact_reference, format_table, summary_rows, write_metrics
    from ..io import read_log, write_trajectory
    from ..log import ReferenceStream
    from ..sim import manual_calibration, output_dir, simulate, write_sim
    from .common import warn

    out = output_dir(args.output)
    t0 = time.perf_counter()
    sim = simulate("moses-lake-night", args.seed, scale=args.scale)
    write_sim(sim, out)
    calibration = out / "calibration.toml"
    # The paper's manual calibration trials: the online calibration falls back to its curve.
    manual = manual_calibration(args.seed)
    write_calibration(calibration, manual)
    curve = manual.curves["night"]
    t1 = time.perf_counter()
    log = read_log(out)
    sets = [f"speed.calibration={str(calibration)!r}", *args.set]
    result = run(log, args.config, sets=sets)
    cfg = result.config
    for message in result.warnings:
        warn(message)
    traj = result.trajectory
    write_trajectory(traj, out / "trajectory.csv")
    t2 = time.perf_counter()

    # Against the exact truth: the reference-noise terms of the bounds are zero.
    truth = sim.truth
    every = max(1, round(sim.params["imu"]["rate_hz"] / sim.params["truth"]["rate_hz"]))
    ref = ReferenceStream(truth.t[::every], truth.position[::every], truth.quat[::every])
    ev = evaluate(traj, ref, exact_reference(cfg))
    write_metrics(out / "metrics.json", ev.metrics)
    t3 = time.perf_counter()

    i = sim.info
    print(
        f"simulated moses-lake-night (seed {args.seed}): {i['duration_s']:.0f} s, "
        f"{i['distance_m']:.1f} m at night on {i['surfaces']}, true flow scale "
        f"{i['scale_true']:.3f} -> {out}/ ({t1 - t0:.1f} s)"
    )
    print(
        f"manual calibration (Fig. 9) from {curve.heights.size} simulated night runs at "
        f"{curve.height_range[0]:.2f}-{curve.height_range[1]:.2f} m: s(h) = "
        + " + ".join(
            f"{c:.4g}{x}" for c, x in zip(curve.coefficients, ("", " h", " h^2"), strict=True)
        )
        + f" -> {calibration}"
    )
    print(f"odometry: {len(traj)} poses -> {out / 'trajectory.csv'} ({t2 - t1:.1f} s)")
    print()
    print(format_table(summary_rows(ev.metrics), "odometry against the simulator's truth"))
    print(f"-> {out / 'metrics.json'} ({t3 - t2:.1f} s)")
    from ..report import write_report

    report = write_report(log, traj, cfg, out / "report.html", truth=ref)
    print(f"report (figures, variants, config) -> {report} ({time.perf_counter() - t3:.1f} s)")
    return 0
