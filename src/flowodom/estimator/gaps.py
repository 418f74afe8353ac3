"""Gaps in the IMU and flow streams (`[gaps]`, docs/gaps.md): found, reported, and paid for in
the covariance by what was not measured.

A stream's silence longer than `max_imu_s` / `max_flow_s` (between its consecutive samples; for
flow, between usable samples) is a gap. The estimator extrapolates over it (the attitude at the
rate held, the position along the velocity interpolated by the trapezoid rule, or at the velocity
after it with `[flow] integration = interval`) and its
covariance grows besides the noise it always integrates, by what the missing stream would have
measured, modelled as an unknown constant departure over the gap of length T:

- IMU: the mean angular rate's departure from the one held, 1-sigma `rate_sigma` per axis, so
  each attitude variance grows by (rate_sigma T)^2 (at most pi^2 / 3, an angle known only to
  lie on the circle), as the gap goes on (flow samples in it show it) and in full once the
  IMU is back;
- flow: the mean velocity's departure from the one extrapolated, 1-sigma `speed_sigma` per axis,
  so each position variance grows by (speed_sigma T)^2 (at the sample that ends the gap, or
  `Odometer.pose_at` within it).

The IMU is silent before its first sample too, from the first flow sample used (`T_BEGIN`):
the poses made before an IMU that starts late are extrapolated as over any gap. (A flow that
starts late is none: the trajectory starts at its first sample.) An IMU silent over `split_s`
while the flow goes on (it started late, stopped early, or its times are in another unit) is
a split at the flow sample that finds it so, not only at the IMU sample that ends it.

A gap over `split_s` is a split: with `on_split = error` the sample that ends it is refused
(`refuse`: `step` leaves the state untouched and says so in `GAP_STOP`); with `restart` the
attitude and position are held across it (nothing is known of the motion) and the covariance
grows as above. Every gap is counted and the first `MAX_RECORDS` and the longest kept in the
state, so batch and streaming give the same warnings; each pose made over a gap has its `gap`
bits.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import parameters as P
from .. import state as S
from .._kernel import kernel
from ..numfmt import sig

Array = NDArray[np.float64]

# The trajectory's `gap` column: bits of what the pose was extrapolated over.
GAP_IMU = 1  # the IMU was silent (a gap ended since the last pose, or one is going on)
GAP_FLOW = 2  # the flow was silent since the last pose
GAP_SPLIT = 4  # one of them was a split: dead reckoning restarted
GAP_CLIP = 8  # an IMU axis was clipped (saturation) since the last pose
LOST_VAR = math.pi**2 / 3.0  # rad^2: a uniformly unknown angle's variance
MAX_RECORDS = (S.GAP_STOP - S.GAP_REC) // 4
_LIMIT_KEY = ("max_imu_s", "max_flow_s")


def fill_params(prm: Array, cfg: Mapping[str, Mapping[str, Any]]) -> None:
    """Write `[gaps]` into the estimator's parameter vector."""
    g = cfg["gaps"]
    prm[P.GAP_MAX_IMU] = g["max_imu_s"]
    prm[P.GAP_MAX_FLOW] = g["max_flow_s"]
    prm[P.GAP_SPLIT] = g["split_s"]
    prm[P.GAP_RESTART] = 1.0 if g["on_split"] == "restart" else 0.0
    prm[P.GAP_RATE_VAR] = g["rate_sigma"] ** 2
    prm[P.GAP_SPEED_VAR] = g["speed_sigma"] ** 2


@kernel()
def _record(st: Array, kind: int, t0: float, gap: float, split: bool) -> None:
    n = int(st[S.GAP_N])
    if n < MAX_RECORDS:
        o = S.GAP_REC + 4 * n
    elif gap > st[S.GAP_LONG + 2]:
        o = S.GAP_LONG
    else:
        o = -1
    if o >= 0:
        st[o] = kind + 1.0
        st[o + 1] = t0
        st[o + 2] = gap
        st[o + 3] = 1.0 if split else 0.0
    if n < MAX_RECORDS and gap > st[S.GAP_LONG + 2]:
        for i in range(4):
            st[S.GAP_LONG + i] = st[o + i]
    st[S.GAP_N] = n + 1.0


@kernel()
def imu_silence(st: Array, t: float) -> tuple[float, float]:
    """How long the IMU has been silent at time t (s) and since when: its last sample, or
    before its first the first flow sample used (NaN before both: no silence)."""
    t0 = st[S.T_IMU] if st[S.HAS_IMU] > 0.0 else st[S.T_BEGIN]
    return t - t0, t0


@kernel()
def imu_growth(st: Array, prm: Array, t: float) -> None:
    """Grow the attitude variance for the IMU's silence up to time t (s): to (rate_sigma T)^2
    for a silence of T s over max_imu_s, what was added before for it subtracted."""
    silence = imu_silence(st, t)[0]
    if not silence > prm[P.GAP_MAX_IMU]:
        return
    # At most the variance of an angle known only to lie on the circle: past it the
    # attitude is lost, and a larger one would only blow up the position's cross terms.
    var = min(prm[P.GAP_RATE_VAR] * silence * silence, LOST_VAR)
    inc = var - st[S.GAP_IMU_VAR]
    if inc > 0.0:
        for i in range(3, 6):
            st[S.COV + 7 * i] += inc
        st[S.GAP_IMU_VAR] = var


@kernel()
def flow_growth(st: Array, prm: Array, dt: float) -> None:
    """Grow the position variance by (speed_sigma dt)^2 when the covariance is propagated over
    a flow silence of dt s over max_flow_s."""
    if st[S.HAS_FLOW] > 0.0 and dt > prm[P.GAP_MAX_FLOW]:
        var = prm[P.GAP_SPEED_VAR] * dt * dt
        for i in range(3):
            st[S.COV + 7 * i] += var


@kernel()
def _gap(st: Array, prm: Array, kind: int, t: float) -> tuple[float, float]:
    """The stream's silence ending at t (s), its start, and 0 when it is no gap."""
    if kind == S.EV_IMU:
        silence, t0 = imu_silence(st, t)
        return (silence if silence > prm[P.GAP_MAX_IMU] else 0.0), t0
    t0 = st[S.T_FLOW]
    return (t - t0 if st[S.HAS_FLOW] > 0.0 and t - t0 > prm[P.GAP_MAX_FLOW] else 0.0), t0


@kernel()
def refuse(kind: int, t: float, d: Array, st: Array, prm: Array) -> bool:
    """Before a sample at time t (s) with payload d: True when it ends a split that
    on_split = error refuses (GAP_STOP says which; the state is otherwise untouched)."""
    if prm[P.GAP_RESTART] > 0.0 or kind > S.EV_FLOW:
        return False
    if kind == S.EV_FLOW and d[S.FLOW_QUALITY] < prm[P.MIN_QUALITY]:
        return False  # dropped: the silence goes on
    gap, t0 = _gap(st, prm, kind, t)
    silent = kind
    if not gap > prm[P.GAP_SPLIT] and kind == S.EV_FLOW:
        # The IMU's silence as this flow sample finds it: one that never ends (it stopped
        # early, or its times are in seconds beside the flow's in ms) is a split too.
        gap, t0 = imu_silence(st, t)
        silent = S.EV_IMU
    if not gap > prm[P.GAP_SPLIT]:
        return False
    st[S.GAP_STOP] = kind + 1.0
    st[S.GAP_STOP + 1] = t0
    st[S.GAP_STOP + 2] = gap
    st[S.GAP_STOP + 3] = silent + 1.0
    return True


@kernel()
def on_sample(kind: int, t: float, st: Array, prm: Array) -> None:
    """An IMU sample, or a flow sample about to be used, at time t (s): record the gap it ends,
    mark the next pose, grow the attitude for the IMU's silence, and at a split make the
    attitude (IMU) or the position (flow) start afresh, held across it."""
    if kind == S.EV_FLOW and math.isnan(st[S.T_BEGIN]):
        st[S.T_BEGIN] = t
    gap, t0 = _gap(st, prm, kind, t)
    if gap == 0.0:
        return
    split = gap > prm[P.GAP_SPLIT]
    _record(st, kind, t0, gap, split)
    bit = GAP_IMU if kind == S.EV_IMU else GAP_FLOW
    st[S.GAP_FLAGS] = float(int(st[S.GAP_FLAGS]) | bit | (GAP_SPLIT if split else 0))
    if kind == S.EV_IMU:
        imu_growth(st, prm, t)
        if split:
            st[S.HAS_IMU] = 0.0  # the next IMU sample starts the attitude afresh: held
    elif split:
        st[S.GAP_HOLD] = 1.0


@kernel()
def row_flags(st: Array, prm: Array, t: float) -> float:
    """The `gap` bits of a pose at time t (s): gaps ended since the last pose, and the IMU's
    silence when it goes on."""
    bits = int(st[S.GAP_FLAGS])
    if imu_silence(st, t)[0] > prm[P.GAP_MAX_IMU]:
        bits |= GAP_IMU
    return float(bits)


def _describe(rec: Array, prm: Array) -> str:
    kind = int(rec[0]) - 1
    text = f"{S.EV_NAMES[kind]}: gap of {sig(rec[2])} s from t = {rec[1]:.6g} s"
    if rec[3] > 0.0:
        return (
            text + f" (over gaps.split_s = {sig(prm[P.GAP_SPLIT])} s): dead reckoning "
            "restarted, the covariance grown"
        )
    limit = prm[P.GAP_MAX_IMU if kind == S.EV_IMU else P.GAP_MAX_FLOW]
    return (
        text + f" (over gaps.{_LIMIT_KEY[kind]} = {sig(limit)} s): extrapolated, the "
        "covariance grown"
    )


def warnings(st: Array, prm: Array) -> tuple[str, ...]:
    """The gaps recorded in state `st`, one message each (the first MAX_RECORDS, then how many
    more and the longest), and an IMU that fell silent before the flow's last sample."""
    n = int(st[S.GAP_N])
    recs = st[S.GAP_REC : S.GAP_REC + 4 * min(n, MAX_RECORDS)].reshape(-1, 4)
    out = [_describe(rec, prm) for rec in recs]
    if n > MAX_RECORDS:
        longest = _describe(st[S.GAP_LONG : S.GAP_LONG + 4], prm)
        out.append(f"{n - MAX_RECORDS} more gaps; the longest: {longest}")
    silent = st[S.T_FLOW] - st[S.T_IMU]
    if st[S.HAS_IMU] > 0.0 and st[S.HAS_FLOW] > 0.0 and silent > prm[P.GAP_MAX_IMU]:
        out.append(
            f"imu: no sample after t = {st[S.T_IMU]:.6g} s, {sig(silent)} s before the last "
            "flow sample: the attitude is extrapolated, its covariance grown"
        )
    return tuple(out)


def refused(st: Array, prm: Array) -> tuple[str, float, str] | None:
    """The split `refuse` refused (on_split = error): the stream's name, the time (s) of the
    sample that ends it, and the message; None when none was."""
    if st[S.GAP_STOP] == 0.0:
        return None
    name = S.EV_NAMES[int(st[S.GAP_STOP]) - 1]
    t0, gap = float(st[S.GAP_STOP + 1]), float(st[S.GAP_STOP + 2])
    if int(st[S.GAP_STOP + 3]) - 1 != int(st[S.GAP_STOP]) - 1:
        if st[S.HAS_IMU] > 0.0 and math.isnan(st[S.T_BEGIN]):
            # Read in chunks, the streams' ends are known only here: say what `run` would.
            message = (
                f"the imu ends at t = {t0:.6g} s, before the flow's first sample at "
                f"{t0 + gap:.6g} s: they do not overlap in time (different clocks or different "
                "recordings)"
            )
            return name, t0 + gap, message
        since = "its last sample" if st[S.HAS_IMU] > 0.0 else "the first flow sample"
        message = (
            f"imu: no sample from {since} at t = {t0:.6g} s to the flow's at {t0 + gap:.6g} s, "
            f"{sig(gap)} s over gaps.split_s = {sig(prm[P.GAP_SPLIT])} s (an IMU that started "
            "late or stopped early, or times in another unit: ms beside s?); set "
            "gaps.on_split = 'restart' to dead-reckon on with the attitude's covariance grown"
        )
        return name, t0 + gap, message
    message = (
        f"{name} time {t0 + gap:.6g} s follows {t0:.6g} s: a gap of {sig(gap)} s over "
        f"gaps.split_s = {sig(prm[P.GAP_SPLIT])} s (a time jump or a restarted logger); set "
        "gaps.on_split = 'restart' to dead-reckon across it with the covariance grown"
    )
    return name, t0 + gap, message
