"""An angular sensor's speed is its image rate times the range, so a range that is off (a
barometer's drift, ground that is not flat) makes the speed off by the same fraction: the
uncalibrated scale's error takes (range_sigma / range)^2, carried across a change of height
as an offset's error is (`calibration.scale.range_var`, `follow_range`)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from flowodom import run
from flowodom.log import FlowStream, Log
from flowodom.trajectory import Trajectory
from test_angular_flow import CF_MOUNT, _cfg, angular_log

V = 0.5  # m/s along x
H1, H2 = 2.0, 4.0  # m: the first half's height, the second's
T_SWITCH = 5.0  # s
UNCAL, RANGE_SIGMA, TAU = 0.1, 0.5, 60.0
# Only the scale's error grows the along-track variance: no speed noise, no gyro noise.
ONLY_SCALE = (
    "speed.scale=none",
    f"speed.uncalibrated_sigma={UNCAL}",
    f"speed.scale_correlation_s={TAU}",
    f"flow.range_sigma_m={RANGE_SIGMA}",
    "noise.speed_density=0",
    "noise.gyro_density=0",
    "noise.gyro_offset_sigma=0",
)


def _two_heights() -> Log:
    """Level flight along x at V, at H1 until T_SWITCH and at H2 after it (the flow of the
    same motion seen from twice as high: half the image rate)."""
    log = angular_log(np.zeros(3), np.array([V, 0.0, 0.0]), H1, CF_MOUNT, duration=10.0)
    f = log.flow
    high = f.t >= T_SWITCH
    v = f.v.copy()
    v[high] *= H1 / H2
    rng = np.where(high, H2, f.height)
    return Log(log.imu, FlowStream(f.t, v, rng, f.quality, kind="angular")).validate()


def _rel(h: float) -> float:
    return UNCAL**2 + (RANGE_SIGMA / h) ** 2


def _along_var(t: float, t0: float) -> float:
    """The along-track variance at t (s) from the start t0 of a Gauss-Markov relative scale
    error s (variance _rel(H1), correlation TAU) that is multiplied by k at T_SWITCH:
    var(V * integral of the error) with the error's covariance rel exp(-|a - b| / TAU)."""
    k = math.sqrt(_rel(H2) / _rel(H1))

    def gain(a: float) -> float:
        return k if a >= T_SWITCH else 1.0

    def cov(b: float, a: float) -> float:
        return gain(a) * gain(b) * math.exp(-abs(a - b) / TAU)

    cuts = [t0, min(t, T_SWITCH), t] if t > T_SWITCH else [t0, t]
    total = 0.0
    for a0, a1 in zip(cuts[:-1], cuts[1:], strict=True):
        for b0, b1 in zip(cuts[:-1], cuts[1:], strict=True):
            total += integrate.dblquad(cov, a0, a1, b0, b1, epsabs=1e-12)[0]
    return V * V * _rel(H1) * total


def _at(traj: Trajectory, t: float) -> int:
    return int(np.argmin(np.abs(traj.t - t)))


def test_the_along_track_variance_is_the_range_offsets_across_a_climb() -> None:
    traj = run(_two_heights(), _cfg(CF_MOUNT, (0, 0, 0), *ONLY_SCALE)).trajectory
    # The scale's 1-sigma each sample used: the uncalibrated sensor's and the range's.
    std = traj.extra["scale_std"]
    low, high = traj.t < T_SWITCH, traj.t >= T_SWITCH + 0.02
    assert np.allclose(std[low], math.sqrt(_rel(H1)), rtol=1e-12)
    assert np.allclose(std[high], math.sqrt(_rel(H2)), rtol=1e-12)
    # The along-track variance against the integral, before and after the climb (the
    # discrete steps start at the first sample and switch one sample late: 1 % of it).
    t0 = traj.t[0]
    var_xx = traj.cov_entry("x", "x")
    for t in (2.5, 4.9, 6.0, 8.0, 9.9):
        i = _at(traj, t)
        assert var_xx[i] == pytest.approx(_along_var(traj.t[i], t0), rel=0.01)
    # Without the range's share the variance would be 7 times smaller at the switch: the
    # test can fail.
    assert _along_var(4.9, t0) > 7.0 * V * V * UNCAL**2 * (4.9 - t0) ** 2 * 0.95


def test_a_range_near_zero_is_capped_and_a_fixed_height_takes_none() -> None:
    from flowodom.calibration.scale import MAX_RANGE_REL_VAR

    on_the_pad = angular_log(np.zeros(3), np.array([V, 0.0, 0.0]), 0.2, CF_MOUNT, duration=1.0)
    traj = run(on_the_pad, _cfg(CF_MOUNT, (0, 0, 0), *ONLY_SCALE)).trajectory
    assert np.allclose(traj.extra["scale_std"], math.sqrt(UNCAL**2 + MAX_RANGE_REL_VAR))
    fixed = ("flow.height_source=fixed", "flow.fixed_height_m=0.2")
    traj = run(on_the_pad, _cfg(CF_MOUNT, (0, 0, 0), *ONLY_SCALE, *fixed)).trajectory
    assert np.allclose(traj.extra["scale_std"], UNCAL)


def test_a_calibrated_scale_takes_no_range_share(tmp_path) -> None:
    # The curve was fitted with the range the sensor had: its variance holds the range's error.
    from flowodom.calibration.curves import Calibration, fit_curve, write_calibration

    # A flat curve at 1, its prediction sigma the coefficients' and the residual's.
    curve = fit_curve([0.5, 1.0, 2.0, 3.0, 4.0, 5.0], [0.97, 1.03, 0.97, 1.03, 0.97, 1.03])
    path = tmp_path / "cal.toml"
    write_calibration(path, Calibration({"default": curve}))
    sets = [s for s in ONLY_SCALE if not s.startswith("speed.scale=")]
    cfg = _cfg(CF_MOUNT, (0, 0, 0), *sets, "speed.scale=manual", f"speed.calibration={path}")
    traj = run(_two_heights(), cfg).trajectory
    at = np.hypot(curve.std(traj.extra["height"]), curve.residual_std)
    assert np.allclose(traj.extra["scale_std"], at, rtol=1e-9)
    assert at.min() > 0.02  # the curve's own, not 0


def test_the_range_share_and_its_carry_at_their_edges() -> None:
    from flowodom import parameters as P
    from flowodom import state as S
    from flowodom.calibration import scale

    prm = np.zeros(P.SIZE)
    prm[P.ANGULAR], prm[P.RANGE_VAR] = 1.0, RANGE_SIGMA**2
    assert scale.range_var(prm, 2.0) == pytest.approx((RANGE_SIGMA / 2.0) ** 2, rel=1e-15)
    # No range to divide by (min_height_m = 0 lets 0 through): the cap, never inf or NaN.
    for rng in (0.0, -1.0, math.nan):
        assert scale.range_var(prm, rng) == scale.MAX_RANGE_REL_VAR
    prm[P.ANGULAR] = 0.0  # a metric sensor's speed does not take its range
    assert scale.range_var(prm, 2.0) == 0.0

    def state(src: int) -> np.ndarray:
        st = np.zeros(S.SIZE)
        st[S.SCALE], st[S.SCALE_VAR], st[S.SCALE_SRC] = 1.0, 0.04, src
        st[S.SCALE_COV : S.SCALE_COV + 7] = np.arange(1.0, 8.0)
        return st

    # Between two uncalibrated samples: multiplied by k = sqrt(0.01 / 0.04) = 0.5.
    st = state(scale.SRC_NONE)
    scale.follow_range(st, 1.0, 0.01, float(scale.SRC_UNIT))
    expected = np.r_[0.5 * np.arange(1.0, 7.0), 0.25 * 7.0]
    np.testing.assert_allclose(st[S.SCALE_COV : S.SCALE_COV + 7], expected, rtol=1e-15)
    # From or to a calibration's scale (the online fit's here): left to the Gauss-Markov
    # relaxation, as the calibration's change is no range's.
    for old, new in ((scale.SRC_ONLINE, scale.SRC_UNIT), (scale.SRC_UNIT, scale.SRC_MANUAL)):
        st = state(old)
        scale.follow_range(st, 1.0, 0.01, float(new))
        np.testing.assert_array_equal(st[S.SCALE_COV : S.SCALE_COV + 7], np.arange(1.0, 8.0))


@pytest.mark.parametrize(("height", "roll_deg"), [(1.0, 0.0), (10.0, 0.0), (10.0, 20.0)])
def test_an_unlearned_gyro_offset_is_an_image_rate_error_times_the_range(
    height: float, roll_deg: float
) -> None:
    """At rest (no attitude error maps into the position), with no speed noise, a position's
    variance per horizontal axis is the unlearned offset's density^2 x range^2 x time: the
    rotation the gyro takes out of the image carries the offset no stop has averaged
    (`odometry.grow_covariance`). The range is along the optical axis: tilted, it is the
    height over cos(tilt), and the body's axes share the variance."""
    from flowodom.estimator.params import UNLEARNED_OFFSET

    tau = 40.0  # s: its density^2 is 2 tau sigma^2
    rpy0 = (roll_deg, 0.0, 0.0)
    log = angular_log(np.zeros(3), np.zeros(3), height, CF_MOUNT, rpy0, duration=4.0)
    quiet = ("speed.scale=none", "noise.speed_density=0", "noise.gyro_density=0")
    unlearned = (*quiet, f"noise.gyro_offset_correlation_s={tau}")
    traj = run(log, _cfg(CF_MOUNT, rpy0, *unlearned)).trajectory
    rng = height / math.cos(math.radians(roll_deg))
    density2 = 2.0 * tau * UNLEARNED_OFFSET**2
    elapsed = traj.t - traj.t[0]
    horizontal = traj.cov_entry("x", "x") + traj.cov_entry("y", "y")
    # body x is level (+1); body y is tilted by the roll, cos^2 of it horizontal
    share = 1.0 + math.cos(math.radians(roll_deg)) ** 2
    np.testing.assert_allclose(horizontal, share * density2 * rng**2 * elapsed, rtol=1e-9)
    for sets in (
        (*unlearned, "flow.gyro_compensation=false"),  # nothing taken out with the gyro
        (*quiet, "noise.gyro_offset_sigma=2e-3"),  # a configured offset (the Crazyflie's)
    ):
        off = run(log, _cfg(CF_MOUNT, rpy0, *sets)).trajectory
        assert np.max(np.abs(off.cov_entry("x", "x"))) < 1e-15


def test_a_stop_that_learns_the_bias_ends_the_offsets_share() -> None:
    from flowodom.estimator.params import UNLEARNED_OFFSET

    log = angular_log(np.zeros(3), np.zeros(3), 10.0, CF_MOUNT, duration=6.0)
    sets = (
        "speed.scale=none",
        "noise.speed_density=0",
        "noise.gyro_density=0",
        "attitude.estimate_gyro_bias=true",
        "attitude.bias_min_s=2",
    )
    traj = run(log, _cfg(CF_MOUNT, (0, 0, 0), *sets)).trajectory
    var = traj.cov_entry("x", "x")
    rate = 2.0 * 30.0 * UNLEARNED_OFFSET**2 * 100.0  # m^2/s before the stop has averaged it
    early = traj.t < traj.t[0] + 1.5
    np.testing.assert_allclose(var[early], rate * (traj.t[early] - traj.t[0]), rtol=1e-9)
    late = traj.t > traj.t[0] + 3.0  # learned: nothing grows it any more
    assert var[late].max() - var[late].min() < 1e-12 * var[late].max()
    assert var[late].max() < rate * 3.0
