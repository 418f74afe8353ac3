"""Exact synthetic sensor data for analytic tests (no noise unless asked)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from flowodom import Odometer, RunResult, run
from flowodom.config import Config
from flowodom.log import FlowStream, ImuStream, Log

G = 9.80665


def planar_log(
    duration: float = 60.0,
    speed: float | Callable[[np.ndarray], np.ndarray] = 0.3,
    yaw_rate: float = 0.0,
    pitch: float = 0.0,
    mount_yaw_deg: float = 0.0,
    imu_rate: float = 200.0,
    flow_rate: float = 100.0,
    height: float = 0.4,
    lateral: float = 0.0,
    speed_noise: float = 0.0,
    gyro_noise: float = 0.0,
    rng: np.random.Generator | None = None,
    flow_offset: float = 0.003,
) -> Log:
    """A vehicle at constant pitch turning at a constant yaw rate (rad/s).

    `speed` is m/s (or a function of time), `lateral` a body-y velocity (m/s, sideways slide).
    The flow sensor is rotated by `mount_yaw_deg` about z; noises are white densities
    (m/s and rad/s per sqrt(Hz)).
    """
    rng = rng or np.random.default_rng(0)
    ti = np.arange(0.0, duration, 1.0 / imu_rate)
    tf = np.arange(flow_offset, duration, 1.0 / flow_rate)
    gyro = np.zeros((len(ti), 3))
    # A constant yaw rate about world z seen in a body pitched by `pitch`.
    gyro[:, 0] = -np.sin(pitch) * yaw_rate
    gyro[:, 2] = np.cos(pitch) * yaw_rate
    if gyro_noise:
        gyro += rng.normal(0.0, gyro_noise * np.sqrt(imu_rate), gyro.shape)
    accel = np.tile([-np.sin(pitch) * G, 0.0, np.cos(pitch) * G], (len(ti), 1))
    v = speed(tf) if callable(speed) else np.full(len(tf), float(speed))
    vb = np.column_stack([v, np.full(len(tf), lateral), np.zeros(len(tf))])
    # Noise along the body x axis only: the norm of a vector with noise across the heading
    # is biased upward by sigma^2 / (2 V), a real property of eq. 3's speed rule.
    if speed_noise:
        vb[:, 0] += rng.normal(0.0, speed_noise * np.sqrt(flow_rate), len(tf))
    r_bs = Rotation.from_euler("z", mount_yaw_deg, degrees=True)
    vs = r_bs.inv().apply(vb)[:, :2]
    meta = {
        # The synthetic flow is exactly scaled: no calibration, and no scale uncertainty.
        "speed": {"scale": "none", "uncalibrated_sigma": 0.0},
        # Nor has its gyro a bias: the paper's eq. 7 is the white gyro noise alone.
        "noise": {"gyro_offset_sigma": 0.0},
        "flow": {"mount_rpy_deg": [0.0, 0.0, mount_yaw_deg]},
        "initial": {"attitude": "config", "rpy_deg": [0.0, float(np.degrees(pitch)), 0.0]},
    }
    log = Log(
        ImuStream(ti, gyro, accel),
        FlowStream(tf, vs, np.full(len(tf), height), np.full(len(tf), np.nan)),
        meta=meta,
    )
    return log.validate()


def feed(odo: Odometer, log: Log, reference: bool = False) -> None:
    """Every sample of `log` into a streaming Odometer in time order, ties in the batch order
    (IMU, flow, wheels, stationary, with `reference` the reference's positions, the
    magnetometer, the orientation)."""
    events = [(t, 0, i) for i, t in enumerate(log.imu.t)]
    events += [(t, 1, i) for i, t in enumerate(log.flow.t)]
    if log.wheels is not None:
        events += [(t, 2, i) for i, t in enumerate(log.wheels.t)]
    if log.stationary is not None:
        events += [(t, 3, i) for i, t in enumerate(log.stationary.t)]
    if reference and log.reference is not None:
        events += [(t, 4, i) for i, t in enumerate(log.reference.t)]
    if log.mag is not None:
        events += [(t, 5, i) for i, t in enumerate(log.mag.t)]
    if log.orientation is not None:
        events += [(t, 6, i) for i, t in enumerate(log.orientation.t)]
    for t, kind, i in sorted(events):
        if kind == 0:
            odo.add_imu(t, log.imu.gyro[i], log.imu.accel[i])
        elif kind == 1:
            odo.add_flow(t, *log.flow.v[i], log.flow.height[i], log.flow.quality[i])
        elif kind == 2:
            assert log.wheels is not None
            odo.add_wheels(t, log.wheels.speed[i])
        elif kind == 3:
            assert log.stationary is not None
            odo.add_stationary(t, bool(log.stationary.stationary[i]))
        elif kind == 4:
            assert log.reference is not None
            odo.add_reference(t, log.reference.position[i])
        elif kind == 5:
            assert log.mag is not None
            odo.add_mag(t, log.mag.b[i])
        else:
            assert log.orientation is not None
            odo.add_orientation(t, log.orientation.quat[i], log.orientation.sigma[i])


def assert_streaming_equals_batch(log: Log, cfg: Config) -> RunResult:
    """Run `log` in batch and fed sample by sample to an Odometer under `cfg`: the same poses,
    attitudes and covariances (to 1e-9) and warnings. Returns the batch run."""
    batch = run(log, cfg)
    odo = Odometer(cfg, history=None)
    feed(odo, log)
    stream = odo.trajectory()
    assert len(stream) == len(batch.trajectory)
    for a, b in (
        (stream.position, batch.trajectory.position),
        (stream.quat_wxyz, batch.trajectory.quat_wxyz),
        (stream.cov_upper, batch.trajectory.cov_upper),
    ):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    assert odo.warnings == batch.warnings
    return batch
