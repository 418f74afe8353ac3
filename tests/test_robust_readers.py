"""Issue 14, binary readers: what the fuzz campaigns found (tests/fuzz_corpus.py,
tests/fuzz_atheris.py), each a one-line InputError naming the file and the position; and the
error printer's one line (docs/robustness.md)."""

from __future__ import annotations

import struct

import pytest

from cli_checks import fails
from dataflash_writer import DataFlashWriter
from flowodom.errors import ConfigError, InputError
from flowodom.io import ReadOptions, read_log, read_recording
from test_crazyflie import _records
from test_io_rosbag import write_fixture
from test_io_ulog import make_ulog
from ulog_writer import ULogWriter
from usd_fixture import FLOWDECK_TYPES, usd_bytes


def test_the_error_printer_collapses_any_message_to_one_line(capsys, monkeypatch) -> None:
    from flowodom.cli import config_cmd

    def noisy(args):
        raise ConfigError("a.toml", "first line\n  MSG: std_msgs/Header\n\nlast")

    monkeypatch.setattr(config_cmd, "main", noisy)
    line = "flowodom: error: a.toml: first line MSG: std_msgs/Header last\n"
    assert fails(capsys, "config") == line
    assert str(InputError("f.bag", "a\nb", row=3)) == "f.bag, row 3: a b"


def test_ulog_topic_without_timestamp(tmp_path) -> None:
    w = ULogWriter(0)
    w.fmt("sensor_combined", [("uint64_t", "time"), ("float[3]", "gyro_rad")])
    w.data(w.add("sensor_combined"), {"time": 1})
    p = tmp_path / "x.ulg"
    p.write_bytes(w.bytes())
    with pytest.raises(InputError, match=r"x.ulg: corrupt ULog: sensor_combined has no timestamp"):
        read_log(p)


def test_ulog_attitude_that_is_not_a_unit_quaternion_is_dropped(tmp_path) -> None:
    p = make_ulog(tmp_path / "f.ulg")
    data = bytearray(p.read_bytes())
    # The first vehicle_attitude q (1, 0, 0, 0): its w becomes 0, a zero quaternion.
    one = struct.pack("<ffff", 1.0, 0.0, 0.0, 0.0)
    at = data.index(one)
    data[at : at + 4] = struct.pack("<f", 0.0)
    p.write_bytes(bytes(data))

    rec = read_recording(p)
    assert "vehicle_attitude: 1 attitudes that are not unit quaternions dropped" in rec.notes
    assert rec.reference is not None and rec.reference.quat is not None


def test_damaged_ros1_chunk_is_one_line_with_the_message_count(tmp_path) -> None:
    p = write_fixture(tmp_path / "f.bag", "ros1", "lz4", chunk=4096)
    data = bytearray(p.read_bytes())
    chunk = data.index(b"op=\x05") + 200  # inside the first chunk's compressed data
    data[chunk : chunk + 64] = bytes(64)
    p.write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"f.bag: corrupt ros1 bag after 0 messages: ") as e:
        read_log(p)
    assert "\n" not in str(e.value)


def test_damaged_message_definition_is_one_short_line(tmp_path) -> None:
    p = write_fixture(tmp_path / "f.bag", "ros1")
    data = p.read_bytes()
    # A flipped byte in a separator line between the definitions of two message types, in the
    # connection records of the index, which rosbags reads.
    at = data.rindex(b"=" * 80) + 40
    p.write_bytes(data[:at] + b"-" + data[at + 1 :])
    with pytest.raises(InputError) as e:
        read_log(p)
    assert "\n" not in str(e.value) and len(str(e.value)) < len(str(p)) + 260
    assert str(e.value).startswith(f"{p}: ")


# ---- what atheris found (tests/fuzz_atheris.py) ------------------------------------------------


def test_ulog_parameter_that_is_not_a_number(tmp_path) -> None:
    p = make_ulog(tmp_path / "f.ulg")
    data = p.read_bytes()
    key = b"float EKF2_OF_POS_X"
    at = data.index(key)
    # The parameter's type declared as char[4]: its 4 value bytes become a string.
    renamed = b"char[4] EKF2_OF_POS_X"
    size = int.from_bytes(data[at - 4 : at - 2], "little") + len(renamed) - len(key)
    head = size.to_bytes(2, "little") + b"P" + bytes([len(renamed)])
    p.write_bytes(data[: at - 4] + head + renamed + data[at + len(key) :])
    with pytest.raises(
        InputError, match=r"f.ulg: corrupt ULog: parameter EKF2_OF_POS_X is not a finite number"
    ):
        read_log(p)


def test_dataflash_format_of_length_zero_is_refused_at_once(tmp_path) -> None:
    """A FMT giving a message type length 0 used to stall the framing scan forever."""
    w = DataFlashWriter()
    w._fmt(130, "IMU", "Q", "TimeUS", 0)
    w.out += b"\xa3\x95\x82" + bytes(8)
    p = tmp_path / "hang.bin"
    p.write_bytes(w.bytes())
    with pytest.raises(
        InputError, match=r"hang.bin, message 1: corrupt DataFlash: FMT at byte offset 89 gives "
    ):
        read_log(p)


def test_crazyflie_variable_declared_twice(tmp_path) -> None:
    gyro = next(f for eid, _, f in FLOWDECK_TYPES if eid == 5)
    types = [(eid, name, [*gyro, gyro[0]] if eid == 5 else f) for eid, name, f in FLOWDECK_TYPES]
    records = [(e, t, [*v, 0.0] if e == 5 else v) for e, t, v in _records(10_000)]
    p = tmp_path / "log00"
    p.write_bytes(usd_bytes(types, records))
    with pytest.raises(InputError, match=r"log00, byte offset \d+: variable gyro.x of event"):
        read_log(p)


def test_unindexed_ros1_bag_whose_definition_lacks_a_field(tmp_path) -> None:
    """Salvaging a bag without an index builds its message classes from the bag's own
    definitions: one that lost a field the reader needs is a corrupt bag, not a traceback."""
    p = write_fixture(tmp_path / "f.bag", "ros1", chunk=4096)
    data = p.read_bytes().replace(b"Point position", b"Point positioX")
    p.write_bytes(data[: len(data) // 2])  # cut off: no index
    with pytest.raises(InputError, match=r"f.bag: corrupt ros1 bag: AttributeError: .*position"):
        read_log(p, ReadOptions(allow_truncated=True))
