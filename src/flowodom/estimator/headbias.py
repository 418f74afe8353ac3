"""The gyro's bias learned from the reference's attitude, or a ground vehicle's course, before
`initial.time_s` (issue 30 item 4), carried through the outage that starts there.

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
configuration, run again, carries the same bias, not half of it). That correlation is set to
at least half the run's length: the error left is one constant for the whole run, and the
Gauss-Markov error's variance is then the constant's at the run's end and above it before.

A reference without attitude (a GPS track alone) has its course (`learn_course`), which is
the heading only for a vehicle that drives where it points: `[motion] model = nonholonomic`
(a ground vehicle). A holonomic one (a quadrotor) flies any way it points, so its course
carries nothing (heading = course less the flow's own course in the body would need the
flow's velocity fitted to the track's; not done). The course sees the heading's axis alone:
the world's up in the body frame, on average over the head (the accelerometer's mean). The
gyro's rate about it, less the planet's vertical rate, integrates to the gyro's heading; over
each COURSE_SEGMENT_S chord of the track its course is the mean heading along it (a steady
speed), compared with the gyro's mean direction over the chord. A chord slower than MIN_SPEED,
whose course's 1-sigma (sqrt(2) `[reference] sigma_xy_m` over its length) is beyond
MAX_COURSE_SIGMA, or along which the gyro turns more than MAX_TURN (a turn in place) is left
out. Consecutive chords (under PAIR_S apart, across a turn or a stop, never across an IMU gap
of half a chord, which the gyro's heading bridges with one step) are compared: the gyro's
turn between them less the course's is the bias's turn plus the two courses' errors,

    (gyro_j - gyro_i) - (course_j - course_i) = b_up (t_j - t_i) + e_j - e_i   (modulo pi),

modulo pi because a chord driven backwards has its course pi off its heading (so it counts
turned by pi; which chords those are is told afterwards, for the note, from the heading's
offset from the gyro's with the bias's turn removed: pi off the others', as most of a drive is
forward). The pairs' sum over their time is b_up; along a chain of consecutive pairs it
telescopes to the chain's ends' course errors. The gate is GATE_MADS robust sigmas of the
pairs' errors in angle, the bias's turn at their median rate taken out (the courses' errors do
not grow with a pair's gap); the 1-sigma is the attitude fit's: the blocks' scatter, at least
the chains' ends' course noise over the head's length (the scatter alone without sigma_xy_m).
Its HeadBias holds b_up along the up axis, 1-sigma inf across it: the weighing leaves those
axes at zero with the prior's sigma. The heading's process noise is then the up axis's 1-sigma
left where gravity or the orientation stream holds roll and pitch (the other axes' error tilts
the body, which they correct), else the largest. A GPS antenna's lever arm and a skid's
sideslip (the course off the heading while turning) are not modelled: they spoil pairs in
turns, which the gate and the turn check mostly leave out.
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
from ..robust import robust_sigma
from ..rotations import wrap_angle
from . import attitude
from .params import UNLEARNED_OFFSET

Array = NDArray[np.float64]

SEGMENT_S = 1.0  # short enough for the bias's turn in it to be first order, long against 1 kHz
BLOCKS = 8  # consecutive blocks whose biases' scatter gives the fit's sigma
MIN_SEGMENTS = 2 * BLOCKS  # at least this many seconds of reference attitude
REACH_S = 0.5  # a segment's end this far from every reference sample is not covered
GATE_MADS = 8.0  # a segment whose turn off the gyro's is beyond this many robust sigmas: dropped
COURSE_SEGMENT_S = 2.0  # a chord of a GPS track: long enough for its course to be good
MIN_SPEED = 0.2  # m/s: slower, a track's course is its noise and the wheels' scrub
MAX_COURSE_SIGMA = 0.1  # rad (6 deg): a chord's course noisier than this is left out
MAX_TURN = 0.2  # rad: a chord the gyro turns more along is no steady arc (a turn in place)
PAIR_S = 60.0  # s: chords further apart are not compared (the bias's turn between: < pi / 2)


@dataclass(frozen=True)
class HeadBias:
    """The gyro's bias (rad/s, body x y z) learned over `seconds` of the reference before the
    start, and its 1-sigma (rad/s) per body axis; with `axis` (a body unit vector: the world's
    up, for a course), the 1-sigma about the two axes across it (inf: a course does not see
    them) and about it, and `reversing_s` the seconds of chords driven backwards (their
    courses turned by pi)."""

    bias: Array
    sigma: Array
    seconds: float
    axis: Array | None = None
    reversing_s: float = 0.0


def learn(cfg: Mapping[str, Mapping[str, Any]], head: Log) -> HeadBias | None:
    """The bias of the gyro over `head` (the log before the start) against its reference's
    attitude (see the module doc); None without one, or with under MIN_SEGMENTS segments of
    it."""
    ref = head.reference
    if ref is None or ref.quat is None or len(ref.t) < 2:
        return None
    t = head.imu.t
    q_ref = quat.slerp_at(ref.t, ref.quat, t)
    planet = attitude.planet_removed(cfg)
    w = head.imu.gyro @ _r_bi(cfg).T - quat.rotate(quat.conj(q_ref), np.tile(planet, (len(t), 1)))
    theta = 0.5 * (w[1:] + w[:-1]) * np.diff(t)[:, None]  # the step's mid-point rule
    seg = _segments(t, ref.t, SEGMENT_S)
    if seg is None:
        return None
    lo, hi = seg
    # Here: only a run from initial.time_s needs scipy's rotations.
    from scipy.spatial.transform import Rotation

    d_gyro = _products(Rotation.from_rotvec(theta).as_quat(scalar_first=True), lo, hi)
    d_ref = quat.mul(quat.conj(q_ref[lo]), q_ref[hi])
    err = Rotation.from_quat(quat.mul(quat.conj(d_ref), d_gyro), scalar_first=True).as_rotvec()
    span = t[hi] - t[lo]
    # A reference sample far off (a motion-capture flip) spoils the two segments it ends.
    rate = np.linalg.norm(err, axis=1) / span
    mid = float(np.median(rate))
    fine = rate <= mid + GATE_MADS * robust_sigma(rate, mid)
    if fine.sum() < MIN_SEGMENTS:
        return None
    err, span = err[fine], span[fine]
    floor = math.sqrt(2.0) * math.radians(cfg["reference"]["sigma_yaw_deg"]) / span.sum()
    bias, sigma = _fit(err, span, floor)
    return HeadBias(bias, sigma, float(span.sum()))


def learn_course(cfg: Mapping[str, Mapping[str, Any]], head: Log) -> HeadBias | None:
    """The bias of the gyro about the world's up over `head` against its reference's course
    (a ground vehicle driving where it points; see the module doc); None with under
    MIN_SEGMENTS pairs of chords to compare."""
    ref = head.reference
    if ref is None or len(ref.t) < 2:
        return None
    t, r_bi = head.imu.t, _r_bi(cfg)
    # The world's up in the body frame on average (the accelerometer's mean: the motion's
    # accelerations average out over a head), the heading's axis.
    up = r_bi @ head.imu.accel.mean(axis=0)
    if not np.linalg.norm(up) > 0.0:
        return None
    up = up / np.linalg.norm(up)
    # The heading's rate: the body's about up, less the planet's vertical part (its
    # northward part has none along up), integrated by the step's mid-point rule.
    rate = head.imu.gyro @ (r_bi.T @ up) - attitude.planet_removed(cfg)[2]
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
    seg = _segments(t, ref.t, COURSE_SEGMENT_S)
    if seg is None:
        return None
    lo, hi = seg
    ends = np.concatenate([lo, hi])
    xy = np.column_stack([np.interp(t[ends], ref.t, ref.position[:, i]) for i in (0, 1)])
    chord = xy[len(lo) :] - xy[: len(lo)]
    dist, span = np.hypot(chord[:, 0], chord[:, 1]), t[hi] - t[lo]
    sigma = math.sqrt(2.0) * cfg["reference"]["sigma_xy_m"] / np.maximum(dist, 1e-300)
    # The chord's course is the mean of the headings along it (at a steady speed): the
    # gyro's own mean direction over the segment is what it is compared with.
    c = np.concatenate([[0.0], np.cumsum(np.cos(yaw))])
    s = np.concatenate([[0.0], np.cumsum(np.sin(yaw))])
    gyro = yaw[lo] + wrap_angle(np.arctan2(s[hi] - s[lo], c[hi] - c[lo]) - yaw[lo])
    course = np.arctan2(chord[:, 1], chord[:, 0])
    keep = (dist >= MIN_SPEED * span) & (sigma <= MAX_COURSE_SIGMA)
    keep &= np.abs(yaw[hi] - yaw[lo]) <= MAX_TURN
    mid = 0.5 * (t[lo] + t[hi])
    k = np.flatnonzero(keep)
    # Consecutive chords compared: the gyro's turn between them less the course's, the
    # bias's turn plus the two courses' errors (telescoping along a chain of pairs); modulo
    # pi, as a chord driven backwards has its course pi off its heading.
    gap = np.diff(mid[k])
    err = wrap_angle(np.diff(gyro[k]) - np.diff(course[k]), math.pi)
    # Nor across an IMU gap between the two: the gyro's heading bridges it with one
    # mid-point step, and a turn made in it would be the pair's error whole.
    silent = np.concatenate([[0], np.cumsum(np.diff(t) >= 0.5 * COURSE_SEGMENT_S)])
    bridged = silent[lo[k[1:]]] > silent[hi[k[:-1]]]
    pair = np.flatnonzero((gap <= PAIR_S) & ~bridged)
    if len(pair) < MIN_SEGMENTS:
        return None
    # Gated in angle, the bias's turn at the median rate taken out: a rate gate lets a pair
    # far apart through with any error, as the courses' errors do not grow with the gap.
    mid_rate = float(np.median(err[pair] / gap[pair]))
    turn_off = err[pair] - mid_rate * gap[pair]
    mid_off = float(np.median(turn_off))
    pair = pair[np.abs(turn_off - mid_off) <= GATE_MADS * robust_sigma(turn_off, mid_off)]
    if len(pair) < MIN_SEGMENTS:
        return None
    err, span = err[pair, None], gap[pair]
    # Each chain's first and last course are what is left of the courses' errors.
    first = np.concatenate([[True], np.diff(pair) > 1])
    last = np.concatenate([np.diff(pair) > 1, [True]])
    ends_var = (sigma[k[pair[first]]] ** 2).sum() + (sigma[k[pair[last] + 1]] ** 2).sum()
    bias, fit_sigma = _fit(err, span, math.sqrt(ends_var) / span.sum())
    # The heading's offset from the gyro's, the bias's turn taken out: one constant going
    # forward (most of the time), pi off it backwards.
    off = wrap_angle(course[k] - gyro[k] + bias[0] * mid[k])
    back = (
        np.abs(wrap_angle(off - math.atan2(np.sin(off).sum(), np.cos(off).sum()))) > 0.5 * math.pi
    )
    across = np.array([np.inf, np.inf, fit_sigma[0]])
    reversing_s = float((t[hi] - t[lo])[k[back]].sum())
    return HeadBias(bias[0] * up, across, float(span.sum()), up, reversing_s)


def _r_bi(cfg: Mapping[str, Mapping[str, Any]]) -> Array:
    """The IMU's mounting (IMU to body), as the step rotates each sample."""
    prm = np.zeros(P.SIZE)
    attitude.fill_imu_params(prm, cfg)
    return prm[P.R_BI : P.R_BI + 9].reshape(3, 3) if prm[P.IMU_ON] > 0.0 else np.eye(3)


def _segments(
    t: Array, ref_t: Array, length: float
) -> tuple[NDArray[np.intp], NDArray[np.intp]] | None:
    """The IMU sample indices (lo, hi) of each `length` s segment of the head the reference
    covers: both ends near a reference sample and no IMU gap of half a segment inside; None
    with under MIN_SEGMENTS of them."""
    edges = np.unique(np.searchsorted(t, np.arange(t[0], t[-1], length)))
    edges = edges[edges < len(t) - 1]
    if len(edges) < 2:
        return None
    lo, hi = edges[:-1], edges[1:]
    k = np.clip(np.searchsorted(ref_t, t[edges]), 1, len(ref_t) - 1)
    near = np.minimum(np.abs(ref_t[k] - t[edges]), np.abs(ref_t[k - 1] - t[edges])) <= REACH_S
    # Up to hi[-1]: reduceat runs its last segment to the end of what it is given.
    widest = np.maximum.reduceat(np.diff(t)[: hi[-1]], lo)
    ok = near[:-1] & near[1:] & (widest < 0.5 * length)
    if ok.sum() < MIN_SEGMENTS:
        return None
    return lo[ok], hi[ok]


def _fit(err: Array, span: Array, floor: float) -> tuple[Array, Array]:
    """The bias (per column of err, the segments' turns off the reference's over their spans)
    and its 1-sigma: the scatter of BLOCKS consecutive blocks' biases over sqrt(BLOCKS), at
    least floor."""
    bias = err.sum(axis=0) / span.sum()
    parts = np.array_split(np.arange(len(span)), BLOCKS)
    blocks = np.array([err[p].sum(axis=0) / span[p].sum() for p in parts])
    sigma = blocks.std(axis=0, ddof=1) / math.sqrt(BLOCKS)
    return bias, np.maximum(sigma, floor)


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
    whole log's head (`learn`, or `learn_course` for a ground vehicle's reference without an
    attitude) in the state `learned` (a fresh one when the online calibration learned nothing)
    for `initial_state`, the configuration whose heading process noise carries its error, and
    the note saying so ('' and everything unchanged otherwise)."""
    t0 = cfg["initial"]["time_s"]
    ref = whole.reference
    if not (math.isfinite(t0) and t0 > whole.t_start and cfg["attitude"]["estimate_gyro_bias"]):
        return cfg, learned, ""
    if ref is None or not (ref.t[0] < t0):
        return cfg, learned, ""
    course = ref.quat is None
    if course and cfg["motion"]["model"] == "holonomic":
        note = (
            "gyro bias: the reference before initial.time_s has no attitude, and a holonomic "
            "vehicle's course is not its heading (motion.model), so no bias is carried into "
            "the run"
        )
        return cfg, learned, note
    try:
        head = whole.before(t0)
    except InputError:  # a stream the head needs has no sample before t0: no head to learn on
        return cfg, learned, ""
    fit = learn_course(cfg, head) if course else learn(cfg, head)
    if fit is None:
        what = (
            f"pairs of {COURSE_SEGMENT_S:g} s chords of the reference's course (no attitude; "
            f"forward at {MIN_SPEED:g} m/s or more, course 1-sigma "
            f"{math.degrees(MAX_COURSE_SIGMA):.0f} deg or less)"
            if course
            else "s of the reference's attitude"
        )
        note = (
            f"gyro bias: under {MIN_SEGMENTS} {what} before initial.time_s, so no bias is "
            "carried into the run"
        )
        return cfg, learned, note
    # The fit weighed against the offset the run assumes of a gyro before it (the prior):
    # a head that says little carries little.
    offset = cfg["noise"]["gyro_offset_sigma"]
    prior = UNLEARNED_OFFSET if math.isnan(offset) else offset
    bias, left, heading = _weighed(fit, prior)
    # A course's heading axis alone is learned: the others' error, the prior's, tilts the
    # body, which gravity or the orientation stream holds; else it is the heading's too.
    held = cfg["attitude"]["roll_pitch_source"] in ("gravity", "orientation")
    carried_sigma = heading if fit.axis is not None and held else float(left.max())
    st = np.zeros(S.SIZE) if learned is None else learned.copy()
    st[S.BIAS : S.BIAS + 3] = bias
    st[S.BIAS_CARRIED] = fit.seconds
    # What is left of the bias is one error for the whole run, not one that decorrelates in
    # gyro_offset_correlation_s: as that Gauss-Markov error (white of density^2 2 tau
    # sigma^2, params) with tau half the run, its variance is the constant's, sigma^2 T^2, at
    # the run's end and above it before.
    run_s = whole.t_end - t0
    tau = max(cfg["noise"]["gyro_offset_correlation_s"], 0.5 * run_s)
    cfg = cfg.replace(
        {"noise": {"gyro_offset_carried_sigma": carried_sigma, "gyro_offset_correlation_s": tau}}
    )
    deg = np.degrees(bias)
    if fit.axis is None:
        source, about, fit_sigma = "attitude", "", fit.sigma.max()
    else:
        u = fit.axis
        source, fit_sigma = "course", fit.sigma[2]
        about = (
            f" (no attitude: about the body's up, x {u[0]:+.3f} y {u[1]:+.3f} z {u[2]:+.3f}, "
            f"alone; none about the other axes, at the prior's 1-sigma; {fit.reversing_s:.0f} "
            "s of it reversing, its course turned by pi)"
        )
    note = (
        f"gyro bias carried from {fit.seconds:.0f} s of the reference's {source} before "
        f"initial.time_s{about}: x {deg[0]:+.4f}, y {deg[1]:+.4f}, z {deg[2]:+.4f} deg/s (the "
        f"fit's 1-sigma {np.degrees(fit_sigma):.2g} deg/s weighed against the prior "
        f"{math.degrees(prior):.2g} deg/s; noise.gyro_offset_carried_sigma = "
        f"{carried_sigma:.3g} rad/s for what is left, one error over the run's {run_s:.0f} s: "
        f"noise.gyro_offset_correlation_s = {tau:.0f})"
    )
    return cfg, st, note


def _weighed(fit: HeadBias, prior: float) -> tuple[Array, Array, float]:
    """The bias carried (body x y z, rad/s): the fit weighed against the prior about zero,
    gain = prior^2 / (prior^2 + sigma^2) per axis of the fit (the body's, or across and
    about a course's axis); its 1-sigma left per body axis; that about the heading's axis."""
    gain = prior**2 / np.maximum(prior**2 + fit.sigma**2, 1e-300)
    if fit.axis is None:
        left = np.sqrt(gain) * fit.sigma
        return gain * fit.bias, left, float(left.max())
    u = fit.axis
    across = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    across /= np.linalg.norm(across)
    frame = np.array([across, np.cross(u, across), u])  # rows: across, across, the axis
    seen = np.isfinite(fit.sigma)
    left_f = np.full(3, prior)  # what the course does not see: the prior's
    left_f[seen] = np.sqrt(gain[seen]) * fit.sigma[seen]
    bias = frame.T @ (gain * (frame @ fit.bias))
    return bias, np.sqrt(frame.T**2 @ left_f**2), float(left_f[2])


def carry(learned: Array, st: Array) -> None:
    """The bias `carried` put in `learned` into the start's state st (none when it carried
    none: the online calibration's head run keeps its own)."""
    if learned[S.BIAS_CARRIED] > 0.0:
        st[S.BIAS : S.BIAS + 3] = learned[S.BIAS : S.BIAS + 3]
        st[S.BIAS_CARRIED] = learned[S.BIAS_CARRIED]
