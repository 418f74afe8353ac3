"""`flowodom calibrate manual|batch|reference`: velocity scale calibration files (paper section
2.3)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from .. import calibration as cal
from ..batch import fit_scale
from ..calibration import runs
from ..config import Config
from ..errors import InputError
from ..io.tables import write_table
from ..log import Log
from .common import add_config_options, add_input_options, load, warn


def register(sub: Any) -> None:
    p = sub.add_parser(
        "calibrate",
        help="fit the flow sensor's velocity scale s(h) into a calibration file",
        description="Velocity scale calibration (paper section 2.3, eq. 8). The calibration "
        "file is read by `run` through [speed] calibration (docs/calibration.md).",
    )
    cmd = p.add_subparsers(dest="method", required=True, metavar="METHOD")

    m = cmd.add_parser(
        "manual",
        help="calibration runs -> a quadratic s(h) per condition (Fig. 9)",
        description="Each RUN is a log with a reference, or with its true distance given by "
        "--distance. Per run the scale at its mean height; a quadratic s(h) per condition "
        "class. Curves of other conditions already in the output file are kept.",
    )
    m.add_argument("runs", nargs="+", metavar="RUN", help="calibration run logs")
    m.add_argument(
        "--distance",
        type=float,
        nargs="+",
        metavar="M",
        help="true distance driven (m) of each RUN, in order (instead of their references)",
    )
    _common(m)
    m.set_defaults(func=main_manual)

    b = cmd.add_parser(
        "batch",
        help="one log -> s(h) from all its accepted windows at once (Fig. 12)",
        description="Run the online auto-calibration's trust heuristics over LOG and fit the "
        "scale from every accepted window at once: one curve per stretch of constant scale "
        "(surface) and one over all of them for the condition.",
    )
    b.add_argument("log", help="log (any readable format)")
    b.add_argument(
        "--windows", metavar="CSV", help="also write every window's verdict (calibration_windows)"
    )
    _common(b)
    b.set_defaults(func=main_batch)

    r = cmd.add_parser(
        "reference",
        help="logs with a reference (motion capture, GPS) -> s(h), or s(rate) for angular flow",
        description="Dead-reckon each LOG with scale 1 and compare windows of it with the "
        "log's reference (moving, long against the reference's noise, not spinning): one curve "
        "for the condition over height, or over the image-motion rate for angular sensors "
        "([calibrate] variable). Curves of other conditions and the wheel slip already in "
        "the output file are kept.",
    )
    r.add_argument("logs", nargs="+", metavar="LOG", help="logs with a reference")
    r.add_argument(
        "--windows", metavar="CSV", help="also write every window's verdict, all logs in one"
    )
    _common(r)
    r.set_defaults(func=main_reference)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", required=True, help="calibration file to write (TOML)")
    p.add_argument("--condition", help="condition class of these runs (default [speed] condition)")
    p.add_argument("--plot", metavar="FILE", help="also draw the points and the fit (PNG)")
    add_config_options(p)
    add_input_options(p)


def _load(args: argparse.Namespace, path: str) -> tuple[Log, Config]:
    log, cfg = load(args, path)
    if args.condition:
        cfg = cfg.replace({"speed": {"condition": args.condition}}, where="--condition")
    return log, cfg


def _describe(name: str, c: cal.ScaleCurve) -> str:
    sd = [
        f"{v:.5g} +- {e:.2g}"
        for v, e in zip(c.coefficients, c.covariance.diagonal() ** 0.5, strict=True)
    ]
    lo, hi = c.height_range
    return (
        f"[{name}] s(h) = c0 + c1 h + c2 h^2: {', '.join(sd)}; residual std "
        f"{c.residual_std:.3g} over {c.heights.size} points, h {lo:.3f}-{hi:.3f} m"
    )


def main_manual(args: argparse.Namespace) -> int:
    if args.distance is not None and len(args.distance) != len(args.runs):
        raise InputError("--distance", f"{len(args.distance)} distances for {len(args.runs)} runs")
    scales = []
    for i, path in enumerate(args.runs):
        log, cfg = _load(args, path)
        dist = None if args.distance is None else args.distance[i]
        r = runs.run_scale(log, cfg, dist, label=path)
        scales.append(r)
        print(
            f"{path}: {r.condition}, height {r.height:.3f} m, scale {r.scale:.4f} "
            f"(flow {r.flow_distance:.2f} m / true {r.true_distance:.2f} m)"
        )
    curves = runs.fit_manual(scales)
    wheels = runs.fit_wheel_slip(scales)
    out = Path(args.output)
    old = cal.read_calibration(out) if out.exists() else None
    kept = [c for c in (old.curves if old else {}) if c not in curves]
    result = cal.with_curves(old, curves, wheels)
    cal.write_calibration(out, result)
    for name, c in curves.items():
        print(_describe(name, c))
    if wheels is not None:
        print(
            f"wheel slip {100 * wheels.slip:.2f} % +- {100 * wheels.std:.2f} % "
            f"from {wheels.runs.size} runs with wheels"
        )
        if wheels.left_out:
            warn(
                f"left out of the wheel slip (wheel distance off by more than "
                f"{100 * runs.MAX_WHEEL_SLIP:.0f} %): {', '.join(wheels.left_out)}"
            )
    if kept:
        print(f"kept condition(s) {', '.join(kept)} from the existing {out}")
    if args.plot:
        from .. import plots

        plots.save(plots.calibration(curves), args.plot)
    print(f"-> {out}")
    return 0


def main_batch(args: argparse.Namespace) -> int:
    log, cfg = _load(args, args.log)
    fit, online = fit_scale(log, cfg)
    w = online.windows
    cal.write_calibration(args.output, fit)
    print(f"{int(w.accepted.sum())} of {len(w)} windows accepted")
    for name, c in fit.curves.items():
        print(_describe(name, c))
    for i, s in enumerate(fit.segments):
        untrusted = "" if s.trusted else ", untrusted: too few accepted windows"
        print(_describe(f"segment {i + 1}: t {s.t_start:.1f}..{s.t_end:.1f} s{untrusted}", s.curve))
    if args.windows:
        write_table(args.windows, w.columns())
    if args.plot:
        from .. import plots

        plots.save(plots.calibration(fit.curves, fit.segments), args.plot)
    print(f"-> {args.output}")
    return 0


def main_reference(args: argparse.Namespace) -> int:
    from ..calibration.reference import calibrate_reference

    loaded = [_load(args, path) for path in args.logs]
    condition = loaded[0][1]["speed"]["condition"]
    out = Path(args.output)
    old = cal.read_calibration(out) if out.exists() else None
    result, curve, windows = calibrate_reference(
        [log for log, _ in loaded], [cfg for _, cfg in loaded], condition, old
    )
    cal.write_calibration(out, result)
    for path, w in zip(args.logs, windows, strict=True):
        print(f"{path}: {int(w.accepted.sum())} of {len(w)} windows accepted")
    print(_describe(condition, curve))
    if args.windows:
        cols = [w.columns() for w in windows]
        merged = {k: np.concatenate([c[k] for c in cols]) for k in cols[0]}
        merged["log"] = np.concatenate([np.full(len(w), w.source, dtype=object) for w in windows])
        write_table(args.windows, merged)
    if args.plot:
        from .. import plots

        plots.save(plots.calibration({condition: curve}), args.plot)
    print(f"-> {out}")
    return 0
