"""Issue 28, the last item: every class of bad input, through the command line, is one line
naming the file (or the option, URL or port) and the field (key, column), exit status 2, no
traceback (docs/robustness.md). One row per class; the message's own words are other tests'."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
import tomli_w

from cli_checks import error_line, logdir, set_column
from flowodom.cli import main
from test_io_mavlink import make_tlog
from test_io_rosbag import write_fixture
from test_io_ulog import make_ulog
from test_robust_calibration import curve, write_cal

__all__ = ["logdir"]  # the fixture

# A case makes its bad input in the temporary directory, beside the valid log directory, and
# gives the command's arguments, the file (or option) the line must name, and the field.
Case = Callable[[Path, Path], tuple[list[str], str, str]]


def _meta(log: Path, doc: dict) -> None:
    (log / "meta.toml").write_text(tomli_w.dumps(doc))


def _run(log: Path, tmp: Path, *extra: str) -> list[str]:
    return ["run", str(log), "-o", str(tmp / "o.csv"), *extra]


def _csv_cell(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    set_column(log / "imu.csv", "gz", "abc", line=5)
    return _run(log, tmp), "imu.csv", "gz"


def _csv_missing_column(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    p = log / "imu.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join(",".join(x.split(",")[:-1]) for x in lines) + "\n")
    return _run(log, tmp), "imu.csv", "az"


def _csv_short_row(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    p = log / "flow.csv"
    lines = p.read_text().splitlines()
    lines[3] = ",".join(lines[3].split(",")[:2])
    p.write_text("\n".join(lines) + "\n")
    return _run(log, tmp), "flow.csv", "row 4"


def _csv_height(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    set_column(log / "flow.csv", "height", "5000", line=3)
    return _run(log, tmp), "flow.csv", "height"


def _csv_time_back(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    set_column(log / "imu.csv", "t", "0", line=10)
    return _run(log, tmp), "imu.csv", "'t'"


def _meta_key(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    _meta(log, {"flow": {"min_quality": 7}})
    return _run(log, tmp), "meta.toml", "flow.min_quality"


def _meta_unknown(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    _meta(log, {"flow": {"hight": 1}})
    return _run(log, tmp), "meta.toml", "flow.hight"


def _config_file(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    (tmp / "c.toml").write_text('[speed]\nscale = "sometimes"\n')
    return _run(log, tmp, "--config", str(tmp / "c.toml")), "c.toml", "speed.scale"


def _set_value(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    return _run(log, tmp, "--set", "imu.gyro_units=degrees"), "--set", "imu.gyro_units"


def _set_syntax(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    return _run(log, tmp, "--set", "flow.kind"), "--set", "flow.kind"


def _fixed_height(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    return _run(log, tmp, "--set", "flow.height_source=fixed"), "--set", "flow.height_source"


def _gyrocompass(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    (tmp / "c.toml").write_text("[attitude]\ngyrocompass = true\n")
    return _run(log, tmp, "--config", str(tmp / "c.toml")), "c.toml", "attitude.gyrocompass"


def _tilt_order(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    _meta(log, {"attitude": {"tilt_cutoff_hz": 400.0}})
    return _run(log, tmp), "meta.toml", "attitude.tilt_cutoff_hz"


def _manual_no_file(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    return _run(log, tmp, "--set", "speed.scale=manual"), "--set", "speed.scale"


def _initial_reference(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    argv = _run(log, tmp, "--set", "initial.attitude=reference")
    return argv, "--set", "initial.attitude"


def _wheels_source(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    return _run(log, tmp, "--set", "speed.source=wheels"), str(log), "speed.source"


def _heading_mag(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    return _run(log, tmp, "--set", "attitude.heading_source=mag"), str(log), "heading_source"


def _flow_kind(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    _meta(log, {"flow": {"kind": "angular"}})
    return _run(log, tmp), "flow.csv", "flow.kind"


def _calibration_value(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    cal = write_cal(tmp / "cal.toml", {"condition": {"grass": curve(residual_std=-1.0)}})
    _meta(log, {"speed": {"scale": "manual", "calibration": str(cal), "condition": "grass"}})
    return _run(log, tmp), "cal.toml", "residual_std"


def _calibration_type(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    cal = write_cal(tmp / "cal.toml", {"condition": {"grass": curve(coefficients="one")}})
    _meta(log, {"speed": {"scale": "manual", "calibration": str(cal), "condition": "grass"}})
    return _run(log, tmp), "cal.toml", "coefficients"


def _calibration_missing_key(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    c = curve()
    del c["covariance"]
    cal = write_cal(tmp / "cal.toml", {"condition": {"grass": c}})
    _meta(log, {"speed": {"scale": "manual", "calibration": str(cal), "condition": "grass"}})
    return _run(log, tmp), "cal.toml", "covariance"


def _calibration_condition(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    cal = write_cal(tmp / "cal.toml", {"condition": {"grass": curve()}})
    _meta(log, {"speed": {"scale": "manual", "calibration": str(cal), "condition": "sand"}})
    return _run(log, tmp), "cal.toml", "speed.condition"


def _traj_nan(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    assert main(_run(log, tmp)) == 0
    set_column(tmp / "o.csv", "y", "nan", line=4)
    return ["evaluate", str(tmp / "o.csv"), "--reference", str(log)], "o.csv", "'y'"


def _traj_missing_column(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    (tmp / "t.csv").write_text("t,x,y\n0,0,0\n1,1,1\n")
    return ["evaluate", str(tmp / "t.csv"), "--reference", str(log)], "t.csv", "qw"


def _tum_cell(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    rows = [f"{i} 0 0 0 0 0 0 1" for i in range(5)]
    rows[2] = "2 0 zz 0 0 0 0 1"
    (tmp / "t.tum").write_text("\n".join(rows) + "\n")
    return ["evaluate", str(tmp / "t.tum"), "--reference", str(log)], "t.tum", "ty"


def _tum_inf(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    rows = [f"{i} 0 0 0 0 0 0 1" for i in range(5)]
    rows[3] = "3 0 0 inf 0 0 0 1"
    (tmp / "t.tum").write_text("\n".join(rows) + "\n")
    return ["evaluate", str(tmp / "t.tum"), "--reference", str(log)], "t.tum", "tz"


def _tum_quaternion(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    rows = [f"{i} 0 0 0 0 0 0 {1 if i != 2 else 3}" for i in range(5)]
    (tmp / "t.tum").write_text("\n".join(rows) + "\n")
    return ["evaluate", str(tmp / "t.tum"), "--reference", str(log)], "t.tum", "q"


def _reference_cell(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    assert main(_run(log, tmp)) == 0
    (tmp / "ref.csv").write_text("t,x,y,z\n0,0,0,0\n1,1,x,0\n")
    return ["evaluate", str(tmp / "o.csv"), "--reference", str(tmp / "ref.csv")], "ref.csv", "y"


def _ulog_topic(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    p = make_ulog(tmp / "f.ulg")
    return (
        ["run", str(p), "-o", str(tmp / "o.csv"), "--set", "topics.flow=nope"],
        "f.ulg",
        "topics.flow",
    )


def _bag_topic(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    p = write_fixture(tmp / "f.bag", "ros1")
    return (
        ["run", str(p), "-o", str(tmp / "o.csv"), "--set", "topics.imu=/range"],
        "f.bag",
        "topics.imu",
    )


def _tlog_topic(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    p = make_tlog(tmp / "f.tlog")
    argv = ["run", str(p), "-o", str(tmp / "o.csv"), "--set", "topics.imu=NOPE"]
    return argv, "f.tlog", "topics.imu"


def _live_port(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    return (
        ["live", "--mavlink", "udpin:127.0.0.1:99999", "-o", str(tmp / "o.csv")],
        "udpin:127.0.0.1:99999",
        "port",
    )


def _live_rate(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    argv = ["live", "--replay", str(log), "--rate", "fast", "-o", str(tmp / "o.csv")]
    return argv, "--rate", "fast"


def _seeds(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    return ["study", "moses-lake-night", "--seeds", "9-1", "-o", str(tmp / "s")], "--seeds", "9-1"


def _quality(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    set_column(log / "flow.csv", "quality", "7", line=6)
    return _run(log, tmp), "flow.csv", "quality"


def _reference_lat(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    (log / "reference.csv").write_text("t,lat,lon,alt\n0,47,8,400\n1,200,8,400\n")
    return _run(log, tmp), "reference.csv", "lat"


def _site_date(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    return _run(log, tmp, "--set", "site.date=yesterday"), "--set site.date", "site.date"


def _online_reference(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    argv = _run(log, tmp, "--set", "speed.scale=online", "--set", "online.source=reference")
    return argv, str(log), "online.source"


def _calibration_format(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    (tmp / "cal.toml").write_text("[condition.grass]\ncoefficients = [1.0, 0.0, 0.0]\n")
    return _run(log, tmp, "--set", f"speed.calibration={tmp / 'cal.toml'}"), "cal.toml", "format"


def _calibration_segment(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    segment = {**curve(), "t_start": 5.0, "t_end": 1.0}
    cal = write_cal(tmp / "cal.toml", {"condition": {"grass": curve()}, "segment": [segment]})
    _meta(log, {"speed": {"scale": "manual", "calibration": str(cal), "condition": "grass"}})
    return _run(log, tmp), "cal.toml [[segment]] 1", "t_start"


def _calibration_slip(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    cal = write_cal(tmp / "cal.toml", {"condition": {"grass": curve()}, "wheels": {"slip": 3}})
    _meta(log, {"speed": {"scale": "manual", "calibration": str(cal), "condition": "grass"}})
    return _run(log, tmp), "cal.toml [wheels]", "slip"


def _tum_short_line(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    rows = [f"{i} 0 0 0 0 0 0 1" for i in range(5)]
    rows[3] = "3 0 0 0 0 0 1"
    (tmp / "t.tum").write_text("# t tx ty tz qx qy qz qw\n" + "\n".join(rows) + "\n")
    return ["evaluate", str(tmp / "t.tum"), "--reference", str(log)], "t.tum", "line 5"


def _kitti_cell(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    rows = ["1 0 0 0 0 1 0 0 0 0 1 0"] * 4
    rows[2] = "1 0 0 0 0 1 0 0 0 0 1 nan"
    (tmp / "t.txt").write_text("\n".join(rows) + "\n")
    return ["evaluate", str(tmp / "t.txt"), "--reference", str(log)], "t.txt", "tz"


def _frames_static(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    p = write_fixture(tmp / "f.bag", "ros1")
    argv = ["run", str(p), "-o", str(tmp / "o.csv"), "--set", 'frames.static=["1 2 x a b"]']
    return argv, "--set frames.static", "frames.static"


def _send_odometry_port(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    argv = ["live", "--replay", str(log), "--rate", "max", "-o", str(tmp / "o.csv")]
    return [*argv, "--send-odometry", "udpout:localhost:70000"], "--send-odometry", "port"


def _view_port(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    argv = ["live", "--replay", str(log), "--view", "--view-port", "99999"]
    return argv, "--view-port", "99999"


def _simulate_rate(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    argv = ["simulate", "moses-lake-night", "--set", "flow.rate_hz=7", "-o", str(tmp / "s")]
    return argv, "--set", "flow.rate_hz"


def _study_step(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    return ["study", "moses-lake-night", "--step", "0", "-o", str(tmp / "s")], "--step", "0"


def _batch_grid(log: Path, tmp: Path) -> tuple[list[str], str, str]:
    return ["batch", str(log), "-o", str(tmp / "r"), "--grid", "flow"], "--grid", "flow"


CASES: dict[str, Case] = {
    "csv cell": _csv_cell,
    "csv missing column": _csv_missing_column,
    "csv short row": _csv_short_row,
    "csv height": _csv_height,
    "csv time back": _csv_time_back,
    "meta.toml value": _meta_key,
    "meta.toml unknown key": _meta_unknown,
    "--config value": _config_file,
    "--set value": _set_value,
    "--set syntax": _set_syntax,
    "fixed height": _fixed_height,
    "gyrocompass": _gyrocompass,
    "tilt cutoff": _tilt_order,
    "manual scale": _manual_no_file,
    "initial attitude": _initial_reference,
    "wheels source": _wheels_source,
    "heading source": _heading_mag,
    "flow kind": _flow_kind,
    "calibration value": _calibration_value,
    "calibration type": _calibration_type,
    "calibration missing key": _calibration_missing_key,
    "calibration condition": _calibration_condition,
    "trajectory nan": _traj_nan,
    "trajectory column": _traj_missing_column,
    "tum cell": _tum_cell,
    "tum inf": _tum_inf,
    "tum quaternion": _tum_quaternion,
    "reference cell": _reference_cell,
    "ulog topic": _ulog_topic,
    "bag topic": _bag_topic,
    "tlog topic": _tlog_topic,
    "live port": _live_port,
    "live rate": _live_rate,
    "study seeds": _seeds,
    "csv quality": _quality,
    "reference latitude": _reference_lat,
    "site date": _site_date,
    "online source": _online_reference,
    "calibration format": _calibration_format,
    "calibration segment": _calibration_segment,
    "calibration slip": _calibration_slip,
    "tum short line": _tum_short_line,
    "kitti cell": _kitti_cell,
    "frames static": _frames_static,
    "send-odometry port": _send_odometry_port,
    "view port": _view_port,
    "simulate rate": _simulate_rate,
    "study step": _study_step,
    "batch grid": _batch_grid,
}


@pytest.mark.parametrize("name", CASES)
def test_each_class_names_the_file_and_the_field(logdir, tmp_path, capsys, name) -> None:
    argv, source, field = CASES[name](logdir, tmp_path)
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own refusal: "flowodom run: error: argument ..."
        code = e.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    line = err if err.startswith("flowodom ") and err.count("\n") == 1 else error_line(err)
    assert source in line and field in line, line


def test_a_recordings_own_settings_are_named_by_the_recording_not_a_meta_toml(tmp_path):
    """A key a reader set (a ULog's platform, a DataFlash EKF delay) is said to come from the
    recording, which has no meta.toml; a log directory's from its meta.toml."""
    from dataclasses import replace

    from flowodom.config import for_log
    from synth import planar_log

    meta = {"flow": {"time_offset_s": 0.05}}
    ulog = tmp_path / "flight.ulg"
    ulog.write_bytes(b"")
    cfg = for_log(replace(planar_log(duration=5.0), meta=meta, source=str(ulog)))
    assert cfg.set_by("flow.time_offset_s") == f"{ulog} (the settings its reader took from it)"
    cfg = for_log(replace(planar_log(duration=5.0), meta=meta, source=str(tmp_path)))
    assert cfg.set_by("flow.time_offset_s") == f"{tmp_path}/meta.toml"
