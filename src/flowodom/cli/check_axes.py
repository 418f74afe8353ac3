"""`flowodom check-axes LOG`: which way the angular flow sensor is mounted, with the evidence."""

from __future__ import annotations

import argparse
import math

from scipy.spatial.transform import Rotation

from ..axes import AxesReport, check_axes
from .common import add_config_options, add_input_options, load
from .progress import Steps


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Correlate an angular flow sensor's output with the gyro during rotations "
        "(and, when the log has a reference, with the full flow model) for all 8 signed axis "
        "permutations, and print the [flow] mount_rpy_deg that fits, with the evidence."
    )
    p.add_argument("log", help="log directory or recording with angular flow")
    add_config_options(p)
    add_input_options(p)
    p.set_defaults(func=main)


def _fmt(x: float) -> str:
    return "   -  " if math.isnan(x) else f"{x:+.3f}"


def render(rep: AxesReport, current: tuple[float, ...]) -> str:
    """The report: one line per candidate (best first), then the verdict."""
    full = not math.isnan(rep.best.corr_full[0])
    lines = [
        f"{rep.n_samples} flow samples; body rotation (band-passed, x and y) rms "
        f"{rep.rotation_rms:.3f} rad/s",
        "corr rot: flow vs the rotation it should show (x, y); gain: flow / that rotation; "
        "corr model: flow vs rotation + translation from the reference",
        f"{'mount_rpy_deg':>22}  {'corr rot x':>10} {'y':>6}  {'gain':>6}  {'resid':>6}  "
        f"{'corr model x':>12} {'y':>6}  axes",
    ]
    for c in rep.candidates:
        mark = "  <- current config" if _same(c.mount_rpy_deg, current) else ""
        rpy = "[" + ", ".join(f"{a:g}" for a in c.mount_rpy_deg) + "]"
        lines.append(
            f"{rpy:>22}  {_fmt(c.corr[0]):>10} {_fmt(c.corr[1]):>6}  {c.gain:+6.2f}  "
            f"{c.residual:6.3f}  {_fmt(c.corr_full[0]):>12} {_fmt(c.corr_full[1]):>6}  "
            f"{c.describe()}{mark}"
        )
    b = rep.best
    basis = "full model" if full else "rotation"
    lines.append("")
    lines.append(
        f"best: mount_rpy_deg = [{', '.join(f'{a:g}' for a in b.mount_rpy_deg)}]  "
        f"({b.describe()}); {basis} correlation {b.score:.2f}, next best "
        f"{rep.candidates[1].score:.2f}"
    )
    if rep.margin < 0.1:
        lines.append(
            "warning: the best and the runner-up are close; record a log with the vehicle "
            "rocked about its x and y axes (and moved), then check again"
        )
    if rep.rotation_rms < 0.02 and not full:
        lines.append("warning: little rotation in this log: the gyro evidence is weak")
    lines.append(
        f"fine rotation about the optical axis: {rep.yaw_offset_deg:+.2f} deg -> mount_rpy_deg "
        f"= [{', '.join(f'{a:g}' for a in rep.refined_mount_rpy_deg)}]"
    )
    lines.append(
        f"rotation gain {b.gain:.3f} (1: counts per radian right for rotation)"
        + (
            f"; translation gain {rep.translation_gain:.3f} (flow / predicted v / range)"
            if full
            else ""
        )
    )
    if not _same(b.mount_rpy_deg, current):
        lines.append(
            "the current config does not match: set [flow] mount_rpy_deg as above (or "
            f"--set flow.mount_rpy_deg=[{', '.join(f'{a:g}' for a in b.mount_rpy_deg)}])"
        )
    return "\n".join(lines)


def _same(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    ra = Rotation.from_euler("ZYX", [a[2], a[1], a[0]], degrees=True)
    rb = Rotation.from_euler("ZYX", [b[2], b[1], b[0]], degrees=True)
    return bool((ra.inv() * rb).magnitude() < 1e-6)


def main(args: argparse.Namespace) -> int:
    with Steps() as steps:
        steps.begin(f"reading {args.log}")
        log, cfg = load(args, args.log)
        steps.begin("correlating the flow with the gyro")
        rep = check_axes(log, min_height_m=cfg["flow"]["min_height_m"])
    print(render(rep, tuple(cfg["flow"]["mount_rpy_deg"])))
    return 0
