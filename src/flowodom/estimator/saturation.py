"""Clipped IMU axes (`[imu] clip_*`, docs/gaps.md "Clipped IMU"): found in the compiled step,
reported, and paid for in the attitude covariance.

A sensor at the end of its range reads one value, its full scale, for as long as the true
value lies beyond it. An axis (gyro or accelerometer, in the IMU's own frame) is clipped while

- its reading is at or beyond the configured full scale (`gyro_range_rad_s`,
  `accel_range_m_s2`; unknown by default), or
- it has read the same value for `clip_run` consecutive samples or more, that value is the
  highest or lowest the axis has read (after it first changed), at least `MIN_GYRO` /
  `MIN_ACCEL` in size, and the IMU's other axes changed in at least half of those samples (a
  live, noisy sensor with one axis pinned; exact synthetic data, where nothing changes,
  is not clipped).

While a gyro axis is clipped the true rate is at least the clipped value c and unknown beyond
it: its excess is modelled, as an IMU gap's rate is (`gaps`), as an unknown constant over the
span, of 1-sigma `clip_excess` |c|, so the attitude variance about that axis (in the world)
grows by (clip_excess c T)^2 over a span of T s (the interval before its first reading
included), at most an angle lost on the circle. A clipped accelerometer only biases the tilt
filter's slow gravity reference; it is reported, not modelled. Every span is counted and the
first `MAX_RECORDS` and the longest kept in the state, so batch, chunks, `Odometer` and live
give the same warnings; each pose made after a clipped reading has the `gap` bit
`gaps.GAP_CLIP`.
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
from .gaps import GAP_CLIP, LOST_VAR

Array = NDArray[np.float64]

# Smallest readings a clipped axis can have: below these an axis sitting on one value is a
# quantised sensor at rest, not one at its full scale (MEMS gyros start at 125 deg/s = 2.2
# rad/s, accelerometers at 2 g).
MIN_GYRO = 0.05  # rad/s
MIN_ACCEL = 2.5  # m/s^2
MAX_RECORDS = (S.CLIP_NCHG - S.CLIP_REC) // 4
_AXES = ("gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z")
_UNITS = ("rad/s", "rad/s", "rad/s", "m/s^2", "m/s^2", "m/s^2")


def fill_params(prm: Array, cfg: Mapping[str, Mapping[str, Any]]) -> None:
    """Write `[imu]`'s clipping keys into the estimator's parameter vector."""
    imu = cfg["imu"]
    prm[P.CLIP_RUN] = imu["clip_run"]
    prm[P.CLIP_GYRO_RANGE] = imu["gyro_range_rad_s"]
    prm[P.CLIP_ACCEL_RANGE] = imu["accel_range_m_s2"]
    prm[P.CLIP_EXCESS] = imu["clip_excess"]


@kernel()
def _put(st: Array, o: int, axis: int, t0: float, t1: float, value: float) -> None:
    st[o] = axis + 1.0
    st[o + 1] = t0
    st[o + 2] = t1
    st[o + 3] = value


@kernel()
def _record(st: Array, axis: int, t0: float, t1: float, value: float) -> None:
    n = int(st[S.CLIP_COUNT])
    if n < MAX_RECORDS:
        _put(st, S.CLIP_REC + 4 * n, axis, t0, t1, value)
    if st[S.CLIP_LONG] == 0.0 or t1 - t0 > st[S.CLIP_LONG + 2] - st[S.CLIP_LONG + 1]:
        _put(st, S.CLIP_LONG, axis, t0, t1, value)
    st[S.CLIP_COUNT] = n + 1.0


@kernel()
def _end(st: Array, i: int) -> None:
    """Close axis i's clipped span at its last reading's time (the last IMU sample's)."""
    if st[S.CLIP_ON + i] > 0.0:
        _record(st, i, st[S.CLIP_T0 + i], st[S.T_IMU], st[S.CLIP_LAST + i])
        st[S.CLIP_ON + i] = 0.0
        if i < S.IMU_ACCEL:
            st[S.CLIP_VAR + i] = 0.0


@kernel()
def _changed(st: Array, i: int, v: float) -> None:
    """Axis i reads a new value v: a run of one, the axis's extremes updated."""
    st[S.CLIP_LAST + i] = v
    st[S.CLIP_LEN + i] = 1.0
    if not v <= st[S.CLIP_HI + i]:
        st[S.CLIP_HI + i] = v
    if not v >= st[S.CLIP_LO + i]:
        st[S.CLIP_LO + i] = v


@kernel()
def _clipped(st: Array, prm: Array, i: int, v: float) -> bool:
    gyro = i < S.IMU_ACCEL
    if abs(v) >= prm[P.CLIP_GYRO_RANGE if gyro else P.CLIP_ACCEL_RANGE]:
        return True
    n = st[S.CLIP_LEN + i]
    if n < prm[P.CLIP_RUN] or abs(v) < (MIN_GYRO if gyro else MIN_ACCEL):
        return False
    if v != st[S.CLIP_HI + i] and v != st[S.CLIP_LO + i]:
        return False
    return 2.0 * (st[S.CLIP_NCHG] - st[S.CLIP_CHG0 + i]) >= n - 1.0


@kernel()
def _grow(st: Array, prm: Array, i: int, t: float) -> None:
    """Grow the attitude variance about gyro axis i (in the world) to (clip_excess c T)^2 for
    its span of T s so far, what was added for the span before subtracted."""
    s = prm[P.CLIP_EXCESS] * st[S.CLIP_LAST + i]
    span = t - st[S.CLIP_T0 + i]
    var = min(s * s * span * span, LOST_VAR)
    inc = var - st[S.CLIP_VAR + i]
    if not inc > 0.0:
        return
    st[S.CLIP_VAR + i] = var
    # The axis in the body (the IMU's mounting), then in the world: u = q (R_BI e_i) q*.
    if prm[P.IMU_ON] > 0.0:
        bx, by, bz = prm[P.R_BI + i], prm[P.R_BI + 3 + i], prm[P.R_BI + 6 + i]
    else:
        bx, by, bz = 1.0 if i == 0 else 0.0, 1.0 if i == 1 else 0.0, 1.0 if i == 2 else 0.0
    w, x, y, z = st[S.Q], st[S.Q + 1], st[S.Q + 2], st[S.Q + 3]
    tx, ty, tz = 2.0 * (y * bz - z * by), 2.0 * (z * bx - x * bz), 2.0 * (x * by - y * bx)
    u0 = bx + w * tx + (y * tz - z * ty)
    u1 = by + w * ty + (z * tx - x * tz)
    u2 = bz + w * tz + (x * ty - y * tx)
    c = S.COV + 21  # the attitude block: rows and columns 3 to 5
    u = (u0, u1, u2)
    for a in range(3):
        for b in range(3):
            st[c + 6 * a + b] += inc * u[a] * u[b]


@kernel()
def _follow(st: Array, prm: Array, t: float, d: Array, k: int) -> None:
    """`on_imu` in full from axis k on (the axes before it changed, and are followed
    already): every axis's run of equal readings, the clipped spans begun and ended, the
    attitude variance grown for the clipped gyro axes."""
    if st[S.HAS_IMU] == 0.0:
        # The first sample, or the first after a split: every run starts afresh.
        for i in range(S.IMU_AXES):
            _end(st, i)
            st[S.CLIP_LAST + i] = d[i]
            st[S.CLIP_LEN + i] = 1.0
            st[S.CLIP_HI + i] = math.nan
            st[S.CLIP_LO + i] = math.nan
        st[S.CLIP_TPREV] = t
        st[S.CLIP_SLOW] = 0.0
        return
    changed = 1.0 if k > 0 else 0.0
    for i in range(k, S.IMU_AXES):
        v = d[i]
        # A span found by the full scale lasts while the readings stay beyond it, equal or not
        # (a part whose real range is wider than the one configured reads on past it).
        over = abs(v) >= prm[P.CLIP_GYRO_RANGE if i < S.IMU_ACCEL else P.CLIP_ACCEL_RANGE]
        going = st[S.CLIP_ON + i] > 0.0 and over
        if v != st[S.CLIP_LAST + i]:
            changed = 1.0
            if not going:
                _end(st, i)
            _changed(st, i, v)
        else:
            st[S.CLIP_LEN + i] += 1.0
            if st[S.CLIP_LEN + i] == 2.0 and not going:
                # The run began at the previous sample: the mid-point rule integrates its
                # reading from the one before; the other axes' changes count from there on.
                st[S.CLIP_T0 + i] = st[S.CLIP_TPREV]
                st[S.CLIP_CHG0 + i] = st[S.CLIP_NCHG]
    st[S.CLIP_NCHG] += changed
    st[S.CLIP_TPREV] = st[S.T_IMU]
    slow = 0.0
    for i in range(S.IMU_AXES):
        if st[S.CLIP_ON + i] == 0.0 and _clipped(st, prm, i, d[i]):
            st[S.CLIP_ON + i] = 1.0
            if st[S.CLIP_LEN + i] == 1.0:
                st[S.CLIP_T0 + i] = st[S.T_IMU]  # at the full scale from its first reading
        if st[S.CLIP_ON + i] > 0.0:
            st[S.GAP_FLAGS] = float(int(st[S.GAP_FLAGS]) | GAP_CLIP)
            if i < S.IMU_ACCEL:
                _grow(st, prm, i, t)
            slow = 1.0
        elif st[S.CLIP_LEN + i] > 1.0:
            slow = 1.0
    st[S.CLIP_SLOW] = slow


@kernel()
def on_imu(st: Array, prm: Array, t: float, d: Array) -> None:
    """An IMU sample at time t (s), payload d (gyro rad/s, accel m/s^2, the IMU's frame), before
    anything else uses it: follow each axis's run of equal readings, record the clipped spans
    that end, mark the next pose and grow the attitude variance for the clipped gyro axes."""
    # Nearly every sample of a live sensor changes every axis, none at its full scale, while
    # no run is going on: that is all done here, and the rest (`_follow`, with its records
    # and growth) stays out of the inner loop.
    if st[S.CLIP_SLOW] > 0.0 or st[S.HAS_IMU] == 0.0:
        _follow(st, prm, t, d, 0)
        return
    g, a = prm[P.CLIP_GYRO_RANGE], prm[P.CLIP_ACCEL_RANGE]
    for i in range(S.IMU_AXES):
        v = d[i]
        if v == st[S.CLIP_LAST + i] or abs(v) >= (g if i < S.IMU_ACCEL else a):
            _follow(st, prm, t, d, i)
            return
        _changed(st, i, v)
    st[S.CLIP_NCHG] += 1.0
    st[S.CLIP_TPREV] = st[S.T_IMU]


def _describe(rec: Array) -> str:
    i = int(rec[0]) - 1
    text = (
        f"imu: {_AXES[i]} clipped at {sig(rec[3])} {_UNITS[i]} from t = {rec[1]:.6g} to "
        f"{rec[2]:.6g} s ({sig(rec[2] - rec[1])} s)"
    )
    if i < S.IMU_ACCEL:
        return text + ": the rate beyond it unknown, the attitude covariance grown"
    return text + ": the tilt from gravity is off while it lasts (not in the covariance)"


def warnings(st: Array) -> tuple[str, ...]:
    """The clipped spans recorded in state `st` and those still going on, one message each
    (the first MAX_RECORDS, then how many more and the longest)."""
    recs = [st[S.CLIP_REC + 4 * k : S.CLIP_REC + 4 * k + 4] for k in range(MAX_RECORDS)]
    n = int(st[S.CLIP_COUNT])
    shown = recs[: min(n, MAX_RECORDS)]
    longest = st[S.CLIP_LONG : S.CLIP_LONG + 4].copy()
    for i in range(S.IMU_AXES):
        if st[S.CLIP_ON + i] > 0.0:
            rec = np.array([i + 1.0, st[S.CLIP_T0 + i], st[S.T_IMU], st[S.CLIP_LAST + i]])
            if len(shown) < MAX_RECORDS:
                shown.append(rec)
            if longest[0] == 0.0 or rec[2] - rec[1] > longest[2] - longest[1]:
                longest = rec
            n += 1
    out = [_describe(rec) for rec in shown]
    if n > len(shown):
        out.append(f"{n - len(shown)} more clipped IMU spans; the longest: {_describe(longest)}")
    return tuple(out)
