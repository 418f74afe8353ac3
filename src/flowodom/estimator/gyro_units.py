"""The gyro's unit checked against the accelerometer (docs/gaps.md, "A gyro in deg/s").

A gyro logged in deg/s but read as rad/s turns the attitude 57.3 times too fast; on a slow
vehicle its readings stay within any plausible rate, so only consistency can tell. Over
windows of `WINDOW_S` the compiled step compares how far the gyro-only attitude (`S.QG`: the
gyro integrated, no gravity correction) turned the direction of gravity in the body with how
far the accelerometer's windowed mean (`S.EMA_A`) saw it turn: the changes of gravity's body x
and y components, each centred (a residual gyro bias turns it by the same amount in every
window), their root-mean-square ratio. Both read the same tilt, so it is about 1 (the
accelerometer's extra noise lowers it: 0.2 to 1.9 on the real and simulated logs, drones
included, whose accelerometer follows thrust rather than gravity); a gyro in deg/s gives about
57. Windows the vehicle ends stationary in are left out (the rate clamp holds the gyro still).
Over `RATIO` with at least `MIN_WINDOWS` windows it is a warning, not a refusal. On a vehicle
whose tilt never changes (a ground robot on a level floor, a simulated log with an exact
accelerometer) both turns are noise, and the accelerometer's can be 0: its turn counts as at
least `MIN_TURN` a window, so that a gyro's noise alone never reads as deg/s.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .. import state as S
from .._kernel import kernel
from ..numfmt import sig

Array = NDArray[np.float64]

WINDOW_S = 2.0  # s
RATIO = 10.0  # a ratio over this looks like deg/s (57.3 times rad/s)
MIN_WINDOWS = 10
MIN_ACCEL = 1.0  # m/s^2: a smaller specific force (free fall, a jump) shows no gravity
# rms turn of gravity's direction per window (rad, 0.06 deg): below any real accelerometer's
# windowed noise (a deg/s gyro's noise turns it 57 times its own, 0.01-0.1 rad on MEMS).
MIN_TURN = 1e-3


@kernel()
def _start(st: Array, t: float, ax: float, ay: float, n: float) -> None:
    w, x, y, z = st[S.QG], st[S.QG + 1], st[S.QG + 2], st[S.QG + 3]
    st[S.UNIT_T0] = t
    st[S.UNIT_G0] = 2.0 * (x * z - w * y)  # the world's up in the body: R^T e_z
    st[S.UNIT_G0 + 1] = 2.0 * (y * z + w * x)
    st[S.UNIT_A0] = ax / n
    st[S.UNIT_A0 + 1] = ay / n


@kernel()
def on_imu(st: Array, t: float) -> None:
    """After an IMU sample at time t (s) has updated the attitude and the window statistics:
    close the open window when it is WINDOW_S long, add its changes to the sums, open the
    next."""
    if t - st[S.UNIT_T0] < WINDOW_S:  # most samples (NaN: no window open, one opens)
        return
    ax, ay, az = st[S.EMA_A], st[S.EMA_A + 1], st[S.EMA_A + 2]
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if not n > MIN_ACCEL:
        st[S.UNIT_T0] = math.nan
        return
    if math.isnan(st[S.UNIT_T0]):
        _start(st, t, ax, ay, n)
        return
    if st[S.STATIONARY] == 0.0:
        w, x, y, z = st[S.QG], st[S.QG + 1], st[S.QG + 2], st[S.QG + 3]
        dg0 = 2.0 * (x * z - w * y) - st[S.UNIT_G0]
        dg1 = 2.0 * (y * z + w * x) - st[S.UNIT_G0 + 1]
        da0 = ax / n - st[S.UNIT_A0]
        da1 = ay / n - st[S.UNIT_A0 + 1]
        s = S.UNIT_SUM
        st[s] += 1.0
        st[s + 1] += dg0
        st[s + 2] += dg1
        st[s + 3] += dg0 * dg0
        st[s + 4] += dg1 * dg1
        st[s + 5] += da0
        st[s + 6] += da1
        st[s + 7] += da0 * da0
        st[s + 8] += da1 * da1
    _start(st, t, ax, ay, n)


def ratio(st: Array) -> tuple[float, int]:
    """The gyro's turn of gravity over the accelerometer's (root-mean-square, centred) in
    state `st`, and the number of windows it is over (NaN with fewer than two)."""
    s = st[S.UNIT_SUM : S.UNIT_SUM + 9]
    n = int(s[0])
    if n < 2:
        return math.nan, n
    var_g = s[3] + s[4] - (s[1] ** 2 + s[2] ** 2) / n
    var_a = max(s[7] + s[8] - (s[5] ** 2 + s[6] ** 2) / n, n * MIN_TURN**2)
    return float(np.sqrt(max(var_g, 0.0) / var_a)), n


def warnings(st: Array) -> tuple[str, ...]:
    """One message when the gyro turns gravity RATIO times as far as the accelerometer shows."""
    r, n = ratio(st)
    if n < MIN_WINDOWS or not r > RATIO:
        return ()
    return (
        f"imu: over {n} windows of {sig(WINDOW_S)} s the gyro turned the direction of gravity "
        f"{sig(r)} times as far as the accelerometer saw it turn (about 1 when both are right): "
        "looks like deg/s (57.3 times rad/s); check the gyro's unit, the run used it as rad/s",
    )
