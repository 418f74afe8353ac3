"""Knowing that the vehicle is parked (paper section 2.2): from the log, the wheels or the IMU.

The verdict `st[S_STATIONARY]` drives the rate clamp, the gyro-bias average, the stationary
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

from ._kernel import kernel
from .state import (
    P_STAT_ACC_VAR,
    P_STAT_ENTER_S,
    P_STAT_FLOW,
    P_STAT_GYRO,
    P_STAT_GYRO_VAR,
    P_STAT_SOURCE,
    P_STAT_TAU,
    P_STAT_USE_FLOW,
    P_STAT_WHEEL,
    S_BIAS,
    S_COND_T0,
    S_EMA_A,
    S_EMA_A2,
    S_EMA_G,
    S_EMA_G2,
    S_EMA_INIT,
    S_FLOW_RAW_SPEED,
    S_HAS_FLOW,
    S_HAS_LOG_STAT,
    S_HAS_WHEELS,
    S_MOVED,
    S_STAT_T0,
    S_STATIONARY,
    S_STATIONARY_LOG,
    S_T_IMU,
    S_WHEELS_STILL,
)

Array = NDArray[np.float64]

SOURCE_AUTO, SOURCE_LOG, SOURCE_WHEELS, SOURCE_IMU = 0.0, 1.0, 2.0, 3.0
_SOURCES = {"auto": SOURCE_AUTO, "log": SOURCE_LOG, "wheels": SOURCE_WHEELS, "imu": SOURCE_IMU}


def fill_params(prm: Array, cfg: Mapping[str, Mapping[str, Any]]) -> None:
    """Write the `[stationary]` settings into the estimator's parameter vector."""
    c = cfg["stationary"]
    prm[P_STAT_SOURCE] = _SOURCES[c["source"]]
    prm[P_STAT_TAU] = c["time_constant_s"]
    prm[P_STAT_GYRO] = c["gyro_threshold"]
    prm[P_STAT_GYRO_VAR] = c["gyro_std_threshold"] ** 2
    prm[P_STAT_ACC_VAR] = c["accel_std_threshold"] ** 2
    prm[P_STAT_USE_FLOW] = 1.0 if c["use_flow"] else 0.0
    prm[P_STAT_FLOW] = c["flow_threshold"]
    prm[P_STAT_WHEEL] = c["wheel_threshold"]
    prm[P_STAT_ENTER_S] = c["enter_s"]


@kernel(inline=True)
def _ema(st: Array, o: int, x: float, k: float) -> None:
    st[o] += k * (x - st[o])


@kernel(inline=True)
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
    k = 1.0 if st[S_EMA_INIT] == 0.0 else dt / (prm[P_STAT_TAU] + dt)
    st[S_EMA_INIT] = 1.0
    _ema(st, S_EMA_G, gx, k)
    _ema(st, S_EMA_G + 1, gy, k)
    _ema(st, S_EMA_G + 2, gz, k)
    _ema(st, S_EMA_G2, gx * gx, k)
    _ema(st, S_EMA_G2 + 1, gy * gy, k)
    _ema(st, S_EMA_G2 + 2, gz * gz, k)
    _ema(st, S_EMA_A, ax, k)
    _ema(st, S_EMA_A + 1, ay, k)
    _ema(st, S_EMA_A + 2, az, k)
    _ema(st, S_EMA_A2, ax * ax, k)
    _ema(st, S_EMA_A2 + 1, ay * ay, k)
    _ema(st, S_EMA_A2 + 2, az * az, k)


@kernel(inline=True)
def _not_rotating(st: Array, prm: Array) -> bool:
    for i in range(3):
        if abs(st[S_EMA_G + i] - st[S_BIAS + i]) > prm[P_STAT_GYRO]:
            return False
    return True


@kernel(inline=True)
def _imu_still(st: Array, prm: Array) -> bool:
    # The flow speed first: while driving it decides at once (the common case, and cheap).
    if prm[P_STAT_USE_FLOW] > 0.0 and st[S_HAS_FLOW] > 0.0:
        if st[S_FLOW_RAW_SPEED] > prm[P_STAT_FLOW]:
            return False
    if not _not_rotating(st, prm):
        return False
    for i in range(3):
        m = st[S_EMA_G + i]
        if st[S_EMA_G2 + i] - m * m > prm[P_STAT_GYRO_VAR]:
            return False
        ma = st[S_EMA_A + i]
        if st[S_EMA_A2 + i] - ma * ma > prm[P_STAT_ACC_VAR]:
            return False
    return True


@kernel(inline=True)
def update(st: Array, prm: Array, t: float) -> None:
    """Re-decide `st[S_STATIONARY]` at time t; track when the current stop began."""
    src = prm[P_STAT_SOURCE]
    if src == SOURCE_AUTO:
        if st[S_HAS_LOG_STAT] > 0.0:
            src = SOURCE_LOG
        elif st[S_HAS_WHEELS] > 0.0:
            src = SOURCE_WHEELS
        else:
            src = SOURCE_IMU
    was = st[S_STATIONARY] > 0.0
    if src == SOURCE_LOG:
        now = st[S_STATIONARY_LOG] > 0.0
    else:
        # A slow skid-steer turn in place barely moves the wheels: wheels also need the gyro.
        if src == SOURCE_WHEELS:
            cond = st[S_WHEELS_STILL] > 0.0 and _not_rotating(st, prm)
        else:
            cond = _imu_still(st, prm)
        if not cond:
            st[S_COND_T0] = math.nan
            now = False
        else:
            if math.isnan(st[S_COND_T0]):
                st[S_COND_T0] = t
            now = t - st[S_COND_T0] >= prm[P_STAT_ENTER_S]
    if now and not was:
        st[S_STAT_T0] = t
    elif was and not now:
        st[S_STAT_T0] = math.nan
        st[S_MOVED] = 1.0
    st[S_STATIONARY] = 1.0 if now else 0.0


@kernel(inline=True)
def on_wheels(st: Array, prm: Array, t: float, d: Array) -> None:
    """Record whether every wheel (NaN-padded payload, m/s) is below the threshold."""
    still = True
    for i in range(len(d)):
        if not math.isnan(d[i]) and abs(d[i]) > prm[P_STAT_WHEEL]:
            still = False
    st[S_WHEELS_STILL] = 1.0 if still else 0.0
    st[S_HAS_WHEELS] = 1.0
    update(st, prm, max(t, st[S_T_IMU]))


@kernel(inline=True)
def on_log_flag(st: Array, prm: Array, t: float, flag: float) -> None:
    st[S_STATIONARY_LOG] = flag
    st[S_HAS_LOG_STAT] = 1.0
    update(st, prm, t)
