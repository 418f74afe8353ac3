"""Read speed of the container readers on synthetic recordings, as a table.

    .venv/bin/python benchmarks/readers.py [--minutes 10]

Each recording holds a 200 Hz IMU and a 100 Hz velocity source (ROS: sensor_msgs/Imu and
geometry_msgs/TwistStamped; ULog: sensor_combined and sensor_optical_flow). The table gives the
wall time of `flowodom.io.read_log` and messages per second; for ROS it also gives the time of
deserialising every message with rosbags, which the vectorised field extraction replaces.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from flowodom.io import read_log

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from ulog_writer import ULogWriter  # noqa: E402


def write_bag(path: Path, fmt: str, seconds: float) -> int:
    store = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    T = store.types
    ros1 = fmt == "ros1"
    Vec, Time = T["geometry_msgs/msg/Vector3"], T["builtin_interfaces/msg/Time"]

    def header(ns: int):  # type: ignore[no-untyped-def]
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        extra = {"seq": 0} if ros1 else {}
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id="base_link", **extra)

    cov = np.zeros(9)
    rng = np.random.default_rng(0)
    n = int(seconds * 200)
    out: list[tuple[str, int, object]] = []
    for k in range(n):
        ns = 1_000_000_000 + k * 5_000_000
        g, a = rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.1 + [0, 0, 9.81]
        out.append(
            (
                "/imu",
                ns,
                T["sensor_msgs/msg/Imu"](
                    header=header(ns),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                    orientation_covariance=cov,
                    angular_velocity=Vec(x=g[0], y=g[1], z=g[2]),
                    angular_velocity_covariance=cov,
                    linear_acceleration=Vec(x=a[0], y=a[1], z=a[2]),
                    linear_acceleration_covariance=cov,
                ),
            )
        )
        if k % 2 == 0:
            out.append(
                (
                    "/twist",
                    ns,
                    T["geometry_msgs/msg/TwistStamped"](
                        header=header(ns),
                        twist=T["geometry_msgs/msg/Twist"](
                            linear=Vec(x=1.0, y=0.0, z=0.0), angular=Vec(x=0.0, y=0.0, z=0.0)
                        ),
                    ),
                )
            )
    types = {"/imu": "sensor_msgs/msg/Imu", "/twist": "geometry_msgs/msg/TwistStamped"}
    if ros1:
        with Writer1(path) as w:
            conns = {t: w.add_connection(t, ty, typestore=store) for t, ty in types.items()}
            for topic, ns, m in out:
                w.write(conns[topic], ns, store.serialize_ros1(m, types[topic]))
    else:
        with Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            conns = {t: w.add_connection(t, ty, typestore=store) for t, ty in types.items()}
            for topic, ns, m in out:
                w.write(conns[topic], ns, store.serialize_cdr(m, types[topic]))
    return len(out)


def write_ulog(path: Path, seconds: float) -> int:
    w = ULogWriter(0)
    w.fmt(
        "sensor_combined",
        [("uint64_t", "timestamp"), ("float[3]", "gyro_rad"), ("float[3]", "accelerometer_m_s2")],
    )
    w.fmt(
        "sensor_optical_flow",
        [
            ("uint64_t", "timestamp"),
            ("float[2]", "pixel_flow"),
            ("float", "distance_m"),
            ("uint32_t", "integration_timespan_us"),
        ],
    )
    imu, flow = w.add("sensor_combined"), w.add("sensor_optical_flow")
    n = int(seconds * 200)
    for k in range(n):
        ts = 1_000_000 + 5000 * k
        w.data(imu, {"timestamp": ts, "accelerometer_m_s2": [0.0, 0.0, -9.81]})
        if k % 2 == 0:
            w.data(
                flow,
                {
                    "timestamp": ts,
                    "pixel_flow": [0.0, 0.01],
                    "distance_m": 1.0,
                    "integration_timespan_us": 10_000,
                },
            )
    path.write_bytes(w.bytes())
    return n + n // 2


def deserialize_all(path: Path) -> float:
    t = time.perf_counter()
    with AnyReader([path]) as r:
        for c, _, raw in r.messages():
            r.deserialize(raw, c.msgtype)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    args = ap.parse_args()
    seconds = args.minutes * 60
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for name, make in (
            ("ROS 1 bag", lambda p: write_bag(p, "ros1", seconds)),
            ("MCAP", lambda p: write_bag(p, "mcap", seconds)),
            ("PX4 ULog", lambda p: write_ulog(p, seconds)),
        ):
            p = Path(d) / {"ROS 1 bag": "b.bag", "MCAP": "m", "PX4 ULog": "u.ulg"}[name]
            n = make(p)
            if name == "MCAP":
                p = p / "m.mcap"
            t = time.perf_counter()
            read_log(p)
            wall = time.perf_counter() - t
            per_msg = deserialize_all(p) if name != "PX4 ULog" else float("nan")
            rows.append((name, n, wall, n / wall, per_msg))
    print(f"{args.minutes:g} min of 200 Hz IMU + 100 Hz velocity/flow")
    print(
        f"{'format':<10} {'messages':>9} {'read_log s':>11} {'msg/s':>11} {'rosbags deser. s':>17}"
    )
    for name, n, wall, rate, per_msg in rows:
        print(f"{name:<10} {n:>9d} {wall:>11.2f} {rate:>11.0f} {per_msg:>17.2f}")


if __name__ == "__main__":
    main()
