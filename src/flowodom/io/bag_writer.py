"""The trajectory as a ROS 1 bag, a ROS 2 bag or an MCAP file (through rosbags): one
nav_msgs/Odometry with covariance per pose, for Foxglove and rviz. ROS frames are the project's
(REP-103/105); only the quaternion order changes (qw, qx, qy, qz -> ROS x, y, z, w).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_path, remove_stale, reported, temp_prefix
from ..errors import InputError
from ..trajectory import Trajectory
from .ros_fields import ODOM


def write_trajectory_bag(
    traj: Trajectory,
    path: str | Path,
    fmt: str,
    *,
    topic: str = "/flowodom/odometry",
    frame_id: str = "odom",
    child_frame_id: str = "base_link",
    twist_var: tuple[float, float] = (0.0, 0.0),
) -> None:
    """Write the trajectory as nav_msgs/Odometry messages (one per pose), atomically.

    fmt: 'ros1' (a .bag file), 'mcap' (one .mcap file, ROS 2 profile) or 'ros2' (a rosbag2
    directory, sqlite3). Pose covariance is `traj.cov` (rows x, y, z, roll, pitch, yaw: the
    ROS layout); twist holds speed along body x and the yaw rate, with variances `twist_var`
    (speed m^2/s^2, yaw rate rad^2/s^2), zero when not given.
    """
    from rosbags.typesys import Stores, get_typestore

    if fmt not in ("ros1", "ros2", "mcap"):
        raise ValueError(f"unknown bag format {fmt!r}")
    store = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    msgs = list(_odometry_messages(traj, store, frame_id, child_frame_id, twist_var))
    target = Path(path)
    with reported(target):
        target.parent.mkdir(parents=True, exist_ok=True)
        remove_stale(target)
        tmpdir = Path(tempfile.mkdtemp(prefix=temp_prefix(target), dir=target.parent))
    try:
        if fmt == "ros1":
            from rosbags.rosbag1 import Writer as Writer1

            out = tmpdir / "out.bag"
            with Writer1(out) as w:
                conn = w.add_connection(topic, ODOM, typestore=store)
                for ns, m in msgs:
                    w.write(conn, ns, store.serialize_ros1(m, ODOM))
        else:
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Writer2

            plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
            out = tmpdir / "bag"
            with Writer2(out, version=9, storage_plugin=plugin) as w:
                conn = w.add_connection(topic, ODOM, typestore=store)
                for ns, m in msgs:
                    w.write(conn, ns, store.serialize_cdr(m, ODOM))
            if fmt == "mcap":
                out = out / "bag.mcap"
        if out.is_dir():
            if target.exists():
                # Only an earlier rosbag2 output is replaced; never some other directory.
                if not (target.is_dir() and (target / "metadata.yaml").exists()):
                    raise InputError(str(target), "exists and is not a rosbag2 directory")
                os.replace(target, tmpdir / "old")
            os.replace(out, target)
        else:
            with atomic_path(target) as tmp:
                os.replace(out, tmp)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)


def _odometry_messages(
    traj: Trajectory, store: Any, frame_id: str, child: str, twist_var: tuple[float, float]
) -> Iterable[tuple[int, Any]]:
    T = store.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Odometry, Pose, Point = T[ODOM], T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"]
    Quat, PoseCov = T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/PoseWithCovariance"]
    Twist, TwistCov = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/TwistWithCovariance"]
    Vec = T["geometry_msgs/msg/Vector3"]
    ros1 = "seq" in Header.__dataclass_fields__
    cov = np.ascontiguousarray(traj.cov.reshape(len(traj), 36))
    yaw = np.unwrap(traj.yaw)
    rate = (np.gradient(yaw, traj.t) if len(traj) > 1 else np.zeros(len(traj))).tolist()
    tcov = np.zeros(36)
    tcov[0], tcov[35] = twist_var
    # Plain Python numbers: the message classes are built once per pose, so numpy scalar
    # indexing would dominate the writer's time.
    ns_all = np.round(traj.t * 1e9).astype(np.int64).tolist()
    pos, quat, speed = traj.position.tolist(), traj.quat_wxyz.tolist(), traj.speed.tolist()
    for k, ns in enumerate(ns_all):
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        hdr = (
            Header(seq=k, stamp=stamp, frame_id=frame_id)
            if ros1
            else Header(stamp=stamp, frame_id=frame_id)
        )
        px, py, pz = pos[k]
        qw, qx, qy, qz = quat[k]
        yield (
            ns,
            Odometry(
                header=hdr,
                child_frame_id=child,
                pose=PoseCov(
                    pose=Pose(
                        position=Point(x=px, y=py, z=pz), orientation=Quat(x=qx, y=qy, z=qz, w=qw)
                    ),
                    covariance=cov[k],
                ),
                twist=TwistCov(
                    twist=Twist(
                        linear=Vec(x=speed[k], y=0.0, z=0.0),
                        angular=Vec(x=0.0, y=0.0, z=rate[k]),
                    ),
                    covariance=tcov,
                ),
            ),
        )
