"""Issue 14, inputs: implausible or malformed data and settings end in one line naming file,
row and field, and exit status 2, before anything is written (docs/robustness.md)."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from cli_checks import fails, logdir, set_column
from flowodom.cli import main
from flowodom.errors import ConfigError
from flowodom.io import read_log, read_trajectory, write_log_dir
from flowodom.log import Log, ReferenceStream, WheelStream
from synth import planar_log
from test_calibration import Seg, drive

__all__ = ["logdir"]  # the fixture


@pytest.mark.parametrize("stream", ["imu", "flow"])
def test_time_1e308_in_the_last_row(logdir, tmp_path, capsys, stream) -> None:
    p = logdir / f"{stream}.csv"
    rows = p.read_text().splitlines()
    set_column(p, "t", "1e308", line=len(rows))
    err = fails(capsys, "run", logdir, "-o", tmp_path / "o.csv")
    where = f"{stream}.csv, row {len(rows)}, field 't'"
    assert f"{where}: time 1e+308 exceeds 1e+10 s: beyond the year 2286" in err
    assert not (tmp_path / "o.csv").exists()


def test_quality_rejecting_every_sample_writes_nothing(tmp_path, capsys) -> None:
    d = tmp_path / "log"
    write_log_dir(drive([Seg(5.0, quality=0.4)]), d)  # with wheels: a windows file would follow
    out = tmp_path / "out" / "traj.csv"
    err = fails(capsys, "run", d, "-o", out, "--set", "flow.min_quality=0.5")
    assert "flow.csv, field 'quality': every flow sample's quality is below" in err
    assert "flow.min_quality = 0.5 (the highest is 0.4)" in err
    assert not out.parent.exists()


@pytest.mark.parametrize(
    ("make", "expect"),
    [
        (lambda p: p.write_bytes(bytes(range(128, 256))), "not a TOML file (not UTF-8 text)"),
        (lambda p: p.mkdir(), "is a directory, not a TOML file"),
        (lambda p: p.write_text('flow = "metric"\n'), "[flow] must be a table"),
        (lambda p: p.write_text("[flow\n"), "not valid TOML"),
    ],
    ids=["binary", "directory", "section-string", "invalid"],
)
def test_bad_meta_toml(logdir, tmp_path, capsys, make, expect) -> None:
    (logdir / "meta.toml").unlink()
    make(logdir / "meta.toml")
    err = fails(capsys, "run", logdir, "-o", tmp_path / "o.csv")
    assert f"{logdir / 'meta.toml'}: " in err and expect in err
    with pytest.raises(ConfigError, match="meta.toml"):
        read_log(logdir)


@pytest.mark.parametrize("kind", ["binary", "directory"])
def test_bad_config_file(logdir, tmp_path, capsys, kind) -> None:
    cfg = tmp_path / "c.toml"
    if kind == "binary":
        cfg.write_bytes(b"a = 1\n\xff\xfe")
    else:
        cfg.mkdir()
    err = fails(capsys, "run", logdir, "-o", tmp_path / "o.csv", "--config", cfg)
    assert f"{cfg}: " in err
    assert ("not a TOML file (not UTF-8 text)" if kind == "binary" else "is a directory") in err


@pytest.mark.parametrize("cell", ["", "nan"])
def test_empty_or_nan_quality_cell(logdir, tmp_path, capsys, cell) -> None:
    set_column(logdir / "flow.csv", "quality", "0.5")
    set_column(logdir / "flow.csv", "quality", cell, line=7)
    err = fails(capsys, "run", logdir, "-o", tmp_path / "o.csv")
    assert "flow.csv, row 7, field 'quality': quality is empty or NaN" in err


@pytest.mark.parametrize("value", ["-0.5", "1.5", "255", "inf"])
def test_quality_outside_0_to_1(logdir, tmp_path, capsys, value) -> None:
    set_column(logdir / "flow.csv", "quality", "0.5")
    set_column(logdir / "flow.csv", "quality", value, line=4)
    err = fails(capsys, "run", logdir, "-o", tmp_path / "o.csv")
    assert f"flow.csv, row 4, field 'quality': quality {float(value):.4g} is outside 0..1" in err


def test_quality_at_its_bounds_is_kept(logdir, tmp_path) -> None:
    n = len(read_log(logdir).flow.t)
    set_column(logdir / "flow.csv", "quality", [str(k % 2) for k in range(n)])
    out = tmp_path / "o.csv"
    assert main(["run", str(logdir), "-o", str(out)]) == 0
    np.testing.assert_array_equal(read_trajectory(out).extra["quality"], np.arange(n) % 2)


def test_implausible_height_is_named_without_a_numpy_warning(logdir, tmp_path, capsys) -> None:
    set_column(logdir / "flow.csv", "height", "1e300", line=5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        err = fails(capsys, "run", logdir, "-o", tmp_path / "o.csv")
    assert "flow.csv, row 5, field 'height': height 1e+300 exceeds 1000 m: no optical-flow" in err


def test_byte_order_mark_is_accepted(logdir, tmp_path) -> None:
    plain = tmp_path / "plain.csv"
    assert main(["run", str(logdir), "-o", str(plain)]) == 0
    for name in ("imu.csv", "flow.csv"):
        p = logdir / name
        p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    bom = tmp_path / "bom.csv"
    assert main(["run", str(logdir), "-o", str(bom)]) == 0
    assert bom.read_bytes() == plain.read_bytes()


def test_numbers_print_as_numbers(logdir, tmp_path, capsys) -> None:
    original = (logdir / "flow.csv").read_text()
    cell = original.splitlines()[4].split(",")[0]
    set_column(logdir / "flow.csv", "t", cell, line=6)
    err = fails(capsys, "run", logdir, "-o", tmp_path / "o.csv")
    t = repr(float(cell))
    assert f"flow.csv, row 6, field 't': time {t} s is duplicated (previous {t} s)" in err
    (logdir / "flow.csv").write_text(original)  # one error at a time: which comes first is not
    (logdir / "stationary.csv").write_text("t,stationary\n0.0,2\n")
    err = fails(capsys, "run", logdir, "-o", tmp_path / "o.csv")
    assert "stationary.csv, row 2, field 'stationary': must be 0 or 1, got 2" in err
    assert "np." not in err


def test_crazyflie_log_with_every_flow_sample_dropped_writes_nothing(tmp_path, capsys) -> None:
    """A uSD log cut off while the Crazyflie still sat on the floor: every range is below the
    PMW3901's 0.08 m focus distance, so the estimator drops every flow sample."""
    from test_crazyflie import _records
    from usd_fixture import write_usd

    floor = [(e, t, [60] if e == 10 else v) for e, t, v in _records(300_000)]  # 60 mm
    src = write_usd(tmp_path / "log00", floor)
    src.write_bytes(src.read_bytes()[:-1000])
    out = tmp_path / "out" / "traj.csv"
    err = fails(capsys, "run", src, "-o", out, "--allow-truncated")
    assert "log00: none of the" in err and "a range below flow.min_height_m" in err
    assert not out.parent.exists()


@pytest.mark.parametrize("command", ["run", "report", "compare"])
def test_no_pose_at_all_is_one_line_for_every_command(logdir, tmp_path, capsys, command) -> None:
    flow = logdir / "flow.csv"
    flow.write_text(flow.read_text().replace("t,vx,vy,height", "t,wx,wy,height", 1))
    (logdir / "meta.toml").write_text('[flow]\nkind = "angular"\nmin_height_m = 10.0\n')
    out = tmp_path / "out" / ("r.html" if command == "report" else "o.csv")
    err = fails(capsys, command, logdir, "-o", out.parent if command == "compare" else out)
    assert f"flow.csv: none of the {len(read_log(logdir).flow.t)} flow samples gave a pose" in err
    assert not out.parent.exists()


COLUMNS = [
    ("imu.csv", c) for c in ("t", "gx", "gy", "gz", "ax", "ay", "az")
] + [("flow.csv", c) for c in ("t", "vx", "vy", "height")] + [
    ("wheels.csv", c) for c in ("t", "left", "right")
] + [("reference.csv", c) for c in ("t", "x", "y", "z")]  # fmt: skip


@pytest.fixture()
def fuller(tmp_path: Path) -> Path:
    """A log directory with wheels and a reference too."""
    base = planar_log(duration=2.0, speed=0.3, yaw_rate=0.02)
    t = base.flow.t
    wheels = WheelStream(t, np.full((len(t), 2), 0.3), ("left", "right"))
    ref = ReferenceStream(t, np.column_stack([0.3 * t, 0 * t, 0 * t]))
    d = tmp_path / "log"
    write_log_dir(Log(base.imu, base.flow, wheels, None, ref, base.meta), d)
    return d


@pytest.mark.parametrize(("file", "field"), COLUMNS)
@pytest.mark.parametrize("value", ["1e308", "-1e200"])
def test_one_huge_value_anywhere_is_named_never_nan(fuller, tmp_path, capsys, file, field, value):
    set_column(fuller / file, field, value, line=5)
    out = tmp_path / "o.csv"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        err = fails(capsys, "run", fuller, "-o", out)
    assert f"{file}, row 5, field '{field}': " in err and not out.exists()


@pytest.mark.parametrize("field", ["wx", "wy"])
def test_angular_flow_rate_beyond_100_rad_per_s(logdir, tmp_path, capsys, field) -> None:
    flow = logdir / "flow.csv"
    flow.write_text(flow.read_text().replace("t,vx,vy,height", "t,wx,wy,height", 1))
    (logdir / "meta.toml").write_text('[flow]\nkind = "angular"\n')
    set_column(flow, field, "1e30", line=3)
    err = fails(capsys, "run", logdir, "-o", tmp_path / "o.csv")
    assert f"row 3, field '{field}': image-motion rate 1e+30 exceeds 100 rad/s" in err


def test_accelerometer_in_mg_is_refused(logdir, tmp_path, capsys) -> None:
    imu = logdir / "imu.csv"
    n = len(imu.read_text().splitlines()) - 1
    set_column(imu, "az", ["980.665"] * n)
    err = fails(capsys, "run", logdir, "-o", tmp_path / "o.csv")
    assert "imu.csv, field 'ax': median accelerometer magnitude 980.7 is above 50" in err
    assert "looks like mg" in err


@pytest.mark.parametrize("name", ["imu.csv", "meta.toml", "--config", "recording"])
def test_a_named_pipe_as_an_input_is_refused_without_blocking(logdir, tmp_path, capsys, name):
    fifo = tmp_path / ("r.ulg" if name == "recording" else "c.toml" if name[0] == "-" else name)
    if name in ("imu.csv", "meta.toml"):
        fifo = logdir / name
        fifo.unlink(missing_ok=True)
    os.mkfifo(fifo)
    log = fifo if name == "recording" else logdir
    extra = ["--config", fifo] if name == "--config" else []
    err = fails(capsys, "run", log, "-o", tmp_path / "out" / "o.csv", *extra)
    assert f"{fifo}: is a named pipe, not a " in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("where", ["log", "-o", "--config"])
def test_a_nul_byte_in_a_path_is_one_line(logdir, tmp_path, capsys, where) -> None:
    argv = {
        "log": ["run", "a\0b", "-o", tmp_path / "o.csv"],
        "-o": ["run", logdir, "-o", "a\0b.csv"],
        "--config": ["run", logdir, "-o", tmp_path / "o.csv", "--config", "a\0b"],
    }[where]
    assert "an argument holds a NUL byte" in fails(capsys, *argv)
