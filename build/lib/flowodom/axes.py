"""Which way an angular flow sensor is mounted: `flowodom check-axes` (docs/angular-flow.md).

An angular flow sensor reports image motion about its own x and y axes (rad/s). A rotation of
the vehicle at body rate w shows up in it as (w . e_x, w . e_y), where e_x, e_y are the sensor
axes in the body frame, whatever the height: so correlating the flow with the gyro tells which
of the 8 signed axis permutations (swap, signs) the sensor has, and how well. Translation adds
(-s v . e_y, s v . e_x) / range (s = +1 when the sensor's z axis points to the ground); a
reference trajectory, when the log has one, predicts it and checks the whole model.

Both sides are compared as interval means over each flow sample's integration interval, and
band-passed (differences of centred moving averages) so that neither slow translation nor the
counts' quantisation noise masks the rotation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import uniform_filter1d
from scipy.spatial.transform import Rotation

from .errors import InputError
from .log import Log
from .quat import slerp_at

Array = NDArray[np.float64]

_AXIS_NAMES = ("x", "y", "z")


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


def _interval_mean(t: Array, x: Array, tf: Array) -> Array:
    """Mean of x(t) (trapezoid) over each interval [tf[i-1], tf[i]], for i >= 1."""
    cum = np.concatenate(
        [np.zeros((1, x.shape[1])), np.cumsum(0.5 * (x[1:] + x[:-1]) * np.diff(t)[:, None], axis=0)]
    )
    at = np.column_stack([np.interp(tf, t, cum[:, i]) for i in range(x.shape[1])])
    return np.diff(at, axis=0) / np.diff(tf)[:, None]


def _bandpass(x: Array, n_lo: int, n_hi: int) -> Array:
    """Moving average over n_lo samples minus one over n_hi: keeps rotation, drops slow
    translation and the count quantisation noise."""
    return uniform_filter1d(x, size=n_lo, axis=0, mode="nearest") - uniform_filter1d(
        x, size=n_hi, axis=0, mode="nearest"
    )


def correlation(a: Array, b: Array) -> float:
    """Pearson correlation of two series (0 when either is constant)."""
    sa, sb = float(np.std(a)), float(np.std(b))
    return float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb)) if sa > 0 and sb > 0 else 0.0


def check_axes(
    log: Log, min_height_m: float = 0.0, band_s: tuple[float, float] = (0.05, 0.5)
) -> AxesReport:
    """Rank the 8 signed axis permutations of the log's angular flow sensor by how well the flow
    follows the gyro (and, with a reference, the full flow model). Samples whose range is
    below `min_height_m` (the sensor out of focus) are left out; `band_s` are the moving-average
    lengths (s) of the rotation band-pass."""
    f = log.flow
    if f.kind != "angular":
        raise InputError(log.source, "check-axes needs angular flow (flow kind 'angular')")
    tf = f.t
    if len(tf) < 20:
        raise InputError(log.source, f"only {len(tf)} flow samples: too few to check axes")
    w = _interval_mean(log.imu.t, log.imu.gyro, tf)  # body rate over each flow interval
    flow, rng = f.v[1:], f.height[1:]
    ok = (rng >= min_height_m) & (tf[:-1] >= log.imu.t[0]) & (tf[1:] <= log.imu.t[-1])
    vb = None
    ref = log.reference
    if ref is not None and ref.quat is not None and len(ref.t) > 1:
        ok &= (tf[:-1] >= ref.t[0]) & (tf[1:] <= ref.t[-1])
        pos = np.column_stack([np.interp(tf, ref.t, ref.position[:, i]) for i in range(3)])
        vw = np.diff(pos, axis=0) / np.diff(tf)[:, None]
        mid = np.clip(0.5 * (tf[1:] + tf[:-1]), ref.t[0], ref.t[-1])
        att = Rotation.from_quat(slerp_at(ref.t, ref.quat, mid), scalar_first=True)
        vb = att.inv().apply(vw)
    idx = np.flatnonzero(ok)
    if len(idx) < 20:
        raise InputError(log.source, "fewer than 20 usable flow samples (range too small?)")
    step = float(np.median(np.diff(tf)))
    n_lo, n_hi = (max(1, int(round(b / step))) for b in band_s)

    def band(x: Array) -> Array:
        return _bandpass(x, n_lo, max(n_hi, n_lo + 2))

    flow_hp = band(flow[idx])
    w_hp = band(w[idx])
    cands = []
    for r_bs in signed_permutations():
        pred = band(w[idx] @ r_bs[:, :2])
        gain = float(np.sum(pred * flow_hp) / max(np.sum(pred * pred), 1e-300))
        res = float(np.sqrt(np.mean((flow_hp - gain * pred) ** 2)))
        full = (math.nan, math.nan)
        if vb is not None:
            s = 1.0 if r_bs[2, 2] <= 0 else -1.0
            v = vb[idx]
            trans = np.column_stack([-s * v @ r_bs[:, 1], s * v @ r_bs[:, 0]]) / rng[idx, None]
            model = w[idx] @ r_bs[:, :2] + trans
            full = (correlation(flow[idx, 0], model[:, 0]), correlation(flow[idx, 1], model[:, 1]))
        corr = (correlation(flow_hp[:, 0], pred[:, 0]), correlation(flow_hp[:, 1], pred[:, 1]))
        cands.append(Candidate(mount_rpy_deg(r_bs), r_bs, corr, gain, res, full))
    cands.sort(key=lambda c: -c.score)
    best = cands[0]
    # Fine rotation about the optical axis: the 2-D Procrustes angle from the prediction (the
    # full model with a reference, else the rotation) to the flow.
    s_b = 1.0 if best.r_bs[2, 2] <= 0 else -1.0
    rot = w[idx] @ best.r_bs[:, :2]
    t_gain = math.nan
    if vb is not None:
        v = vb[idx]
        trans = np.column_stack([-s_b * v @ best.r_bs[:, 1], s_b * v @ best.r_bs[:, 0]])
        trans /= rng[idx, None]
        rest = flow[idx] - best.gain * rot
        t_gain = float(np.sum(trans * rest) / max(np.sum(trans * trans), 1e-300))
        pred, obs = rot + trans, flow[idx]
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
    )
