"""`flowodom check-axes LOG`: which way the angular flow sensor is mounted, with the evidence;
`--imu`: which way the IMU is (up from gravity, forward from the speed source)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping
from typing import Any

from scipy.spatial.transform import Rotation

from ..axes import AxesReport, check_axes
from ..imu_axes import ImuAxes, imu_axes
from ..orientation_axes import WINDOW_S, OrientationAxes, orientation_axes
from .common import add_config_options, add_input_options, load
from .progress import Steps


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Correlate an angular flow sensor's output with the gyro during rotations "
        "(and, when the log has a reference, with the full flow model) for all 8 signed axis "
        "permutations, and print the [flow] mount_rpy_deg that fits, with the evidence; the "
        "lag of the flow's rotation behind the gyro's, as [flow] time_offset_s."
    )
    p.add_argument("log", help="log directory or recording with angular flow")
    p.add_argument(
        "--imu",
        action="store_true",
        help="check the IMU's mounting instead: up from gravity while still, forward from the "
        "accelerometer against the speed source (metric flow or wheels), as [imu] mount_rpy_deg",
    )
    add_config_options(p)
    add_input_options(p)
    p.set_defaults(func=main)


def _fmt(x: float) -> str:
    return "   -  " if math.isnan(x) else f"{x:+.3f}"


# A lag below this (s) is left alone: within a few IMU samples of none.
LAG_NOTICE_S = 0.01


def render(rep: AxesReport, current: tuple[float, ...], offset_s: float = 0.0) -> str:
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
    if not math.isnan(rep.time_offset_s):
        total = offset_s + rep.time_offset_s
        lines.append(
            f"flow timing: its rotation follows the gyro's best {rep.time_offset_s * 1e3:+.0f} ms "
            f"later (correlation {rep.lag_corr:.2f}; flow.time_offset_s = {offset_s:g} applied)"
        )
        if abs(rep.time_offset_s) >= LAG_NOTICE_S:
            lines.append(f"the flow is stamped late: --set flow.time_offset_s={total:.3f}")
    return "\n".join(lines)


def _same(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    ra = Rotation.from_euler("ZYX", [a[2], a[1], a[0]], degrees=True)
    rb = Rotation.from_euler("ZYX", [b[2], b[1], b[0]], degrees=True)
    return bool((ra.inv() * rb).magnitude() < 1e-6)


def _rpy(a: tuple[float, ...]) -> str:
    return "[" + ", ".join(f"{x:g}" for x in a) + "]"


def render_imu(rep: ImuAxes, current: tuple[float, ...]) -> str:
    """The IMU report: up (and how it was found), forward candidates, the verdict."""
    if rep.still_s:
        how = f"the mean specific force over {rep.still_s:.1f} s still"
    else:
        how = "the median direction of the specific force (never still: a flyer's thrust)"
    # Only a still log's gravity measures the IMU's tilt; a flyer's thrust leans with its drag.
    lean = "" if rep.still_s else ", the thrust's lean: no tilt is measured"
    lines = [f"up = IMU {rep.up} ({how}); {rep.tilt_deg:.2f} deg off that axis{lean}"]
    if not rep.candidates:
        lines.append(
            "forward: no speed source (metric flow or wheels) to tell it; taken as the IMU "
            "axis nearest body x"
        )
    else:
        lines.append(
            "forward candidates: corr along (accel vs d speed/dt), across (vs speed x yaw rate)"
        )
        for c in rep.candidates:
            lines.append(f"  IMU {c.axis}: {_fmt(c.along)} {_fmt(c.across)}")
        if rep.forward is None:
            lines.append("warning: the log neither speeds up nor turns: forward is undecided")
        elif rep.margin < 0.3:
            lines.append(
                "warning: weak evidence (a multirotor's accelerometer reads its thrust, not its "
                "acceleration; a ground vehicle should start, stop and turn in the log)"
            )
    best = f"best: [imu] mount_rpy_deg = {_rpy(rep.mount_rpy_deg)}"
    lines.append(best + (f"; levelled: {_rpy(rep.refined_mount_rpy_deg)}" if rep.still_s else ""))
    weak = bool(rep.candidates) and (rep.forward is None or rep.margin < 0.3)
    if weak and not _same(rep.mount_rpy_deg, current):
        # Advice would outrun its evidence: say what would decide it instead.
        lines.append(
            "the current config differs, but this evidence cannot tell: keep it, or record a "
            "log in which the robot speeds up, slows down and turns, and check again"
        )
    elif not _same(rep.mount_rpy_deg, current):
        lines.append(
            "the current config does not match: set [imu] mount_rpy_deg as above (or "
            f"--set imu.mount_rpy_deg={_rpy(rep.mount_rpy_deg).replace(' ', '')})"
        )
    return "\n".join(lines)


def render_orientation(rep: OrientationAxes, imu: Mapping[str, Any]) -> str:
    """The orientation stream's frame and north with their evidence, and the keys to set
    where the evidence decides and the configuration differs."""
    if rep.frame is None and math.isnan(rep.correlation):
        lines = [
            f"orientation frame: undecided (the gyro turned {rep.turn_rms_rad:.3f} rad per "
            f"{WINDOW_S:g} s window, rms, over {rep.windows} windows: too little to compare)"
        ]
    else:
        how = {"enu": "ENU", "ned": "NED (its heading clockwise)", None: "undecided"}[rep.frame]
        lines = [
            f"orientation frame: {how}: its heading's turns against the gyro's correlate "
            f"{rep.correlation:+.2f} over {rep.windows} windows of {WINDOW_S:g} s"
        ]
    if rep.frame is not None and rep.compared:
        decl = "unknown" if math.isnan(rep.declination_deg) else f"{rep.declination_deg:+.2f} deg"
        what = {"true": "true north", "magnetic": "magnetic north", None: "undecided"}
        lines.append(
            f"orientation north: {what[rep.north]}: its heading is {rep.offset_deg:+.2f} deg "
            f"(spread {rep.spread_deg:.1f}) from {rep.against} over {rep.compared} samples; "
            f"the site's declination is {decl}"
        )
    elif rep.frame is not None:
        lines.append(f"orientation north: undecided ({rep.against} to compare with)")
    sets = [
        f"--set imu.orientation_{key}={value}"
        for key, value in (("frame", rep.frame), ("north", rep.north))
        if value is not None and value != imu[f"orientation_{key}"]
    ]
    if sets:
        lines.append("the current config does not match: " + " ".join(sets))
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    with Steps() as steps:
        steps.begin(f"reading {args.log}")
        log, cfg = load(args, args.log)
        if args.imu:
            steps.begin("finding the IMU's axes and its orientation stream's frame")
            imu_rep = imu_axes(log)
            orient = orientation_axes(log, cfg, imu_rep.up_imu)
        else:
            steps.begin("correlating the flow with the gyro")
            offset = cfg["flow"]["time_offset_s"]
            rep = check_axes(
                log.flow_shifted(offset),
                min_height_m=cfg["flow"]["min_height_m"],
                integration=cfg["flow"]["integration"],
            )
    if args.imu:
        print(render_imu(imu_rep, tuple(cfg["imu"]["mount_rpy_deg"])))
        if orient is not None:
            print(render_orientation(orient, cfg["imu"]))
    else:
        print(render(rep, tuple(cfg["flow"]["mount_rpy_deg"]), offset))
    return 0
