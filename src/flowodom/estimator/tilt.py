"""Gravity tilt (paper section 2.2): the matched complementary Butterworth pair.

Roll and pitch come from two complementary sources: the accelerometer's gravity direction
(right when the attitude changes slowly) and the integrated gyro (right over short times). The
fused angles are gyro + LP(accel - gyro) = LP(accel) + (1 - LP)(gyro): one low-pass over the
accelerometer-minus-gyro difference, so the high-pass half is exactly the complement. While
parked long enough the low-pass is reset to the accelerometer's angles (the paper's stationary
reset). The filter is designed once per (order, cutoff, IMU rate) with scipy.signal and kept
beside the compiled kernel (`cached_design`), so a run imports no scipy.signal.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import parameters as P
from .. import state as S
from .._kernel import kernel, numba_cache_dir
from ..atomic import atomic_path
from ..config import key_error
from ..errors import ConfigError
from ..rotations import euler, fast_atan2, quat_mul_rotvec, set_euler

Array = NDArray[np.float64]


def cached_design(key: str, design: Callable[[], list[list[float]]]) -> list[list[float]]:
    """Numbers designed once (a filter's coefficients), from a JSON file beside the compiled
    kernel (numba's cache directory), keyed by `key` and scipy's version: `design()` runs
    only on a miss. Importing scipy.signal for the design costs ~0.45 s, more than a long
    log's estimation takes."""
    # Where numba keeps the kernel's cache ($NUMBA_CACHE_DIR's when set): a read-only
    # install's package directory is never written.
    home = numba_cache_dir(Path(__file__).parent)
    cache = (home or Path(__file__).parent / "__pycache__") / "designs.json"
    full = f"scipy {metadata.version('scipy')}: {key}"
    try:
        table = json.loads(cache.read_text())
    except (OSError, ValueError):
        table = {}
    if not isinstance(table, dict):
        table = {}  # not ours: start again
    hit = table.get(full)
    if isinstance(hit, list) and all(
        isinstance(row, list) and all(isinstance(x, float) for x in row) for row in hit
    ):
        return hit
    value = design()
    # The newest 32 designs (dicts keep insertion order).
    table = {k: table[k] for k in list(table)[-31:]}
    table[full] = value
    try:
        cache.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(cache) as tmp:
            tmp.write_text(json.dumps(table))
    except OSError:
        pass  # a read-only install designs every time
    return value


def tilt_filter(
    cutoff_hz: float, order: int, rate_hz: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The low-pass half of the matched complementary pair: Butterworth second-order sections
    (scipy's sos layout) and their steady-state initial conditions per unit input
    (`sosfilt_zi`). The high-pass half is exactly 1 - low-pass."""
    # The rate to 6 significant digits (an IMU clock's own error is larger), so every log of
    # one IMU shares the design and its cache entry.
    rate = float(f"{rate_hz:.6g}")
    if not 0.0 < cutoff_hz < 0.5 * rate:
        raise ConfigError(
            "[attitude]",
            f"attitude.tilt_cutoff_hz = {cutoff_hz} must lie in (0, {0.5 * rate:g}) Hz "
            f"for an IMU at {rate:g} Hz",
            key="attitude.tilt_cutoff_hz",
        )
    if not 1 <= order <= 8:
        message = f"attitude.tilt_order = {order} must be 1 to 8"
        raise ConfigError("[attitude]", message, key="attitude.tilt_order")

    def design() -> list[list[float]]:
        from scipy import signal

        sos = signal.butter(order, cutoff_hz, fs=rate, output="sos")
        zi = signal.sosfilt_zi(sos)
        return [[float(x) for x in row] for row in np.column_stack([sos, zi])]

    key = f"butter order {order} cutoff {cutoff_hz!r} Hz at {rate!r} Hz, with zi"
    try:
        table = np.array(cached_design(key, design))
    except (ValueError, np.linalg.LinAlgError):
        table = np.full((1, 8), np.nan)  # scipy could not design it: refused below
    if not np.isfinite(table).all():
        # A cutoff this far below the IMU rate leaves the filter's poles on the unit circle in
        # double precision: its steady state does not exist.
        raise ConfigError(
            "[attitude]",
            f"attitude.tilt_cutoff_hz = {cutoff_hz:g} Hz is too low for an IMU at {rate:g} Hz "
            "(the filter cannot be designed): raise it, or set attitude.imu_rate_hz",
            key="attitude.tilt_cutoff_hz",
        )
    return table[:, :6], table[:, 6:]


def gravity_on(a: Mapping[str, Any]) -> bool:
    """Whether gravity holds roll and pitch for `[attitude]` a: `roll_pitch_source = gravity`,
    or `auto` (no orientation stream chose) with `gravity_tilt`."""
    source = a["roll_pitch_source"]
    return bool(source == "gravity" or (source == "auto" and a["gravity_tilt"]))


def fill_params(prm: Array, cfg: Mapping[str, Mapping[str, Any]], imu_rate_hz: float) -> None:
    """Write the tilt filter's `[attitude]` settings into the parameter vector; imu_rate_hz is
    the nominal IMU rate the filter is designed for. Needs P.GYRO_VAR filled."""
    a = cfg["attitude"]
    if not gravity_on(a):
        return
    try:
        sos, zi = tilt_filter(a["tilt_cutoff_hz"], a["tilt_order"], imu_rate_hz)
    except ConfigError as e:  # named by where its key was set
        raise key_error(cfg, e.key or "attitude.tilt_cutoff_hz", e.message) from None
    prm[P.TILT_ON] = 1.0
    prm[P.TILT_NSEC] = len(sos)
    prm[P.TILT_SOS : P.TILT_SOS + sos.size] = sos.ravel()
    prm[P.TILT_ZI : P.TILT_ZI + zi.size] = zi.ravel()
    prm[P.TILT_RESET_S] = a["tilt_reset_s"]
    # Roll/pitch error: the high-passed gyro random walk (variance about
    # sigma_w^2 / (2 pi fc), one filter time constant) plus the accelerometer's floor.
    prm[P.TILT_VAR] = (
        prm[P.GYRO_VAR] / (2.0 * math.pi * a["tilt_cutoff_hz"])
        + math.radians(a["tilt_sigma_deg"]) ** 2
    )


@kernel()
def _sos_step(st: Array, prm: Array, channel: int, x: float) -> float:
    # Transposed direct form II per section, states (z1, z2) at S.TILT_Z + 8 channel + 2 k.
    for k in range(int(prm[P.TILT_NSEC])):
        c = P.TILT_SOS + 6 * k
        z = S.TILT_Z + 8 * channel + 2 * k
        y = prm[c] * x + st[z]
        st[z] = prm[c + 1] * x - prm[c + 4] * y + st[z + 1]
        st[z + 1] = prm[c + 2] * x - prm[c + 5] * y
        x = y
    return x


@kernel()
def _sos_hold(st: Array, prm: Array, channel: int, x: float) -> None:
    # Steady state for a constant input x: the output is then x exactly.
    for k in range(int(prm[P.TILT_NSEC])):
        z = S.TILT_Z + 8 * channel + 2 * k
        st[z] = prm[P.TILT_ZI + 2 * k] * x
        st[z + 1] = prm[P.TILT_ZI + 2 * k + 1] * x


@kernel()
def update(st: Array, prm: Array, t: float, ax: float, ay: float, az: float, still: bool) -> None:
    """Low-pass the accelerometer-minus-gyro roll and pitch (the complementary pair's shared
    filter): the fused angles are gyro + LP(accel - gyro) = LP(accel) + (1 - LP)(gyro)."""
    # Gravity's direction in the gyro frame, g_b = R_g^T e_z; each difference of angles is one
    # atan2 of the cross and dot products, wrapped to [-pi, pi] by construction.
    w, x, y, z = st[S.QG], st[S.QG + 1], st[S.QG + 2], st[S.QG + 3]
    gx = 2.0 * (x * z - w * y)
    gy = 2.0 * (y * z + w * x)
    gz = 1.0 - 2.0 * (x * x + y * y)
    dr = fast_atan2(ay * gz - az * gy, az * gz + ay * gy)
    ha = math.sqrt(ay * ay + az * az)
    hg = math.sqrt(gy * gy + gz * gz)
    dp = fast_atan2(gx * ha - ax * hg, ha * hg + ax * gx)
    if still:
        st[S.TILT_SUM] += dr
        st[S.TILT_SUM + 1] += dp
        st[S.TILT_N] += 1.0
    elif st[S.TILT_N] > 0.0:
        st[S.TILT_SUM] = st[S.TILT_SUM + 1] = st[S.TILT_N] = 0.0
    if still and t - st[S.STAT_T0] >= prm[P.TILT_RESET_S]:
        # Parked long enough: trust gravity (the paper's stationary reset).
        lr = st[S.TILT_SUM] / st[S.TILT_N]
        lp = st[S.TILT_SUM + 1] / st[S.TILT_N]
        _sos_hold(st, prm, 0, lr)
        _sos_hold(st, prm, 1, lp)
    else:
        lr = _sos_step(st, prm, 0, dr)
        lp = _sos_step(st, prm, 1, dp)
    st[S.TILT_D] = lr
    st[S.TILT_D + 1] = lp


@kernel()
def refresh(st: Array, prm: Array) -> None:
    """Bring the output attitude st[S.Q] up to date with the last IMU sample: the gyro attitude
    with roll and pitch moved by the tilt filter (yaw stays the gyro's). Done only where the
    attitude is used (flow samples, gyrocompass): the filter itself runs at every sample."""
    if prm[P.TILT_ON] == 0.0:
        for i in range(4):
            st[S.Q + i] = st[S.QG + i]
        return
    dr, dp = st[S.TILT_D], st[S.TILT_D + 1]
    # Rz(yaw) Ry(pitch + dp) Rx(roll + dr) = R_g Ry'(dp) Rx(dr), where Ry' turns about
    # Rx(-roll) e_y = (0, cos roll, -sin roll): two small rotations instead of Euler angles.
    w, x, y, z = st[S.QG], st[S.QG + 1], st[S.QG + 2], st[S.QG + 3]
    sr = 2.0 * (w * x + y * z)
    cr = 1.0 - 2.0 * (x * x + y * y)
    n = math.sqrt(sr * sr + cr * cr)  # cos(pitch): zero only at gimbal lock
    if n > 1e-9:
        quat_mul_rotvec(st, S.QG, 0.0, dp * cr / n, -dp * sr / n, st, S.Q)
        quat_mul_rotvec(st, S.Q, dr, 0.0, 0.0, st, S.Q)
    else:
        rg, pg, yg = euler(st, S.QG)
        set_euler(st, S.Q, rg + dr, pg + dp, yg)


@kernel()
def bound_tilt_covariance(st: Array, prm: Array) -> None:
    """With the tilt filter on, roll/pitch variance cannot exceed its steady-state bound:
    scale the horizontal attitude rows and columns (a congruence, so the matrix stays PSD)."""
    if prm[P.TILT_ON] == 0.0:
        return
    worst = max(st[S.COV + 6 * 3 + 3], st[S.COV + 6 * 4 + 4])
    if worst <= prm[P.TILT_VAR]:
        return
    f = math.sqrt(prm[P.TILT_VAR] / worst)
    for i in (3, 4):
        for j in range(6):
            st[S.COV + 6 * i + j] *= f
            st[S.COV + 6 * j + i] *= f
