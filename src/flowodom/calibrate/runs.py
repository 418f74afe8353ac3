"""Manual calibration runs (paper Fig. 9): the scale of each straight run at its height.

A client of the dead reckoning, as evaluation is: each run is dead-reckoned with scale 1 and
compared with its reference (a similarity fit) or a known distance. `fit_manual` fits a
quadratic s(h) per condition class; `fit_wheel_slip` the wheels' base slip on the terrain.
"""

from __future__ import annotations

import math
import warnings as _warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..batch import run
from ..calibration.curves import ScaleCurve, WheelSlip, fit_curve
from ..config import Config
from ..errors import InputError
from ..log import Log
from ..robust import MAD_TO_SIGMA

Array = NDArray[np.float64]

MAX_WHEEL_SLIP = 0.3  # a calibration run's wheel/true distance beyond 1 +- this is a fault
OUTLIER_SIGMA = 5.0  # reference positions this many robust sigma off the fit are jumps


@dataclass(frozen=True)
class RunScale:
    """One calibration run: the scale at its mean height while moving."""

    label: str
    condition: str
    height: float  # m
    scale: float
    flow_distance: float  # m, integrated unscaled flow speed
    true_distance: float  # m, from the reference or the command line
    wheel_distance: float = math.nan  # m, integrated mean wheel speed (nan: no wheels)


def _similarity_scale(p: Array, q: Array) -> float:
    """c minimising |q - (c R p + t)| over rotations R and translations t (Umeyama), with two
    rounds of dropping reference outliers (position jumps) beyond 5 robust sigmas."""
    from scipy.spatial.transform import Rotation

    keep = np.ones(len(p), dtype=bool)
    c = 1.0
    for _ in range(3):
        pc = p[keep] - p[keep].mean(axis=0)
        qc = q[keep] - q[keep].mean(axis=0)
        with _warnings.catch_warnings():
            # A straight run leaves the rotation about its own line undefined; the scale is not.
            _warnings.simplefilter("ignore", UserWarning)
            rot, _ = Rotation.align_vectors(qc, pc)
        rp = rot.apply(pc)
        c = float(np.sum(qc * rp) / np.sum(pc * pc))
        resid = np.linalg.norm(
            q - q[keep].mean(axis=0) - c * rot.apply(p - p[keep].mean(axis=0)), axis=1
        )
        mad = float(np.median(resid[keep]))
        keep = resid <= OUTLIER_SIGMA * MAD_TO_SIGMA * max(mad, 1e-9)
    return c


def run_scale(
    log: Log,
    cfg: Config,
    distance: float | None = None,
    label: str | None = None,
) -> RunScale:
    """The scale of one calibration run (paper Fig. 9): flow distance over true distance.

    With `distance` (m) the flow speed integrated over the log is compared with it; otherwise
    the dead-reckoned path with scale 1 is fitted to the reference by a similarity transform,
    whose scale factor is 1/s (robust to reference noise, which is in the fitted target only).
    The height is the mean flow height while moving.
    """
    base = cfg.replace({"speed": {"scale": "none", "source": "flow", "calibration": ""}})
    traj = run(log, base).trajectory
    name = label if label is not None else log.source
    moving = np.abs(traj.speed) > cfg["online"]["noise_floor"]
    if not moving.any():
        raise InputError(name, "the vehicle never moves: no calibration run")
    height = float(np.mean(traj.extra["height"][moving]))
    flow_dist = float(np.trapezoid(np.abs(traj.speed), traj.t))
    if distance is not None:
        if not distance > 0.0:
            raise InputError(name, f"--distance {distance!r} must be > 0 m")
        true = float(distance)
        scale = flow_dist / true
    else:
        ref = log.reference
        if ref is None:
            raise InputError(name, "needs a reference (reference.csv) or --distance")
        inside = (traj.t >= ref.t[0]) & (traj.t <= ref.t[-1])
        if inside.sum() < 10:
            raise InputError(name, "the reference does not overlap the flow samples")
        q = np.column_stack(
            [np.interp(traj.t[inside], ref.t, ref.position[:, i]) for i in range(3)]
        )
        c = _similarity_scale(traj.position[inside], q)
        scale = 1.0 / c
        true = flow_dist / scale
    wheels = math.nan
    if log.wheels is not None:
        # Signed: a calibration run drives one way, and the encoders' noise while parked then
        # averages out instead of adding up as its magnitude would.
        mean = np.nanmean(log.wheels.speed, axis=1)
        wheels = abs(float(np.trapezoid(mean, log.wheels.t)))
    return RunScale(name, cfg["speed"]["condition"], height, scale, flow_dist, true, wheels)


def fit_manual(runs: Sequence[RunScale]) -> dict[str, ScaleCurve]:
    """A quadratic s(h) per condition class from calibration runs."""
    out: dict[str, ScaleCurve] = {}
    for cond in sorted({r.condition for r in runs}):
        rs = [r for r in runs if r.condition == cond]
        out[cond] = fit_curve([r.height for r in rs], [r.scale for r in rs], [r.label for r in rs])
    return out


def fit_wheel_slip(runs: Sequence[RunScale]) -> WheelSlip | None:
    """The wheels' base slip from the calibration runs that had wheels (None without any):
    the mean of wheel distance over true distance minus 1, with its standard error. One
    value for all the runs given: calibrate each terrain into its own file."""
    measured = [
        (r.label, r.wheel_distance / r.true_distance - 1.0)
        for r in runs
        if math.isfinite(r.wheel_distance)
    ]
    # A wheel that reads nothing, or a run out and back (the wheel distance is signed), is
    # no slip: such runs are left out and named.
    good = [(label, x) for label, x in measured if abs(x) < MAX_WHEEL_SLIP]
    bad = tuple(label for label, x in measured if abs(x) >= MAX_WHEEL_SLIP)
    if not good:
        return None
    slips = np.array([x for _, x in good])
    n = len(slips)
    std = float(np.std(slips, ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    return WheelSlip(float(np.mean(slips)), std, slips, tuple(label for label, _ in good), bad)
