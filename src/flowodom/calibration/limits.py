"""What a calibration file's values may be: the checks `curves.read_calibration` applies to
every curve, segment and wheel slip it reads, so a file is validated like every other input
(one line naming the file, the table and the field; docs/robustness.md).

A scale outside `SCALE` is no sensor's and would turn a speed into inf or NaN (1e-300), flip
it (negative) or divide by zero; spreads beyond `SPREAD` square past what the covariance can
hold (a residual std of 1e300).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from ..checks import MAX_HEIGHT_M, MAX_IMAGE_RATE
from ..errors import InputError

if TYPE_CHECKING:
    from .curves import ScaleCurve

SCALE = (0.01, 100.0)  # a flow sensor's lies within 0.5-2 (curves.PLAUSIBLE_SCALE)
SPREAD = 10.0  # the largest standard deviation of a scale (residuals, the curve's own)
SLIP_STD = 1.0  # the largest standard deviation of a wheel slip


def table(doc: Mapping[str, Any], key: str, where: str, kind: str = "table") -> Any:
    """`doc[key]` (empty without it) when it is what the file format has there: a "table",
    "tables" (a table of tables: [condition.NAME]) or "array" (of tables: [[segment]])."""
    value: Any = doc.get(key, [] if kind == "array" else {})
    inner = value.values() if isinstance(value, dict) else value
    ok = isinstance(value, list if kind == "array" else dict) and (
        kind == "table" or all(isinstance(v, dict) for v in inner)
    )
    if not ok:
        shape = {"table": f"a table [{key}]", "tables": f"tables [{key}.NAME]"}
        raise InputError(
            where, f"{key} must be {shape.get(kind, f'tables [[{key}]]')}, not {value!r}"[:200]
        )
    return value


def check_curve(c: ScaleCurve, where: str) -> None:
    """An InputError naming `where` and the field when curve `c` is not one a run can use."""
    lo, hi = c.height_range
    top, unit = (MAX_HEIGHT_M, "m") if c.variable == "height" else (MAX_IMAGE_RATE, "rad/s")
    if not 0.0 <= lo <= hi <= top:
        raise InputError(
            where, f"height_range_m [{lo!r}, {hi!r}] must lie within 0..{top:g} {unit}, low first"
        )
    s = _extremes(c)
    if not (SCALE[0] <= s.min() and s.max() <= SCALE[1]):
        raise InputError(
            where,
            f"coefficients give a scale of {float(s.min()):.3g} to {float(s.max()):.3g} over "
            f"height_range_m: a scale must lie within {SCALE[0]:g}..{SCALE[1]:g} (a flow "
            "sensor's within 0.5..2)",
        )
    if not 0.0 <= c.residual_std <= SPREAD:
        raise InputError(where, f"residual_std {c.residual_std!r} must lie within 0..{SPREAD:g}")
    cov = c.covariance
    scale = max(float(np.abs(cov).max()), 1e-300)
    if not np.allclose(cov, cov.T, rtol=1e-6, atol=1e-12 * scale):
        raise InputError(where, "covariance must be symmetric")
    if float(np.linalg.eigvalsh(cov).min()) < -1e-9 * scale:
        raise InputError(where, "covariance must be positive semi-definite")
    worst = float(np.max(c.std(np.linspace(lo, hi, 21))))
    if not worst <= SPREAD:
        raise InputError(
            where, f"covariance gives the scale a std of {worst:.3g}: at most {SPREAD:g}"
        )
    if not (np.all(np.isfinite(c.heights)) and np.all(np.isfinite(c.scales))):
        raise InputError(where, "points_height_m and points_scale must be finite")


def check_slip_std(std: float, where: str) -> None:
    if not (math.isnan(std) or 0.0 <= std <= SLIP_STD):
        raise InputError(where, f"slip_std {std!r} must lie within 0..{SLIP_STD:g}")


def check_span(t0: float, t1: float, where: str) -> None:
    """A segment's times: t_start before t_end (-inf and inf: the log's start and end)."""
    if not t0 < t1:
        raise InputError(where, f"t_start {t0!r} s must be before t_end {t1!r} s")


def _extremes(c: ScaleCurve) -> np.ndarray:
    """The scale at the range's ends and at the parabola's vertex within it."""
    lo, hi = c.height_range
    c0, c1, c2 = (float(x) for x in c.coefficients)
    h = [lo, hi]
    if c2 != 0.0 and lo < -c1 / (2.0 * c2) < hi:
        h.append(-c1 / (2.0 * c2))
    with np.errstate(all="ignore"):
        s = np.asarray(c(np.asarray(h)))
    return np.where(np.isfinite(s), s, np.nan)
