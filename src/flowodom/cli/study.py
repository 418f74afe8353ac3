"""`flowodom study PRESET --seeds 0-499 -o DIR`: a Monte Carlo consistency study on Dask."""

from __future__ import annotations

import argparse

from ..sim.params import PRESETS
from .batch import add_cluster_options, add_grid_option
from .common import add_scale_option, with_scale


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Simulate, run and evaluate one log per seed (per --grid combination) on "
        "Dask workers, against the simulator's truth. Writes DIR/runs.parquet (one row per "
        "run), DIR/study.json, DIR/study.html and figures: the average NEES over runs at "
        "each time against its chi-square bounds (the consistency test), the fraction of runs "
        "inside 3 sigma per axis, drift ensembles with intervals (the paper's Fig. 3) and "
        "drift rates. --set/--grid names starting with sim. are simulator parameters (see "
        "`flowodom simulate PRESET --show-params`), the others estimator keys. Runs already "
        "done with the same inputs are not run again."
    )
    p.add_argument("preset", choices=tuple(PRESETS), metavar="PRESET", help=", ".join(PRESETS))
    p.add_argument("--seeds", default="0-9", help="seeds, e.g. 0-499 or 0,3,7-9 (default 0-9)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="study directory")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="sim.NAME=VALUE: a simulator parameter (e.g. sim.duration_s=600); SECTION.KEY="
        "VALUE: an estimator key (repeatable)",
    )
    add_scale_option(p)
    add_grid_option(p)
    p.add_argument(
        "--config", action="append", default=[], metavar="FILE", help="estimator TOML config"
    )
    p.add_argument(
        "--step",
        type=float,
        default=10.0,
        metavar="S",
        help="time step of the consistency series (s, default 10)",
    )
    add_cluster_options(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ..fleet import cluster, engine, study
    from .common import calibration_inputs, check_results, note, plural

    fragments = engine.user_fragments(args.config, with_scale(args.set, args.scale, "sim.scale"))
    seeds = study.parse_seeds(args.seeds)
    tasks = study.plan(args.preset, seeds, args.output, fragments, args.grid, args.step)
    estimator = engine.config(None, study.split(fragments)[1])
    check_results([*args.config, *calibration_inputs(estimator)], "-o", args.output, study.WRITES)
    per_seed = len(tasks) // len(seeds)
    print(
        f"{len(tasks)} runs of {args.preset}: {plural(len(seeds), 'seed')} x "
        f"{plural(per_seed, 'variant')}"
    )
    with cluster.connect(args.scheduler, args.workers, note) as client:
        result = study.study(tasks, client, not args.quiet, note)
    for name, r in result.consistency.items():
        f = r["fraction_of_times"]
        axes = ", ".join(f"{a} {d['overall_inside_3sigma']:.1%}" for a, d in r["axes"].items())
        print(
            f"{name}: {r['runs']} runs; average NEES inside its bounds at {f['inside']:.0%} of "
            f"times (above {f['above']:.0%}, below {f['below']:.0%}): {r['verdict']}; "
            f"inside 3 sigma: {axes}"
        )
        for k, m in r["drift_rates"].items():
            if m.get("runs", 0) > 1:
                lo, hi = m["ci95"]
                print(f"  drift {k}: {m['mean']:.3f} [{lo:.3f}, {hi:.3f}] over {m['runs']} runs")
    for r in result.rows:
        if r["status"] != "ok":
            print(f"failed: {r['variant']} seed {r['seed']}: {r.get('error')}")
    print(f"-> {', '.join(str(f) for f in result.files)}")
    return min(result.failed, 125)
