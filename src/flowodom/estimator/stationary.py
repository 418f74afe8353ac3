"""Knowing that the vehicle is parked (paper section 2.2): from the log, the wheels or the IMU.

The verdict `st[S.STATIONARY]` drives the rate clamp, the gyro-bias average, the stationary
tilt reset and (calibration) the speed clamp. The IMU test uses exponentially weighted window
statistics (time constant `time_constant_s`): per axis, the bias-free mean rate and the rate
and acceleration standard deviations must stay below their thresholds for `enter_s` seconds;
any failure ends the stop at once. An IMU cannot tell parked from smooth straight driving, so
by default the flow speed must also be below its threshold; wheels cannot see a slow turn in
place, so the wheel test also needs the gyro's mean rate below its threshold.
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

Array = NDArray[np.float64]

SOURCE_AUTO, SOURCE_LOG, SOURCE_WHEELS, SOURCE_IMU = 0.0, 1.0, 2.0, 3.0
_SOURCES = {"auto": SOURCE_AUTO, "log": SOURCE_LOG, "wheels": SOURCE_WHEELS, "imu": SOURCE_IMU}


def fill_params(prm: Array, cfg: Mapping[str, Mapping[str, Any]]) -> None:
    """Write the `[stationary]` settings into the estimator's parameter vector."""
    c = cfg["stationary"]
    prm[P.STAT_SOURCE] = _SOURCES[c["source"]]
    prm[P.STAT_TAU] = c["time_constant_s"]
    prm[P.STAT_GYRO] = c["gyro_threshold"]
    prm[P.STAT_GYRO_VAR] = c["gyro_std_threshold"] ** 2
    prm[P.STAT_ACC_VAR] = c["accel_std_threshold"] ** 2
    prm[P.STAT_USE_FLOW] = 1.0 if c["use_flow"] else 0.0
    prm[P.STAT_FLOW] = c["flow_threshold"]
    prm[P.STAT_WHEEL] = c["wheel_threshold"]
    prm[P.STAT_ENTER_S] = c["enter_s"]


@kernel()
def _ema(st: Array, o: int, x: float, k: float) -> None:
    st[o] += k * (x - st[o])


@kernel()
def imu_window(
    st: Array,
    prm: Array,
    dt: float,
    gx: float,
    gy: float,
    gz: float,
    ax: float,
    ay: float,
    az: float,
) -> None:
    """Update the IMU window statistics with one sample (gyro rad/s, accel m/s^2)."""
    # The first sample seeds the means (k = 1), so the variances start at zero.
    # dt / (tau + dt) is 1 - exp(-dt / tau) to first order, without the exponential.
    k = 1.0 if st[S.EMA_INIT] == 0.0 else dt / (prm[P.STAT_TAU] + dt)
    st[S.EMA_INIT] = 1.0
    _ema(st, S.EMA_G, gx, k)
    _ema(st, S.EMA_G + 1, gy, k)
    _ema(st, S.EMA_G + 2, gz, k)
    _ema(st, S.EMA_G2, gx * gx, k)
    _ema(st, S.EMA_G2 + 1, gy * gy, k)
    _ema(st, S.EMA_G2 + 2, gz * gz, k)
    _ema(st, S.EMA_A, ax, k)
    _ema(st, S.EMA_A + 1, ay, k)
    _ema(st, S.EMA_A + 2, az, k)
    _ema(st, S.EMA_A2, ax * ax, k)
    _ema(st, S.EMA_A2 + 1, ay * ay, k)
    _ema(st, S.EMA_A2 + 2, az * az, k)


@kernel()
def _not_rotating(st: Array, prm: Array) -> bool:
    for i in range(3):
        if abs(st[S.EMA_G + i] - st[S.BIAS + i]) > prm[P.STAT_GYRO]:
            return False
    return True


@kernel()
def _imu_still(st: Array, prm: Array) -> bool:
    # The flow speed first: while driving it decides at once (the common case, and cheap).
    if prm[P.STAT_USE_FLOW] > 0.0 and st[S.HAS_FLOW] > 0.0:
        if st[S.FLOW_RAW_SPEED] > prm[P.STAT_FLOW]:
            return False
    if not _not_rotating(st, prm):
        return False
    for i in range(3):
        m = st[S.EMA_G + i]
        if st[S.EMA_G2 + i] - m * m > prm[P.STAT_GYRO_VAR]:
            return False
        ma = st[S.EMA_A + i]
        if st[S.EMA_A2 + i] - ma * ma > prm[P.STAT_ACC_VAR]:
            return False
    return True


@kernel()
def update(st: Array, prm: Array, t: float) -> None:
    """Re-decide `st[S.STATIONARY]` at time t; track when the current stop began."""
    src = prm[P.STAT_SOURCE]
    if src == SOURCE_AUTO:
        if st[S.HAS_LOG_STAT] > 0.0:
            src = SOURCE_LOG
        elif st[S.HAS_WHEELS] > 0.0:
            src = SOURCE_WHEELS
        else:
            src = SOURCE_IMU
    was = st[S.STATIONARY] > 0.0
    if src == SOURCE_LOG:
        now = st[S.STATIONARY_LOG] > 0.0
    else:
        # A slow skid-steer turn in place barely moves the wheels: wheels also need the gyro.
        if src == SOURCE_WHEELS:
            cond = st[S.WHEELS_STILL] > 0.0 and _not_rotating(st, prm)
        else:
            cond = _imu_still(st, prm)
        if not cond:
            st[S.COND_T0] = math.nan
            now = False
        else:
            if math.isnan(st[S.COND_T0]):
                st[S.COND_T0] = t
            now = t - st[S.COND_T0] >= prm[P.STAT_ENTER_S]
    if now and not was:
        st[S.STAT_T0] = t
    elif was and not now:
        st[S.STAT_T0] = math.nan
        st[S.MOVED] = 1.0
    st[S.STATIONARY] = 1.0 if now else 0.0


@kernel()
def on_wheels(st: Array, prm: Array, t: float, d: Array) -> None:
    """Record whether every wheel (NaN-padded payload, m/s) is below the threshold."""
    still = True
    for i in range(len(d)):
        if not math.isnan(d[i]) and abs(d[i]) > prm[P.STAT_WHEEL]:
            still = False
    st[S.WHEELS_STILL] = 1.0 if still else 0.0
    st[S.HAS_WHEELS] = 1.0
    update(st, prm, max(t, st[S.T_IMU]))


@kernel()
def on_log_flag(st: Array, prm: Array, t: float, flag: float) -> None:
    st[S.STATIONARY_LOG] = flag
    st[S.HAS_LOG_STAT] = 1.0
    update(st, prm, t)
