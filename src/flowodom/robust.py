"""A Gaussian's standard deviation from the median absolute deviation, which outliers barely
move: the scale's batch fit, the magnetometer's iron fit, the heading bias's gates and the
evaluation's noise floor share it."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

MAD_TO_SIGMA = 1.4826  # median absolute deviation of a Gaussian, times this, is its sigma


def robust_sigma(x: NDArray[np.float64], centre: float | None = None) -> float:
    """Standard deviation of Gaussian x from its median absolute deviation about its median
    (or about `centre`, for residuals a fit already centred); 0 for no x."""
    if not len(x):
        return 0.0
    c = float(np.median(x)) if centre is None else centre
    return MAD_TO_SIGMA * float(np.median(np.abs(x - c)))
