"""Calibrating the flow's scale against a reference (paper section 2.3, with a motion-capture
room or a good GPS as the trusted source in place of the wheels).

Each log is dead-reckoned with scale 1 (a client of `batch.run`, as `runs` is), cut into
windows of `[calibrate] window_s`, and each window judged: the reference must cover it, the
vehicle move, the reference's displacement be long against its own noise, and (an angular
sensor's gyro compensation errs most while it spins) the body not rotate fast. An accepted
window gives a point: its horizontal displacement by the flow over the reference's, at the
window's mean height, or, for an angular sensor, at its mean image-motion rate (rad/s), the
variable such a sensor's response bends with (docs/calibration.md). One curve per condition is
fitted to all points of all logs (robustly, as the batch fit's pieces are); its residual
variance is the scatter of the logs' mean residuals, the error a new log's scale carries.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..batch import run
from ..calibration.batch import height_degree, robust_curve
from ..calibration.curves import Calibration, ScaleCurve
from ..calibration.verdicts import (
    NOISE_RATIO,
    R_OK,
    R_SHORT,
    REASONS,
    WINDOW_MARGIN,
    noise_travel,
    reference_verdict,
)
from ..config import Config
from ..errors import InputError
from ..log import Log
from ..numfmt import sig
from ..trajectory import Trajectory

Array = NDArray[np.float64]

COLUMNS = ("t_start", "t_end", "x", "reference_speed", "flow_speed", "scale", "accepted")
RATE_BANDWIDTH = 0.1  # rad/s: rates closer than half this do not support a slope
MIN_WINDOWS = 3  # accepted windows a curve needs
# The looser noise ratios tried, in turn, when fewer than MIN_WINDOWS pass NOISE_RATIO: a
# window at 5 times its noise errs by up to 20 % from it, the curve by that over sqrt(n).
RELAXED_RATIOS = (10.0, 5.0)


@dataclass(frozen=True)
class RefWindows:
    """Every window's verdict against the reference, one row per window: COLUMNS (x is the
    curve's variable: height m or image rate rad/s), and the reason as a `verdicts.REASONS`
    index (`verdicts`: the online calibration judges its windows against a reference alike)."""

    records: Array  # (N, len(COLUMNS))
    reason: NDArray[np.int64]
    variable: str
    source: str = ""
    # Each window's reference displacement at least this many times the noise of it
    # (sqrt(2) [reference] sigma_xy_m): NOISE_RATIO unless too few windows passed it.
    noise_ratio: float = NOISE_RATIO
    sigma_xy_m: float = math.nan  # the reference's noise the windows were judged against

    def __len__(self) -> int:
        return len(self.records)

    @property
    def accepted(self) -> NDArray[np.bool_]:
        return self.reason == R_OK

    def column(self, name: str) -> Array:
        return self.records[:, COLUMNS.index(name)]

    def columns(self) -> dict[str, object]:
        """The table of the windows' CSV, with the variable's name for x and the reason in
        words."""
        cols: dict[str, object] = {
            ("height" if self.variable == "height" else "rate") if n == "x" else n: self.column(n)
            for n in COLUMNS[:-1]
        }
        cols["accepted"] = self.accepted.astype(np.int64)
        cols["reason"] = np.array([REASONS[int(r)] for r in self.reason], dtype=object)
        return cols


def reference_windows(log: Log, cfg: Config) -> RefWindows:
    """The windows of one log, dead-reckoned with scale 1 (see the module doc)."""
    return _windows(log, cfg, _unscaled(log, cfg), NOISE_RATIO)


def _unscaled(log: Log, cfg: Config) -> Trajectory:
    """The log dead-reckoned with scale 1."""
    if log.reference is None:
        raise InputError(log.source, "needs a reference (motion capture, GPS) to calibrate against")
    base = cfg.replace({"speed": {"scale": "none", "source": "flow", "calibration": ""}})
    return run(log, base).trajectory


def _windows(log: Log, cfg: Config, traj: Trajectory, noise_ratio: float) -> RefWindows:
    """The windows of `traj` (the log dead-reckoned with scale 1) against the log's reference,
    each needing a displacement of `noise_ratio` times the reference's noise of it."""
    ref = log.reference
    assert ref is not None
    c = cfg["calibrate"]
    variable = _variable(cfg)
    # The verdict holds the noise to NOISE_RATIO: a looser ratio is a smaller noise to it.
    sigma = cfg["reference"]["sigma_xy_m"] * noise_ratio / NOISE_RATIO
    # Long enough that the reference's own noise is small against the distance it measures
    # at the typical moving speed (the dead reckoning's: a noisy reference's steps overstate
    # it), with room for the scale error and the speed's spread (WINDOW_MARGIN).
    moving = traj.extra["stationary"][1:] < 0.5
    rate = np.linalg.norm(np.diff(traj.position[:, :2], axis=0), axis=1) / np.maximum(
        np.diff(traj.t), 1e-9
    )
    speed = float(np.median(rate[moving])) if moving.any() else 0.0
    window = max(c["window_s"], WINDOW_MARGIN * noise_travel(sigma) / max(speed, 1e-3))
    t0 = float(traj.t[0])
    edges = np.arange(t0, float(traj.t[-1]) + window, window)
    k = np.searchsorted(traj.t, edges)
    gyro_t, gyro = log.imu.t, np.linalg.norm(log.imu.gyro, axis=1)
    x_all = traj.extra["height"] if variable == "height" else traj.extra["flow_rate"]
    rows, reasons = [], []
    for a, b in zip(k[:-1], k[1:], strict=True):
        if b - a < 2:
            continue
        ts, te = float(traj.t[a]), float(traj.t[b - 1])
        est = traj.position[b - 1, :2] - traj.position[a, :2]
        inside = ts >= ref.t[0] and te <= ref.t[-1]
        if inside:
            ends = [[np.interp(x, ref.t, ref.position[:, i]) for i in range(2)] for x in (ts, te)]
            d_ref = float(np.linalg.norm(np.subtract(ends[1], ends[0])))
        else:
            d_ref = math.nan
        d_est = float(np.linalg.norm(est))
        s = d_est / d_ref if d_ref > 0.0 else math.nan
        span = max(te - ts, 1e-9)
        g = (gyro_t >= ts) & (gyro_t <= te)
        spin = float(gyro[g].max()) if g.any() else 0.0
        still = bool(traj.extra["stationary"][a:b].max() > 0.5)
        reason = reference_verdict(
            inside,
            still,
            d_ref,
            s,
            spin,
            sigma,
            float(c["min_distance_m"]),
            float(c["max_rotation_rate"]),
        )
        x = float(np.nanmean(x_all[a:b]))
        rows.append([ts, te, x, d_ref / span, d_est / span, s, float(reason == R_OK)])
        reasons.append(reason)
    records = np.array(rows, dtype=np.float64).reshape(-1, len(COLUMNS))
    verdict = np.array(reasons, dtype=np.int64)
    sigma_xy = float(cfg["reference"]["sigma_xy_m"])
    return RefWindows(records, verdict, variable, log.source, noise_ratio, sigma_xy)


def _variable(cfg: Config) -> str:
    v = cfg["calibrate"]["variable"]
    if v != "auto":
        return str(v)
    return "rate" if cfg["flow"]["kind"] == "angular" else "height"


def fit_reference(
    logs: Sequence[Log], configs: Sequence[Config], condition: str
) -> tuple[ScaleCurve, list[RefWindows]]:
    """The curve of `condition` from the reference windows of every log (each with its own
    configuration), and every log's windows. When fewer than 3 windows pass the noise rule
    (a GPS's metres on a short or hovering flight), the windows are made again with the
    looser ratios of RELAXED_RATIOS, the first that passes 3 kept (`RefWindows.noise_ratio`
    says which): each window's scale then errs by up to 1/ratio from the noise, which its
    scatter and so the curve's uncertainty carry."""
    pairs = list(zip(logs, configs, strict=True))
    runs = [_unscaled(log, cfg) for log, cfg in pairs]
    for ratio in (NOISE_RATIO, *RELAXED_RATIOS):
        windows = [
            _windows(log, cfg, traj, ratio) for (log, cfg), traj in zip(pairs, runs, strict=True)
        ]
        if sum(int(w.accepted.sum()) for w in windows) >= MIN_WINDOWS:
            break
    return fit_windows(windows, configs[0]["online"]["bandwidth_m"]), windows


def fit_windows(windows: Sequence[RefWindows], bandwidth_m: float) -> ScaleCurve:
    """The curve through the accepted windows of several logs (`reference_windows`; a
    leave-one-out study reuses them); `bandwidth_m`: [online] bandwidth_m, for curves over
    height."""
    windows = list(windows)
    variables = {w.variable for w in windows}
    if len(variables) > 1:
        first = {w.variable: w.source for w in reversed(windows)}
        logs = " and ".join(f"{first[v]} (over {v})" for v in sorted(first))
        raise InputError(logs, "the logs mix metric and angular flow sensors: calibrate apart")
    variable = variables.pop()
    ok = [w.accepted for w in windows]
    n_ok = sum(int(a.sum()) for a in ok)
    if n_ok < MIN_WINDOWS:
        common = Counter(REASONS[int(r)] for w in windows for r in w.reason).most_common(3)
        why = ", ".join(f"{r}: {n}" for r, n in common) or "no windows"
        logs = ", ".join(w.source for w in windows[:3]) + (" ..." if len(windows) > 3 else "")
        raise InputError(
            logs, f"{n_ok} windows accepted, {MIN_WINDOWS} needed ({why}){_needs(windows)}"
        )
    x = np.concatenate([w.column("x")[a] for w, a in zip(windows, ok, strict=True)])
    s = np.concatenate([w.column("scale")[a] for w, a in zip(windows, ok, strict=True)])
    labels = tuple(w.source for w, a in zip(windows, ok, strict=True) for _ in range(int(a.sum())))
    bandwidth = bandwidth_m if variable == "height" else RATE_BANDWIDTH
    degree = height_degree(x, bandwidth, most=2 if variable == "height" else 1)
    curve = robust_curve(x, s, degree, variable=variable)
    return ScaleCurve(
        curve.coefficients,
        curve.covariance,
        _between_logs_std(curve, windows, ok),
        curve.height_range,
        x,
        s,
        labels,
        variable,
    )


def _needs(windows: Sequence[RefWindows]) -> str:
    """What the windows would have needed, when the reference's noise refused most: a
    moving stretch of so many metres of straight travel, at the loosest ratio tried."""
    short = sum(int((w.reason == R_SHORT).sum()) for w in windows)
    if not windows or short * 2 < sum(len(w) for w in windows):
        return ""
    ratio = min(w.noise_ratio for w in windows)
    sigma = max(w.sigma_xy_m for w in windows)
    need = ratio * math.sqrt(2.0) * sigma
    return (
        f": even at {ratio:g} times the reference's noise (sigma_xy_m = {sigma:g} m) each "
        f"window needs {sig(need, 2)} m of straight travel while moving; fly longer straight "
        "legs, or calibrate against a reference with less noise"
    )


def _between_logs_std(
    curve: ScaleCurve, windows: list[RefWindows], ok: list[NDArray[np.bool_]]
) -> float:
    """What a new log's scale errs by: the scatter of the logs' mean residuals about the
    curve (windows of one log share its texture, lighting and mounting, so their scatter
    says little about the next log's); with one log, its windows' scatter over their count."""
    means, resid = [], []
    for w, a in zip(windows, ok, strict=True):
        if a.sum():
            r = w.column("scale")[a] - curve(w.column("x")[a])
            means.append(float(np.median(r)))
            resid.append(r)
    if len(means) >= 2:
        return float(np.std(means, ddof=1))
    r = resid[0]
    return float(np.std(r, ddof=1) / math.sqrt(len(r))) if len(r) > 1 else 0.0


def calibrate_reference(
    logs: Sequence[Log], configs: Sequence[Config], condition: str, into: Calibration | None
) -> tuple[Calibration, ScaleCurve, list[RefWindows]]:
    """`fit_reference`, merged into the calibration `into` (its other conditions and wheel
    slip kept): the calibration, the new curve and the windows."""
    from ..calibration.curves import with_curves

    curve, windows = fit_reference(logs, configs, condition)
    return with_curves(into, {condition: curve}), curve, windows
