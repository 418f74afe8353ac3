"""Online scale calibration (paper section 2.3): learn s(h) while driving.

Every window (3 s), a battery of trust heuristics decides whether the wheel odometry was good
(all wheels agree with the mean and on direction, speed above the noise floor, small yaw rate,
level enough, adequate flow quality, not stationary). An accepted window adds a point (mean
height, flow speed / wheel speed). A recursive locally weighted linear least squares over
height gives the scale at the current height: fixed-memory sufficient statistics per height
bin (1 cm), forgotten exponentially over moving time so the scale follows surface changes, and
a Gaussian kernel over bins at query time, cached per bin centre until the data change. Where
the kernel-weighted count of local points is too small there is no local fit (NaN) and
`scale` falls back to the manual curve.

Compiled per-sample code called from `odometry.step`, so streaming and batch replay give
identical numbers; its state is the `ONLINE_*` fields of the state vector (`state`), the open
window's accumulators at `WIN_*` offsets and each closed window's verdict at `REC_*` offsets.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import parameters as P
from .. import state as S
from .._kernel import kernel

Array = NDArray[np.float64]

# Window verdicts, in the order the heuristics are tested (the first failing one is reported).
REASONS = (
    "accepted",
    "no flow or wheel data",
    "stationary",
    "below noise floor",
    "wheels disagree on direction",
    "wheel speeds disagree",
    "yaw rate",
    "slope",
    "flow quality",
    "flow and wheels disagree on direction",
    "implausible scale",
)
(
    R_OK,
    R_NO_DATA,
    R_STATIONARY,
    R_NOISE_FLOOR,
    R_DIRECTION,
    R_WHEELS,
    R_YAW,
    R_SLOPE,
    R_QUALITY,
    R_FLOW_DIRECTION,
    R_IMPLAUSIBLE,
) = range(len(REASONS))
YAW_LOWPASS_S = 0.2  # time constant of the yaw-rate low-pass: gyro noise off, a 1 s turn on
RIDGE = 0.2  # slope prior: heights spread much less than RIDGE * bandwidth fit a local constant
KERNEL_REACH = 4.0  # bandwidths: bins farther than this carry under exp(-8) of the weight
PLAUSIBLE = (1.0 / 3.0, 3.0)  # a window's flow/wheel ratio outside this is a fault, not a scale


@kernel()
def _reset_window(st: Array, t0: float, stationary: float) -> None:
    w = S.ONLINE_WIN
    for i in range(S.WIN_SIZE):
        st[w + i] = 0.0
    st[w + S.WIN_STARTED] = 1.0
    st[w + S.WIN_T0] = t0
    st[w + S.WIN_QMIN] = np.inf
    st[w + S.WIN_WMIN] = np.inf
    st[w + S.WIN_STAT] = stationary


@kernel()
def _forget(st: Array, prm: Array, dt: float) -> None:
    lam = math.exp(-dt / prm[P.ONLINE_MEMORY])
    if lam >= 1.0:
        return
    for j in range(S.ONLINE_BINS):
        b = S.ONLINE_STATS + S.BIN_SIZE * j
        if st[b + S.BIN_W] == 0.0:
            continue
        for i in range(S.BIN_N):
            st[b + i] *= lam * lam if i == S.BIN_W2 else lam
    st[S.ONLINE_VER] += 1.0


@kernel()
def _learn(st: Array, prm: Array, h: float, s: float) -> None:
    j = min(max(int(h / prm[P.ONLINE_BIN]), 0), S.ONLINE_BINS - 1)
    b = S.ONLINE_STATS + S.BIN_SIZE * j
    st[b + S.BIN_W] += 1.0
    st[b + S.BIN_W2] += 1.0
    st[b + S.BIN_H] += h
    st[b + S.BIN_HH] += h * h
    st[b + S.BIN_S] += s
    st[b + S.BIN_HS] += h * s
    st[b + S.BIN_SS] += s * s
    st[b + S.BIN_N] += 1.0
    st[S.ONLINE_VER] += 1.0


@kernel()
def _close_window(st: Array, prm: Array, t0: float, t1: float) -> None:
    w = S.ONLINE_WIN
    nf, nw = st[w + S.WIN_NF], st[w + S.WIN_NW]
    h = st[w + S.WIN_SH] / nf if nf > 0 else np.nan
    vf = st[w + S.WIN_SF] / nf if nf > 0 else np.nan
    vw = st[w + S.WIN_SW] / nw if nw > 0 else np.nan
    s = vf / vw if nf > 0 and nw > 0 and vw != 0.0 else np.nan
    floor = prm[P.ONLINE_NOISE_FLOOR]
    if nf == 0 or nw == 0:
        reason = R_NO_DATA
    elif st[w + S.WIN_STAT] > 0.0:
        reason = R_STATIONARY
    elif st[w + S.WIN_WMIN] < floor:
        reason = R_NOISE_FLOOR
    elif st[w + S.WIN_NMIX] > 0 or (st[w + S.WIN_NPOS] > 0 and st[w + S.WIN_NNEG] > 0):
        reason = R_DIRECTION
    elif st[w + S.WIN_DEV] > prm[P.ONLINE_WHEEL_TOL]:
        reason = R_WHEELS
    elif st[w + S.WIN_YAW] > prm[P.ONLINE_MAX_YAW]:
        reason = R_YAW
    elif st[w + S.WIN_PITCH] > prm[P.ONLINE_MAX_PITCH]:
        reason = R_SLOPE
    elif st[w + S.WIN_QMIN] < prm[P.ONLINE_MIN_QUALITY]:
        reason = R_QUALITY
    elif not s > 0.0:
        reason = R_FLOW_DIRECTION
    elif s < PLAUSIBLE[0] or s > PLAUSIBLE[1]:
        reason = R_IMPLAUSIBLE
    else:
        reason = R_OK
    # Forget over moving time only (a parked vehicle keeps its calibration), and only when a
    # new point arrives: without new evidence the old points remain the best estimate.
    if reason != R_NO_DATA and reason != R_STATIONARY and reason != R_NOISE_FLOOR:
        st[S.ONLINE_FORGET_DT] += t1 - t0
    if reason == R_OK:
        _forget(st, prm, st[S.ONLINE_FORGET_DT])
        st[S.ONLINE_FORGET_DT] = 0.0
        _learn(st, prm, h, s)
    r = S.ONLINE_LAST
    st[r + S.REC_T_START] = t0
    st[r + S.REC_T_END] = t1
    st[r + S.REC_HEIGHT] = h
    st[r + S.REC_WHEEL_SPEED] = vw
    st[r + S.REC_FLOW_SPEED] = vf
    st[r + S.REC_SCALE] = s
    st[r + S.REC_ACCEPTED] = 1.0 if reason == R_OK else 0.0
    st[r + S.REC_REASON] = reason
    st[S.ONLINE_NWIN] += 1.0


@kernel(inline=True)
def advance(st: Array, prm: Array, t: float) -> None:
    """Before a sample at time t (s) is processed: close the open window when t is past its end.

    The window's verdict goes to st[S.ONLINE_LAST:] and st[S.ONLINE_NWIN] counts up; windows are
    consecutive [t0, t0 + window) from the first sample on, empty ones are skipped.
    """
    if prm[P.ONLINE_ON] <= 0.0:
        return
    w = S.ONLINE_WIN
    stationary = st[S.STATIONARY]
    if st[w + S.WIN_STARTED] == 0.0:
        _reset_window(st, t, stationary)
        return
    # The verdict held since the previous sample belongs to the window that is ending.
    st[w + S.WIN_STAT] = max(st[w + S.WIN_STAT], stationary)
    t0 = st[w + S.WIN_T0]
    length = prm[P.ONLINE_WINDOW]
    if t < t0 + length:
        return
    _close_window(st, prm, t0, t0 + length)
    # At least one window on: t0 + length may round to t while (t - t0) / length is under 1
    # (t0 = 126.7 s, 6 s windows), and the same window would close again at every sample.
    _reset_window(st, t0 + length * max(math.floor((t - t0) / length), 1.0), stationary)


@kernel(inline=True)
def on_imu(st: Array, prm: Array, t: float, wz: float) -> None:
    """IMU sample at t (s), body yaw rate wz (rad/s); call before the attitude update."""
    if prm[P.ONLINE_ON] <= 0.0:
        return
    if st[S.HAS_IMU] > 0.0:
        dt = t - st[S.T_IMU]
        st[S.ONLINE_YAW_LP] += dt / (YAW_LOWPASS_S + dt) * (wz - st[S.ONLINE_YAW_LP])
    else:
        st[S.ONLINE_YAW_LP] = wz
    a = S.ONLINE_WIN + S.WIN_YAW
    st[a] = max(st[a], abs(st[S.ONLINE_YAW_LP]))
    # sin(pitch) = -R[2, 0] of the body-to-world rotation.
    r20 = 2.0 * (st[S.Q + 1] * st[S.Q + 3] - st[S.Q] * st[S.Q + 2])
    a = S.ONLINE_WIN + S.WIN_PITCH
    st[a] = max(st[a], abs(r20))


@kernel()
def on_wheels(st: Array, prm: Array, d: Array) -> None:
    """Wheel sample: speeds d (m/s, NaN-padded); st[S.WHEEL_SPEED] already holds their mean
    over the ground (divided by 1 + base slip)."""
    if prm[P.ONLINE_ON] <= 0.0:
        return
    w = S.ONLINE_WIN
    m = st[S.WHEEL_SPEED]  # ground speed: the wheels' mean corrected for their base slip
    raw = m * (1.0 + prm[P.WHEEL_SLIP])
    scale = max(abs(raw), prm[P.ONLINE_NOISE_FLOOR], 1e-9)
    dev = 0.0
    npos = 0
    nneg = 0
    n = 0
    for i in range(S.EVENT_WIDTH):
        if math.isnan(d[i]):
            continue
        n += 1
        dev = max(dev, abs(d[i] - raw) / scale)
        if d[i] > 0.0:
            npos += 1
        elif d[i] < 0.0:
            nneg += 1
    if npos == n:
        st[w + S.WIN_NPOS] += 1.0
    elif nneg == n:
        st[w + S.WIN_NNEG] += 1.0
    else:
        st[w + S.WIN_NMIX] += 1.0
    st[w + S.WIN_NW] += 1.0
    st[w + S.WIN_SW] += m
    st[w + S.WIN_DEV] = max(st[w + S.WIN_DEV], dev)
    st[w + S.WIN_WMIN] = min(st[w + S.WIN_WMIN], abs(m))


@kernel(inline=True)
def on_flow(st: Array, prm: Array, raw_speed: float, height: float, quality: float) -> None:
    """Flow sample used by the estimator: its unscaled signed speed (m/s), height (m), quality."""
    if prm[P.ONLINE_ON] <= 0.0:
        return
    w = S.ONLINE_WIN
    st[w + S.WIN_NF] += 1.0
    st[w + S.WIN_SF] += raw_speed
    st[w + S.WIN_SH] += height
    if not math.isnan(quality):
        st[w + S.WIN_QMIN] = min(st[w + S.WIN_QMIN], quality)


@kernel(inline=True)
def on_flow_dropped(st: Array, prm: Array, quality: float) -> None:
    """A flow sample dropped for low quality still counts against its window's quality."""
    if prm[P.ONLINE_ON] > 0.0:
        st[S.ONLINE_WIN + S.WIN_QMIN] = min(st[S.ONLINE_WIN + S.WIN_QMIN], quality)


@kernel()
def local_fit(st: Array, prm: Array, h0: float) -> tuple[float, float, float]:
    """Locally weighted linear least squares of the learned points at height h0 (m).

    Returns (scale, its variance, kernel-weighted count of local points); scale is NaN when
    the count is below P.ONLINE_MIN_POINTS. The count ignores forgetting (it says whether the
    height is covered); the fit weighs each point by its decayed memory times the kernel, and
    its variance is the sandwich estimate of the intercept with the local residual variance.
    """
    bw = prm[P.ONLINE_BW]
    dh = prm[P.ONLINE_BIN]
    jc = int(h0 / dh)
    reach = int(KERNEL_REACH * bw / dh) + 1
    count = sk = s1 = s2 = ss = s1s = sss = sk2 = 0.0
    for j in range(max(jc - reach, 0), min(jc + reach, S.ONLINE_BINS - 1) + 1):
        b = S.ONLINE_STATS + S.BIN_SIZE * j
        wj = st[b + S.BIN_W]
        if st[b + S.BIN_N] == 0.0 or wj < 1e-250:
            continue
        hj = st[b + S.BIN_H]
        u = (hj / wj - h0) / bw
        k = math.exp(-0.5 * u * u)
        count += k * st[b + S.BIN_N]
        sk += k * wj
        s1 += k * (hj - h0 * wj)
        s2 += k * (st[b + S.BIN_HH] - 2.0 * h0 * hj + h0 * h0 * wj)
        ss += k * st[b + S.BIN_S]
        s1s += k * (st[b + S.BIN_HS] - h0 * st[b + S.BIN_S])
        sss += k * st[b + S.BIN_SS]
        sk2 += k * k * st[b + S.BIN_W2]
    if not count >= prm[P.ONLINE_MIN_POINTS] or not sk > 1e-250 * count:
        return np.nan, np.nan, count
    s2r = s2 + sk * (RIDGE * bw) ** 2
    det = sk * s2r - s1 * s1
    a = (s2r * ss - s1 * s1s) / det
    b1 = (sk * s1s - s1 * ss) / det
    rss = sss - 2.0 * a * ss - 2.0 * b1 * s1s + a * a * sk + 2.0 * a * b1 * s1 + b1 * b1 * s2
    neff = sk * sk / sk2
    sigma2 = max(rss, 0.0) / sk * neff / max(neff - 2.0, 1.0)
    return a, sigma2 * (s2r / det) * (sk2 / sk), count


@kernel()
def centre_fit(st: Array, prm: Array, j: int) -> tuple[float, float]:
    """`local_fit` at the centre of height bin j, cached until the learned data change:
    (scale, variance), scale NaN where the centre has too few local points."""
    c = S.ONLINE_CACHE + 3 * j
    if st[c] != st[S.ONLINE_VER] + 1.0:
        s, var, _ = local_fit(st, prm, (j + 0.5) * prm[P.ONLINE_BIN])
        st[c] = st[S.ONLINE_VER] + 1.0
        st[c + 1] = s
        st[c + 2] = var
    return st[c + 1], st[c + 2]


def fill_params(prm: Array, cfg: Mapping[str, Mapping[str, Any]]) -> None:
    """Write the `[online]` settings into the parameter vector; the windows are collected when
    the flow is the speed source and the scale is online or batch."""
    sp, on = cfg["speed"], cfg["online"]
    learn = sp["scale"] in ("online", "batch") and sp["source"] == "flow"
    prm[P.ONLINE_ON] = 1.0 if learn else 0.0
    prm[P.ONLINE_WINDOW] = on["window_s"]
    prm[P.ONLINE_WHEEL_TOL] = on["wheel_tolerance"]
    prm[P.ONLINE_NOISE_FLOOR] = on["noise_floor"]
    prm[P.ONLINE_MAX_YAW] = on["max_yaw_rate"]
    prm[P.ONLINE_MAX_PITCH] = math.sin(min(on["max_pitch"], math.pi / 2))
    prm[P.ONLINE_BW] = on["bandwidth_m"]
    prm[P.ONLINE_MIN_POINTS] = on["min_points"]
    prm[P.ONLINE_MIN_QUALITY] = on["min_quality"]
    prm[P.ONLINE_MEMORY] = on["memory_s"]
    prm[P.ONLINE_BIN] = on["height_max_m"] / S.ONLINE_BINS


# ---- window verdicts ----------------------------------------------------------------------


@dataclass(frozen=True)
class Windows:
    """Every closed window's verdict: columns of `state.WINDOW_COLUMNS` (reason as a REASONS
    index)."""

    records: Array  # (N, S.REC_SIZE)

    def __len__(self) -> int:
        return len(self.records)

    def column(self, name: str) -> Array:
        return self.records[:, S.WINDOW_COLUMNS.index(name)]

    @property
    def accepted(self) -> NDArray[np.bool_]:
        return self.column("accepted") > 0.5

    @property
    def reasons(self) -> list[str]:
        return [REASONS[int(r)] for r in self.column("reason")]

    def columns(self) -> dict[str, Any]:
        """The table of `calibration_windows.csv`: t_start, t_end, height, wheel_speed,
        flow_speed, scale, accepted (0/1), reason (text)."""
        cols: dict[str, Any] = {n: self.column(n) for n in S.WINDOW_COLUMNS[:-2]}
        cols["accepted"] = self.accepted.astype(np.int64)
        cols["reason"] = np.array(self.reasons, dtype=object)
        return cols


def empty_windows() -> Windows:
    return Windows(np.empty((0, S.REC_SIZE)))
