"""The gyro's bias learned from the reference's attitude before `initial.time_s` (issue 30
item 4), carried through the outage that starts there.

A run started mid-log (`initial.time_s`: the GPS lost there) has the log's head, where the
reference still came, to learn from. Over each SEGMENT_S of the head the gyro's rotation (the
planet's rate removed as the step removes it, `attitude.planet_removed`; the step's mid-point
rule) is compared with the reference's own between the segment's ends, both in the body frame:

    Log(dR_ref^T dR_gyro) = b dt + (the reference's attitude errors at the two ends),

so the segments' sum over their total time is the bias b (rad/s, body x y z). The reference's
errors at the ends of consecutive segments cancel (the sum telescopes) but for the first and
the last, as does a lag between the reference's clock and the IMU's: a bias fitted from the
whole head is good to about sqrt(2) sigma_att / T. Its 1-sigma per axis is the scatter of
BLOCKS consecutive blocks' biases over sqrt(BLOCKS): conservative where the reference's errors
telescope, honest where the bias wanders; at least sqrt(2) `[reference] sigma_yaw_deg` over
the head's length. A segment whose disagreement is beyond GATE_MADS robust sigmas of the
others' (a reference sample far off: a motion-capture flip) is left out.

The fit is weighed against the prior the run holds of the gyro's offset before it,
`[noise] gyro_offset_sigma` (nan: UNLEARNED_OFFSET, 2e-3 rad/s) about zero, per axis: the
bias carried is gain times the fit, gain = prior^2 / (prior^2 + sigma^2), and its 1-sigma
sqrt(gain) sigma; a head that says little (the fit's sigma near the prior's) carries little.
The bias goes into the start's state (`initial_state`), where the step subtracts it from every
gyro sample as it does a bias a stop averaged. The state has no covariance for the bias: its
error is the heading's process noise: the largest axis's 1-sigma left, set as `[noise]
gyro_offset_carried_sigma` and carried as the Gauss-Markov error of `gyro_offset_correlation_s`
(docs/metrics.md) in place of the prior's, which stays as it was (so the run's own
configuration, run again, carries the same bias, not half of it). A reference
without attitude (a GPS track alone) carries nothing: its course is not used (yet).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import parameters as P
from .. import quat
from .. import state as S
from ..config import Config
from ..errors import InputError
from ..log import Log
from . import attitude
from .params import UNLEARNED_OFFSET

Array = NDArray[np.float64]

SEGMENT_S = 1.0  # short enough for the bias's turn in it to be first order, long against 1 kHz
BLOCKS = 8  # consecutive blocks whose biases' scatter gives the fit's sigma
MIN_SEGMENTS = 2 * BLOCKS  # at least this many seconds of reference attitude
REACH_S = 0.5  # a segment's end this far from every reference sample is not covered
GATE_MADS = 8.0  # a segment whose turn off the gyro's is beyond this many robust sigmas: dropped


@dataclass(frozen=True)
class HeadBias:
    """The gyro's bias (rad/s, body x y z) learned over `seconds` of the reference's attitude
    before the start, and its 1-sigma per axis (rad/s)."""

    bias: Array
    sigma: Array
    seconds: float


def learn(cfg: Mapping[str, Mapping[str, Any]], head: Log) -> HeadBias | None:
    """The bias of the gyro over `head` (the log before the start) against its reference's
    attitude (see the module doc); None without one, or with under MIN_SEGMENTS segments of
    it."""
    ref = head.reference
    if ref is None or ref.quat is None or len(ref.t) < 2:
        return None
    t = head.imu.t
    prm = np.zeros(P.SIZE)
    attitude.fill_imu_params(prm, cfg)
    r_bi = prm[P.R_BI : P.R_BI + 9].reshape(3, 3) if prm[P.IMU_ON] > 0.0 else np.eye(3)
    q_ref = quat.slerp_at(ref.t, ref.quat, t)
    planet = attitude.planet_removed(cfg)
    w = head.imu.gyro @ r_bi.T - quat.rotate(quat.conj(q_ref), np.tile(planet, (len(t), 1)))
    dt = np.diff(t)
    theta = 0.5 * (w[1:] + w[:-1]) * dt[:, None]  # the step's mid-point rule
    edges = np.unique(np.searchsorted(t, np.arange(t[0], t[-1], SEGMENT_S)))
    edges = edges[edges < len(t) - 1]
    if len(edges) < 2:
        return None
    lo, hi = edges[:-1], edges[1:]
    # Covered: both ends near a reference sample and no IMU gap of half a segment inside.
    k = np.clip(np.searchsorted(ref.t, t[edges]), 1, len(ref.t) - 1)
    near = np.minimum(np.abs(ref.t[k] - t[edges]), np.abs(ref.t[k - 1] - t[edges])) <= REACH_S
    # Up to hi[-1]: reduceat runs its last segment to the end of what it is given.
    widest = np.maximum.reduceat(dt[: hi[-1]], lo)
    ok = near[:-1] & near[1:] & (widest < 0.5 * SEGMENT_S)
    if ok.sum() < MIN_SEGMENTS:
        return None
    lo, hi = lo[ok], hi[ok]
    # Here: only a run from initial.time_s needs scipy's rotations.
    from scipy.spatial.transform import Rotation

    d_gyro = _products(Rotation.from_rotvec(theta).as_quat(scalar_first=True), lo, hi)
    d_ref = quat.mul(quat.conj(q_ref[lo]), q_ref[hi])
    err = Rotation.from_quat(quat.mul(quat.conj(d_ref), d_gyro), scalar_first=True).as_rotvec()
    span = t[hi] - t[lo]
    # A reference sample far off (a motion-capture flip) spoils the two segments it ends.
    rate = np.linalg.norm(err, axis=1) / span
    mid = np.median(rate)
    fine = rate <= mid + GATE_MADS * 1.4826 * np.median(np.abs(rate - mid))
    if fine.sum() < MIN_SEGMENTS:
        return None
    err, span = err[fine], span[fine]
    bias = err.sum(axis=0) / span.sum()
    parts = np.array_split(np.arange(len(span)), BLOCKS)
    blocks = np.array([err[p].sum(axis=0) / span[p].sum() for p in parts])
    sigma = blocks.std(axis=0, ddof=1) / math.sqrt(BLOCKS)
    floor = math.sqrt(2.0) * math.radians(cfg["reference"]["sigma_yaw_deg"]) / span.sum()
    return HeadBias(bias, np.maximum(sigma, floor), float(span.sum()))


def _products(steps: Array, lo: NDArray[np.intp], hi: NDArray[np.intp]) -> Array:
    """The rotations steps[lo] ... steps[hi - 1] (qw qx qy qz) of each segment multiplied
    along the segments' samples, all segments at once."""
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(lo), 1))
    for j in range(int((hi - lo).max())):
        i = lo + j
        live = i < hi
        q[live] = quat.mul(q[live], steps[i[live]])
    return q


def carried(cfg: Config, whole: Log, learned: Array | None) -> tuple[Config, Array | None, str]:
    """With `initial.time_s` and `[attitude] estimate_gyro_bias`: the bias learned over the
    whole log's head (`learn`) in the state `learned` (a fresh one when the online calibration
    learned nothing) for `initial_state`, the configuration whose heading process noise carries
    its error, and the note saying so ('' and everything unchanged otherwise)."""
    t0 = cfg["initial"]["time_s"]
    ref = whole.reference
    if not (math.isfinite(t0) and t0 > whole.t_start and cfg["attitude"]["estimate_gyro_bias"]):
        return cfg, learned, ""
    if ref is None or not (ref.t[0] < t0):
        return cfg, learned, ""
    if ref.quat is None:
        note = (
            "gyro bias: the reference before initial.time_s has no attitude, so no bias is "
            "carried into the run (its course is not used)"
        )
        return cfg, learned, note
    try:
        head = whole.before(t0)
    except InputError:  # a stream the head needs has no sample before t0: no head to learn on
        return cfg, learned, ""
    fit = learn(cfg, head)
    if fit is None:
        note = (
            f"gyro bias: under {MIN_SEGMENTS} s of the reference's attitude before "
            "initial.time_s, so no bias is carried into the run"
        )
        return cfg, learned, note
    # The fit weighed against the offset the run assumes of a gyro before it (the prior):
    # a head that says little carries little.
    offset = cfg["noise"]["gyro_offset_sigma"]
    prior = UNLEARNED_OFFSET if math.isnan(offset) else offset
    gain = prior**2 / np.maximum(prior**2 + fit.sigma**2, 1e-300)
    bias, left = gain * fit.bias, np.sqrt(gain) * fit.sigma
    st = np.zeros(S.SIZE) if learned is None else learned.copy()
    st[S.BIAS : S.BIAS + 3] = bias
    st[S.BIAS_CARRIED] = fit.seconds
    cfg = cfg.replace({"noise": {"gyro_offset_carried_sigma": float(left.max())}})
    deg = np.degrees(bias)
    note = (
        f"gyro bias carried from {fit.seconds:.0f} s of the reference's attitude before "
        f"initial.time_s: x {deg[0]:+.4f}, y {deg[1]:+.4f}, z {deg[2]:+.4f} deg/s (the fit's "
        f"1-sigma {np.degrees(fit.sigma.max()):.2g} deg/s weighed against the prior "
        f"{math.degrees(prior):.2g} deg/s; noise.gyro_offset_carried_sigma = {left.max():.3g} "
        "rad/s "
        "for what is left)"
    )
    return cfg, st, note


def carry(learned: Array, st: Array) -> None:
    """The bias `carried` put in `learned` into the start's state st (none when it carried
    none: the online calibration's head run keeps its own)."""
    if learned[S.BIAS_CARRIED] > 0.0:
        st[S.BIAS : S.BIAS + 3] = learned[S.BIAS : S.BIAS + 3]
        st[S.BIAS_CARRIED] = learned[S.BIAS_CARRIED]
