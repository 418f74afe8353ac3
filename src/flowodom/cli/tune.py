"""`flowodom tune LOG... -o noise.toml`: noise densities fitted to logs with a reference."""

from __future__ import annotations

import argparse
from typing import Any

from .batch import add_cluster_options, add_log_options, fleet_inputs
from .common import add_config_options


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Maximise the likelihood of the errors against the reference (truth.csv "
        "beside a simulated log, --reference-from, or the log's own) at spaced-out times, "
        "given the predicted covariance plus the reference's noise, over the chosen keys; "
        "the logs are probed in parallel on Dask. Writes a config file to pass with --config "
        "and prints each log's mean NEES before and after."
    )
    add_log_options(p)
    p.add_argument("-o", "--output", required=True, metavar="TOML", help="config file to write")
    p.add_argument(
        "--keys",
        default="noise.speed_density,noise.gyro_density",
        metavar="KEY,...",
        help="the densities to fit (default noise.speed_density,noise.gyro_density)",
    )
    p.add_argument(
        "--samples",
        type=int,
        default=20,
        metavar="N",
        help="spaced-out times per log in the likelihood (default 20)",
    )
    add_config_options(p)
    add_cluster_options(p)
    p.set_defaults(func=main)


def _nees(r: dict[str, Any]) -> str:
    if r.get("mean") is None:
        return "-"
    lo, hi = r["mean_bounds"]
    mark = "inside" if r["mean_within_bounds"] else "outside"
    return f"{r['mean']:8.2f} {mark} [{lo:.2f}, {hi:.2f}]"


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..fleet import cluster, engine, inputs, tune
    from .common import check_outputs, note

    keys = [k.strip() for k in args.keys.split(",") if k.strip()]
    tune.check_keys(keys)
    out = Path(args.output)
    fragments = engine.user_fragments(args.config, args.set)
    srcs = inputs.sources(args.logs, fragments, args.reference_from, args.allow_truncated)
    check_outputs(fleet_inputs(args, srcs), [("-o", out)])
    with cluster.connect(args.scheduler, args.workers, note) as client:
        result = tune.tune(srcs, keys, client, args.samples, not args.quiet, note)
    for r in result.failed:
        print(f"failed: {r['name']}: {r['error']}")
    before = {r["name"]: r for r in result.before}
    width = max(len(r["name"]) for r in result.after)
    print(f"{'log':<{width}}  {'mean NEES before':<32}  mean NEES after")
    for r in result.after:
        print(f"{r['name']:<{width}}  {_nees(before[r['name']]):<32}  {_nees(r)}")
    for r in result.after:
        if "why" in r:
            print(f"{r['name']}: outside its bounds: {r['why']}")
    for k, v in zip(result.keys, result.values, strict=True):
        print(f"{k} = {v:.6g}")
    path = tune.write_config(result, out)
    print(f"-> {path} (pass with --config {path})")
    return 0
