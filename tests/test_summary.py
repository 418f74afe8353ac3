"""The words of the summaries: significant digits, the NEES said with its meaning, the
verdict, and calibration curves written as a person writes them."""

from __future__ import annotations

import numpy as np
import pytest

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


def _nees(mean: float) -> dict[str, object]:
    from flowodom.evaluate.errors import nees_summary

    # A constant series: its mean is `mean`, its bounds those of many independent samples.
    return nees_summary(np.full(400, mean) + np.tile([-1e-9, 1e-9], 200), 3)


def test_nees_says_below_inside_above_and_what_it_means() -> None:
    assert nees_verdict(_nees(0.62)) == (
        "below",
        "covariance too pessimistic: the errors are smaller than it predicts",
    )
    assert nees_verdict(_nees(3.0))[0] == "inside"  # type: ignore[index]
    above = nees_verdict(_nees(259.9))
    assert above is not None and above[0] == "above" and "too optimistic" in above[1]
    assert nees_verdict({"samples": 0, "dof": 3}) is None


def test_verdict_names_the_accuracy_consistency_and_every_warning() -> None:
    m = {
        "estimate_path_length_m": 703.4,
        "path_length_m": 699.8,
        "distance_error_percent": 0.514,
        "final_position_error_m": 1.23,
        "final_error_percent_of_distance": 0.176,
        "final_heading_error_deg": 0.42,
        "errors": {"nees": _nees(259.9)},
    }
    words = verdict(m, "the simulator's truth", ["no calibration for 3485 of 3485 samples"])
    assert words[0].startswith("Against the simulator's truth: distance travelled 703.4 m")
    assert "+0.514 %" in words[0] and "1.23 m (0.176 % of the path)" in words[0]
    assert words[1].startswith("Covariance too optimistic") and "above" in words[1]
    assert words[2] == "Warning: no calibration for 3485 of 3485 samples"
    assert verdict(m, "x", [])[-1] == "The run gave no warnings."
    assert "above its 95 % bounds" in words[1]
    assert verdict(None, "nothing", None) == [
        "No reference or truth: the accuracy and the covariance cannot be judged."
    ]
    # The lengths printed are the ones the percentage compares, when the metrics have them.
    m["distance_compared_m"] = {"estimate": 701.2, "reference": 697.6}
    both = verdict(m, "x", [])[0]
    assert "701.2 m against 697.6 m (+0.514 %)" in both and "703.4" not in both
