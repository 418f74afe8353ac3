"""Covariance propagation (paper eq. 6 and 7) against the closed form, the planar step, a
Monte Carlo of the estimator itself, and symmetric positive semi-definiteness."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from covariance_oracles import propagate_planar, straight_line_closed_form
from flowodom import build_config, run
from synth import planar_log

SIGMA_V, SIGMA_W = 0.02, 7.27e-4


def test_planar_covariance_equals_eq7() -> None:
    speed = 0.4
    log = planar_log(duration=200.0, speed=speed, flow_offset=0.0)
    cfg = build_config(log.meta)
    traj = run(log, cfg).trajectory
    sy = math.radians(cfg["initial"]["sigma_yaw_deg"])
    p0 = np.diag([0.0, 0.0, sy**2])
    cov = traj.cov
    for k in (1, 100, len(traj) // 2, len(traj) - 1):
        expected = straight_line_closed_form(p0, speed, traj.t[k], SIGMA_V, SIGMA_W)
        got = cov[k][np.ix_([0, 1, 5], [0, 1, 5])]
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-15)


def test_gyro_offset_is_eq7_with_its_gauss_markov_density() -> None:
    """[noise] gyro_offset_sigma: eq. 7 with the gyro density^2 raised by 2 tau sigma^2, and
    the heading's variance (sigma t)^2 of a constant offset at t = 2 tau."""
    speed, sigma, tau = 0.4, 2.9e-3, 30.0
    log = planar_log(duration=200.0, speed=speed, flow_offset=0.0)
    sets = [f"noise.gyro_offset_sigma={sigma}", f"noise.gyro_offset_correlation_s={tau}"]
    cfg = build_config(log.meta, sets=sets)
    traj = run(log, cfg).trajectory
    sy = math.radians(cfg["initial"]["sigma_yaw_deg"])
    p0 = np.diag([0.0, 0.0, sy**2])
    sw = math.sqrt(SIGMA_W**2 + 2.0 * tau * sigma**2)
    for k in (100, len(traj) // 2, len(traj) - 1):
        expected = straight_line_closed_form(p0, speed, traj.t[k], SIGMA_V, sw)
        got = traj.cov[k][np.ix_([0, 1, 5], [0, 1, 5])]
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-15)
    k = int(np.searchsorted(traj.t, 2.0 * tau))
    offset_var = traj.cov[k, 5, 5] - sy**2 - SIGMA_W**2 * traj.t[k]
    assert offset_var == pytest.approx((sigma * traj.t[k]) ** 2, rel=1e-6)


def test_eq6_steps_compose_to_eq7() -> None:
    p = np.diag([0.01, 0.02, 0.003])
    for _ in range(1000):
        p = propagate_planar(p, 0.5, 0.0, 0.01, SIGMA_V, SIGMA_W)
    np.testing.assert_allclose(
        p,
        straight_line_closed_form(np.diag([0.01, 0.02, 0.003]), 0.5, 10.0, SIGMA_V, SIGMA_W),
        rtol=1e-9,
    )


def test_eq6_planar_matches_6d_block_when_turning() -> None:
    log = planar_log(
        duration=30.0, speed=0.3, yaw_rate=0.05, imu_rate=100.0, flow_rate=100.0, flow_offset=0.0
    )
    cfg = build_config(log.meta)
    traj = run(log, cfg).trajectory
    sy = math.radians(cfg["initial"]["sigma_yaw_deg"])
    p = np.diag([0.0, 0.0, sy**2])
    # The estimator holds each flow sample's velocity until the next one.
    for k in range(1, len(traj)):
        dt = traj.t[k] - traj.t[k - 1]
        p = propagate_planar(p, traj.speed[k - 1], traj.yaw[k - 1], dt, SIGMA_V, SIGMA_W)
    got = traj.cov[-1][np.ix_([0, 1, 5], [0, 1, 5])]
    np.testing.assert_allclose(got, p, rtol=1e-6)


@settings(max_examples=25, deadline=None)
@given(
    speed=st.floats(-1.5, 1.5),
    yaw_rate=st.floats(-0.5, 0.5),
    pitch=st.floats(-0.4, 0.4),
    mount=st.floats(-180, 180),
    lever=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
    holonomic=st.booleans(),
    seed=st.integers(0, 1000),
)
def test_covariance_symmetric_psd(
    speed: float,
    yaw_rate: float,
    pitch: float,
    mount: float,
    lever: list[float],
    holonomic: bool,
    seed: int,
) -> None:
    rng = np.random.default_rng(seed)
    log = planar_log(
        duration=8.0,
        speed=speed,
        yaw_rate=yaw_rate,
        pitch=pitch,
        mount_yaw_deg=mount,
        imu_rate=rng.choice([50.0, 200.0]),
        flow_rate=rng.choice([20.0, 100.0]),
        speed_noise=0.05,
        gyro_noise=0.01,
        rng=rng,
    )
    sets = [f"flow.lever_arm_m={lever}"] + (["motion.model=holonomic"] if holonomic else [])
    traj = run(log, build_config(log.meta, sets=sets)).trajectory
    cov = traj.cov
    np.testing.assert_array_equal(cov, np.transpose(cov, (0, 2, 1)))
    eig = np.linalg.eigvalsh(cov)
    assert np.all(eig >= -1e-12 * np.maximum(1.0, eig[:, -1:]))
    assert np.isfinite(traj.cov_upper).all() and np.isfinite(traj.position).all()


def test_covariance_matches_monte_carlo() -> None:
    """Noisy runs scatter as the propagated covariance says (within sampling bounds)."""
    n_runs, duration, speed, w = 300, 60.0, 0.5, 0.01
    sv, sw = 0.02, 2e-3
    finals = []
    for seed in range(n_runs):
        log = planar_log(
            duration=duration,
            speed=speed,
            yaw_rate=w,
            imu_rate=50.0,
            flow_rate=25.0,
            speed_noise=sv,
            gyro_noise=sw,
            rng=np.random.default_rng(seed),
        )
        cfg = build_config(
            log.meta,
            sets=[
                f"noise.speed_density={sv}",
                f"noise.gyro_density={sw}",
                "initial.sigma_yaw_deg=0",
                "initial.sigma_tilt_deg=0",
            ],
        )
        traj = run(log, cfg).trajectory
        finals.append(np.r_[traj.position[-1, :2], traj.yaw[-1]])
        if seed == 0:
            predicted = traj.cov[-1][np.ix_([0, 1, 5], [0, 1, 5])]
    noisefree = run(
        planar_log(duration=duration, speed=speed, yaw_rate=w, imu_rate=50.0, flow_rate=25.0)
    ).trajectory
    truth = np.r_[noisefree.position[-1, :2], noisefree.yaw[-1]]
    err = np.array(finals) - truth
    # Along-track, cross-track and heading together through the Mahalanobis distance.
    d2 = np.einsum("ni,ij,nj->n", err, np.linalg.inv(predicted), err)
    # Mean of chi-square(3) is 3; its standard error over 300 runs is sqrt(6/300) = 0.14.
    assert abs(d2.mean() - 3.0) < 4 * math.sqrt(6.0 / n_runs)
    emp = np.cov(err.T)
    for i in range(3):
        ratio = emp[i, i] / predicted[i, i]
        assert 0.7 < ratio < 1.4, (i, ratio)


def test_scale_none_carries_the_uncalibrated_scale_error() -> None:
    """`[speed] scale = none` is scale 1 by choice, not a known scale: the along-track variance
    gains that of a Gauss-Markov scale error of 1-sigma `uncalibrated_sigma` and correlation
    time tau, sigma^2 v^2 2 tau^2 (T/tau - 1 + exp(-T/tau)) after T seconds at speed v, and the
    positions are the same."""
    speed, sigma, tau = 0.5, 0.1, 60.0
    log = planar_log(duration=120.0, speed=speed, flow_offset=0.0)
    exact = run(log, sets=["speed.uncalibrated_sigma=0"]).trajectory
    guessed = run(log, sets=[f"speed.uncalibrated_sigma={sigma}"]).trajectory
    np.testing.assert_array_equal(guessed.position, exact.position)
    for t_end in (10.0, 60.0, 119.0):
        k = int(np.searchsorted(guessed.t, t_end))
        big_t = guessed.t[k] - guessed.t[0]
        extra = guessed.cov[k][0, 0] - exact.cov[k][0, 0]
        want = sigma**2 * speed**2 * 2 * tau**2 * (big_t / tau - 1 + math.exp(-big_t / tau))
        assert extra == pytest.approx(want, rel=0.02), t_end
        assert guessed.cov[k][1, 1] == pytest.approx(exact.cov[k][1, 1], rel=1e-9)
