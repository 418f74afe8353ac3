"""The words of the summaries: significant digits, the NEES said with its meaning, the
verdict, and calibration curves written as a person writes them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from flowodom.evaluate.result import Metrics, Nees
from flowodom.evaluate.summary import nees_verdict, verdict
from flowodom.numfmt import polynomial, sig


@pytest.mark.parametrize(
    ("x", "digits", "text"),
    [
        (1.4e-5, 2, "1.4e-5"),
        (0.0, 3, "0"),
        (0.62, 3, "0.620"),
        (259.94, 3, "260"),
        (3506.2, 4, "3506"),
        (123456.0, 3, "1.23e5"),
        (-0.00123, 2, "-0.0012"),
        # Rounded up into the next decade: as many digits as the rounded value has.
        (99.97, 3, "100"),
        (9.996, 3, "10.0"),
        (0.0009996, 3, "0.00100"),
        (1.7976931348623157e308, 3, "1.80e308"),
        (-1.7976931348623157e308, 3, "-1.80e308"),
        (None, 3, "-"),
        (float("nan"), 3, "-"),
    ],
)
def test_significant_digits(x: float | None, digits: int, text: str) -> None:
    assert sig(x, digits) == text


def test_polynomial_signs_are_operators() -> None:
    assert polynomial([1.261, -0.8399, 0.0]) == "1.261 - 0.8399 h"
    assert polynomial([1.1, 0.0, 0.25]) == "1.100 + 0.2500 h^2"
    assert polynomial([-0.5, 2.0]) == "-0.5000 + 2.000 h"
    assert polynomial([0.0, 0.0, 0.0]) == "0"


def _nees(mean: float) -> Nees:
    from flowodom.evaluate.errors import nees_summary

    # A constant series: its mean is `mean`, its bounds those of many independent samples.
    return Nees.from_json(nees_summary(np.full(400, mean) + np.tile([-1e-9, 1e-9], 200), 3))


def test_nees_says_below_inside_above_and_what_it_means() -> None:
    assert nees_verdict(_nees(0.62)) == (
        "below",
        "covariance too pessimistic: the errors are smaller than it predicts",
    )
    assert nees_verdict(_nees(3.0))[0] == "inside"  # type: ignore[index]
    above = nees_verdict(_nees(259.9))
    assert above is not None and above[0] == "above" and "too optimistic" in above[1]
    assert nees_verdict(Nees(3, 0)) is None


def _evaluated() -> Metrics:
    """The metrics of a straight 700 m drive's estimate (its numbers are replaced below)."""
    from flowodom.config import build_config
    from flowodom.evaluate import evaluate
    from flowodom.log import ReferenceStream
    from test_evaluate import make_traj

    t = np.arange(0.0, 700.0, 1.0)
    pos = np.column_stack([t, np.zeros_like(t), np.zeros_like(t)])
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    cov = np.tile(np.eye(6), (len(t), 1, 1))
    traj = make_traj(t, pos + [0.0, 0.01, 0.0], quat, cov)
    return evaluate(traj, ReferenceStream(t, pos), build_config()).result


def test_verdict_names_the_accuracy_consistency_and_every_warning() -> None:
    m = replace(
        _evaluated(),
        compared_estimate_m=703.4,
        compared_reference_m=699.8,
        distance_error_percent=0.514,
        final_position_error_m=1.23,
        final_error_percent_of_distance=0.176,
        final_heading_error_deg=0.42,
    )
    m = replace(m, errors=replace(m.errors, nees=_nees(259.9)))
    words = verdict(m, "the simulator's truth", ["no calibration for 3485 of 3485 samples"])
    assert words[0].startswith("Against the simulator's truth: distance travelled 703.4 m")
    assert "703.4 m against 699.8 m (+0.514 %)" in words[0]
    assert "1.23 m (0.176 % of the path)" in words[0] and "heading error +0.420 deg" in words[0]
    assert words[1].startswith("Covariance too optimistic") and "above" in words[1]
    assert words[2] == "Warning: no calibration for 3485 of 3485 samples"
    assert verdict(m, "x", [])[-1] == "The run gave no warnings."
    assert "above its 95 % bounds" in words[1]
    assert verdict(None, "nothing", None) == [
        "No reference or truth: the accuracy and the covariance cannot be judged."
    ]
