"""Velocity scale calibration (paper section 2.3, eq. 8: v_measured = s(h) v_actual + b + noise).

Three ways to know s(h), the flow sensor's scale as a function of its height above the ground:

- manual (`flowodom.calibrate.runs`): per calibration run (a log with a reference, or a known
  distance) the scale at the run's mean height; a quadratic s(h) per condition class (day,
  night, ...) with its coefficient covariance and residuals, stored in a calibration file
  (`curves`).
- online (`online`): while driving, windows in which the wheel odometry is trustworthy teach a
  recursive locally weighted least squares over height; compiled per-sample code.
- batch (`batch`): all windows of a log at once, split where the surface changes, a curve per
  piece; `run` with `scale = "batch"` uses it and runs the log again.

`scale` chooses the scale of each flow sample by `[speed] scale`, with the manual curve (else
1) as the fallback. The names below are the package's file and curve API. The fits that run or
read whole logs (manual runs, windows against a reference, a log's magnetometer) are
`flowodom.calibrate`'s: they sit above the estimator. `batch`, `online` and
`verdicts` are imported when first used: they compile with numba (0.3 s to import), which a
command that only resolves or reads a calibration file never needs.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .curves import (
    BUILTIN,
    Calibration,
    ScaleCurve,
    Segment,
    WheelSlip,
    builtin_calibrations,
    calibration_file,
    curve_text,
    describe,
    fit_curve,
    implausible,
    load_calibration,
    merge,
    read_calibration,
    read_existing,
    segment_text,
    slip_text,
    with_curves,
    write_calibration,
)

if TYPE_CHECKING:
    from .batch import batch_scales, fit_batch
    from .verdicts import REASONS, Windows, empty_windows

# name -> the module defining it, imported on first use
_LAZY = {
    "batch_scales": "batch",
    "fit_batch": "batch",
    "REASONS": "verdicts",
    "Windows": "verdicts",
    "empty_windows": "verdicts",
}

if not TYPE_CHECKING:  # to mypy, the names above are imported: a misspelt one is an error

    def __getattr__(name: str) -> Any:
        module = _LAZY.get(name)
        if module is None:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f".{module}", __name__), name)
        globals()[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted({*globals(), *_LAZY})


__all__ = [
    "BUILTIN",
    "REASONS",
    "Calibration",
    "ScaleCurve",
    "Segment",
    "WheelSlip",
    "Windows",
    "batch_scales",
    "builtin_calibrations",
    "calibration_file",
    "curve_text",
    "describe",
    "empty_windows",
    "fit_batch",
    "fit_curve",
    "implausible",
    "load_calibration",
    "merge",
    "read_calibration",
    "read_existing",
    "segment_text",
    "slip_text",
    "with_curves",
    "write_calibration",
]
