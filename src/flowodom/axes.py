"""Which way an angular flow sensor is mounted: `flowodom check-axes` (docs/angular-flow.md).

An angular flow sensor reports image motion about its own x and y axes (rad/s). A rotation of
the vehicle at body rate w shows up in it as (w . e_x, w . e_y), where e_x, e_y are the sensor
axes in the body frame, whatever the height: so correlating the flow with the gyro tells which
of the 8 signed axis permutations (swap, signs) the sensor has, and how well. Translation adds
(-s v . e_y, s v . e_x) / range (s = +1 when the sensor's z axis points to the ground); a
reference trajectory, when the log has one, predicts it and checks the whole model.

Both sides are compared as interval means over each flow sample's integration interval, and
band-passed (differences of centred moving averages) so that neither slow translation nor the
counts' quantisation noise masks the rotation (`flowlag`, which also finds the lag at which
the flow's rotation best follows the gyro's: how late the flow is stamped, `[flow]
time_offset_s`); the translation gain compares displacements over a few seconds, where a
GPS's noise averages out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import uniform_filter1d
from scipy.spatial.transform import Rotation

from .errors import InputError
from .flowlag import BAND_S, band_of, correlation, flow_intervals, flow_lag, integral, window_mean
from .log import Log
from .quat import slerp_at

Array = NDArray[np.float64]

_AXIS_NAMES = ("x", "y", "z")
# The reference's velocity is its displacement over this window (s) for the translation gain.
TRANSLATION_WINDOW_S = 4.0


@dataclass(frozen=True)
class Candidate:
    """One signed axis permutation and how well the flow fits it.

    `corr`: correlation of the high-passed flow x and y with the rotation they should show;
    `gain`: least-squares flow / predicted rotation (1 for a correct counts-per-radian);
    `residual`: rms of flow - gain * prediction (rad/s); `corr_full`: correlation with the
    full model (rotation + translation from the reference), NaN without a reference.
    """

    mount_rpy_deg: tuple[float, float, float]
    r_bs: Array
    corr: tuple[float, float]
    gain: float
    residual: float
    corr_full: tuple[float, float]

    @property
    def score(self) -> float:
        """Mean correlation: of the full model when there is a reference, else of rotation."""
        c = self.corr if math.isnan(self.corr_full[0]) else self.corr_full
        return 0.5 * (c[0] + c[1])

    def describe(self) -> str:
        """'sensor x = body -x, sensor y = body +y, optical axis = body -z'."""
        parts = []
        for name, col in (("sensor x", 0), ("sensor y", 1)):
            parts.append(f"{name} = body {signed_axis(self.r_bs[:, col])}")
        down = self.r_bs[:, 2] if self.r_bs[2, 2] <= 0 else -self.r_bs[:, 2]
        parts.append(f"optical axis = body {signed_axis(down)}")
        return ", ".join(parts)


@dataclass(frozen=True)
class AxesReport:
    """Every candidate (best first), the fine yaw offset of the best and the evidence."""

    candidates: list[Candidate]
    yaw_offset_deg: float  # rotation about the optical axis that fits the best one better
    refined_mount_rpy_deg: tuple[float, float, float]
    n_samples: int
    rotation_rms: float  # rms high-passed body rate about x and y (rad/s): the excitation
    translation_gain: float  # flow / predicted translation (NaN without a reference)
    # How late the flow's rotation is after the gyro's (s; NaN when the log is too short),
    # the candidates judged with it taken off, and the rotation correlation at that lag.
    time_offset_s: float = math.nan
    lag_corr: float = math.nan

    @property
    def best(self) -> Candidate:
        return self.candidates[0]

    @property
    def margin(self) -> float:
        """Best score minus the runner-up's (correlations; near 0: undecided)."""
        return self.candidates[0].score - self.candidates[1].score


def signed_axis(v: Array) -> str:
    """'+x', '-z', ...: the axis a vector lies nearest to, with its sign."""
    i = int(np.argmax(np.abs(v)))
    return ("+" if v[i] > 0 else "-") + _AXIS_NAMES[i]


def signed_permutations() -> list[Array]:
    """The 8 sensor-to-body rotations whose sensor x and y lie along body +-x, +-y."""
    out = []
    axes = [np.array(v, dtype=np.float64) for v in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0))]
    for ex in axes:
        for ey in axes:
            if abs(float(ex @ ey)) < 0.5:
                out.append(np.column_stack([ex, ey, np.cross(ex, ey)]))
    return out


def mount_rpy_deg(r_bs: Array) -> tuple[float, float, float]:
    """The `[flow] mount_rpy_deg` (roll, pitch, yaw; ZYX) of a sensor-to-body rotation."""
    yaw, pitch, roll = Rotation.from_matrix(r_bs).as_euler("ZYX", degrees=True)
    return (_clean(roll), _clean(pitch), _clean(yaw))


def _clean(a: float) -> float:
    r = round(float(a), 3) + 0.0
    return 180.0 if r == -180.0 else r


def check_axes(
    log: Log,
    min_height_m: float = 0.0,
    band_s: tuple[float, float] = BAND_S,
    integration: str = "trapezoid",
    window_s: float = TRANSLATION_WINDOW_S,
    find_lag: bool = True,
) -> AxesReport:
    """Rank the 8 signed axis permutations of the log's angular flow sensor by how well the flow
    follows the gyro (and, with a reference, the full flow model). Samples whose range is
    below `min_height_m` (the sensor out of focus) are left out; `band_s` are the moving-average
    lengths (s) of the rotation band-pass; `integration` is `[flow] integration` (which
    interval each sample is the mean over: `flow_intervals`); `window_s` the window (s) the
    translation gain compares displacements over. The flow's lag behind the gyro is found
    first (`find_lag`) and every candidate judged with the flow moved that much earlier; the
    report's `time_offset_s` is that lag, on top of any `[flow] time_offset_s` the caller
    applied (`Log.flow_shifted`)."""
    f = log.flow
    if f.kind != "angular":
        raise InputError(log.source, "check-axes needs angular flow (flow kind 'angular')")
    tf = f.t
    if len(tf) < 20:
        raise InputError(log.source, f"only {len(tf)} flow samples: too few to check axes")
    lo, hi = flow_intervals(tf, integration)
    imu = log.imu
    cum = integral(imu.t, imu.gyro)
    timing = (math.nan, math.nan)
    if find_lag:
        # The mounting is judged where the flow's rotation lines up with the gyro's: a flow
        # stamped 150 ms late correlates with the wrong axes at lag 0.
        lag, lag_corr, _ = flow_lag(log, integration, band_s)
        if math.isfinite(lag) and lag != 0.0:
            rep = check_axes(
                log.flow_shifted(lag), min_height_m, band_s, integration, window_s, False
            )
            return replace(rep, time_offset_s=lag, lag_corr=lag_corr)
        timing = (lag, lag_corr)
    flow, rng = f.v, f.height
    ok = (rng >= min_height_m) & (lo >= imu.t[0]) & (hi <= imu.t[-1]) & (hi > lo)
    vb = None
    ref = log.reference
    if ref is not None and ref.quat is not None and len(ref.t) > 1:
        ok &= (lo >= ref.t[0]) & (hi <= ref.t[-1])
        # The reference's velocity over a window (cut at its ends): a GPS's noise over one
        # flow interval would swamp its motion (and dilute the gain towards 0).
        ends = [np.clip(tf + d, ref.t[0], ref.t[-1]) for d in (-0.5 * window_s, 0.5 * window_s)]
        at = [
            np.column_stack([np.interp(e, ref.t, ref.position[:, i]) for i in range(3)])
            for e in ends
        ]
        vw = (at[1] - at[0]) / np.maximum(ends[1] - ends[0], 1e-9)[:, None]
        att = Rotation.from_quat(
            slerp_at(ref.t, ref.quat, np.clip(tf, ref.t[0], ref.t[-1])), scalar_first=True
        )
        vb = att.inv().apply(vw)
    idx = np.flatnonzero(ok)
    if len(idx) < 20:
        raise InputError(log.source, "fewer than 20 usable flow samples (range too small?)")
    w = window_mean(imu.t, cum, lo[idx], hi[idx])  # body rate over each flow interval
    flow, rng = flow[idx], rng[idx]
    step = float(np.median(np.diff(tf)))
    band = band_of(tf, band_s)

    flow_hp = band(flow)
    w_hp = band(w)
    cands = []
    for r_bs in signed_permutations():
        pred = band(w @ r_bs[:, :2])
        gain = float(np.sum(pred * flow_hp) / max(np.sum(pred * pred), 1e-300))
        res = float(np.sqrt(np.mean((flow_hp - gain * pred) ** 2)))
        full = (math.nan, math.nan)
        if vb is not None:
            s = 1.0 if r_bs[2, 2] <= 0 else -1.0
            v = vb[idx]
            trans = np.column_stack([-s * v @ r_bs[:, 1], s * v @ r_bs[:, 0]]) / rng[:, None]
            model = w @ r_bs[:, :2] + trans
            full = (correlation(flow[:, 0], model[:, 0]), correlation(flow[:, 1], model[:, 1]))
        corr = (correlation(flow_hp[:, 0], pred[:, 0]), correlation(flow_hp[:, 1], pred[:, 1]))
        cands.append(Candidate(mount_rpy_deg(r_bs), r_bs, corr, gain, res, full))
    cands.sort(key=lambda c: -c.score)
    best = cands[0]
    # Fine rotation about the optical axis: the 2-D Procrustes angle from the prediction (the
    # full model with a reference, else the rotation) to the flow.
    s_b = 1.0 if best.r_bs[2, 2] <= 0 else -1.0
    rot = w @ best.r_bs[:, :2]
    t_gain = math.nan
    if vb is not None:
        v = vb[idx]
        trans = np.column_stack([-s_b * v @ best.r_bs[:, 1], s_b * v @ best.r_bs[:, 0]])
        trans /= rng[:, None]
        # Both sides averaged over the reference's window, so its noise averages out of the
        # regressor too.
        n_w = max(1, int(round(window_s / step)))
        rest = uniform_filter1d(flow - best.gain * rot, size=n_w, axis=0, mode="nearest")
        smooth = uniform_filter1d(trans, size=n_w, axis=0, mode="nearest")
        t_gain = float(np.sum(smooth * rest) / max(np.sum(smooth * smooth), 1e-300))
        pred, obs = rot + trans, flow
    else:
        pred, obs = band(rot), flow_hp
    theta = math.atan2(
        float(np.sum(pred[:, 0] * obs[:, 1] - pred[:, 1] * obs[:, 0])),
        float(np.sum(pred[:, 0] * obs[:, 0] + pred[:, 1] * obs[:, 1])),
    )
    # flow = R(theta) pred means the sensor axes are turned by -theta about the sensor z.
    refined = best.r_bs @ Rotation.from_euler("z", -theta).as_matrix()
    return AxesReport(
        cands,
        math.degrees(-theta),
        mount_rpy_deg(refined),
        len(idx),
        float(np.sqrt(np.mean(w_hp[:, :2] ** 2))),
        t_gain,
        *timing,
    )
