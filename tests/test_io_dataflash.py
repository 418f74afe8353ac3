"""The DataFlash record parser (io/dataflash.py) against pymavlink's DFReader, message by
message, field by field: every format character, multipliers, FMT records met mid-log, a
redefined type; and the copter log of a real flight (tests/dataflash_writer.copter_bin)."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import os
import warnings
from pathlib import Path

import numpy as np
import pytest
from pymavlink import DFReader

from dataflash_writer import DataFlashWriter, copter_bin
from flowodom import run
from flowodom.config import for_log
from flowodom.errors import InputError
from flowodom.evaluate import evaluate
from flowodom.io import read_log, read_recording
from flowodom.io.dataflash import DataFlash
from flowodom.log import Log

# Two types between them hold every format character (FMT has room for 16).
ALL = ("bBhHiIfdcCeELMqQ", "QnNZ")


def _value(rng: np.random.Generator, c: str) -> float | bytes:
    ints = {
        "b": (-128, 128), "B": (0, 256), "M": (0, 128), "h": (-32768, 32768), "H": (0, 65536),
        "c": (-32768, 32768), "C": (0, 65536), "i": (-2**31, 2**31), "e": (-2**31, 2**31),
        "L": (-1_800_000_000, 1_800_000_000), "I": (0, 2**32), "E": (0, 2**32),
        "q": (-2**62, 2**62), "Q": (0, 2**63),
    }  # fmt: skip
    if c in ints:
        return int(rng.integers(*ints[c]))
    if c in "fd":
        return float(rng.normal() * 10.0 ** int(rng.integers(-3, 6)))
    size = {"n": 4, "N": 16, "Z": 64}[c]
    return bytes(rng.integers(65, 91, size=int(rng.integers(1, size + 1)), dtype=np.uint8))


def _pymavlink(path: Path) -> dict[str, list[dict[str, object]]]:
    out: dict[str, list[dict[str, object]]] = {}
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        r = DFReader.DFReader_binary(str(path), zero_time_base=False)
        while (m := r.recv_msg()) is not None:
            out.setdefault(m.get_type(), []).append(m.to_dict())
    return out


def _same(ours: object, theirs: object) -> bool:
    if isinstance(ours, bytes):
        return ours.split(b"\0", 1)[0].decode() == theirs
    if isinstance(theirs, float) and math.isnan(theirs):
        return math.isnan(float(ours))  # type: ignore[arg-type]
    return float(ours) == float(theirs) if isinstance(theirs, float) else int(ours) == theirs  # type: ignore[call-overload]


def test_every_format_character_as_pymavlink_decodes_it(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    w = DataFlashWriter()
    for type_id, fmt in enumerate(ALL, 200):
        cols = ",".join(f"F{c}" if c.islower() else f"G{c}" for c in fmt)
        w.fmt(type_id, f"AL{type_id - 200}", fmt, cols)
    w.fmt(205, "TWO", "QfL", "TimeUS,V,Lat")
    for k in range(300):
        for i, fmt in enumerate(ALL):
            w.msg(f"AL{i}", *(_value(rng, c) for c in fmt))
        if k % 3 == 0:
            w.msg("TWO", 1000 * k, float(rng.normal()), int(rng.integers(-9e8, 9e8)))
        if k == 150:  # a type defined mid-log, as ArduPilot 4 writes them on first use
            w.fmt(210, "LATE", "Qcc", "TimeUS,A,B")
        if k > 150:
            w.msg("LATE", 1000 * k, int(rng.integers(-30000, 30000)), -5)
    path = tmp_path / "all.bin"
    path.write_bytes(w.bytes())
    theirs = _pymavlink(path)
    df = DataFlash(path.read_bytes())
    assert df.problem is None and df.count == sum(len(v) for v in theirs.values())
    for name in ("AL0", "AL1", "TWO", "LATE"):
        ours = df.records(name)
        assert ours is not None and len(ours) == len(theirs[name])
        for row, msg in zip(ours, theirs[name], strict=True):
            for col in ours.dtype.names or ():
                assert _same(row[col], msg[col]), (name, col, row[col], msg[col])
    t = df.times("TWO")
    np.testing.assert_array_equal(t, np.arange(0, 300_000, 3000) * 1e-6)  # as float(TimeUS) * 1e-6


def test_a_redefined_type_keeps_the_records_of_its_last_layout(tmp_path: Path) -> None:
    w = DataFlashWriter()
    w.fmt(150, "X", "Qf", "TimeUS,A")
    w.msg("X", 1, 1.5)
    w.fmt(150, "X", "Qff", "TimeUS,A,B")
    w.msg("X", 2, 2.5, 3.5)
    df = DataFlash(w.bytes())
    r = df.records("X")
    assert r is not None and list(r["A"]) == [2.5] and list(r["B"]) == [3.5]


def test_a_format_that_does_not_make_its_length_names_the_fmt(tmp_path: Path) -> None:
    w = DataFlashWriter()
    w._fmt(150, "BAD", "Qf", "TimeUS,A", 3 + 8 + 8)  # says 16 bytes of fields, has 12
    w.out += b"\xa3\x95\x96" + bytes(16)
    df = DataFlash(w.bytes())
    with pytest.raises(InputError, match=r"FMT of BAD at byte offset 89 .* 16 bytes"):
        df.records("BAD", "x.bin")


def _tiny_flight(d: Path) -> Path:
    """A log directory of 2 s: still IMU at 50 Hz, flow at 10 Hz at 1 m, a GPS fix at 5 Hz."""
    d.mkdir()
    t = np.arange(0.0, 2.0, 0.02)
    imu = np.column_stack([t, np.zeros((len(t), 5)), np.full(len(t), 9.81)])
    np.savetxt(d / "imu.csv", imu, delimiter=",", header="t,gx,gy,gz,ax,ay,az", comments="")
    tf = np.arange(0.05, 2.0, 0.1)
    flow = np.column_stack([tf, np.zeros((len(tf), 2)), np.ones(len(tf)), np.ones(len(tf))])
    np.savetxt(d / "flow.csv", flow, delimiter=",", header="t,wx,wy,height,quality", comments="")
    tr = np.arange(0.1, 2.0, 0.2)
    ref = np.tile([-37.87, 144.68, 10.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0], (len(tr), 1))
    header = "t,lat,lon,alt,qw,qx,qy,qz,gps_speed,gps_course_deg"
    np.savetxt(d / "reference.csv", np.column_stack([tr, ref]), delimiter=",", header=header,
               comments="")  # fmt: skip
    return d


@pytest.mark.parametrize(
    ("params", "offset", "name"),
    [
        ({}, 0.01, "EK3_FLOW_DELAY = 10 ms"),  # the firmware's default
        ({"EK3_FLOW_DELAY": 120.0}, 0.12, "EK3_FLOW_DELAY = 120 ms"),
        # The EKF in use is AHRS_EKF_TYPE's, not the other one a log lists too.
        ({"AHRS_EKF_TYPE": 2.0, "EK2_FLOW_DELAY": 60.0}, 0.06, "EK2_FLOW_DELAY = 60 ms"),
    ],
)
def test_the_ekf_flow_delay_is_the_flow_time_offset(
    tmp_path: Path, params: dict[str, float], offset: float, name: str
) -> None:
    """ArduPilot's EKn_FLOW_DELAY is how far the flow lags the IMU after the end of its
    averaging: `[flow] time_offset_s`, on top of OF's move to the middle of its interval."""
    path = tmp_path / "f.bin"
    path.write_bytes(copter_bin(_tiny_flight(tmp_path / "f"), params=params))
    rec = read_recording(path)
    assert rec.meta["flow"]["time_offset_s"] == pytest.approx(offset, abs=1e-9)
    assert name in rec.why["flow.time_offset_s"]


def test_a_log_without_the_ekf_flow_delay_keeps_the_default_offset(tmp_path: Path) -> None:
    path = tmp_path / "f.bin"
    # An implausible delay (ms) is no delay: the default stands.
    path.write_bytes(copter_bin(_tiny_flight(tmp_path / "f"), flow_delay_ms=-5.0))
    assert "time_offset_s" not in read_recording(path).meta["flow"]


REAL = os.environ.get("FLOWODOM_REAL_DATA")
needs_real = pytest.mark.skipif(not REAL, reason="FLOWODOM_REAL_DATA not set")


@needs_real
def test_copter_log_of_a_real_flight(tmp_path: Path) -> None:
    """quad122a's DataFlash copy: the streams are the log directory's (FRD -> FLU and back,
    centidegrees, milligauss, 1e-7 degrees), the values pymavlink's, the vehicle a copter,
    OF moved to the middle of its interval."""
    src = Path(str(REAL)) / "px4flow-quad" / "quad122a"
    path = tmp_path / "quad122a.bin"
    # The flight's day (2014-08-15, 23:59:50 UTC): the GPS week and time of week say it.
    path.write_bytes(copter_bin(src, start_unix_s=1_408_147_190.0))
    theirs = _pymavlink(path)
    df = DataFlash(path.read_bytes())
    for name in ("IMU", "OF", "ATT", "GPS", "MAG"):
        ours = df.records(name)
        assert ours is not None
        for col in ("Roll", "Yaw", "Lat", "Lng", "Alt", "GyrZ", "flowX", "MagX"):
            if col in (ours.dtype.names or ()):
                np.testing.assert_array_equal(
                    np.asarray(ours[col], dtype=np.float64), [m[col] for m in theirs[name]]
                )
    rec = read_recording(path)
    assert rec.notes[0].startswith("a multirotor (MSG 'ArduCopter")
    assert rec.meta["motion"] == {"model": "holonomic", "vertical": "range"}
    assert rec.meta["attitude"]["gravity_tilt"] is False
    # The first fix's GPS time (0.043 s in): the date the magnetic field's model needs.
    assert rec.meta["site"]["date"] == "2014-08-15" and "GWk" in rec.why["site.date"]
    assert rec.meta["flow"]["time_offset_s"] == 0.01  # EK3_FLOW_DELAY's default
    log, ref = read_log(path), read_log(src)
    np.testing.assert_allclose(log.imu.gyro, ref.imu.gyro, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(log.imu.accel, ref.imu.accel, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(log.flow.v, ref.flow.v, rtol=1e-6)
    # BARO at the log times, interpolated to the middle of each interval
    h = np.interp(log.flow.t, ref.flow.t, ref.flow.height)
    np.testing.assert_allclose(log.flow.height, h, rtol=1e-6)
    # Logged at the end of each interval; stamped at its middle.
    dt = np.diff(ref.flow.t)
    np.testing.assert_allclose(
        log.flow.t[1:], ref.flow.t[1:] - 0.5 * np.minimum(dt, 1.5 * np.median(dt)), atol=1e-6
    )
    assert log.orientation is not None and log.reference is not None
    o = np.genfromtxt(src / "orientation.csv", delimiter=",", skip_header=1)
    np.testing.assert_allclose(log.orientation.t, o[:, 0], atol=1e-6)
    # centidegrees and the CSV's 7 digits: the angle between the quaternions within 0.1 deg
    dot = np.abs(np.sum(log.orientation.quat * o[:, 1:], axis=1))
    assert np.degrees(2 * np.arccos(np.minimum(dot, 1.0))).max() < 0.1
    np.testing.assert_allclose(log.reference.position, ref.reference.position, atol=0.02)
    # MAG: milligauss FRD -> uT FLU, mag.csv's values to the 0.1 uT the int16 holds
    m = np.genfromtxt(src / "mag.csv", delimiter=",", skip_header=1)
    assert log.mag is not None
    np.testing.assert_allclose(log.mag.t, m[:, 0], atol=1e-6)
    np.testing.assert_allclose(log.mag.b, m[:, 1:], atol=0.051)


@needs_real
@pytest.mark.parametrize("quad", ["quad122a", "quad123"])
def test_a_copter_copy_travels_as_far_as_its_log_directory(tmp_path: Path, quad: str) -> None:
    """Issue 25: the DataFlash copies' distance errors (+20 %, +47 %) are their log
    directories' (+24 %, +44 %): the copy adds no distance. The one stream that differs is
    the flow's time (OF at the middle of its interval, 48 ms earlier, and the height
    interpolated there); with the copy's flow stream the directory travels as far as the
    copy within 1 %, whatever else its meta.toml sets (min_quality, site, reference noise)."""
    src = Path(str(REAL)) / "px4flow-quad" / quad
    path = tmp_path / f"{quad}.bin"
    # No EKF flow delay: the copy's streams alone, without an offset the directory lacks.
    path.write_bytes(copter_bin(src, start_unix_s=1_408_104_000.0, flow_delay_ms=0.0))
    copy, ref = read_log(path), read_log(src)
    cfg = for_log(ref)

    def travelled(log: Log) -> tuple[float, float]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = evaluate(run(log).trajectory, ref.reference, cfg).result.to_json()
        return m["distance_compared_m"]["estimate"], m["distance_error_percent"]

    d_copy, pct_copy = travelled(copy)
    d_dir, pct_dir = travelled(ref)
    d_swapped, _ = travelled(dataclasses.replace(ref, flow=copy.flow))
    assert abs(pct_copy - pct_dir) < 6.0
    assert abs(d_swapped - d_copy) < 0.01 * d_copy
