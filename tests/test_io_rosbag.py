"""ROS 1 / ROS 2 / MCAP reader and the trajectory bag writer: fixtures written with rosbags'
own writers, values and frames checked against what was written."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from scipy.spatial.transform import Rotation

from flowodom.cli import main as cli_main
from flowodom.errors import InputError
from flowodom.io import ReadOptions, read_log, read_recording, sniff_format
from flowodom.io.bag_writer import write_trajectory_bag
from flowodom.rotations import quat_from_rpy
from flowodom.trajectory import Trajectory

T0 = 1_700_000_000.0
N_IMU, N_ODOM = 100, 50
LAT0, LON0, ALT0 = 47.1, -119.3, 300.0
BAG_DELAY_NS = 7_000_000  # the bag receives each message 7 ms after its header stamp


def _ns(t: float) -> int:
    return round(t * 1e9)


def _messages(store, extra: bool = False):  # type: ignore[no-untyped-def]
    T = store.types
    ros1 = "seq" in T["std_msgs/msg/Header"].__dataclass_fields__
    Time, Vec = T["builtin_interfaces/msg/Time"], T["geometry_msgs/msg/Vector3"]
    Quat, Point = T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Point"]

    def hdr(t: float, frame: str):  # type: ignore[no-untyped-def]
        ns = _ns(t)
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        kw = {"seq": 0} if ros1 else {}
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame, **kw)

    out = []
    # Static mountings: IMU upside down (roll 180), flow sensor yawed 90 deg and offset.
    tfs = []
    for child, rpy, xyz in (
        ("imu_link", (math.pi, 0.0, 0.0), (0.0, 0.0, 0.0)),
        ("flow_link", (0.0, 0.0, math.pi / 2), (0.2, -0.1, -0.05)),
    ):
        qx, qy, qz, qw = Rotation.from_euler("ZYX", rpy[::-1]).as_quat()
        tfs.append(
            T["geometry_msgs/msg/TransformStamped"](
                header=hdr(T0, "base_link"),
                child_frame_id=child,
                transform=T["geometry_msgs/msg/Transform"](
                    translation=Vec(x=xyz[0], y=xyz[1], z=xyz[2]),
                    rotation=Quat(x=qx, y=qy, z=qz, w=qw),
                ),
            )
        )
    out.append(
        ("/tf_static", "tf2_msgs/msg/TFMessage", T0, T["tf2_msgs/msg/TFMessage"](transforms=tfs))
    )
    cov9 = np.zeros(9)
    for k in range(N_IMU):
        t = T0 + 0.01 * k
        out.append(
            (
                "/imu",
                "sensor_msgs/msg/Imu",
                t,
                T["sensor_msgs/msg/Imu"](
                    header=hdr(t, "imu_link"),
                    orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0),
                    orientation_covariance=cov9,
                    angular_velocity=Vec(x=0.1, y=0.2, z=0.3 + 0.001 * k),
                    angular_velocity_covariance=cov9,
                    linear_acceleration=Vec(x=0.5, y=-0.25, z=-9.81),
                    linear_acceleration_covariance=cov9,
                ),
            )
        )
    cov36 = np.zeros(36)
    for k in range(N_ODOM):
        t = T0 + 0.02 * k + 0.001
        out.append(
            (
                "/twist",
                "geometry_msgs/msg/TwistStamped",
                t,
                T["geometry_msgs/msg/TwistStamped"](
                    header=hdr(t, "flow_link"),
                    twist=T["geometry_msgs/msg/Twist"](
                        linear=Vec(x=1.0 + 0.01 * k, y=-0.2, z=0.0),
                        angular=Vec(x=0.0, y=0.0, z=0.0),
                    ),
                ),
            )
        )
        if extra:
            out.append(
                (
                    "/twist_cov",
                    "geometry_msgs/msg/TwistWithCovarianceStamped",
                    t,
                    T["geometry_msgs/msg/TwistWithCovarianceStamped"](
                        header=hdr(t, "base_link"),
                        twist=T["geometry_msgs/msg/TwistWithCovariance"](
                            twist=T["geometry_msgs/msg/Twist"](
                                linear=Vec(x=2.0, y=0.5, z=0.0), angular=Vec(x=0.0, y=0.0, z=0.0)
                            ),
                            covariance=np.zeros(36),
                        ),
                    ),
                )
            )
            out.append(
                (
                    "/pose",
                    "geometry_msgs/msg/PoseStamped",
                    t,
                    T["geometry_msgs/msg/PoseStamped"](
                        header=hdr(t, "map"),
                        pose=T["geometry_msgs/msg/Pose"](
                            position=Point(x=-1.0, y=-2.0 * k, z=0.0),
                            orientation=Quat(x=0.0, y=0.0, z=1.0, w=0.0),
                        ),
                    ),
                )
            )
        # Ground truth pose: moving east at 1 m/s, yawed 30 deg.
        qx, qy, qz, qw = Rotation.from_euler("z", 30, degrees=True).as_quat()
        out.append(
            (
                "/ground_truth",
                "nav_msgs/msg/Odometry",
                t,
                T["nav_msgs/msg/Odometry"](
                    header=hdr(t, "map"),
                    child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](
                        pose=T["geometry_msgs/msg/Pose"](
                            position=Point(x=0.02 * k, y=1.0, z=0.5),
                            orientation=Quat(x=qx, y=qy, z=qz, w=qw),
                        ),
                        covariance=cov36,
                    ),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=T["geometry_msgs/msg/Twist"](
                            linear=Vec(x=0.0, y=0.0, z=0.0), angular=Vec(x=0.0, y=0.0, z=0.0)
                        ),
                        covariance=cov36,
                    ),
                ),
            )
        )
    for k in range(10):  # 5 Hz range finder; the third reading is out of range (no echo)
        t = T0 + 0.2 * k
        r = 0.5 + 0.1 * k if k != 2 else 99.0
        out.append(
            (
                "/range",
                "sensor_msgs/msg/Range",
                t,
                T["sensor_msgs/msg/Range"](
                    header=hdr(t, "flow_link"),
                    radiation_type=1,
                    field_of_view=0.1,
                    min_range=0.05,
                    max_range=4.0,
                    range=r,
                ),
            )
        )
    for k in range(5):
        t = T0 + 0.25 * k
        out.append(
            (
                "/fix",
                "sensor_msgs/msg/NavSatFix",
                t,
                T["sensor_msgs/msg/NavSatFix"](
                    header=hdr(t, "gps"),
                    status=T["sensor_msgs/msg/NavSatStatus"](status=0 if k != 3 else -1, service=1),
                    latitude=LAT0 + 1e-5 * k,
                    longitude=LON0 + 2e-5 * k,
                    altitude=ALT0 + k,
                    position_covariance=cov9,
                    position_covariance_type=0,
                ),
            )
        )
    out.sort(key=lambda m: m[2])
    return out


def _store(fmt: str):  # type: ignore[no-untyped-def]
    store = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in store.types:  # the Noetic store lacks tf2_msgs
        store.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
    return store


def write_fixture(
    path: Path, fmt: str, compression: str = "none", chunk: int = 1 << 20, extra: bool = False
) -> Path:
    store = _store(fmt)
    return write_messages(
        path, fmt, store, _messages(store, extra), BAG_DELAY_NS, compression, chunk
    )


def write_messages(  # type: ignore[no-untyped-def]
    path: Path,
    fmt: str,
    store,
    msgs: list,
    delay_ns: int = 0,
    compression: str = "none",
    chunk: int = 1 << 20,
) -> Path:
    """(topic, type, header time s, message) into a ROS 1 bag, a ROS 2 bag or an MCAP file
    (`fmt`), each received `delay_ns` after its stamp; the path to read it from."""
    if fmt == "ros1":
        w = Writer1(path)
        if compression != "none":
            w.set_compression(Writer1.CompressionFormat[compression.upper()])
        w.chunk_threshold = chunk
        with w:
            conns = {}
            for topic, ty, t, m in msgs:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, ty, typestore=store)
                w.write(conns[topic], _ns(t) + delay_ns, store.serialize_ros1(m, ty))
    else:
        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        with Writer2(path, version=9, storage_plugin=plugin) as w:
            conns = {}
            for topic, ty, t, m in msgs:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, ty, typestore=store)
                w.write(conns[topic], _ns(t) + delay_ns, store.serialize_cdr(m, ty))
        if fmt == "mcap":
            return path / f"{path.name}.mcap"
    return path


@pytest.fixture(params=["ros1", "ros2", "mcap"])
def bag(request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    name = {"ros1": "f.bag", "ros2": "f2", "mcap": "fm"}[request.param]
    return write_fixture(tmp_path / name, request.param)


def test_sniff(bag: Path) -> None:
    assert sniff_format(bag) in ("ros1", "ros2", "mcap")


def test_imu_header_stamps_and_tf_rotation(bag: Path) -> None:
    # A closed bag is read through its index (rosbags), not record by record.
    assert not any("without an index" in n for n in read_recording(bag).notes)
    log = read_log(bag)
    # Header stamps, not the bag's receive time (7 ms later).
    np.testing.assert_allclose(log.imu.t, T0 + 0.01 * np.arange(N_IMU), atol=1e-6)
    # The IMU is mounted upside down (roll 180 in /tf_static): y and z flip into base_link.
    np.testing.assert_allclose(log.imu.gyro[5], [0.1, -0.2, -0.305], atol=1e-12)
    np.testing.assert_allclose(log.imu.accel[0], [0.5, 0.25, 9.81], atol=1e-12)


def test_twist_is_metric_flow_with_mount_from_tf(bag: Path) -> None:
    log = read_log(bag)
    f = log.flow
    assert f.kind == "metric" and len(f.t) == N_ODOM
    np.testing.assert_allclose(f.v[:, 0], 1.0 + 0.01 * np.arange(N_ODOM), atol=1e-12)
    np.testing.assert_allclose(f.v[:, 1], -0.2, atol=1e-12)
    mount = log.meta["flow"]
    np.testing.assert_allclose(mount["mount_rpy_deg"], [0.0, 0.0, 90.0], atol=1e-9)
    np.testing.assert_allclose(mount["lever_arm_m"], [0.2, -0.1, -0.05], atol=1e-9)


def test_range_height_skips_out_of_range(bag: Path) -> None:
    f = read_log(bag).flow
    tr = T0 + 0.2 * np.arange(10)
    r = 0.5 + 0.1 * np.arange(10)
    ok = np.arange(10) != 2
    np.testing.assert_allclose(f.height, np.interp(f.t, tr[ok], r[ok]), rtol=1e-6)  # float32


def test_ground_truth_odometry_is_the_reference(bag: Path) -> None:
    ref = read_log(bag).reference
    assert ref is not None and ref.quat is not None
    np.testing.assert_allclose(ref.position[:, 0], 0.02 * np.arange(N_ODOM), atol=1e-12)
    yaw = Rotation.from_quat(ref.quat[:, [1, 2, 3, 0]]).as_euler("ZYX")[:, 0]
    np.testing.assert_allclose(yaw, math.radians(30), atol=1e-9)


def test_navsatfix_to_enu(bag: Path) -> None:
    ref = read_log(bag, ReadOptions({"reference": "/fix"})).reference
    assert ref is not None and ref.quat is None
    assert ref.geodetic_origin == pytest.approx((LAT0, LON0, ALT0))
    k = np.array([0, 1, 2, 4])  # fix 3 has status -1 (no fix): dropped
    np.testing.assert_allclose(ref.t, T0 + 0.25 * k, atol=1e-6)
    # Independent small-offset check: metres per degree on the WGS84 ellipsoid at LAT0.
    a, e2 = 6378137.0, 6.69437999014e-3
    s = math.sin(math.radians(LAT0))
    m_lat = math.radians(1) * a * (1 - e2) / (1 - e2 * s * s) ** 1.5
    m_lon = math.radians(1) * a * math.cos(math.radians(LAT0)) / math.sqrt(1 - e2 * s * s)
    np.testing.assert_allclose(ref.position[:, 0], 2e-5 * k * m_lon, rtol=1e-4)
    np.testing.assert_allclose(ref.position[:, 1], 1e-5 * k * m_lat, rtol=1e-4)
    np.testing.assert_allclose(ref.position[:, 2], k, atol=1e-3)


def test_odometry_as_wheels_and_as_velocity_source(bag: Path) -> None:
    rec = read_recording(bag, ReadOptions({"wheels": "/twist"}))
    # A topic feeds one stream: taken as wheels, /twist is no longer the default flow.
    assert rec.wheels is not None and rec.flow is None
    np.testing.assert_allclose(rec.wheels.speed[:, 0], 1.0 + 0.01 * np.arange(N_ODOM), atol=1e-12)
    log = read_log(bag, ReadOptions({"flow": "/ground_truth", "reference": "-"}))
    assert log.reference is None
    np.testing.assert_allclose(log.flow.v, 0.0)
    # The Odometry pose z (0.5 m) is the height when no Range topic is chosen.
    log = read_log(bag, ReadOptions({"flow": "/ground_truth", "reference": "-", "height": "-"}))
    np.testing.assert_allclose(log.flow.height, 0.5)


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_twist_with_covariance_and_pose_stamped(tmp_path: Path, fmt: str) -> None:
    bag = write_fixture(tmp_path / "x", fmt, extra=True)
    log = read_log(bag)
    assert next(c for c in read_recording(bag).channels if c.name == "/pose").maps_to == "reference"
    ref = log.reference
    assert ref is not None and ref.quat is not None
    # PoseStamped is preferred over a ground-truth Odometry; yaw 180 deg (qz = 1).
    np.testing.assert_allclose(ref.position[:, 1], -2.0 * np.arange(N_ODOM), atol=1e-12)
    np.testing.assert_allclose(np.abs(ref.quat[:, 3]), 1.0, atol=1e-12)
    log = read_log(bag, ReadOptions({"flow": "/twist_cov"}))
    np.testing.assert_allclose(log.flow.v, np.tile([2.0, 0.5], (N_ODOM, 1)), atol=1e-12)
    assert "flow" not in log.meta  # already in base_link: no mounting


def test_missing_and_wrong_topic(bag: Path) -> None:
    with pytest.raises(InputError, match="topics.imu = '/nope' is not in the bag"):
        read_log(bag, ReadOptions({"imu": "/nope"}))
    with pytest.raises(
        InputError,
        match="topic /range has type sensor_msgs/msg/Range, expected sensor_msgs/msg/Imu",
    ):
        read_log(bag, ReadOptions({"imu": "/range"}))


def test_inspect_lists_rates(bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["inspect", str(bag)]) == 0
    lines = capsys.readouterr().out.splitlines()
    imu = next(x for x in lines if x.startswith("/imu "))
    assert imu.split()[1:4] == ["sensor_msgs/msg/Imu", str(N_IMU), f"{100.0:.3f}"]
    assert "imu" in imu.split(maxsplit=5)[5]
    fix = next(x for x in lines if x.startswith("/fix "))
    assert fix.split()[2] == "5" and fix.split()[3] == "4.000"


def test_wrong_payload_names_message_index(tmp_path: Path) -> None:
    store = _store("ros1")
    msgs = [m for m in _messages(store) if m[0] == "/imu"][:5]
    p = tmp_path / "bad.bag"
    with Writer1(p) as w:
        c = w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=store)
        for k, (_, ty, t, m) in enumerate(msgs):
            raw = store.serialize_ros1(m, ty)
            w.write(c, _ns(t), raw[:20] if k == 3 else raw)
    with pytest.raises(InputError, match=r"bad.bag, /imu message 3: cannot decode as sensor_msgs"):
        read_log(p)


def test_corrupt_and_truncated_mcap(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    full = write_fixture(tmp_path / "m", "mcap")
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(InputError, match=r"truncated mid-record: \d+ of \d+ bytes readable"):
        read_recording(cut)
    rec = read_recording(cut, ReadOptions(allow_truncated=True))
    assert rec.truncation is not None and rec.truncation.readable_bytes < len(data)
    whole = read_recording(full)
    assert rec.imu is not None and whole.imu is not None
    n = len(rec.imu.t)
    assert 0 < n < N_IMU
    np.testing.assert_array_equal(rec.imu.gyro, whole.imu.gyro[:n])
    garbage = tmp_path / "g.bag"
    garbage.write_bytes(b"#ROSBAG V2.0\n" + bytes(64))
    assert cli_main(["inspect", str(garbage)]) == 2
    err = capsys.readouterr().err
    assert "g.bag" in err and err.count("\n") == 1


@pytest.mark.parametrize("compression", ["none", "bz2", "lz4"])
def test_truncated_ros1_bag(tmp_path: Path, compression: str) -> None:
    """A bag cut off by a power loss has no index: read record by record up to the damage."""
    full = write_fixture(tmp_path / "full.bag", "ros1", compression, chunk=4096)
    data = full.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: int(len(data) * 0.5)])
    with pytest.raises(InputError, match=r"cut.bag: truncated mid-record: \d+ of \d+ bytes"):
        read_recording(cut)
    rec = read_recording(cut, ReadOptions(allow_truncated=True))
    whole = read_recording(full)
    assert rec.truncation is not None and rec.imu is not None and whole.imu is not None
    n = len(rec.imu.t)
    assert 0 < n < N_IMU
    np.testing.assert_array_equal(rec.imu.t, whole.imu.t[:n])
    np.testing.assert_array_equal(rec.imu.gyro, whole.imu.gyro[:n])
    count = next(c.count for c in rec.channels if c.name == "/imu")
    assert count == n
    # The same bytes with the index intact read completely through rosbags.
    assert len(whole.imu.t) == N_IMU and whole.truncation is None


# ---- writer ----------------------------------------------------------------------------------


def _trajectory(n: int = 40) -> Trajectory:
    rng = np.random.default_rng(3)
    t = 50.0 + 0.05 * np.arange(n)
    yaw = 0.2 * np.arange(n) * 0.05
    rpy = np.column_stack([0.01 * np.ones(n), -0.02 * np.ones(n), yaw])
    quat = np.array([quat_from_rpy(*r) for r in rpy])
    a = rng.normal(size=(n, 6, 6))
    cov = a @ np.transpose(a, (0, 2, 1))
    iu = np.triu_indices(6)
    return Trajectory(t, rng.normal(size=(n, 3)), quat, rpy, np.full(n, 1.5), cov[:, iu[0], iu[1]])


@pytest.mark.parametrize(("fmt", "name"), [("ros1", "o.bag"), ("mcap", "o.mcap"), ("ros2", "odir")])
def test_trajectory_bag_round_trip(tmp_path: Path, fmt: str, name: str) -> None:
    traj = _trajectory()
    out = tmp_path / name
    write_trajectory_bag(traj, out, fmt, twist_var=(0.04, 0.001))
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]  # nothing left behind
    with AnyReader([out]) as r:
        (conn,) = r.connections
        assert conn.msgtype == "nav_msgs/msg/Odometry"
        msgs = [(ts, r.deserialize(raw, conn.msgtype)) for _, ts, raw in r.messages()]
    assert len(msgs) == len(traj)
    for k, (ts, m) in enumerate(msgs):
        assert ts == round(traj.t[k] * 1e9)
        p, q = m.pose.pose.position, m.pose.pose.orientation
        np.testing.assert_allclose([p.x, p.y, p.z], traj.position[k], atol=1e-12)
        np.testing.assert_allclose([q.w, q.x, q.y, q.z], traj.quat_wxyz[k], atol=1e-12)
        np.testing.assert_allclose(m.pose.covariance.reshape(6, 6), traj.cov[k], atol=1e-12)
        assert m.twist.twist.linear.x == 1.5
        assert m.twist.covariance[0] == 0.04 and m.twist.covariance[35] == 0.001
        assert m.header.frame_id == "odom" and m.child_frame_id == "base_link"
    # Yaw rate: yaw grows 0.01 rad per 0.05 s.
    assert msgs[10][1].twist.twist.angular.z == pytest.approx(0.2, rel=1e-9)


def test_ros2_writer_replaces_only_a_bag_directory(tmp_path: Path) -> None:
    traj = _trajectory()
    out = tmp_path / "odir"
    write_trajectory_bag(traj, out, "ros2")
    write_trajectory_bag(traj, out, "ros2")  # an earlier rosbag2 output is replaced
    assert sorted(p.name for p in out.iterdir()) == ["bag.db3", "metadata.yaml"]
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    with pytest.raises(InputError, match="exists and is not a rosbag2 directory"):
        write_trajectory_bag(traj, other, "ros2")
    assert (other / "notes.txt").read_text() == "keep"


def test_trajectory_bag_read_back_as_reference(tmp_path: Path) -> None:
    """The written bag is itself readable: an Odometry topic as the reference pose."""
    traj = _trajectory()
    out = tmp_path / "o.bag"
    write_trajectory_bag(traj, out, "ros1")
    rec = read_recording(out, ReadOptions({"reference": "/flowodom/odometry"}))
    assert rec.reference is not None and rec.reference.quat is not None
    np.testing.assert_allclose(rec.reference.position, traj.position, atol=1e-12)
    np.testing.assert_allclose(rec.reference.t, traj.t, atol=1e-9)


# ---- the real AR.Drone bag -------------------------------------------------------------------

REAL = os.environ.get("FLOWODOM_REAL_DATA")
ARDRONE = Path(REAL or "/nonexistent") / "ros1-bag" / "ardrone-test3.bag"
real = pytest.mark.skipif(not ARDRONE.exists(), reason="FLOWODOM_REAL_DATA AR.Drone bag absent")


@real
def test_real_ardrone_bag(capsys: pytest.CaptureFixture[str]) -> None:
    truth = {}
    with AnyReader([ARDRONE]) as r:
        for c in r.connections:
            st = []
            for _, _, raw in r.messages(connections=[c]):
                h = r.deserialize(raw, c.msgtype).header.stamp
                st.append(h.sec + h.nanosec * 1e-9)
            truth[c.topic] = (len(st), (len(st) - 1) / (max(st) - min(st)))
    rec = read_recording(ARDRONE)
    assert rec.truncation is None and not any("without an index" in n for n in rec.notes)
    log = rec.to_log()
    assert len(log.imu.t) == truth["/ardrone/imu"][0]
    assert log.flow.kind == "metric" and len(log.flow.t) == truth["/ardrone/odometry/raw"][0]
    assert float(np.median(log.flow.height)) > 0.3  # altitude from pose.z, metres
    assert cli_main(["inspect", str(ARDRONE)]) == 0
    out = capsys.readouterr().out
    for topic, (count, rate) in truth.items():
        fields = next(x for x in out.splitlines() if x.startswith(topic + " ")).split()
        assert int(fields[2]) == count
        assert float(fields[3]) == pytest.approx(rate, abs=5e-4)


# ---- vectorised field extraction -----------------------------------------------------------


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
@pytest.mark.parametrize(
    ("topic", "msgtype"),
    [
        ("/imu", "sensor_msgs/msg/Imu"),
        ("/ground_truth", "nav_msgs/msg/Odometry"),
        ("/range", "sensor_msgs/msg/Range"),
        ("/fix", "sensor_msgs/msg/NavSatFix"),
    ],
)
def test_vectorised_fields_equal_per_message(
    tmp_path: Path, fmt: str, topic: str, msgtype: str
) -> None:
    from flowodom.io.ros_fields import columns, get, offsets
    from flowodom.io.rosbag import _fields

    bag = write_fixture(tmp_path / ("v.bag" if fmt == "ros1" else "v"), fmt)
    role = "reference" if topic in ("/ground_truth", "/fix") else "imu"
    fields = _fields(msgtype, role)
    with AnyReader([bag]) as r:
        raws = [bytes(raw) for c, _, raw in r.messages() if c.topic == topic]
        ser = r.typestore.serialize_ros1 if fmt == "ros1" else r.typestore.serialize_cdr
        assert offsets(r.deserialize(raws[0], msgtype), msgtype, fields, ser) is not None
        fast = columns(raws, msgtype, fields, r.deserialize, ser, lambda i, e: e, fmt == "mcap")
        slow = [[float(get(r.deserialize(x, msgtype), p)) for p, _ in fields] for x in raws]
    np.testing.assert_array_equal(fast, np.array(slow))


def test_vectorised_fields_fall_back_on_varying_length(tmp_path: Path) -> None:
    """Frame ids of different lengths move the fields: read message by message instead."""
    store = _store("ros1")
    msgs = [m for m in _messages(store) if m[0] == "/imu"]
    p = tmp_path / "vary.bag"
    with Writer1(p) as w:
        c = w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=store)
        for k, (_, ty, t, m) in enumerate(msgs):
            m.header.frame_id = "base_link" if k % 3 else "b"
            w.write(c, _ns(t), store.serialize_ros1(m, ty))
    imu = read_recording(p).imu
    assert imu is not None
    np.testing.assert_allclose(imu.gyro[:, 2], 0.3 + 0.001 * np.arange(N_IMU), atol=1e-12)
