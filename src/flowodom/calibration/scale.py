"""The velocity scale of each flow sample (paper section 2.3, eq. 8), as `[speed] scale` says.

`none`: 1. `manual`: the calibration file's curve for the condition, clamped into its heights.
`online`: the online fit at the sample's height (`online`), interpolated between the two
nearest bin centres; where a centre has no local fit, the manual curve, else 1 (counted, so
the run can warn). `batch`: precomputed per sample by the batch fit (`batch.batch_scales`)
and carried in the flow payload. A manual curve is a function of height (m) or, for a curve
fitted against a reference on an angular sensor, of the image-motion rate (rad/s). The
scale's relative variance is the stationary variance of the covariance's scale error state
(`scale_error`, `covariance.propagate_scale`; docs/calibration.md).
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
from ..config import key_error
from . import online
from .curves import Calibration

Array = NDArray[np.float64]

MODES = ("none", "manual", "online", "batch")
MODE_NONE, MODE_MANUAL, MODE_ONLINE, MODE_BATCH = range(4)
# Where a flow sample's scale came from: the trajectory's `scale_source` column holds the
# index (0 none, 1 manual, 2 online, 3 batch, 4 scale 1 for want of any calibration, 5 wheels
# as the speed source).
SOURCES = ("none", "manual", "online", "batch", "unit", "wheels")
SRC_NONE, SRC_MANUAL, SRC_ONLINE, SRC_BATCH, SRC_UNIT, SRC_WHEELS = range(len(SOURCES))
# What a manual curve is a function of (`ScaleCurve.variable`): the flow sensor's height, or
# the image-motion rate an angular sensor's response bends with.
VAR_HEIGHT, VAR_RATE = 0.0, 1.0
# The most relative variance a range's error gives the speed (`range_var`): 100 %, past which
# (a range near 0, on the pad) the scale is anyone's guess.
MAX_RANGE_REL_VAR = 1.0


@kernel()
def manual_scale(prm: Array, h: float, rate: float) -> tuple[float, float]:
    """The manual curve at height h (m) or image rate (rad/s), as the curve's variable says,
    clamped into its range: (scale, variance).

    The variance is the prediction variance of a new run: coefficient covariance plus the
    run-to-run residual variance.
    """
    x = rate if prm[P.MANUAL_VAR] == VAR_RATE else h
    hc = min(max(x, prm[P.MANUAL_H]), prm[P.MANUAL_H + 1])
    g0, g1, g2 = 1.0, hc, hc * hc
    s = prm[P.MANUAL_C] + prm[P.MANUAL_C + 1] * g1 + prm[P.MANUAL_C + 2] * g2
    c = P.MANUAL_COV
    var = (
        g0 * (prm[c] * g0 + prm[c + 1] * g1 + prm[c + 2] * g2)
        + g1 * (prm[c + 3] * g0 + prm[c + 4] * g1 + prm[c + 5] * g2)
        + g2 * (prm[c + 6] * g0 + prm[c + 7] * g1 + prm[c + 8] * g2)
    )
    return s, var + prm[P.MANUAL_VAR0]


@kernel()
def range_var(prm: Array, rng: float) -> float:
    """The relative variance an angular sensor's speed takes from its range's error where no
    calibration holds it: (sigma_r / r)^2, sigma_r `[flow] range_sigma_m`, capped at
    MAX_RANGE_REL_VAR. Its speed is the image rate times the range, and a range's error is
    mostly an offset (a barometer's drift, ground that is not flat): off by the same fraction
    for as long. A calibration's curve is left as it is: its variance holds the range's
    errors over the runs it was fitted on (not a barometer's new offset on another flight,
    docs/calibration.md); a fixed height has no reading to be off."""
    if prm[P.ANGULAR] <= 0.0 or prm[P.FIXED_HEIGHT] > 0.0:
        return 0.0
    if not rng > 0.0:
        return MAX_RANGE_REL_VAR
    return min(prm[P.RANGE_VAR] / (rng * rng), MAX_RANGE_REL_VAR)


@kernel()
def follow_range(st: Array, s: float, s_var: float, src: float) -> None:
    """The scale error state carried to a flow sample's relative variance var / s^2 from the
    last one's, where neither came from a calibration (their change is the range's share,
    `range_var`): the error s_e = e / r of a range offset e scales by r_old / r_new, so the
    state is multiplied by k = sqrt(new / old), its variance by k^2 and its correlations by k
    (a linear map of the state: the covariance stays positive semi-definite)."""
    old = st[S.SCALE_SRC]
    if not (src == SRC_NONE or src == SRC_UNIT) or not (old == SRC_NONE or old == SRC_UNIT):
        return
    s0, v0 = st[S.SCALE], st[S.SCALE_VAR]
    if not (v0 > 0.0 and s0 > 0.0 and s_var > 0.0 and s > 0.0):
        return
    k2 = (s_var / (s * s)) / (v0 / (s0 * s0))
    if k2 == 1.0:
        return
    k = math.sqrt(k2)
    c = S.SCALE_COV
    for i in range(6):
        st[c + i] *= k
    st[c + 6] *= k2


@kernel()
def fallback_scale(prm: Array, h: float, rate: float) -> tuple[float, float, float]:
    """The manual curve if one is loaded, else scale 1: (scale, variance, source)."""
    if prm[P.MANUAL_OK] > 0.0:
        s, var = manual_scale(prm, h, rate)
        return s, var, float(SRC_MANUAL)
    return 1.0, prm[P.UNIT_VAR] + range_var(prm, h), float(SRC_UNIT)


@kernel()
def fallback_scales(
    prm: Array, heights: Array, rates: Array, scale: Array, var: Array, src: Array
) -> None:
    """`fallback_scale` at every height (m) and image rate (rad/s), into the output arrays."""
    for i in range(len(heights)):
        scale[i], var[i], src[i] = fallback_scale(prm, heights[i], rates[i])


@kernel()
def _centre(st: Array, prm: Array, j: int, rate: float) -> tuple[float, float, float]:
    s, var = online.centre_fit(st, prm, j)
    if math.isnan(s):
        return fallback_scale(prm, (j + 0.5) * prm[P.ONLINE_BIN], rate)
    return s, var, float(SRC_ONLINE)


@kernel()
def scale_at(st: Array, prm: Array, height: float, rate: float) -> tuple[float, float, float]:
    """Scale at `height` (m) and image rate (rad/s) by the configured mode: (scale, variance,
    source SRC_*).

    Online: linear interpolation between the fits at the two nearest bin centres (each the
    local fit or its fallback), source that of the nearer centre.
    """
    mode = int(prm[P.SCALE_MODE])
    if mode == MODE_NONE:
        # Scale 1 by choice is still a guess: its error is an uncalibrated sensor's.
        return 1.0, prm[P.UNIT_VAR] + range_var(prm, height), float(SRC_NONE)
    if mode != MODE_ONLINE:
        return fallback_scale(prm, height, rate)
    u = height / prm[P.ONLINE_BIN] - 0.5
    j0 = min(max(int(math.floor(u)), 0), S.ONLINE_BINS - 2)
    f = min(max(u - j0, 0.0), 1.0)
    s0, v0, src0 = _centre(st, prm, j0, rate)
    s1, v1, src1 = _centre(st, prm, j0 + 1, rate)
    return s0 + f * (s1 - s0), v0 + f * (v1 - v0), src0 if f < 0.5 else src1


@kernel()
def flow_scale(st: Array, prm: Array, d: Array, rate: float) -> tuple[float, float, float]:
    """The scale for flow payload d (vx vy height quality [scale variance source]) at image
    rate `rate` (rad/s); counts fallbacks. Batch mode reads the scale precomputed per sample
    from d[S.FLOW_SCALE:]."""
    if prm[P.SPEED_SOURCE] > 0.0:
        return 1.0, 0.0, float(SRC_WHEELS)
    mode = int(prm[P.SCALE_MODE])
    if mode == MODE_BATCH:
        s, var, src = d[S.FLOW_SCALE], d[S.FLOW_SCALE + 1], d[S.FLOW_SCALE + 2]
    else:
        s, var, src = scale_at(st, prm, d[S.FLOW_H], rate)
    if src == SRC_UNIT:
        st[S.SCALE_N_UNIT] += 1.0
    elif src == SRC_MANUAL and mode != MODE_MANUAL:
        st[S.SCALE_N_FALLBACK] += 1.0
    return s, var, src


@kernel()
def scale_error(st: Array, prm: Array, dt: float) -> tuple[float, float]:
    """The scale error state's Gauss-Markov decay over dt (s) and the variance it gains
    (`covariance.propagate_scale`): its stationary variance is the relative variance of the
    scale the last flow sample used, var(s) / s^2, with correlation time `[speed]
    scale_correlation_s`."""
    phi = math.exp(-dt / prm[P.SCALE_TAU]) if dt > 0.0 else 1.0
    var = st[S.SCALE_VAR]
    s = st[S.SCALE]
    rel = var / (s * s) if var > 0.0 and s > 0.0 else 0.0
    return phi, rel * (1.0 - phi * phi)


def fill_params(prm: Array, cfg: Mapping[str, Mapping[str, Any]], cal: Calibration | None) -> None:
    """Write `[speed] scale` and the calibration file's manual curve for `[speed] condition`
    into the parameter vector."""
    sp = cfg["speed"]
    mode = MODES.index(sp["scale"])
    prm[P.SCALE_MODE] = mode
    prm[P.SCALE_TAU] = sp["scale_correlation_s"]
    prm[P.UNIT_VAR] = sp["uncalibrated_sigma"] ** 2
    if mode == MODE_MANUAL and cal is None:
        raise key_error(
            cfg, "speed.scale", "speed.scale = 'manual' needs a [speed] calibration file"
        )
    if cal is not None and _reads_curve(sp, cal):
        curve = cal.curve(sp["condition"])
        prm[P.MANUAL_OK] = 1.0
        prm[P.MANUAL_C : P.MANUAL_C + 3] = curve.coefficients
        prm[P.MANUAL_COV : P.MANUAL_COV + 9] = curve.covariance.ravel()
        prm[P.MANUAL_VAR0] = curve.residual_std**2
        prm[P.MANUAL_H : P.MANUAL_H + 2] = curve.height_range
        prm[P.MANUAL_VAR] = VAR_RATE if curve.variable == "rate" else VAR_HEIGHT


def _reads_curve(sp: Mapping[str, Any], cal: Calibration) -> bool:
    """Whether a run reads `cal`'s curve for its condition. A file with only the wheels' slip
    or only the magnetometer's iron (no curves) leaves the scale to the online fit; one with
    nothing at all is a file without the condition's curve."""
    mode = MODES.index(sp["scale"])
    nothing = cal.wheels is None and cal.mag is None
    return mode != MODE_NONE and (bool(cal.curves) or nothing or mode == MODE_MANUAL)


def curve_note(cfg: Mapping[str, Mapping[str, Any]], cal: Calibration | None) -> str:
    """What a run says of the curve it reads when it is not its condition's own (a file
    written before the default condition was `default`: `Calibration.applies`), else ''."""
    sp = cfg["speed"]
    if cal is None or not _reads_curve(sp, cal):
        return ""
    return cal.applies(sp["condition"])[1]


def scale_note(cfg: Mapping[str, Mapping[str, Any]], cal: Calibration | None) -> str:
    """A run's line on its scale: the method, the calibration file and the curve of it read
    (the one `Calibration.applies`, which may be another name's than the condition's)."""
    sp = cfg["speed"]
    curve = ""
    if cal is not None and cal.curves and _reads_curve(sp, cal):
        curve = f" [{cal.applies(sp['condition'])[0]}]"
    return f"speed scale {sp['scale']}, calibration {sp['calibration']}{curve}"


def warnings(st: Array, n_flow: int) -> tuple[str, ...]:
    """The scale fallbacks counted in state `st` over `n_flow` flow samples, as messages for
    the user (empty when none)."""
    out = []
    unit, manual = int(st[S.SCALE_N_UNIT]), int(st[S.SCALE_N_FALLBACK])
    if unit:
        out.append(
            f"speed scale: no calibration for {unit} of {n_flow} flow samples (no learned points "
            "at their height and no manual curve): used scale 1"
        )
    if manual:
        out.append(
            f"speed scale: {manual} of {n_flow} flow samples fell back to the manual curve "
            "(too few learned points at their height)"
        )
    return tuple(out)
