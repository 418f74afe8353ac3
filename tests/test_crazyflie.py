"""Crazyflie uSD event log reader: round trip through a fixture writer, damage, real logs."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from flowodom import FlowodomWarning, run
from flowodom.cli import main as cli
from flowodom.config import build_config
from flowodom.errors import InputError
from flowodom.io import read_log, read_log_dir, sniff_format
from flowodom.io.crazyflie import PMW3901_COUNTS_PER_RAD, crazyflie_meta, read_crazyflie
from flowodom.io.recording import ReadOptions
from usd_fixture import FLOWDECK_TYPES, usd_bytes, write_usd

GYRO = (10.0, -5.0, 3.0)  # deg/s, exact in float32


def _records(duration_us: int = 2_000_000) -> list[tuple[int, int, list[float]]]:
    rec: list[tuple[int, int, list[float]]] = []
    for t in range(1000, duration_us, 1000):
        rec.append((1, t - 50, [0.0, 0.0, 1.0]))
        rec.append((5, t, list(GYRO)))
        if t % 10_000 == 3000:
            rec.append((4, t, [5, -3]))
        if t % 40_000 == 1000:
            rec.append((10, t, [0 if t == 41_000 else 500]))
        if t % 5000 == 2000:
            rec.append((6, t, [1.0, 2.0, 0.5, 0.0, 0.0, 0.6, 0.8]))
    return rec


@pytest.fixture
def usd(tmp_path: Path) -> Path:
    return write_usd(tmp_path / "log00", _records())


def test_round_trip_units_and_frames(usd: Path) -> None:
    rec = read_crazyflie(usd)
    log = rec.to_log()
    assert np.allclose(log.imu.gyro, np.radians(GYRO))
    assert np.allclose(log.imu.accel, [0.0, 0.0, 9.80665])
    n_flow = sum(1 for r in _records() if r[0] == 4)
    assert len(log.flow.t) == n_flow - 1  # the first has no interval
    assert np.allclose(np.diff(log.flow.t), 0.01)
    assert np.allclose(log.flow.v, np.array([5, -3]) / 0.01 / PMW3901_COUNTS_PER_RAD)
    assert log.flow.kind == "angular"
    assert np.allclose(log.flow.height, 0.5)  # the 0 mm reading is no reading
    assert log.reference is not None and log.reference.quat is not None
    assert np.allclose(log.reference.quat, [0.8, 0.0, 0.0, 0.6])  # qw first
    assert np.allclose(log.reference.position, [1.0, 2.0, 0.5])
    assert log.meta == crazyflie_meta()
    assert {c.name for c in rec.channels} >= {"estFlow", "estGyroscope", "estPose"}
    assert PMW3901_COUNTS_PER_RAD == pytest.approx(35 / np.radians(42) * 10)


def test_provenance_names_the_event_type_of_each_stream(usd: Path) -> None:
    from flowodom.report.provenance import provenance

    rows = dict(provenance(read_log(usd)))
    assert rows["imu stream"].startswith(f"{usd} estGyroscope: ")
    assert rows["flow stream"].startswith(f"{usd} estFlow: ")
    assert rows["reference stream"].startswith(f"{usd} estPose: ")
    n_flow = sum(1 for r in _records() if r[0] == 4) - 1
    assert f"{n_flow} samples, 100 Hz" in rows["flow stream"]


def test_dispatch_run_and_convert(usd: Path, tmp_path: Path, capsys) -> None:
    assert sniff_format(usd) == "crazyflie"
    log = read_log(usd)
    assert log.flow.kind == "angular"
    out = tmp_path / "traj.csv"
    assert cli(["run", str(usd), "-o", str(out)]) == 0 and out.exists()
    # The run says which calibration scaled the flow: the reader's built-in one, of the
    # default condition (an indoor flight is no day), so no other curve stands in for it.
    err = capsys.readouterr().err
    assert "note: speed scale manual, calibration flowodom:crazyflie-flowdeck [default]" in err
    assert "has no [condition.default]" not in err
    conv = tmp_path / "logdir"
    assert cli(["convert", str(usd), "-o", str(conv)]) == 0
    back = read_log_dir(conv)
    assert back.meta == crazyflie_meta()
    assert np.allclose(back.flow.v, log.flow.v)
    a = run(log, build_config(log.meta)).trajectory
    b = run(back, build_config(back.meta)).trajectory
    assert np.allclose(a.position, b.position, atol=1e-9)


def test_truncated_file_is_an_error_unless_allowed(usd: Path, tmp_path: Path) -> None:
    data = usd.read_bytes()
    cut = tmp_path / "cut"
    cut.write_bytes(data[: len(data) // 2 + 3])
    with pytest.raises(InputError, match=r"truncated mid-record: \d+ of \d+ bytes readable"):
        read_crazyflie(cut)
    rec = read_crazyflie(cut, ReadOptions(allow_truncated=True))
    assert rec.truncation is not None
    assert rec.truncation.size_bytes == len(data) // 2 + 3
    assert 0 < rec.truncation.size_bytes - rec.truncation.readable_bytes < 40
    assert any("bytes dropped" in n for n in rec.notes)
    full = read_crazyflie(usd).to_log()
    part = rec.to_log()
    n = len(part.imu.t)
    assert 0 < n < len(full.imu.t)
    assert np.array_equal(part.imu.t, full.imu.t[:n])
    # The command line: one line, exit 2; --allow-truncated runs.
    assert cli(["run", str(cut), "-o", str(tmp_path / "t.csv")]) == 2
    assert not (tmp_path / "t.csv").exists()
    assert cli(["run", str(cut), "--allow-truncated", "-o", str(tmp_path / "t.csv")]) == 0


def test_corrupt_files_name_what_and_where(usd: Path, tmp_path: Path) -> None:
    data = bytearray(usd.read_bytes())
    bad = tmp_path / "bad"
    flipped = data.copy()
    flipped[len(data) // 2] ^= 0x10
    bad.write_bytes(bytes(flipped))
    with pytest.raises(InputError, match="CRC32 mismatch|unknown event id|truncated"):
        read_crazyflie(bad)
    payload = data.copy()
    payload[-10] ^= 0x01  # inside the last record's payload: structure intact
    bad.write_bytes(bytes(payload))
    with pytest.raises(InputError, match="CRC32 mismatch"):
        read_crazyflie(bad)
    bad.write_bytes(b"\xbd" + bytes(data[1:]))
    with pytest.raises(InputError, match="byte offset 0.*magic"):
        read_crazyflie(bad)
    # An unknown event id where the first record starts.
    start = len(usd_bytes(FLOWDECK_TYPES, [])) - 4
    unknown = data.copy()
    unknown[start : start + 2] = b"\x63\x00"
    bad.write_bytes(bytes(unknown))
    with pytest.raises(InputError, match=r"unknown event id 99 at byte offset \d+ \(record 0\)"):
        read_crazyflie(bad)


def test_bad_time_stamps_name_the_record(tmp_path: Path) -> None:
    rec = _records(200_000)
    i = next(k for k, r in enumerate(rec) if r[0] == 5 and r[1] == 50_000)
    rec[i] = (5, 49_000, list(GYRO))  # repeats the previous gyro time stamp
    with pytest.raises(InputError, match=r"record \d+, field 't'.*duplicated"):
        read_crazyflie(write_usd(tmp_path / "dup", rec)).to_log()


# ---- the real logs ---------------------------------------------------------------------------

REAL = os.environ.get("FLOWODOM_REAL_DATA")
LOGS = ("0425-traj11", "0422-log00")


def _real(name: str) -> Path:
    if not REAL:
        pytest.skip("FLOWODOM_REAL_DATA is not set")
    p = Path(REAL) / "crazyflie-flowdeck" / name
    if not p.exists():
        pytest.skip(f"{p} is missing")
    return p


@pytest.mark.parametrize("name", LOGS)
def test_real_log_run_as_read_travels_the_true_distance(name: str) -> None:
    """The reader's settings alone (holonomic, the Flow deck's built-in calibration) give the
    distance travelled within 3 % and the end within 3 % of the path; without the calibration
    the same flight is more than 4 % short."""
    from flowodom.evaluate import evaluate

    log = read_log(_real(name))
    cfg = build_config(log.meta)
    assert cfg["flow"]["gyro_compensation"] and cfg["flow"]["height_source"] == "range"
    assert cfg["motion"]["model"] == "holonomic"
    assert cfg["speed"]["calibration"] == "flowodom:crazyflie-flowdeck"
    ref = log.reference
    assert ref is not None
    m = evaluate(run(log, cfg).trajectory, ref, cfg).result.to_json()
    assert m["path_length_m"] > 20.0
    assert abs(m["distance_error_percent"]) < 3.0, m["distance_error_percent"]
    both = m["distance_compared_m"]
    assert 100.0 * (both["estimate"] / both["reference"] - 1.0) == pytest.approx(
        m["distance_error_percent"], rel=1e-9
    )
    assert m["final_error_percent_of_distance"] < 3.0, m["final_error_percent_of_distance"]
    with pytest.warns(FlowodomWarning, match="no calibration"):
        plain = run(log, sets=["speed.scale=online", "speed.calibration=''"]).trajectory
    assert evaluate(plain, ref, cfg).result.to_json()["distance_error_percent"] < -4.0


@pytest.mark.parametrize("name", LOGS)
def test_real_log_check_axes_finds_the_flowdeck_mounting(name: str) -> None:
    from flowodom.axes import check_axes

    log = read_log(_real(name))
    # Each estFlow record holds the counts since the previous one: [flow] integration.
    rep = check_axes(log, min_height_m=0.08, integration="interval")
    assert rep.best.mount_rpy_deg == (180.0, 0.0, 180.0)
    assert rep.margin > 0.3
    assert rep.best.gain == pytest.approx(1.0, abs=0.1)


def test_every_struct_type_round_trips(tmp_path: Path) -> None:
    from flowodom.io.crazyflie import read_usd_events

    chars = "bB?hHiIlLqQefd"
    values = [-5, 200, True, -30000, 60000, -(2**31), 2**32 - 1, -7, 7, -(2**62), 2**64 - 1]
    values += [1.5, 0.25, 1e300]
    types = [(3, "estAll", [(f"v{c}", c) for c in chars]), (0, "estEmpty", [])]
    p = tmp_path / "all"
    p.write_bytes(usd_bytes(types, [(3, 10, values), (0, 20, []), (3, 30, values)]))
    ev = read_usd_events(p)
    assert ev.n_records == 3 and ev.truncation is None
    got = ev.events["estAll"]
    assert np.allclose(got.t, [10e-6, 30e-6])
    for c, v in zip(chars, values, strict=True):
        assert got.values[f"v{c}"][1] == v, c
    assert list(ev.events["estEmpty"].record) == [1]
