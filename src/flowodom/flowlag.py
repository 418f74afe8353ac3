"""How late an angular flow sensor's samples are stamped, from the log itself.

An angular sensor's flow carries the body's rotation (`axes`): the lag at which the
band-passed flow best follows the band-passed gyro is how much later than the motion it
shows each sample is stamped. A PX4Flow's is about 150 ms (its own averaging and the
autopilot's queue), which no log states; left in, it turns every manoeuvre's rotation
compensation into a spurious translation (quad122a: +24 % of distance travelled, +13 % with it
taken out). `check-axes` reports the lag; a run adds it to `[flow] time_offset_s`
(`[flow] lag_from_gyro`) when the evidence is clear, from the first `SPAN_S` of the log, which
a day-long log's first chunk holds too.

Both sides are compared as interval means over each flow sample's integration interval
(`flow_intervals`), band-passed (differences of centred moving averages) so that neither slow
translation nor the counts' quantisation noise masks the rotation.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from .config import Config
from .log import Log
from .numfmt import sig

Array = NDArray[np.float64]

# The lag is searched over +-MAX_S in steps of STEP_S (s).
MAX_S = 0.5
STEP_S = 0.005
# A lag counts when its correlation is this many times the correlation without one.
EVIDENCE = 1.25
# The rotation band: moving averages over these lengths (s).
BAND_S = (0.05, 0.5)
# A run estimates the lag from this much of the log's start (s): 30 s gave the same lag to
# 5 ms as the whole flight on both PX4Flow flights.
SPAN_S = 30.0
# The seconds of a log's start the lag is found in: its flow's first SPAN_S and the IMU
# around them (what a chunked run's head holds).
HEAD_S = SPAN_S + 2.0 * MAX_S + 1.0
# A lag smaller than this (s) is not applied: a stamp's own jitter.
MIN_S = 0.01
# A run applies a lag only where the correlation at it is at least MIN_CORR and RUN_EVIDENCE
# times the correlation at none, and the gyro's band-passed rate has MIN_ROTATION rms
# (rad/s): with little rotation the best lag is noise, often at the edge of the search. Over
# the first 30 s the PX4Flow flights' lags score 0.82 and 3.0-4.8 times none; the 14
# Crazyflie flights' (whose flow is on time: 0 over the whole flights) at most 1.67 times.
MIN_CORR = 0.5
RUN_EVIDENCE = 2.0
MIN_ROTATION = 0.02


class LagFit(NamedTuple):
    """A lag found (s; 0 when none beat no lag by EVIDENCE, NaN when too few samples), the
    correlation at it and at no lag."""

    lag_s: float
    corr: float
    corr_at_zero: float


def integral(t: Array, x: Array) -> Array:
    """The trapezoid integral of x(t) from t[0], at every t."""
    steps = 0.5 * (x[1:] + x[:-1]) * np.diff(t)[:, None]
    return np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(steps, axis=0)])


def window_mean(t: Array, cum: Array, lo: Array, hi: Array) -> Array:
    """Mean of x over each [lo, hi] from its integral `cum` at times t."""
    at = [
        np.column_stack([np.interp(b, t, cum[:, i]) for i in range(cum.shape[1])]) for b in (lo, hi)
    ]
    return (at[1] - at[0]) / (hi - lo)[:, None]


def flow_intervals(tf: Array, integration: str) -> tuple[Array, Array]:
    """Each flow sample's interval [lo, hi] (s): with `[flow] integration = interval` the time
    since the previous sample (the sample is stamped at its end); otherwise (a rate at its
    stamp, or an integrated rate stamped at its middle, as the ULog and autopilot readers
    stamp it) halfway to each neighbour. The first sample's lo is extrapolated."""
    d = np.diff(tf)
    d0 = d[0] if len(d) else 0.0
    if integration == "interval":
        return np.concatenate([[tf[0] - d0], tf[:-1]]), tf.copy()
    mid = 0.5 * (tf[1:] + tf[:-1])
    return np.concatenate([[tf[0] - 0.5 * d0], mid]), np.concatenate(
        [mid, [tf[-1] + 0.5 * d[-1] if len(d) else tf[-1]]]
    )


def bandpass(x: Array, n_lo: int, n_hi: int) -> Array:
    """Moving average over n_lo samples minus one over n_hi: keeps rotation, drops slow
    translation and the count quantisation noise."""
    # Here, not at the top: scipy.ndimage's import (0.3-0.5 s) would slow every run, and only
    # an angular flow sensor's lag search filters.
    from scipy.ndimage import uniform_filter1d

    return uniform_filter1d(x, size=n_lo, axis=0, mode="nearest") - uniform_filter1d(
        x, size=n_hi, axis=0, mode="nearest"
    )


def band_of(tf: Array, band_s: tuple[float, float] = BAND_S) -> Callable[[Array], Array]:
    """The rotation band-pass for flow sampled at times tf."""
    step = float(np.median(np.diff(tf))) if len(tf) > 1 else 1.0
    n_lo, n_hi = (max(1, int(round(b / step))) for b in band_s)
    return lambda x: bandpass(x, n_lo, max(n_hi, n_lo + 2))


def correlation(a: Array, b: Array) -> float:
    """Pearson correlation of two series (0 when either is constant)."""
    sa, sb = float(np.std(a)), float(np.std(b))
    return float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb)) if sa > 0 and sb > 0 else 0.0


def flow_lag(
    log: Log, integration: str, band_s: tuple[float, float] = BAND_S, span_s: float = math.inf
) -> LagFit:
    """How late (s) the angular flow's rotation comes after the gyro's, whatever the mounting,
    over the first `span_s` of the flow: the lag that maximises the correlation of the
    band-passed flow x and y with the body rates x and y (either pairing, either sign)
    averaged over each interval moved that much earlier, in steps of STEP_S over +-MAX_S,
    refined by a parabola; the correlation there and at no lag."""
    f, imu = log.flow, log.imu
    keep = f.t <= f.t[0] + span_s
    tf, v = f.t[keep], f.v[keep]
    if len(tf) < 20:
        return LagFit(math.nan, math.nan, math.nan)
    t = imu.t[imu.t <= tf[-1] + 2.0 * MAX_S]
    cum = integral(t, imu.gyro[: len(t)])
    lo, hi = flow_intervals(tf, integration)
    band = band_of(tf, band_s)
    flow_hp = band(v)
    lags = np.arange(-MAX_S, MAX_S + 0.5 * STEP_S, STEP_S)
    ok = (lo - MAX_S >= t[0]) & (hi + MAX_S <= t[-1])
    if ok.sum() < 20:
        return LagFit(math.nan, math.nan, math.nan)
    scores = np.empty(len(lags))
    for k, d in enumerate(lags):
        g = band(window_mean(t, cum, lo - d, hi - d)[:, :2])[ok]
        c = [[abs(correlation(flow_hp[ok, i], g[:, j])) for j in (0, 1)] for i in (0, 1)]
        scores[k] = 0.5 * max(c[0][0] + c[1][1], c[0][1] + c[1][0])
    k = int(np.argmax(scores))
    zero = float(scores[len(lags) // 2])
    # A lag that barely beats none is the noise of a weakly rotating log: none.
    if not scores[k] > EVIDENCE * zero:
        return LagFit(0.0, zero, zero)
    lag = float(lags[k])
    if 0 < k < len(lags) - 1:
        a, b, c2 = scores[k - 1], scores[k], scores[k + 1]
        if a - 2 * b + c2 < 0:
            lag += 0.5 * STEP_S * (a - c2) / (a - 2 * b + c2)
    return LagFit(lag, float(scores[k]), zero)


def _rotation(log: Log) -> float:
    """The rms (rad/s) of the band-passed body rate x and y over the first SPAN_S."""
    imu = log.imu
    keep = imu.t <= log.flow.t[0] + SPAN_S
    if keep.sum() < 3:
        return 0.0
    w = band_of(imu.t[keep])(imu.gyro[keep, :2])
    return float(np.sqrt(np.mean(w**2)))


# The lag search's results by what it reads (the first seconds of the flow, moved by its
# offset, and of the IMU; the integration): a report, `compare` and `tune` run one log many
# times (each search 0.3 s of a 43 s flight's 0.4 s run). Keyed by content, not by the log
# object, so that a log whose arrays were changed in place is searched again; the oldest go
# beyond MEMO_SIZE.
MEMO_SIZE = 64
_SEARCHED: dict[bytes, tuple[LagFit, float]] = {}


def _head_digest(log: Log, integration: str) -> bytes:
    """A digest of what `flow_lag` and `_rotation` read of `log` (a second beyond it)."""
    f, imu = log.flow, log.imu
    t0 = f.t[0] if len(f.t) else 0.0
    n_flow = int(np.searchsorted(f.t, t0 + SPAN_S + 1.0, side="right"))
    n_imu = int(np.searchsorted(imu.t, t0 + SPAN_S + 2.0 * MAX_S + 1.0, side="right"))
    h = hashlib.blake2b(repr((integration, f.kind, n_flow, n_imu)).encode(), digest_size=20)
    for a in (f.t[:n_flow], f.v[:n_flow], imu.t[:n_imu], imu.gyro[:n_imu]):
        h.update(np.ascontiguousarray(a).data)
    return h.digest()


def _search(log: Log, integration: str) -> tuple[LagFit, float]:
    """`flow_lag` over the first SPAN_S of `log`'s flow (moved by its offset already) and the
    band-passed rotation there (`_rotation`), once per content."""
    key = _head_digest(log, integration)
    found = _SEARCHED.get(key)
    if found is None:
        found = (flow_lag(log, integration, span_s=SPAN_S), _rotation(log))
        while len(_SEARCHED) >= MEMO_SIZE:
            _SEARCHED.pop(next(iter(_SEARCHED)))
        _SEARCHED[key] = found
    return found


def timed(cfg: Config, log: Log) -> tuple[Config, Log, str]:
    """The configuration with `[flow] time_offset_s` as a run applies it (the configured
    offset, plus with `[flow] lag_from_gyro` the lag the log's own angular flow shows behind
    the gyro over its first SPAN_S, when clear: at least MIN_S, inside the search, with
    MIN_CORR, RUN_EVIDENCE and MIN_ROTATION), the log with its flow
    moved by it (`Log.flow_shifted`), and the note saying what was found ('' for nothing)."""
    offset = float(cfg["flow"]["time_offset_s"])
    shifted = log.flow_shifted(offset)
    if not cfg["flow"]["lag_from_gyro"] or log.flow.kind != "angular":
        return cfg, shifted, ""
    (lag, corr, zero), rotation = _search(shifted, str(cfg["flow"]["integration"]))
    inside = MIN_S <= abs(lag) < MAX_S - STEP_S  # the edge of the search is no peak
    clear = corr >= MIN_CORR and corr >= RUN_EVIDENCE * zero
    if not (inside and clear and rotation >= MIN_ROTATION):
        return cfg, shifted, ""
    total = round(offset + lag, 4)
    note = (
        f"flow timing: the flow's rotation follows the gyro's {sig(lag * 1e3, 3)} ms late "
        f"(correlation {corr:.2f}, {zero:.2f} at none, over the first {SPAN_S:g} s), so "
        "flow.time_offset_s = "
        f"{total:g} s ({offset:g} configured); flow.lag_from_gyro = false keeps the "
        "configured offset"
    )
    return cfg.replace({"flow": {"time_offset_s": total}}), log.flow_shifted(total), note
