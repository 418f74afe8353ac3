"""The thresholded distance sum of path_length in numpy against the plain loop over every
point it replaced, and its distances against math.dist, both to the last bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flowodom.evaluate.pathsum import counted_sum, dist


def loop_sum(pts: np.ndarray, step_min: float) -> np.ndarray:
    """The definition, one point at a time: a point counts once it is step_min from the last
    counted one."""
    points = pts.tolist()
    cum, last, total = [0.0], points[0], 0.0
    for p in points[1:]:
        d = math.dist(p, last)
        if d >= step_min:
            total += d
            last = p
        cum.append(total)
    return np.array(cum)


def test_dist_is_math_dist_to_the_last_bit() -> None:
    rng = np.random.default_rng(3)
    n = 50_000
    a = rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(-12, 6, (n, 1))
    b = a + rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(-12, 6, (n, 1))
    b[:100] = a[:100]  # zero distances
    a[100, 1], a[101, 2], a[102] = np.inf, np.nan, 1e-310  # math.dist's special cases
    want = [math.dist(p, q) for p, q in zip(a.tolist(), b.tolist(), strict=True)]
    got = dist(a, b)
    np.testing.assert_array_equal(got, want)  # NaN where NaN
    assert dist(a, b[7]).tolist()[:50] == [math.dist(p, b[7].tolist()) for p in a[:50].tolist()]


@pytest.mark.parametrize("seed", range(12))
def test_counted_sum_is_the_loop_bit_for_bit(seed: int) -> None:
    # Moves and stops, with noise: steps on both sides of the threshold, stalls of every length.
    rng = np.random.default_rng(seed)
    n = 30_000
    moving = np.repeat(rng.uniform(size=n // 500) < 0.6, 500)[:, None]
    pts = np.cumsum(rng.normal(0.0, 0.01, (n, 3)) * moving, axis=0)
    pts += rng.normal(0.0, 10.0 ** rng.uniform(-4, -2), (n, 3))
    step_min = 10.0 ** rng.uniform(-3.5, -1)
    np.testing.assert_array_equal(counted_sum(pts, step_min), loop_sum(pts, step_min))


def test_counted_sum_of_a_point_at_rest_and_of_one_step() -> None:
    assert counted_sum(np.zeros((1, 3)), 0.1).tolist() == [0.0]
    still = np.random.default_rng(0).normal(0.0, 1e-3, (5000, 3))
    assert counted_sum(still, 0.05)[-1] == 0.0  # noise inside the threshold adds nothing
    two = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0]])
    assert counted_sum(two, 1.0).tolist() == [0.0, 5.0]
