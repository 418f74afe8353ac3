"""PX4 ULog reader: fixtures from tests/ulog_writer.py, frames checked against hand-worked
FRD/NED -> FLU/ENU conversions, truncation, corruption, and the real sample log."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom import build_config, run
from flowodom.cli import main as cli_main
from flowodom.errors import InputError
from flowodom.io import ReadOptions, read_log, read_recording, sniff_format
from flowodom.io.ulog import read_ulog
from ulog_writer import SENSOR_COMBINED, SENSOR_OPTICAL_FLOW, ULogWriter

N_IMU, N_FLOW = 200, 40
T0_US = 5_000_000


def _px4_quat(roll: float, pitch: float, yaw: float) -> list[float]:
    """PX4's q (w, x, y, z) of FRD body to NED for ZYX Euler angles (rad)."""
    x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
    return [w, x, y, z]


def make_ulog(
    path: Path,
    *,
    attitude: tuple[float, float, float] = (0.0, 0.0, 0.0),
    vehicle_type: int | None = None,
) -> Path:
    """`vehicle_type`: a vehicle_status message with it (1 rotary wing, 2 fixed wing)."""
    w = ULogWriter(T0_US)
    w.info("sys_name", "PX4")
    w.fmt(
        "sensor_combined",
        SENSOR_COMBINED,
    )
    w.fmt(
        "sensor_optical_flow",
        SENSOR_OPTICAL_FLOW,
    )
    w.fmt(
        "distance_sensor",
        [
            ("uint64_t", "timestamp"),
            ("float", "min_distance"),
            ("float", "max_distance"),
            ("float", "current_distance"),
            ("uint8_t", "orientation"),
        ],
    )
    w.fmt("vehicle_attitude", [("uint64_t", "timestamp"), ("float[4]", "q")])
    w.fmt(
        "vehicle_local_position",
        [
            ("uint64_t", "timestamp"),
            ("float", "x"),
            ("float", "y"),
            ("float", "z"),
            ("bool", "xy_valid"),
        ],
    )
    if vehicle_type is not None:
        w.fmt("vehicle_status", [("uint64_t", "timestamp"), ("uint8_t", "vehicle_type")])
        status = w.add("vehicle_status")
        w.data(status, {"timestamp": T0_US, "vehicle_type": vehicle_type})
    w.param("EKF2_OF_POS_X", 0.05)
    w.param("EKF2_OF_POS_Y", 0.02)
    w.param("EKF2_OF_POS_Z", 0.10)
    imu, flow, rng = (
        w.add("sensor_combined"),
        w.add("sensor_optical_flow"),
        w.add("distance_sensor"),
    )
    att, lpos = w.add("vehicle_attitude"), w.add("vehicle_local_position")
    q = _px4_quat(*attitude)
    pmw3901 = (0x6C << 16) | (1 << 8)
    for k in range(N_IMU):
        ts = T0_US + 5000 * k  # 200 Hz
        w.data(
            imu,
            {"timestamp": ts, "gyro_rad": [0.1, 0.2, 1.0], "accelerometer_m_s2": [0.3, 0.4, -9.8]},
        )
        w.data(att, {"timestamp": ts, "q": q})
        if k % 5 == 0:  # 40 Hz flow, 10 ms integration
            w.data(
                flow,
                {
                    "timestamp": ts + 100,
                    "timestamp_sample": ts,
                    "device_id": pmw3901,
                    "pixel_flow": [0.02, -0.01],
                    "distance_m": 0.5,
                    "integration_timespan_us": 10_000,
                    "quality": 200,
                },
            )
        if k % 10 == 0:  # 20 Hz range finder; every other reading out of range
            d = 1.0 + 0.01 * k if k % 20 == 0 else 50.0
            w.data(
                rng,
                {
                    "timestamp": ts,
                    "min_distance": 0.1,
                    "max_distance": 10.0,
                    "current_distance": d,
                    "orientation": 25,
                },
            )
            w.data(lpos, {"timestamp": ts, "x": 1.0 * k, "y": 2.0, "z": -3.0, "xy_valid": True})
    path.write_bytes(w.bytes())
    return path


@pytest.fixture
def ulog(tmp_path: Path) -> Path:
    return make_ulog(tmp_path / "flight.ulg")


def test_sniff_and_counts(ulog: Path) -> None:
    assert sniff_format(ulog) == "ulog"
    rec = read_recording(ulog)
    by = {c.name: c for c in rec.channels}
    assert by["sensor_combined"].count == N_IMU
    assert by["sensor_combined"].rate == pytest.approx(200.0, rel=1e-9)
    assert by["sensor_optical_flow"].rate == pytest.approx(40.0, rel=1e-9)


def test_imu_frd_to_flu(ulog: Path) -> None:
    log = read_log(ulog)
    # FRD (x fwd, y right, z down) -> FLU: y and z flip.
    np.testing.assert_allclose(log.imu.gyro[0], [0.1, -0.2, -1.0], rtol=1e-6)
    np.testing.assert_allclose(log.imu.accel[0], [0.3, -0.4, 9.8], rtol=1e-6)
    np.testing.assert_allclose(log.imu.t, (T0_US + 5000 * np.arange(N_IMU)) * 1e-6)


def test_flow_integral_to_rate(ulog: Path) -> None:
    log = read_log(ulog)
    f = log.flow
    assert f.kind == "angular"
    assert len(f.t) == N_FLOW
    # 0.02 rad over 10 ms = 2 rad/s, in the sensor's FRD axes; stamped mid-interval.
    np.testing.assert_allclose(f.v, np.tile([2.0, -1.0], (N_FLOW, 1)), rtol=1e-6)
    np.testing.assert_allclose(f.t, (T0_US + 25_000 * np.arange(N_FLOW) - 5000) * 1e-6)
    np.testing.assert_allclose(f.quality, 200.0 / 255.0)  # 0..255 -> 0..1


def test_height_from_distance_sensor_skips_invalid(ulog: Path) -> None:
    f = read_log(ulog).flow
    # Valid readings 1.0 + 0.01 k at k = 0, 20, 40, ... (t = T0 + 5 ms k); 50 m is out of range.
    k = (f.t * 1e6 - T0_US) / 5000.0
    expected = np.interp(k, np.arange(0, N_IMU, 20), 1.0 + 0.01 * np.arange(0, N_IMU, 20))
    np.testing.assert_allclose(f.height, expected, rtol=1e-6)


def test_flow_meta_px4_pmw3901(ulog: Path) -> None:
    meta = read_log(ulog).meta["flow"]
    assert meta["kind"] == "angular"
    assert meta["mount_rpy_deg"] == [180.0, 0.0, 0.0]
    np.testing.assert_allclose(meta["lever_arm_m"], [0.05, -0.02, -0.10], rtol=1e-6)
    assert meta["min_height_m"] == pytest.approx(0.08)


def test_local_position_ned_to_enu(ulog: Path) -> None:
    ref = read_log(ulog).reference
    assert ref is not None and ref.quat is not None
    # NED (x north = 0.05 t, y east = 2, z down = -3) -> ENU (2, 0.05 t.., 3), at attitude times.
    k = (ref.t * 1e6 - T0_US) / 5000.0
    np.testing.assert_allclose(ref.position[:, 0], 2.0, rtol=1e-6)
    np.testing.assert_allclose(ref.position[:, 1], 1.0 * k, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(ref.position[:, 2], 3.0, rtol=1e-6)


@pytest.mark.parametrize(
    ("rpy_frd_deg", "heading_axis_enu"),
    [
        ((0.0, 0.0, 0.0), [0.0, 1.0, 0.0]),  # PX4 yaw 0 faces north = ENU +y
        ((0.0, 0.0, 90.0), [1.0, 0.0, 0.0]),  # yaw 90 (clockwise from north) faces east
        ((0.0, 30.0, 0.0), [0.0, math.cos(math.radians(30)), math.sin(math.radians(30))]),
    ],
)
def test_attitude_ned_frd_to_enu_flu(
    tmp_path: Path, rpy_frd_deg: tuple[float, float, float], heading_axis_enu: list[float]
) -> None:
    path = make_ulog(tmp_path / "a.ulg", attitude=tuple(math.radians(a) for a in rpy_frd_deg))
    ref = read_log(path).reference
    assert ref is not None and ref.quat is not None
    rot = Rotation.from_quat(ref.quat[0, [1, 2, 3, 0]])
    # Body forward in the world: positive PX4 pitch is nose up, so the nose rises in ENU.
    np.testing.assert_allclose(rot.apply([1.0, 0.0, 0.0]), heading_axis_enu, atol=1e-6)
    # Body up (FLU z) stays world up when level.
    if rpy_frd_deg[1] == 0.0:
        np.testing.assert_allclose(rot.apply([0.0, 0.0, 1.0]), [0.0, 0.0, 1.0], atol=1e-6)


def test_attitude_is_the_orientation_initial_attitude_imu_starts_from(tmp_path: Path) -> None:
    """vehicle_attitude is also the log's orientation stream, with or without a reference:
    PX4 yaw 30 deg (east of north) starts the run at ENU yaw 60 deg."""
    path = make_ulog(tmp_path / "a.ulg", attitude=(0.0, 0.0, math.radians(30.0)))
    for opts in (ReadOptions(), ReadOptions({"reference": "-"})):
        log = read_log(path, opts)
        o = log.orientation
        assert o is not None and len(o.t) == N_IMU and np.isnan(o.sigma).all()
        yaw = Rotation.from_quat(o.quat, scalar_first=True).as_euler("ZYX", degrees=True)[:, 0]
        np.testing.assert_allclose(yaw, 60.0, atol=1e-4)
    assert read_log(path, ReadOptions({"orientation": "-"})).orientation is None
    cfg = build_config(log.meta, sets=["initial.attitude=imu", "initial.sigma_yaw_deg=3"])
    traj = run(log, cfg).trajectory
    # The first pose is at the first flow sample, a few ms in: the 1 rad/s yaw has moved it
    # by under half a degree.
    assert math.degrees(traj.rpy[0, 2]) == pytest.approx(60.0, abs=0.5)
    assert math.degrees(math.sqrt(traj.cov[0, 5, 5])) == pytest.approx(3.0, rel=0.01)


def test_roll_right_wing_down(tmp_path: Path) -> None:
    """PX4 roll +20 deg (right wing down): the FLU left axis rises by sin 20 deg."""
    path = make_ulog(tmp_path / "r.ulg", attitude=(math.radians(20), 0.0, 0.0))
    ref = read_log(path).reference
    assert ref is not None and ref.quat is not None
    left = Rotation.from_quat(ref.quat[0, [1, 2, 3, 0]]).apply([0.0, 1.0, 0.0])
    assert left[2] == pytest.approx(math.sin(math.radians(20)), abs=1e-6)


def test_truncated_is_an_error_then_allowed(ulog: Path, tmp_path: Path) -> None:
    data = ulog.read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: len(data) // 2 + 3])  # cut mid-message (power loss)
    with pytest.raises(InputError, match=r"truncated mid-record: \d+ of \d+ bytes readable"):
        read_log(cut)
    rec = read_recording(cut, ReadOptions(allow_truncated=True))
    assert rec.truncation is not None
    assert 0 < rec.truncation.size_bytes - rec.truncation.readable_bytes < 100
    full = read_log(ulog)
    assert rec.imu is not None and 0 < len(rec.imu.t) < N_IMU
    np.testing.assert_array_equal(rec.imu.t, full.imu.t[: len(rec.imu.t)])


def test_truncated_cli_exit_codes(
    ulog: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = ulog.read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[:-7])
    assert cli_main(["inspect", str(cut)]) == 2
    err = capsys.readouterr().err
    assert str(cut) in err and "--allow-truncated" in err and err.count("\n") == 1
    assert cli_main(["inspect", "--allow-truncated", str(cut)]) == 0
    out = capsys.readouterr().out
    assert "bytes dropped" in out


def test_corrupt_message_type_names_offset(ulog: Path, tmp_path: Path) -> None:
    data = bytearray(ulog.read_bytes())
    bad_at = len(data) // 2
    # Find the message header at or after the middle and give it an unknown type.
    from flowodom.io.ulog import HEADER_SIZE

    pos = HEADER_SIZE
    while pos < bad_at:
        pos += 3 + int.from_bytes(data[pos : pos + 2], "little")
    data[pos + 2] = 0x7A
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(bytes(data))
    with pytest.raises(InputError, match=f"unknown message type 0x7a at byte offset {pos}"):
        read_log(bad)


def test_missing_and_wrong_topics(ulog: Path) -> None:
    with pytest.raises(InputError, match="topics.flow = 'optical_flow' is not in the log"):
        read_log(ulog, ReadOptions({"flow": "optical_flow"}))
    with pytest.raises(InputError, match="topics.imu = 'vehicle_attitude': expected one of"):
        read_log(ulog, ReadOptions({"imu": "vehicle_attitude"}))


def test_not_a_ulog(tmp_path: Path) -> None:
    p = tmp_path / "x.ulg"
    p.write_bytes(b"ULog\x00garbage")
    with pytest.raises(InputError, match="not a ULog file"):
        read_ulog(p)


# ---- the real PX4 log ----------------------------------------------------------------------

REAL = os.environ.get("FLOWODOM_REAL_DATA")
SAMPLE = Path(REAL or "/nonexistent") / "px4-ulog" / "sample_log_small.ulg"
real = pytest.mark.skipif(not SAMPLE.exists(), reason="FLOWODOM_REAL_DATA sample ULog absent")


@real
def test_real_ulog_reads_and_inspect_rates(capsys: pytest.CaptureFixture[str]) -> None:
    from pyulog import ULog

    u = ULog(str(SAMPLE), ["sensor_combined", "vehicle_attitude"])
    truth = {}
    for d in u.data_list:
        t = d.data["timestamp"] * 1e-6
        truth[d.name] = (len(t), (len(t) - 1) / (t[-1] - t[0]))
    rec = read_recording(SAMPLE)
    assert rec.imu is not None and len(rec.imu.t) == truth["sensor_combined"][0]
    rec.imu.validate()
    assert rec.reference is not None and rec.reference.quat is not None
    rec.reference.validate()
    # At rest the accelerometer reads about +g on FLU z (PX4's FRD z reads -g).
    assert np.mean(rec.imu.accel[:, 2]) == pytest.approx(9.7, abs=0.3)
    assert cli_main(["inspect", str(SAMPLE)]) == 0
    out = capsys.readouterr().out
    for name, (count, rate) in truth.items():
        line = next(x for x in out.splitlines() if x.startswith(name + " "))
        fields = line.split()
        assert int(fields[2]) == count
        assert float(fields[3]) == pytest.approx(rate, abs=5e-4)


@real
def test_real_ulog_attitude_matches_px4_heading() -> None:
    """PX4's vehicle_local_position.heading (rad, clockwise from north) is an independent
    record of yaw: ENU yaw must be pi/2 - heading."""
    from pyulog import ULog

    u = ULog(str(SAMPLE), ["vehicle_local_position"])
    lp = u.data_list[0].data
    rec = read_recording(SAMPLE)
    assert rec.reference is not None and rec.reference.quat is not None
    yaw = Rotation.from_quat(rec.reference.quat[:, [1, 2, 3, 0]]).as_euler("ZYX")[:, 0]
    heading = np.interp(rec.reference.t, lp["timestamp"] * 1e-6, lp["heading"])
    err = np.angle(np.exp(1j * (yaw - (math.pi / 2 - heading))))
    assert np.max(np.abs(err)) < math.radians(1.0)


@real
def test_real_ulog_without_flow_names_what_is_missing() -> None:
    with pytest.raises(InputError, match="no flow stream in this PX4 ULog"):
        read_log(SAMPLE)


def test_legacy_optical_flow_topic(tmp_path: Path) -> None:
    """PX4 before v1.13: `optical_flow` with *_integral fields and its own ground distance."""
    w = ULogWriter(0)
    w.fmt(
        "sensor_combined",
        [("uint64_t", "timestamp"), ("float[3]", "gyro_rad"), ("float[3]", "accelerometer_m_s2")],
    )
    w.fmt(
        "optical_flow",
        [
            ("uint64_t", "timestamp"),
            ("float", "pixel_flow_x_integral"),
            ("float", "pixel_flow_y_integral"),
            ("float", "ground_distance_m"),
            ("uint32_t", "integration_timespan"),
            ("uint8_t", "quality"),
        ],
    )
    imu, flow = w.add("sensor_combined"), w.add("optical_flow")
    for k in range(20):
        ts = 1_000_000 + 10_000 * k
        w.data(imu, {"timestamp": ts, "accelerometer_m_s2": [0.0, 0.0, -9.8]})
        w.data(
            flow,
            {
                "timestamp": ts,
                "pixel_flow_x_integral": -0.005,
                "pixel_flow_y_integral": 0.0025,
                "ground_distance_m": 0.0 if k == 3 else 1.5,  # 0: no reading
                "integration_timespan": 5000 if k else 0,  # the first has no interval
                "quality": 99,
            },
        )
    p = tmp_path / "old.ulg"
    p.write_bytes(w.bytes())
    log = read_log(p)
    assert len(log.flow.t) == 19
    np.testing.assert_allclose(log.flow.v, np.tile([-1.0, 0.5], (19, 1)), rtol=1e-6)
    np.testing.assert_allclose(log.flow.height, 1.5, rtol=1e-6)
    np.testing.assert_allclose(log.flow.t, (1_000_000 + 10_000 * np.arange(1, 20) - 2500) * 1e-6)


@pytest.mark.parametrize("vehicle_type", [None, 1, 2])
def test_a_rotary_wing_vehicle_gets_the_multirotor_setup(
    tmp_path: Path, vehicle_type: int | None
) -> None:
    rec = read_recording(make_ulog(tmp_path / "v.ulg", vehicle_type=vehicle_type))
    if vehicle_type == 1:
        assert rec.meta["motion"] == {"model": "holonomic", "vertical": "range"}
        assert rec.meta["attitude"] == {"gravity_tilt": False}
        assert rec.meta["speed"] == {"scale": "none"}
        assert any("a multirotor (vehicle_status vehicle_type 1" in n for n in rec.notes)
        assert "attitude.gravity_tilt" in rec.why
    else:
        assert "motion" not in rec.meta and "attitude" not in rec.meta
