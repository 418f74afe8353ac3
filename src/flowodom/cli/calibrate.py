"""`flowodom calibrate manual|batch|reference`: velocity scale calibration files (paper section
2.3); `flowodom calibrate mag`: the magnetometer's iron, into the same file."""

from __future__ import annotations

import argparse

import numpy as np

from .. import calibration as cal
from ..batch import fit_scale
from ..calibrate import runs
from ..config import Config
from ..errors import InputError
from ..io.tables import write_table
from ..log import Log
from ..numfmt import sig
from .common import (
    add_config_options,
    add_input_options,
    check_outputs,
    estimator_step,
    inputs,
    load,
    note,
    warn,
)
from .progress import Steps


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Velocity scale calibration (paper section 2.3, eq. 8). The calibration "
        "file is read by `run` through [speed] calibration (docs/calibration.md)."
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

    g = cmd.add_parser(
        "mag",
        help="logs with a magnetometer -> its hard and soft iron ([mag] of the file)",
        description="Fit the magnetometer's hard and soft iron from the logs' own samples "
        "(one vehicle: fitted together): an ellipsoid when they turn through enough of the "
        "sphere, else a level fit with the field's inclination from IGRF-14 ([site] "
        "latitude_deg, longitude_deg, date) and each sample's tilt (docs/magnetometer.md). "
        "The scale's curves already in the output file are kept.",
    )
    g.add_argument("logs", nargs="+", metavar="LOG", help="logs with a magnetometer stream")
    g.add_argument(
        "--method",
        choices=("auto", "ellipsoid", "level"),
        default="auto",
        help="the fit (auto: ellipsoid when the samples cover the sphere, else level)",
    )
    g.add_argument("-o", "--output", required=True, help="calibration file to write (TOML)")
    g.add_argument("--plot", metavar="FILE", help="also draw the samples and the fit (PNG)")
    add_config_options(g)
    add_input_options(g)
    g.set_defaults(func=main_mag)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", required=True, help="calibration file to write (TOML)")
    p.add_argument("--condition", help="condition class of these runs (default [speed] condition)")
    p.add_argument("--plot", metavar="FILE", help="also draw the points and the fit (PNG)")
    add_config_options(p)
    add_input_options(p)


def _load(args: argparse.Namespace, path: str) -> tuple[Log, Config]:
    log, cfg = load(args, path)
    if args.condition:
        own = cfg["speed"]["condition"]
        if "condition" in log.meta.get("speed", {}) and own != args.condition:
            warn(
                f"{path}: its meta.toml says condition '{own}'; --condition relabels it "
                f"'{args.condition}'"
            )
        cfg = cfg.replace({"speed": {"condition": args.condition}}, where="--condition")
    return log, cfg


def _save(
    path: str,
    merged: cal.Calibration,
    old: cal.Calibration | None,
    new: cal.Calibration,
) -> None:
    """Write `merged` (`new` merged into `old`, the file's content) to `path`, and say what
    changed and which fitted values look wrong."""
    cal.write_calibration(path, merged)
    for line in cal.merge(old, new)[1]:
        print(f"{path}: {line}")
    for message in cal.implausible(new):
        warn(message)


def _merge_save(path: str, new: cal.Calibration) -> None:
    """Merge `new` into the calibration file at `path` (refusing any other file there)."""
    old = cal.read_existing(path)
    _save(path, cal.merge(old, new)[0], old, new)


def _outputs(args: argparse.Namespace) -> list[tuple[str, str]]:
    named = (
        ("-o", args.output),
        ("--plot", args.plot),
        ("--windows", getattr(args, "windows", None)),
    )
    return [(option, path) for option, path in named if path is not None]


def main_manual(args: argparse.Namespace) -> int:
    check_outputs(inputs(args, *args.runs), _outputs(args))
    if args.distance is not None and len(args.distance) != len(args.runs):
        raise InputError("--distance", f"{len(args.distance)} distances for {len(args.runs)} runs")
    cal.read_existing(args.output)  # refuse a foreign file before the runs are dead-reckoned
    scales = []
    with Steps() as steps:
        for i, path in enumerate(args.runs):
            steps.begin(f"reading {path}")
            log, cfg = _load(args, path)
            if i == 0:
                estimator_step(steps, f"dead reckoning {path}")
            else:
                steps.begin(f"dead reckoning {path}")
            dist = None if args.distance is None else args.distance[i]
            scales.append(runs.run_scale(log, cfg, dist, label=path))
    for r in scales:
        print(
            f"{r.label}: {r.condition}, height {sig(r.height)} m, scale {sig(r.scale, 4)} "
            f"(flow {sig(r.flow_distance, 4)} m / true {sig(r.true_distance, 4)} m)"
        )
    curves = runs.fit_manual(scales)
    wheels = runs.fit_wheel_slip(scales)
    for name, c in curves.items():
        print(f"[{name}] {cal.describe(c)}")
    if wheels is not None:
        print(cal.slip_text(wheels) + " with wheels")
        if wheels.left_out:
            warn(
                f"left out of the wheel slip (wheel distance off by more than "
                f"{100 * runs.MAX_WHEEL_SLIP:.0f} %): {', '.join(wheels.left_out)}"
            )
    _merge_save(args.output, cal.Calibration(curves, wheels=wheels))
    if args.plot:
        from .. import plots

        plots.save(plots.calibration(curves), args.plot)
    print(f"-> {args.output}")
    return 0


def main_batch(args: argparse.Namespace) -> int:
    check_outputs(inputs(args, args.log), _outputs(args))
    cal.read_existing(args.output)
    with Steps() as steps:
        steps.begin(f"reading {args.log}")
        log, cfg = _load(args, args.log)
        estimator_step(steps, "batch calibration")
        fit, online = fit_scale(log, cfg)
    for message in online.notes:
        note(message)
    w = online.windows
    print(f"{int(w.accepted.sum())} of {len(w)} windows accepted")
    _say_slip(cfg, fit)
    # The pieces carry the texture's wander (and the wheel slip's error) in their uncertainty;
    # the condition's curve over all accepted windows (kept for reuse as a manual curve) only
    # the windows' scatter.
    for i, seg in enumerate(fit.segments):
        print(cal.segment_text(i + 1, seg))
    for name, c in fit.curves.items():
        print(f"[{name}] over all accepted windows, its +- their scatter only: {cal.describe(c)}")
    _merge_save(args.output, fit)
    if args.windows:
        write_table(args.windows, w.columns())
    if args.plot:
        from .. import plots

        plots.save(plots.calibration(fit.curves, fit.segments), args.plot)
    print(f"-> {args.output}")
    return 0


def _say_slip(cfg: Config, fit: cal.Calibration) -> None:
    """What the windows' wheels were corrected by: the batch scale is the flow's against them,
    so a slip left in them biases it by as much."""
    slip = float(cfg["wheels"]["slip"])
    if np.isfinite(slip):
        print(f"against the wheels less [wheels] slip = {sig(100 * slip)} % (its error not in +-)")
    elif fit.wheels is not None:
        print(f"against the wheels less the calibration file's {cal.slip_text(fit.wheels)}")
    else:
        warn(
            "the wheels' slip is not taken out (no wheel slip in the calibration file and "
            "[wheels] slip unset): the scale is low by the slip (about 0.5 % on sand); "
            "`flowodom calibrate manual` fits it from runs with a reference"
        )


def main_reference(args: argparse.Namespace) -> int:
    from ..calibrate.reference import calibrate_reference
    from ..calibration.verdicts import NOISE_RATIO

    check_outputs(inputs(args, *args.logs), _outputs(args))
    loaded = [_load(args, path) for path in args.logs]
    condition = loaded[0][1]["speed"]["condition"]
    old = cal.read_existing(args.output)
    result, curve, windows = calibrate_reference(
        [log for log, _ in loaded], [cfg for _, cfg in loaded], condition, old
    )
    for path, w in zip(args.logs, windows, strict=True):
        print(f"{path}: {int(w.accepted.sum())} of {len(w)} windows accepted")
    if (ratio := windows[0].noise_ratio) < NOISE_RATIO:
        warn(
            f"too few windows were {NOISE_RATIO:g} times longer than the reference's noise "
            f"(sigma_xy_m = {windows[0].sigma_xy_m:g} m): the curve is fitted to windows of at "
            f"least {ratio:g} times it, each scale up to {100 / ratio:.0f} % off from that noise "
            "alone (the curve's uncertainty carries it); longer straight legs make it tighter"
        )
    print(f"[{condition}] {cal.describe(curve)}")
    _save(args.output, result, old, cal.Calibration({condition: curve}))
    if args.windows:
        cols = [w.columns() for w in windows]
        merged = {k: np.concatenate([c[k] for c in cols]) for k in cols[0]}
        merged["log"] = np.concatenate([np.full(len(w), w.source, dtype=object) for w in windows])
        write_table(args.windows, merged)
    if args.plot:
        from .. import plots

        plots.save(plots.calibration({condition: curve}), args.plot)
    print(f"-> {args.output}")
    return 0


def main_mag(args: argparse.Namespace) -> int:
    from ..calibrate.maglog import log_iron

    check_outputs(inputs(args, *args.logs), _outputs(args))
    old = cal.read_existing(args.output)
    with Steps() as steps:
        loaded = []
        for path in args.logs:
            steps.begin(f"reading {path}")
            loaded.append(load(args, path))
        steps.begin("fitting the iron")
        got = log_iron([log for log, _ in loaded], [cfg for _, cfg in loaded], args.method)
    for line in got.notes:
        print(line)
    fit = got.fit
    print(f"[mag] {fit.text()}")
    if fit.verdict:
        warn(f"the iron fit is poor: {fit.verdict}")
    _save(args.output, cal.merge(old, cal.Calibration(mag=fit))[0], old, cal.Calibration(mag=fit))
    if args.plot:
        from .. import plots

        plots.save(plots.iron(got), args.plot)
    print(f"-> {args.output}")
    return 0
