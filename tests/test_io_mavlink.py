"""MAVLink .tlog and ArduPilot DataFlash readers: fixtures encoded with pymavlink (tlog) and
tests/dataflash_writer.py, checked for units, FRD -> FLU, truncation and corruption."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from scipy.spatial.transform import Rotation

from dataflash_writer import DataFlashWriter
from flowodom import build_config, run
from flowodom.cli import main as cli_main
from flowodom.errors import InputError
from flowodom.io import ReadOptions, read_log, read_recording, sniff_format

G = 9.80665
N_IMU = 100  # 50 Hz
LAT0, LON0 = 47.1, -119.3
UNIX_US = 1_600_000_000_000_000  # the ground station's clock when the vehicle booted


# The autopilot's attitude in the fixtures (FRD in NED, rad): roll, pitch, yaw east of north.
RPY_NED = (0.1, 0.2, 1.0)


def make_tlog(
    path: Path,
    *,
    metric: bool = False,
    gps_unix: bool = False,
    attitude: str = "",
    heartbeat: tuple[int, int] = (2, 3),
) -> Path:
    """`attitude`: "" none, "euler" ATTITUDE, "quaternion" ATTITUDE_QUATERNION (RPY_NED);
    `heartbeat`: HEARTBEAT (type, autopilot), a quadrotor's on ArduPilot by default."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = bytearray()

    def rec(msg: object, t_us: int) -> None:
        out.extend(struct.pack(">Q", UNIX_US + t_us) + msg.pack(mav))  # type: ignore[attr-defined]

    for k in range(N_IMU):
        t = 1_000_000 + 20_000 * k
        # milli-g and milli-rad/s, FRD
        rec(mavlink.MAVLink_raw_imu_message(t, 100, -200, -1000, 50, 100, 1000, 0, 0, 0, 0, 0), t)
        if k % 2 == 0:
            if metric:
                msg = mavlink.MAVLink_optical_flow_message(t, 0, 3, -2, 0.4, -0.1, 180, 0.8, 0, 0)
            else:
                msg = mavlink.MAVLink_optical_flow_rad_message(
                    t, 0, 40_000, 0.04, -0.02, 0.0, 0.0, 0.0, 0, 180, 0, 0.8
                )
            rec(msg, t + 100)
        if k % 5 == 0:
            dist = 70 + k if k != 10 else 5000  # cm; 5000 > max_distance: no echo
            rec(
                mavlink.MAVLink_distance_sensor_message(
                    t // 1000, 10, 400, dist, 0, 0, 25, 0, 0, 0, [0, 0, 0, 0], 0
                ),
                t + 200,
            )
        if attitude == "euler":
            rec(mavlink.MAVLink_attitude_message(t // 1000, *RPY_NED, 0, 0, 0), t + 50)
        elif attitude == "quaternion":
            q = Rotation.from_euler("ZYX", RPY_NED[::-1]).as_quat(scalar_first=True)
            q = q if k != 3 else [0.0, 0.0, 0.0, 0.0]  # a message that is not a rotation
            rec(mavlink.MAVLink_attitude_quaternion_message(t // 1000, *q, 0, 0, 0), t + 50)
        if k % 25 == 0:
            rec(mavlink.MAVLink_heartbeat_message(*heartbeat, 0, 0, 4, 3), t + 300)
            fix = 3 if k != 25 else 1
            rec(
                mavlink.MAVLink_gps_raw_int_message(
                    t + (UNIX_US if gps_unix else 0),
                    fix,
                    int(round((LAT0 + 1e-5 * k) * 1e7)),
                    int(round(LON0 * 1e7)),
                    100_000 + 10 * k,
                    100,
                    100,
                    0,
                    0,
                    10,
                ),
                t + 400,
            )
    path.write_bytes(bytes(out))
    return path


def make_bin(path: Path) -> Path:
    w = DataFlashWriter()
    w.fmt(130, "IMU", "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ")
    w.fmt(131, "OF", "QBffff", "TimeUS,Qual,flowX,flowY,bodyX,bodyY")
    w.fmt(132, "RFND", "QBfB", "TimeUS,Instance,Dist,Orient")
    w.fmt(133, "GPS", "QBLLf", "TimeUS,Status,Lat,Lng,Alt")
    w.fmt(134, "ATT", "Qffffff", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw")
    for k in range(N_IMU):
        t = 2_000_000 + 4000 * k  # 250 Hz
        w.msg("IMU", t, 0, 0.1, 0.2, 1.0, 0.5, -0.5, -9.8)
        w.msg("IMU", t + 1, 1, 9.0, 9.0, 9.0, 9.0, 9.0, 9.0)  # a second IMU: not the primary
        if k % 4 == 0:
            w.msg("OF", t + 10, 150, 0.3, -0.6, 0.01, 0.02)
            r, p, y = np.degrees(RPY_NED)
            w.msg("ATT", t + 15, 0.0, r, 0.0, p, 0.0, y)
        if k % 10 == 0:
            w.msg("RFND", t + 20, 0, 0.5 + 0.01 * k, 25)
        if k % 20 == 0:
            w.msg(
                "GPS", t + 30, 3, int(round(LAT0 * 1e7)), int(round((LON0 + 1e-5 * k) * 1e7)), 50.0
            )
    path.write_bytes(w.bytes())
    return path


@pytest.fixture
def tlog(tmp_path: Path) -> Path:
    return make_tlog(tmp_path / "flight.tlog")


@pytest.fixture
def dfbin(tmp_path: Path) -> Path:
    return make_bin(tmp_path / "00000001.BIN")


# ---- tlog -----------------------------------------------------------------------------------


def test_tlog_imu_units_and_frames(tlog: Path) -> None:
    assert sniff_format(tlog) == "tlog"
    log = read_log(tlog)
    np.testing.assert_allclose(log.imu.t, 1.0 + 0.02 * np.arange(N_IMU))
    # mrad/s FRD (50, 100, 1000) -> rad/s FLU (0.05, -0.1, -1.0)
    np.testing.assert_allclose(log.imu.gyro[0], [0.05, -0.1, -1.0], rtol=1e-12)
    # milli-g FRD (100, -200, -1000) -> m/s^2 FLU
    np.testing.assert_allclose(log.imu.accel[0], [0.1 * G, 0.2 * G, 1.0 * G], rtol=1e-12)


def test_tlog_optical_flow_rad(tlog: Path) -> None:
    log = read_log(tlog)
    f = log.flow
    assert f.kind == "angular" and len(f.t) == N_IMU // 2
    # 0.04 rad over 40 ms = 1 rad/s (FRD sensor axes, kept); stamped mid-interval.
    np.testing.assert_allclose(f.v, np.tile([1.0, -0.5], (len(f.t), 1)), rtol=1e-6)
    np.testing.assert_allclose(f.t, 1.0 + 0.04 * np.arange(len(f.t)) - 0.02)
    np.testing.assert_allclose(f.quality, 180.0 / 255.0)  # 0..255 -> 0..1
    assert log.meta["flow"] == {"kind": "angular", "mount_rpy_deg": [180.0, 0.0, 0.0]}


def test_tlog_height_from_distance_sensor(tlog: Path) -> None:
    f = read_log(tlog).flow
    k = np.arange(0, N_IMU, 5)
    ok = k != 10
    tk = (1_000_000 + 20_000 * k) // 1000 * 1e-3
    np.testing.assert_allclose(f.height, np.interp(f.t, tk[ok], (70 + k[ok]) * 1e-2), rtol=1e-9)


def test_tlog_gps_to_enu(tlog: Path) -> None:
    ref = read_log(tlog).reference
    assert ref is not None
    assert len(ref.t) == 3  # 4 messages, one without a 3-D fix
    north = ref.position[:, 1]
    # 1e-5 deg of latitude per k at 47.1 N is about 1.1116 m.
    np.testing.assert_allclose(north, [0.0, 50e-5 * 111_160.0, 75e-5 * 111_160.0], rtol=2e-3)
    np.testing.assert_allclose(ref.position[:, 2], [0.0, 0.5, 0.75], atol=1e-3)


def test_tlog_gps_on_unix_time_is_retimed(tmp_path: Path) -> None:
    """GPS_RAW_INT stamped in UNIX time goes onto the IMU's boot clock through the ground
    station's receive times (the GPS records arrive 400 us after their sample, the IMU's 0)."""
    rec = read_recording(make_tlog(tmp_path / "u.tlog", gps_unix=True))
    assert rec.reference is not None and rec.imu is not None
    np.testing.assert_allclose(
        rec.reference.t, 1.0 + 0.02 * np.array([0, 50, 75]) + 4e-4, atol=1e-6
    )
    assert any("GPS_RAW_INT: own clock" in n for n in rec.notes)


def test_tlog_metric_optical_flow(tmp_path: Path) -> None:
    log = read_log(make_tlog(tmp_path / "m.tlog", metric=True))
    assert log.flow.kind == "metric"
    np.testing.assert_allclose(log.flow.v[0], [0.4, -0.1], rtol=1e-6)


def test_tlog_inspect(tlog: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["inspect", str(tlog)]) == 0
    out = capsys.readouterr().out
    raw = next(x for x in out.splitlines() if x.startswith("RAW_IMU ")).split()
    assert raw[2] == str(N_IMU) and float(raw[3]) == pytest.approx(50.0)
    hb = next(x for x in out.splitlines() if x.startswith("HEARTBEAT ")).split()
    assert hb[2] == "4" and hb[-1] == "-"


def test_tlog_truncated(tlog: Path, tmp_path: Path) -> None:
    data = tlog.read_bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[: len(data) - 11])
    with pytest.raises(InputError, match=r"truncated mid-record: \d+ of \d+ bytes readable"):
        read_log(cut)
    rec = read_recording(cut, ReadOptions(allow_truncated=True))
    assert rec.truncation is not None
    assert rec.truncation.size_bytes - rec.truncation.readable_bytes < 60
    assert rec.imu is not None and len(rec.imu.t) == N_IMU - 1  # the cut record was RAW_IMU


def test_tlog_corrupt_frame(tlog: Path, tmp_path: Path) -> None:
    data = bytearray(tlog.read_bytes())
    frame_len = 8 + 12 + data[9]  # the first record: time + MAVLink v2 frame
    data[frame_len + 8] = 0x42  # the second record's frame start byte
    bad = tmp_path / "bad.tlog"
    bad.write_bytes(bytes(data))
    with pytest.raises(
        InputError,
        match=rf"record 1: corrupt tlog: no MAVLink frame start .* offset {frame_len + 8}",
    ):
        read_log(bad)
    data = bytearray(tlog.read_bytes())
    data[8 + 12] ^= 0xFF  # a payload byte of record 0: the CRC no longer matches
    bad.write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"record 0: bad MAVLink frame at byte offset 8"):
        read_log(bad)


def test_tlog_wrong_topic(tlog: Path) -> None:
    with pytest.raises(InputError, match="topics.imu = 'GPS_RAW_INT': expected one of"):
        read_log(tlog, ReadOptions({"imu": "GPS_RAW_INT"}))
    with pytest.raises(InputError, match="topics.imu = 'SCALED_IMU' is not in the log"):
        read_log(tlog, ReadOptions({"imu": "SCALED_IMU"}))


# ---- DataFlash ------------------------------------------------------------------------------


def test_dataflash_round_trip(dfbin: Path) -> None:
    assert sniff_format(dfbin) == "dataflash"
    log = read_log(dfbin)
    np.testing.assert_allclose(log.imu.t, 2.0 + 0.004 * np.arange(N_IMU))
    np.testing.assert_allclose(log.imu.gyro, np.tile([0.1, -0.2, -1.0], (N_IMU, 1)), rtol=1e-6)
    np.testing.assert_allclose(log.imu.accel[0], [0.5, 0.5, 9.8], rtol=1e-6)
    f = log.flow
    assert f.kind == "angular" and len(f.t) == N_IMU // 4
    np.testing.assert_allclose(f.v, np.tile([0.3, -0.6], (len(f.t), 1)), rtol=1e-6)
    k = np.arange(0, N_IMU, 10)
    np.testing.assert_allclose(
        f.height, np.interp(f.t, 2.0 + 0.004 * k + 2e-5, 0.5 + 0.01 * k), rtol=1e-6
    )
    ref = log.reference
    assert ref is not None and ref.geodetic_origin is not None
    assert ref.geodetic_origin[:2] == pytest.approx((LAT0, LON0), abs=1e-7)
    m_per_deg_lon = 111_320.0 * math.cos(math.radians(LAT0))
    np.testing.assert_allclose(
        ref.position[:, 0], 1e-5 * np.arange(0, N_IMU, 20) * m_per_deg_lon, rtol=3e-3
    )


def _flu_enu_rpy(quat: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(quat, scalar_first=True).as_euler("ZYX")[:, ::-1]


@pytest.mark.parametrize("attitude", ["euler", "quaternion", "dataflash"])
def test_autopilot_attitude_is_the_orientation_initial_attitude_imu_starts_from(
    tmp_path: Path, attitude: str
) -> None:
    """ATTITUDE, ATTITUDE_QUATERNION (tlog) and ATT (DataFlash, degrees) are the log's
    orientation stream. In FLU / ENU the roll is the same, the pitch changes sign (y points
    left, not right) and the yaw is measured from east, counter-clockwise: 90 deg - yaw."""
    if attitude == "dataflash":
        path, n = make_bin(tmp_path / "a.bin"), N_IMU // 4
    else:
        path, n = make_tlog(tmp_path / "a.tlog", attitude=attitude), N_IMU
    log = read_log(path)
    o = log.orientation
    assert o is not None and np.isnan(o.sigma).all()
    # The zeroed quaternion is dropped, with a note.
    assert len(o.t) == (n - 1 if attitude == "quaternion" else n)
    roll, pitch, yaw = RPY_NED
    expected = np.tile([roll, -pitch, math.pi / 2 - yaw], (len(o.t), 1))
    np.testing.assert_allclose(_flu_enu_rpy(o.quat), expected, atol=1e-6)
    # The trajectory starts there: roll and pitch too (the accelerometer's level tilt is not
    # used with initial.attitude = imu).
    cfg = build_config(log.meta, sets=["initial.attitude=imu", "initial.sigma_yaw_deg=4"])
    traj = run(log, cfg).trajectory
    np.testing.assert_allclose(traj.rpy[0], expected[0], atol=0.03)
    assert math.degrees(math.sqrt(traj.cov[0, 5, 5])) == pytest.approx(4.0, rel=0.01)


def test_autopilot_attitude_can_be_left_out(tmp_path: Path) -> None:
    log = read_log(
        make_tlog(tmp_path / "a.tlog", attitude="euler"), ReadOptions({"orientation": "-"})
    )
    assert log.orientation is None
    with pytest.raises(InputError, match="ATTITUDE_QUATERNION, ATTITUDE"):
        read_log(
            make_tlog(tmp_path / "b.tlog", attitude="euler"), ReadOptions({"orientation": "ATT"})
        )


def test_dataflash_truncated_and_corrupt(
    dfbin: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = dfbin.read_bytes()
    cut = tmp_path / "cut.bin"
    cut.write_bytes(data[: len(data) - 5])
    assert cli_main(["inspect", str(cut)]) == 2
    assert "truncated mid-record" in capsys.readouterr().err
    rec = read_recording(cut, ReadOptions(allow_truncated=True))
    assert rec.imu is not None and len(rec.imu.t) in (N_IMU - 1, N_IMU)
    assert rec.truncation is not None and rec.truncation.readable_bytes < len(data)
    bad = bytearray(data)
    pos = 89 * 5 + 5 * 33  # past the FMTs and a few messages: a header byte
    while bad[pos : pos + 2] != b"\xa3\x95":
        pos += 1
    bad[pos] = 0x00
    p = tmp_path / "bad.bin"
    p.write_bytes(bytes(bad))
    with pytest.raises(InputError, match=rf"no message header 0xA3 0x95 at byte offset {pos}"):
        read_log(p)


@pytest.mark.parametrize(
    ("heartbeat", "copter"), [((2, 3), True), ((13, 12), True), ((10, 3), False), ((6, 8), False)]
)
def test_tlog_heartbeat_of_a_rotorcraft_gives_the_multirotor_setup(
    tmp_path: Path, heartbeat: tuple[int, int], copter: bool
) -> None:
    """A quadrotor (2) or hexarotor (13) HEARTBEAT: the multirotor setup; a ground rover (10)
    or a ground station's heartbeat (type 6, autopilot 8 'invalid'): none."""
    rec = read_recording(make_tlog(tmp_path / "h.tlog", heartbeat=heartbeat))
    assert ("motion" in rec.meta) is copter
    if copter:
        assert rec.meta["attitude"]["gravity_tilt"] is False
        assert any(n.startswith(f"a multirotor (HEARTBEAT type {heartbeat[0]}") for n in rec.notes)


def _bin_with(tmp_path: Path, msg: bytes | None, params: tuple[str, ...]) -> Path:
    w = DataFlashWriter()
    w.fmt(160, "PARM", "QNf", "TimeUS,Name,Value")
    w.fmt(161, "MSG", "QZ", "TimeUS,Message")
    if msg is not None:
        w.msg("MSG", 0, msg)
    for name in params:
        w.msg("PARM", 0, name.encode(), 1.0)
    path = make_bin(tmp_path / "v.bin")
    path.write_bytes(w.bytes() + path.read_bytes()[89:])  # its own FMT of FMT dropped
    return path


@pytest.mark.parametrize(
    ("msg", "params", "evidence"),
    [
        (b"ArduCopter V4.3.0 (abc)", (), "MSG 'ArduCopter V4.3.0 (abc)'"),
        (b"Frame: HEXA/X", (), "MSG 'Frame: HEXA/X'"),
        (None, ("FRAME_CLASS", "MOT_SPIN_ARM"), "PARM FRAME_CLASS and MOT_SPIN_ARM"),
        (b"ArduRover V4.2.0 (abc)", ("FRAME_CLASS",), None),
    ],
)
def test_dataflash_copter_evidence(
    tmp_path: Path, msg: bytes | None, params: tuple[str, ...], evidence: str | None
) -> None:
    rec = read_recording(_bin_with(tmp_path, msg, params))
    if evidence is None:
        assert "motion" not in rec.meta
    else:
        assert rec.meta["motion"]["model"] == "holonomic"
        assert any(n.startswith(f"a multirotor ({evidence}") for n in rec.notes)


@pytest.mark.parametrize("code", ["C", "H"])
def test_an_older_rfnd_s_centimetres_are_scaled_once(tmp_path: Path, code: str) -> None:
    """ArduCopter 3.x logged RFND's Dist1 in centimetres, as 'C' (uint16 * 100: the decoding
    makes it metres) or as a plain uint16: either way the flow's height is metres."""
    w = DataFlashWriter()
    w.fmt(130, "IMU", "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ")
    w.fmt(131, "OF", "QBffff", "TimeUS,Qual,flowX,flowY,bodyX,bodyY")
    w.fmt(132, "RFND", f"Q{code}{code}", "TimeUS,Dist1,Dist2")
    for k in range(N_IMU):
        t = 2_000_000 + 4000 * k
        w.msg("IMU", t, 0, 0.1, 0.2, 1.0, 0.5, -0.5, -9.8)
        if k % 4 == 0:
            w.msg("OF", t + 10, 150, 0.3, -0.6, 0.01, 0.02)
        if k % 10 == 0:
            w.msg("RFND", t + 20, 157, 0)  # 1.57 m
    path = tmp_path / f"rfnd-{code}.bin"
    path.write_bytes(w.bytes())
    np.testing.assert_allclose(read_log(path).flow.height, 1.57, rtol=1e-9)
