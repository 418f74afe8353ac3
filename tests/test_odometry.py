"""Section 2.1 dead reckoning against analytic results."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flowodom import Odometer, build_config, run
from flowodom.covariance import propagate_planar, straight_line_closed_form
from flowodom.log import FlowStream, ImuStream, Log
from synth import planar_log

SIGMA_V, SIGMA_W = 0.02, 7.27e-4


def test_straight_line_is_exact() -> None:
    log = planar_log(duration=100.0, speed=0.4)
    traj = run(log, build_config(log.meta))
    t = traj.t - traj.t[0]
    np.testing.assert_allclose(traj.position[:, 0], 0.4 * t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(traj.position[:, 1:], 0.0, atol=1e-12)
    np.testing.assert_allclose(traj.speed, 0.4, rtol=1e-12)
    np.testing.assert_allclose(traj.yaw, 0.0, atol=1e-12)


def test_planar_covariance_equals_eq7() -> None:
    speed = 0.4
    log = planar_log(duration=200.0, speed=speed, flow_offset=0.0)
    cfg = build_config(log.meta)
    traj = run(log, cfg)
    sy = math.radians(cfg["initial"]["sigma_yaw_deg"])
    p0 = np.diag([0.0, 0.0, sy**2])
    cov = traj.cov
    for k in (1, 100, len(traj) // 2, len(traj) - 1):
        expected = straight_line_closed_form(p0, speed, traj.t[k], SIGMA_V, SIGMA_W)
        got = cov[k][np.ix_([0, 1, 5], [0, 1, 5])]
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-15)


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
    traj = run(log, cfg)
    sy = math.radians(cfg["initial"]["sigma_yaw_deg"])
    p = np.diag([0.0, 0.0, sy**2])
    # The estimator holds each flow sample's velocity until the next one.
    for k in range(1, len(traj)):
        dt = traj.t[k] - traj.t[k - 1]
        p = propagate_planar(p, traj.speed[k - 1], traj.yaw[k - 1], dt, SIGMA_V, SIGMA_W)
    got = traj.cov[-1][np.ix_([0, 1, 5], [0, 1, 5])]
    np.testing.assert_allclose(got, p, rtol=1e-6)


def test_constant_rate_circle_closes() -> None:
    w, v = 0.02, 0.3
    period = 2 * math.pi / w
    log = planar_log(duration=period + 1.0, speed=v, yaw_rate=w)
    traj = run(log, build_config(log.meta))
    k = int(np.argmin(np.abs(traj.t - traj.t[0] - period)))
    radius = v / w
    # Closed form for the position along the circle at that sample.
    tk = traj.t[k] - traj.t[0]
    expected = radius * np.array([math.sin(w * tk), 1 - math.cos(w * tk)])
    np.testing.assert_allclose(traj.position[k, :2], expected, atol=1e-5 * 2 * math.pi * radius)
    assert abs(traj.position[k, 0]) < 0.01 and abs(traj.position[k, 1]) < 0.01


@pytest.mark.parametrize("slope_deg", [-10.0, 5.0, 20.0])
def test_slope_changes_height_by_l_sin_a(slope_deg: float) -> None:
    a = math.radians(slope_deg)
    log = planar_log(duration=50.0, speed=0.5, pitch=-a)  # nose up = negative pitch (ZYX, FLU)
    traj = run(log, build_config(log.meta))
    length = 0.5 * (traj.t[-1] - traj.t[0])
    assert traj.position[-1, 2] == pytest.approx(length * math.sin(a), rel=1e-9)
    assert traj.position[-1, 0] == pytest.approx(length * math.cos(a), rel=1e-9)


def test_mounting_rotation_gives_same_path() -> None:
    base = run(*_with_cfg(planar_log(duration=40.0, speed=0.3, yaw_rate=0.01)))
    turned = run(*_with_cfg(planar_log(duration=40.0, speed=0.3, yaw_rate=0.01, mount_yaw_deg=90)))
    np.testing.assert_allclose(turned.position, base.position, atol=1e-9)
    # Without declaring the mounting the sign rule sees the sensor's x axis sideways.
    log = planar_log(duration=40.0, speed=0.3, mount_yaw_deg=90)
    undeclared = run(log, build_config({"initial": log.meta["initial"]}))
    assert np.linalg.norm(undeclared.position[-1] - base.position[-1]) > 1.0


def test_reversing_gives_negative_speed() -> None:
    log = planar_log(duration=20.0, speed=lambda t: np.where(t < 10.0, 0.2, -0.2))
    traj = run(log, build_config(log.meta))
    assert np.all(traj.speed[traj.t < 9.9] > 0) and np.all(traj.speed[traj.t > 10.1] < 0)
    assert traj.position[-1, 0] == pytest.approx(0.0, abs=2e-3)


def test_holonomic_follows_sideways_slide() -> None:
    log = planar_log(duration=20.0, speed=0.3, lateral=0.2)
    cfg = build_config(log.meta, sets=["motion.model=holonomic"])
    traj = run(log, cfg)
    t = traj.t[-1] - traj.t[0]
    np.testing.assert_allclose(traj.position[-1, :2], [0.3 * t, 0.2 * t], rtol=1e-9)
    # The non-holonomic model puts the whole flow norm along the heading.
    nh = run(log, build_config(log.meta))
    assert nh.position[-1, 0] == pytest.approx(math.hypot(0.3, 0.2) * t, rel=1e-9)


def test_streaming_equals_batch() -> None:
    rng = np.random.default_rng(3)
    log = planar_log(
        duration=30.0,
        speed=0.3,
        yaw_rate=0.03,
        pitch=0.05,
        speed_noise=0.01,
        gyro_noise=1e-3,
        rng=rng,
    )
    cfg = build_config(log.meta, sets=["flow.lever_arm_m=[0.3, 0.1, -0.2]"])
    batch = run(log, cfg)
    odo = Odometer(cfg)
    events = [(t, 0, i) for i, t in enumerate(log.imu.t)] + [
        (t, 1, i) for i, t in enumerate(log.flow.t)
    ]
    for t, kind, i in sorted(events):
        if kind == 0:
            odo.add_imu(t, log.imu.gyro[i], log.imu.accel[i])
        else:
            odo.add_flow(t, log.flow.v[i, 0], log.flow.v[i, 1], log.flow.height[i])
    stream = odo.trajectory()
    assert len(stream) == len(batch)
    for a, b in (
        (stream.position, batch.position),
        (stream.quat, batch.quat),
        (stream.cov_upper, batch.cov_upper),
        (stream.speed, batch.speed),
    ):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    assert odo.pose is not None and odo.pose.t == batch.t[-1]


def test_streaming_accel_initialisation_matches_batch() -> None:
    log = planar_log(duration=5.0, speed=0.2, pitch=0.1)
    cfg = build_config(None)  # attitude from the accelerometer
    batch = run(log, cfg)
    odo = Odometer(cfg)
    for t, g, a in zip(log.imu.t, log.imu.gyro, log.imu.accel, strict=True):
        odo.add_imu(t, g, a)
        for k in np.flatnonzero((log.flow.t > t) & (log.flow.t <= t + 1 / 200 - 1e-12)):
            odo.add_flow(log.flow.t[k], *log.flow.v[k], log.flow.height[k])
    np.testing.assert_allclose(odo.trajectory().position, batch.position, atol=1e-12)
    assert batch.rpy[0, 1] == pytest.approx(0.1, abs=1e-9)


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
    traj = run(log, build_config(log.meta, sets=sets))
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
        traj = run(log, cfg)
        finals.append(np.r_[traj.position[-1, :2], traj.yaw[-1]])
        if seed == 0:
            predicted = traj.cov[-1][np.ix_([0, 1, 5], [0, 1, 5])]
    noisefree = run(
        *_with_cfg(
            planar_log(duration=duration, speed=speed, yaw_rate=w, imu_rate=50.0, flow_rate=25.0)
        )
    )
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


def _with_cfg(log: Log) -> tuple[Log, dict]:
    return log, build_config(log.meta)


def test_low_quality_flow_is_dropped() -> None:
    log = planar_log(duration=10.0, speed=0.2)
    q = np.where((log.flow.t > 4) & (log.flow.t < 6), 0.0, 1.0)
    f = log.flow
    log2 = Log(log.imu, FlowStream(f.t, f.v, f.height, q), meta=log.meta)
    traj = run(log2, build_config(log.meta, sets=["flow.min_quality=0.5"]))
    assert len(traj) == int(np.sum(q >= 0.5))
    # The gap is bridged by the trapezoid at constant speed.
    assert traj.position[-1, 0] == pytest.approx(0.2 * (traj.t[-1] - traj.t[0]), rel=1e-9)


def test_imu_only_before_flow_keeps_attitude_integration() -> None:
    ti = np.arange(0, 2, 0.01)
    imu = ImuStream(ti, np.tile([0, 0, 0.1], (len(ti), 1)), np.tile([0, 0, 9.8], (len(ti), 1)))
    flow = FlowStream(
        np.array([1.5, 1.6]),
        np.array([[0.1, 0.0], [0.1, 0.0]]),
        np.array([0.3, 0.3]),
        np.full(2, np.nan),
    )
    traj = run(Log(imu, flow).validate(), build_config(None, sets=["initial.attitude=config"]))
    assert traj.yaw[0] == pytest.approx(0.15, rel=1e-9)


def test_starting_on_the_reference_inherits_its_noise() -> None:
    from flowodom.log import ReferenceStream

    log = planar_log(duration=5.0, speed=0.2)
    ref = ReferenceStream(np.array([0.0, 5.0]), np.array([[3.0, 4.0, 1.0], [4.0, 4.0, 1.0]]))
    log = Log(log.imu, log.flow, reference=ref, meta=log.meta).validate()
    sets = ["reference.sigma_xy_m=0.3", "reference.sigma_z_m=0.5", "initial.position=auto"]
    traj = run(log, build_config(log.meta, sets=sets))
    np.testing.assert_allclose(traj.position[0], [3.0, 4.0, 1.0], atol=1e-9)
    assert traj.cov_entry("x", "x")[0] == pytest.approx(0.09, rel=1e-3)
    assert traj.cov_entry("z", "z")[0] == pytest.approx(0.25, rel=1e-6)
