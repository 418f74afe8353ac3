"""A ground robot's ROS 1 bag as real ones come (a Husky's, robot_localization's test bags):
an IMU mounted rotated in `imu_link` with no /tf_static recorded (the launch file published
it), its own orientation and covariances; a wheel controller's odometry at 10 Hz with its twist
covariance; a GPS fix at 5 Hz with its position covariance. The truth is kept beside it."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pymap3d
from numpy.typing import NDArray
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

Array = NDArray[np.float64]

G = 9.80665
T0 = 1_600_000_000.0
LAT0, LON0, ALT0 = 40.44, -79.94, 300.0  # Pittsburgh
# imu_link in base_link: rotated +90 deg about x, then -90 deg about z (extrinsically), the
# mounting robot_localization's Husky test describes.
MOUNT = Rotation.from_euler("xz", [90.0, -90.0], degrees=True)
STATIC = "0.2 -0.07 0.19 {} {} {} base_link imu_link".format(*MOUNT.as_euler("ZYX"))
YAW0_DEG = 40.0
IMU_HZ, WHEEL_HZ, GPS_HZ = 50.0, 10.0, 5.0
GYRO_NOISE = 0.002  # rad/s per sample
ACCEL_NOISE = 0.02  # m/s^2 per sample
SPEED_SIGMA = 0.02  # m/s per wheel message (its twist covariance says so)
GPS_SIGMA = 0.5  # m, horizontal and vertical (its position covariance says so)
ORIENT_SIGMA = (0.01, 0.01, 0.05)  # rad: roll, pitch, yaw of the IMU's own filter


@dataclass(frozen=True)
class Truth:
    """The drive: times (s, the bag's clock), ENU positions (m), yaw (rad), speed (m/s),
    yaw rate (rad/s); and what the IMU wrote in its own frame (gyro, accel)."""

    t: Array
    position: Array
    yaw: Array
    speed: Array
    yaw_rate: Array


BENDS_S = 40.0  # one period of S-bends


def drive(duration: float = 140.0, rest: float = 5.0, straight: float = 20.0) -> Truth:
    """Parked for `rest` s, then at 1 m/s: `straight` s ahead, one period of S-bends (yaw rate
    0.1 rad/s amplitude), `straight` s ahead again, S-bends to the end; on level ground,
    starting at heading YAW0_DEG."""
    t = np.arange(0.0, duration, 0.001)
    first = rest + straight
    second = first + BENDS_S + straight
    bends = ((t >= first) & (t < first + BENDS_S)) | (t >= second)
    ramp = np.clip((t - rest) / 2.0, 0.0, 1.0)
    speed = 1.0 * ramp
    yaw_rate = np.where(bends, 0.1 * np.sin(2 * math.pi * (t - first) / BENDS_S), 0.0)
    dt = np.diff(t, prepend=t[0])
    yaw = math.radians(YAW0_DEG) + np.cumsum(yaw_rate * dt)
    vel = speed[:, None] * np.column_stack([np.cos(yaw), np.sin(yaw)])
    xy = np.cumsum(vel * dt[:, None], axis=0)
    position = np.column_stack([xy, np.zeros(len(t))])
    return Truth(T0 + t, position, yaw, speed, yaw_rate)


def _at(truth: Truth, hz: float, offset: float = 0.0) -> NDArray[np.int64]:
    step = round(1.0 / (hz * 0.001))
    return np.arange(round(offset / 0.001), len(truth.t), step)


def write_ground_bag(path: Path, truth: Truth, seed: int = 0) -> Path:
    """The bag at `path`; sensor noise from `seed`."""
    rng = np.random.default_rng(seed)
    store = get_typestore(Stores.ROS1_NOETIC)
    T = store.types
    Vec, Quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    Point, Time = T["geometry_msgs/msg/Point"], T["builtin_interfaces/msg/Time"]

    def hdr(t: float, frame: str):  # type: ignore[no-untyped-def]
        ns = round(t * 1e9)
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)

    msgs = []
    # Body rates and specific force (level ground: the centripetal and along-track accelerations).
    dspeed = np.gradient(truth.speed, truth.t)
    for k in _at(truth, IMU_HZ):
        t = float(truth.t[k])
        gyro_b = np.array([0.0, 0.0, truth.yaw_rate[k]])
        accel_b = np.array([dspeed[k], truth.speed[k] * truth.yaw_rate[k], G])
        gyro = MOUNT.inv().apply(gyro_b) + rng.normal(0.0, GYRO_NOISE, 3)
        accel = MOUNT.inv().apply(accel_b) + rng.normal(0.0, ACCEL_NOISE, 3)
        # REP-145: the IMU frame's orientation in ENU, from its own filter (with its errors).
        body = Rotation.from_euler("ZYX", [truth.yaw[k], 0.0, 0.0])
        err = Rotation.from_rotvec(rng.normal(0.0, 1.0, 3) * np.array(ORIENT_SIGMA))
        qx, qy, qz, qw = (err * body * MOUNT).as_quat()
        cov9 = np.zeros(9)
        cov9[[0, 4, 8]] = np.square(ORIENT_SIGMA)
        msgs.append(
            (
                "/imu/data",
                "sensor_msgs/msg/Imu",
                t,
                T["sensor_msgs/msg/Imu"](
                    header=hdr(t, "imu_link"),
                    orientation=Quat(x=qx, y=qy, z=qz, w=qw),
                    orientation_covariance=cov9,
                    angular_velocity=Vec(x=gyro[0], y=gyro[1], z=gyro[2]),
                    angular_velocity_covariance=np.full(9, 0.0),
                    linear_acceleration=Vec(x=accel[0], y=accel[1], z=accel[2]),
                    linear_acceleration_covariance=np.full(9, 0.0),
                ),
            )
        )
    cov36 = np.zeros(36)
    cov36[0] = SPEED_SIGMA**2
    cov36[35] = 0.03**2
    for k in _at(truth, WHEEL_HZ, 0.003):
        t = float(truth.t[k])
        v = truth.speed[k] + rng.normal(0.0, SPEED_SIGMA)
        msgs.append(
            (
                "/husky_velocity_controller/odom",
                "nav_msgs/msg/Odometry",
                t,
                T["nav_msgs/msg/Odometry"](
                    header=hdr(t, "odom"),
                    child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](
                        pose=T["geometry_msgs/msg/Pose"](
                            position=Point(x=0.0, y=0.0, z=0.0),
                            orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0),
                        ),
                        covariance=np.zeros(36),
                    ),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=T["geometry_msgs/msg/Twist"](
                            linear=Vec(x=v, y=0.0, z=0.0),
                            angular=Vec(x=0.0, y=0.0, z=truth.yaw_rate[k]),
                        ),
                        covariance=cov36,
                    ),
                ),
            )
        )
    cov9 = np.zeros(9)
    cov9[[0, 4, 8]] = GPS_SIGMA**2
    for k in _at(truth, GPS_HZ, 0.011):
        t = float(truth.t[k])
        e, n, u = truth.position[k] + rng.normal(0.0, GPS_SIGMA, 3)
        lat, lon, alt = pymap3d.enu2geodetic(e, n, u, LAT0, LON0, ALT0)
        msgs.append(
            (
                "/navsat/fix",
                "sensor_msgs/msg/NavSatFix",
                t,
                T["sensor_msgs/msg/NavSatFix"](
                    header=hdr(t, "gps"),
                    status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
                    latitude=float(lat),
                    longitude=float(lon),
                    altitude=float(alt),
                    position_covariance=cov9,
                    position_covariance_type=2,
                ),
            )
        )
    msgs.sort(key=lambda m: m[2])
    with Writer(path) as w:
        conns = {}
        for topic, ty, t, m in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, ty, typestore=store)
            w.write(conns[topic], round((t + 0.004) * 1e9), store.serialize_ros1(m, ty))
    return path
