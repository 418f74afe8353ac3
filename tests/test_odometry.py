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


def _interval_log(integration: str, holonomic: bool = False) -> tuple[Log, np.ndarray]:
    """A straight run at a speed that varies, its flow samples the mean speed since the previous
    sample (a PMW3901's counts over time) at 100 Hz with a fifth of the samples missing, as on
    the Crazyflie logs; and s(t), the distance travelled by time t (m)."""
    rng = np.random.default_rng(11)
    ti = np.arange(0.0, 30.0, 0.005)
    imu = ImuStream(ti, np.zeros((len(ti), 3)), np.tile([0.0, 0.0, 9.80665], (len(ti), 1)))
    grid = np.arange(0.013, 29.9, 0.01)
    tf = grid[rng.random(len(grid)) > 0.2]

    def dist(t: np.ndarray) -> np.ndarray:
        return 0.5 * t - 0.2 * np.cos(t) + 0.05 * np.sin(3.0 * t)

    mean = np.diff(dist(tf)) / np.diff(tf)
    v = np.column_stack([mean, np.zeros(len(mean))])
    flow = FlowStream(tf[1:], v, np.full(len(mean), 0.4), np.full(len(mean), np.nan))
    meta = {
        # A still IMU would read as parked and clamp the speed: the speed is the flow's alone.
        "speed": {"scale": "none", "clamp_when_stationary": False},
        "flow": {"integration": integration},
        "motion": {"model": "holonomic" if holonomic else "nonholonomic"},
        "initial": {"attitude": "config", "rpy_deg": [0.0, 0.0, 0.0]},
    }
    return Log(imu, flow, meta=meta).validate(), dist(tf)


@pytest.mark.parametrize("holonomic", [False, True])
def test_interval_samples_integrate_over_their_own_interval(holonomic: bool) -> None:
    """[flow] integration = interval: the run ends where the vehicle went (s(t) exactly, a
    straight line) though the intervals are uneven; the trapezoid rule ends where the sum of
    (v[k-1] + v[k]) / 2 dt[k], computed here, says; the Odometer gives the batch's numbers."""
    log, s = _interval_log("interval", holonomic)
    traj = run(log, build_config(log.meta)).trajectory
    np.testing.assert_allclose(traj.position[:, 0] - traj.position[0, 0], s[1:] - s[1], atol=1e-9)
    v, dt = log.flow.v[:, 0], np.diff(log.flow.t)
    trap_log, _ = _interval_log("trapezoid", holonomic)
    trap = run(trap_log, build_config(trap_log.meta)).trajectory
    expected = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    np.testing.assert_allclose(trap.position[:, 0] - trap.position[0, 0], expected, atol=1e-9)
    # The uneven intervals are what the rule changes: millimetres over the 30 s run here.
    assert np.max(np.abs(expected - (s[1:] - s[1]))) > 2e-3
    odo = Odometer(build_config(log.meta), history=None)
    feed(odo, log)
    streamed = odo.trajectory()
    np.testing.assert_allclose(streamed.position, traj.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(streamed.cov_upper, traj.cov_upper, rtol=0, atol=1e-12)
    # Along the track the variance grows by the speed noise over each interval, never less.
    assert np.all(np.isfinite(traj.cov_upper)) and np.all(np.diff(traj.cov_upper[:, 0]) >= 0.0)


def test_interval_first_sample_grows_no_covariance_along_its_velocity() -> None:
    """The first flow sample has no interval: with the IMU running 5 s before it, its pose's
    covariance is the trapezoid run's (nothing moved along its 2 m/s, nothing grew)."""
    rng = np.random.default_rng(0)
    ti = np.arange(0.0, 8.0, 0.005)
    # A noisy IMU, so that the vehicle is not parked (a parked one holds the covariance).
    gyro = rng.normal(0.0, 0.01, (len(ti), 3))
    accel = np.tile([0.0, 0.0, 9.80665], (len(ti), 1)) + rng.normal(0.0, 0.05, (len(ti), 3))
    imu = ImuStream(ti, gyro, accel)
    tf = np.arange(5.0, 8.0, 0.01)
    flow = FlowStream(
        tf, np.tile([2.0, 0.0], (len(tf), 1)), np.full(len(tf), 0.4), np.full(len(tf), np.nan)
    )
    first = {}
    for integration in ("trapezoid", "interval"):
        meta = {
            "speed": {"scale": "none"},
            "flow": {"integration": integration},
            "initial": {"attitude": "config", "rpy_deg": [0.0, 0.0, 0.0]},
        }
        log = Log(imu, flow, meta=meta).validate()
        first[integration] = run(log, build_config(meta)).trajectory.cov_upper[0]
    np.testing.assert_allclose(first["interval"], first["trapezoid"], rtol=1e-12, atol=1e-15)
