"""The magnetometer from each container format, through the project's own fixture encoders:
units (gauss, milligauss, tesla -> uT) and frames (FRD -> FLU; a ROS sensor frame rotated into
the body by /tf_static) checked against hand-worked values, `[topics] mag`, `inspect`."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from scipy.spatial.transform import Rotation

from flowodom.cli import main as cli_main
from flowodom.errors import InputError
from flowodom.io import ReadOptions, read_recording
from test_io_mavlink import UNIX_US
from test_io_rosbag import _store, write_messages
from ulog_writer import SENSOR_COMBINED, ULogWriter

N = 40
# The field in FRD as the autopilot logs it, uT: north-ish, east, down (northern hemisphere).
FRD_UT = np.array([20.0, -3.0, 45.0])
FLU_UT = FRD_UT * np.array([1.0, -1.0, -1.0])


def _tlog(path: Path, with_highres: bool = True) -> Path:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = bytearray()

    def rec(msg: object, t_us: int) -> None:
        out.extend(struct.pack(">Q", UNIX_US + t_us) + msg.pack(mav))  # type: ignore[attr-defined]

    mg = (FRD_UT * 10).round().astype(int)  # milligauss
    for k in range(N):
        t = 1_000_000 + 20_000 * k
        # RAW_IMU without a magnetometer (zeros), SCALED_IMU2 with one (milligauss).
        rec(mavlink.MAVLink_raw_imu_message(t, 0, 0, -1000, 0, 0, 0, 0, 0, 0, 0, 0), t)
        rec(mavlink.MAVLink_scaled_imu2_message(t // 1000, 0, 0, -1000, 0, 0, 0, *mg, 0), t + 10)
        if with_highres:
            ga = FRD_UT / 100.0  # gauss
            fields = 0x1C0 if k != 5 else 0x7  # one message without its mag updated
            rec(
                mavlink.MAVLink_highres_imu_message(
                    t, 0, 0, -9.8, 0, 0, 0, *ga, 1000, 0, 0, 20, fields, 0
                ),
                t + 20,
            )
    path.write_bytes(bytes(out))
    return path


def test_tlog_highres_gauss_and_scaled_milligauss(tmp_path: Path) -> None:
    p = _tlog(tmp_path / "f.tlog")
    rec = read_recording(p)
    assert rec.mag is not None  # HIGHRES_IMU first: gauss -> uT, FRD -> FLU
    assert len(rec.mag.t) == N - 1  # the message without mag bits is not a sample
    np.testing.assert_allclose(rec.mag.b, np.tile(FLU_UT, (N - 1, 1)), rtol=1e-6)
    assert rec.mag.origin.rows is not None and 5 not in rec.mag.origin.rows
    chan = {c.name: c.maps_to for c in rec.channels}
    assert "magnetometer (gauss -> uT" in chan["HIGHRES_IMU"]
    scaled = read_recording(p, ReadOptions({"mag": "SCALED_IMU2"}))
    assert scaled.mag is not None
    np.testing.assert_allclose(scaled.mag.b[0], FLU_UT, atol=0.05)  # 0.1 uT resolution
    np.testing.assert_allclose(scaled.mag.t, 1.0 + 0.02 * np.arange(N))
    assert read_recording(p, ReadOptions({"mag": "-"})).mag is None
    with pytest.raises(InputError, match="topics.mag = 'RAW_IMU' is not in the log"):
        read_recording(p, ReadOptions({"mag": "RAW_IMU"}))  # it has no magnetometer


def test_tlog_without_highres_takes_the_scaled_imu(tmp_path: Path) -> None:
    rec = read_recording(_tlog(tmp_path / "f.tlog", with_highres=False))
    assert rec.mag is not None and len(rec.mag.t) == N
    np.testing.assert_allclose(rec.mag.b[0], FLU_UT, atol=0.05)


def _ulog(path: Path, topic: str) -> Path:
    w = ULogWriter(1_000_000)
    w.fmt("sensor_combined", SENSOR_COMBINED)
    if topic == "vehicle_magnetometer":
        fields = [
            ("uint64_t", "timestamp"),
            ("uint64_t", "timestamp_sample"),
            ("float[3]", "magnetometer_ga"),
        ]
    else:
        fields = [
            ("uint64_t", "timestamp"),
            ("uint64_t", "timestamp_sample"),
            ("float", "x"),
            ("float", "y"),
            ("float", "z"),
        ]
    w.fmt(topic, fields)
    imu, mag = w.add("sensor_combined"), w.add(topic)
    ga = FRD_UT / 100.0
    for k in range(N):
        ts = 1_000_000 + 10_000 * k
        w.data(imu, {"timestamp": ts, "gyro_rad": [0, 0, 0], "accelerometer_m_s2": [0, 0, -9.8]})
        v = (
            {"magnetometer_ga": list(ga)}
            if topic == "vehicle_magnetometer"
            else dict(zip("xyz", ga, strict=True))
        )
        if k == 7:
            v = {k2: ([math.nan] * 3 if isinstance(x, list) else math.nan) for k2, x in v.items()}
        w.data(mag, {"timestamp": ts + 500, "timestamp_sample": ts, **v})
    path.write_bytes(w.bytes())
    return path


@pytest.mark.parametrize("topic", ["vehicle_magnetometer", "sensor_mag"])
def test_ulog_magnetometer(tmp_path: Path, topic: str) -> None:
    rec = read_recording(_ulog(tmp_path / "f.ulg", topic))
    assert rec.mag is not None and len(rec.mag.t) == N - 1  # the NaN sample dropped
    np.testing.assert_allclose(rec.mag.b, np.tile(FLU_UT, (N - 1, 1)), rtol=1e-6)
    # Stamped when sampled, not when published.
    assert rec.mag.t[0] == pytest.approx(1.0)
    assert any("without a finite value" in n for n in rec.notes)
    calibrated = any("PX4's own iron calibration" in n for n in rec.notes)
    assert calibrated == (topic == "vehicle_magnetometer")


def _bag(path: Path, fmt: str) -> Path:
    store = _store(fmt)
    T = store.types
    ros1 = "seq" in T["std_msgs/msg/Header"].__dataclass_fields__
    Vec = T["geometry_msgs/msg/Vector3"]

    def hdr(t: float, frame: str):  # type: ignore[no-untyped-def]
        ns = round(t * 1e9)
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame, **({"seq": 0} if ros1 else {}))

    qx, qy, qz, qw = Rotation.from_euler("x", math.pi).as_quat()  # mounted upside down
    tf = T["tf2_msgs/msg/TFMessage"](
        transforms=[
            T["geometry_msgs/msg/TransformStamped"](
                header=hdr(1e9, "base_link"),
                child_frame_id="mag_link",
                transform=T["geometry_msgs/msg/Transform"](
                    translation=Vec(x=0.0, y=0.0, z=0.0),
                    rotation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
                ),
            )
        ]
    )
    msgs = [("/tf_static", "tf2_msgs/msg/TFMessage", 1e9, tf)]
    tesla = FLU_UT * 1e-6
    for k in range(N):
        t = 1e9 + 0.05 * k
        field = Vec(x=tesla[0], y=tesla[1], z=tesla[2] if k != 3 else math.nan)
        m = T["sensor_msgs/msg/MagneticField"](
            header=hdr(t, "mag_link"), magnetic_field=field, magnetic_field_covariance=np.zeros(9)
        )
        msgs.append(("/imu/mag", "sensor_msgs/msg/MagneticField", t, m))
    return write_messages(path, fmt, store, msgs)


@pytest.mark.parametrize("fmt", ["ros1", "ros2", "mcap"])
def test_ros_magnetic_field(tmp_path: Path, fmt: str) -> None:
    rec = read_recording(_bag(tmp_path / {"ros1": "m.bag", "ros2": "m2", "mcap": "mm"}[fmt], fmt))
    assert rec.mag is not None and len(rec.mag.t) == N - 1
    # Tesla -> uT, and the sensor's upside-down frame turned into base_link: y and z flip.
    np.testing.assert_allclose(rec.mag.b[0], FLU_UT * [1.0, -1.0, -1.0], rtol=1e-9)
    assert any("rotated from mag_link into base_link" in n for n in rec.notes)
    assert any("without a finite field dropped" in n for n in rec.notes)


def test_inspect_shows_the_magnetometer(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _tlog(tmp_path / "f.tlog")
    assert cli_main(["inspect", str(p)]) == 0
    out = capsys.readouterr().out
    assert "magnetometer" in out


def test_convert_writes_the_magnetometer_and_the_attitude(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from test_io_mavlink import make_tlog

    p = make_tlog(tmp_path / "a.tlog", attitude="euler")
    p.write_bytes(p.read_bytes() + _tlog(tmp_path / "m.tlog").read_bytes())
    out = tmp_path / "logdir"
    assert cli_main(["convert", str(p), "-o", str(out)]) == 0
    said = capsys.readouterr().out
    assert f"mag {N - 1}" in said and "orientation 100" in said
    lines = (out / "mag.csv").read_text().splitlines()
    assert lines[0] == "t,mx,my,mz" and len(lines) == N
    np.testing.assert_allclose([float(x) for x in lines[1].split(",")[1:]], FLU_UT, rtol=1e-6)
    assert (out / "orientation.csv").exists()
    assert cli_main(["inspect", str(out)]) == 0
    shown = capsys.readouterr().out
    assert "mag.csv" in shown and "orientation.csv" in shown


def test_a_magnetometer_in_another_unit_is_left_out_not_the_log(tmp_path: Path) -> None:
    """PX4's RAW_IMU holds raw counts: a 'field' of thousands of uT is no magnetometer, and the
    log stays readable without it."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = bytearray()
    for k in range(N):
        t = 1_000_000 + 20_000 * k
        msg = mavlink.MAVLink_raw_imu_message(t, 0, 0, -1000, 0, 0, 0, 30000, -30000, 30000, 0, 0)
        out.extend(struct.pack(">Q", UNIX_US + t) + msg.pack(mav))
    p = tmp_path / "raw.tlog"
    p.write_bytes(bytes(out))
    rec = read_recording(p)
    assert rec.mag is None and rec.imu is not None
    assert any("magnetometer left out" in n for n in rec.notes)


def test_the_logs_own_date_for_the_field(tmp_path: Path) -> None:
    """A tlog's receive times and a bag's header stamps are UNIX time: the log's date."""
    tlog = read_recording(_tlog(tmp_path / "f.tlog"))
    assert tlog.meta["site"]["date"] == "2020-09-13"  # UNIX_US + 1 s
    assert "receive time" in tlog.why["site.date"]
    from test_io_rosbag import write_fixture

    bag = read_recording(write_fixture(tmp_path / "b.bag", "ros1"))
    assert bag.meta["site"]["date"] == "2023-11-14"  # T0 = 1.7e9 s
    ulog = read_recording(_ulog(tmp_path / "f.ulg", "sensor_mag"))  # no GPS: no date
    assert "date" not in ulog.meta.get("site", {})
