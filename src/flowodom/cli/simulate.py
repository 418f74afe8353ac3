"""`flowodom simulate PRESET -o DIR`: write a simulated rover log (docs/simulator.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..io.logdir import LOG_FILES
from ..sim.params import PRESETS
from .common import add_scale_option, check_outputs, key_value, with_scale
from .progress import Steps


def configure(p: argparse.ArgumentParser) -> None:
    presets = "; ".join(f"{name}: {doc}" for name, (doc, _) in PRESETS.items())
    p.description = (
        "Simulate a skid-steered rover with an optical-flow unit, IMU, wheel "
        "encoders and GPS-INS, and write the log directory (imu.csv, flow.csv, wheels.csv, "
        "stationary.csv, reference.csv, meta.toml) plus truth.csv. Presets: " + presets
    )
    p.add_argument("preset", choices=tuple(PRESETS), metavar="PRESET", help=", ".join(PRESETS))
    p.add_argument("-o", "--output", metavar="DIR", help="log directory to write")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        type=key_value,
        metavar="NAME=VALUE",
        help="override a simulator parameter (repeatable), e.g. --set imu.grade=mems "
        "--set duration_s=600; --show-params lists them",
    )
    add_scale_option(p)
    p.add_argument(
        "--show-params",
        action="store_true",
        help="print every parameter of the preset (after --set) and exit",
    )
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ..errors import ConfigError
    from ..sim import output_dir, simulate_runs, write_sim
    from ..sim.params import parse_set, resolve

    overrides = parse_set(with_scale(args.set, args.scale))
    if args.show_params:
        import tomli_w

        params = resolve(args.preset, overrides, "--set")
        print(tomli_w.dumps(params), end="")
        return 0
    if not args.output:
        raise ConfigError("-o", "simulate needs a directory (where the log directory goes)")
    output_dir(args.output)
    check_outputs([], [("-o", Path(args.output) / n) for n in (*LOG_FILES, "truth.csv")])
    with Steps() as steps:
        steps.begin(f"simulating {args.preset}")
        runs = simulate_runs(args.preset, args.seed, overrides, where="--set")
        steps.begin(f"writing {args.output}")
        dirs = write_sim(runs[0] if len(runs) == 1 else runs, args.output)
    for r, d in zip(runs, dirs, strict=True):
        i = r.info
        print(
            f"{r.name}: {i['duration_s']:.0f} s, {i['distance_m']:.1f} m, "
            f"{len(r.log.imu.t)} IMU / {len(r.log.flow.t)} flow samples -> {d}"
        )
    return 0
