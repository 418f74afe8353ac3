"""Section 2.1 dead reckoning against analytic results."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from flowodom import Odometer, build_config, run
from flowodom.log import FlowStream, ImuStream, Log
from synth import feed, planar_log

SIGMA_V, SIGMA_W = 0.02, 7.27e-4


def test_straight_line_is_exact() -> None:
    log = planar_log(duration=100.0, speed=0.4)
    traj = run(log, build_config(log.meta)).trajectory
    t = traj.t - traj.t[0]
    np.testing.assert_allclose(traj.position[:, 0], 0.4 * t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(traj.position[:, 1:], 0.0, atol=1e-12)
    np.testing.assert_allclose(traj.speed, 0.4, rtol=1e-12)
    np.testing.assert_allclose(traj.yaw, 0.0, atol=1e-12)


def test_constant_rate_circle_closes() -> None:
    w, v = 0.02, 0.3
    period = 2 * math.pi / w
    log = planar_log(duration=period + 1.0, speed=v, yaw_rate=w)
    traj = run(log, build_config(log.meta)).trajectory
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
    traj = run(log, build_config(log.meta)).trajectory
    length = 0.5 * (traj.t[-1] - traj.t[0])
    assert traj.position[-1, 2] == pytest.approx(length * math.sin(a), rel=1e-9)
    assert traj.position[-1, 0] == pytest.approx(length * math.cos(a), rel=1e-9)


def test_mounting_rotation_gives_same_path() -> None:
    base = run(planar_log(duration=40.0, speed=0.3, yaw_rate=0.01)).trajectory
    turned = run(planar_log(duration=40.0, speed=0.3, yaw_rate=0.01, mount_yaw_deg=90)).trajectory
    np.testing.assert_allclose(turned.position, base.position, atol=1e-9)
    # Without declaring the mounting the sensor's axes are taken for the body's: a holonomic
    # run then drives sideways.
    log = planar_log(duration=40.0, speed=0.3, mount_yaw_deg=90)
    holonomic = ["motion.model=holonomic"]
    declared = run(log, sets=holonomic).trajectory
    bare = {k: log.meta[k] for k in ("initial", "speed")}
    undeclared = run(dataclasses.replace(log, meta=bare), sets=holonomic).trajectory
    assert np.linalg.norm(undeclared.position[-1] - declared.position[-1]) > 1.0


def test_reversing_gives_negative_speed() -> None:
    log = planar_log(duration=20.0, speed=lambda t: np.where(t < 10.0, 0.2, -0.2))
    traj = run(log, build_config(log.meta)).trajectory
    assert np.all(traj.speed[traj.t < 9.9] > 0) and np.all(traj.speed[traj.t > 10.1] < 0)
    assert traj.position[-1, 0] == pytest.approx(0.0, abs=2e-3)


def test_holonomic_follows_sideways_slide() -> None:
    log = planar_log(duration=20.0, speed=0.3, lateral=0.2)
    cfg = build_config(log.meta, sets=["motion.model=holonomic"])
    traj = run(log, cfg).trajectory
    t = traj.t[-1] - traj.t[0]
    np.testing.assert_allclose(traj.position[-1, :2], [0.3 * t, 0.2 * t], rtol=1e-9)
    # The non-holonomic model puts the whole flow norm along the heading.
    nh = run(log, build_config(log.meta)).trajectory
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
    batch = run(log, cfg).trajectory
    odo = Odometer(cfg, history=None)
    feed(odo, log)
    stream = odo.trajectory()
    assert len(stream) == len(batch)
    for a, b in (
        (stream.position, batch.position),
        (stream.quat_wxyz, batch.quat_wxyz),
        (stream.cov_upper, batch.cov_upper),
        (stream.speed, batch.speed),
    ):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    assert odo.pose is not None and odo.pose.t == batch.t[-1]


def test_streaming_accel_initialisation_matches_batch() -> None:
    log = planar_log(duration=5.0, speed=0.2, pitch=0.1)
    cfg = build_config(None)  # attitude from the accelerometer
    batch = run(log, cfg).trajectory
    odo = Odometer(cfg, history=None)
    for t, g, a in zip(log.imu.t, log.imu.gyro, log.imu.accel, strict=True):
        odo.add_imu(t, g, a)
        for k in np.flatnonzero((log.flow.t > t) & (log.flow.t <= t + 1 / 200 - 1e-12)):
            odo.add_flow(log.flow.t[k], *log.flow.v[k], log.flow.height[k])
    np.testing.assert_allclose(odo.trajectory().position, batch.position, atol=1e-12)
    assert batch.rpy[0, 1] == pytest.approx(0.1, abs=1e-9)


def test_low_quality_flow_is_dropped() -> None:
    log = planar_log(duration=10.0, speed=0.2)
    q = np.where((log.flow.t > 4) & (log.flow.t < 6), 0.0, 1.0)
    f = log.flow
    log2 = Log(log.imu, FlowStream(f.t, f.v, f.height, q), meta=log.meta)
    traj = run(log2, build_config(log.meta, sets=["flow.min_quality=0.5"])).trajectory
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
    traj = run(
        Log(imu, flow).validate(), build_config(None, sets=["initial.attitude=config"])
    ).trajectory
    assert traj.yaw[0] == pytest.approx(0.15, rel=1e-9)


def test_starting_on_the_reference_inherits_its_noise() -> None:
    from flowodom.log import ReferenceStream

    log = planar_log(duration=5.0, speed=0.2)
    ref = ReferenceStream(np.array([0.0, 5.0]), np.array([[3.0, 4.0, 1.0], [4.0, 4.0, 1.0]]))
    log = Log(log.imu, log.flow, reference=ref, meta=log.meta).validate()
    sets = ["reference.sigma_xy_m=0.3", "reference.sigma_z_m=0.5", "initial.position=auto"]
    traj = run(log, build_config(log.meta, sets=sets)).trajectory
    np.testing.assert_allclose(traj.position[0], [3.0, 4.0, 1.0], atol=1e-9)
    assert traj.cov_entry("x", "x")[0] == pytest.approx(0.09, rel=1e-3)
    assert traj.cov_entry("z", "z")[0] == pytest.approx(0.25, rel=1e-6)
