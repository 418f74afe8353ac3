"""`flowodom run` and `flowodom config`: outputs, and one clear line + exit 2 for bad input."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from flowodom.cli import main
from flowodom.config import SCHEMA, default_config, render_toml
from flowodom.io import read_log, read_trajectory, write_log_dir
from flowodom.trajectory import COV_COLUMNS, POSE_COLUMNS
from synth import planar_log


@pytest.fixture()
def logdir(tmp_path: Path) -> Path:
    d = tmp_path / "log"
    write_log_dir(planar_log(duration=6.0, speed=0.3, yaw_rate=0.02), d)
    return d


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_run_writes_every_column(logdir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "traj.csv"
    code, stdout, _ = _run(capsys, "run", str(logdir), "-o", str(out))
    assert code == 0 and "poses" in stdout
    header = out.read_text().splitlines()[0].split(",")
    assert header[: len(POSE_COLUMNS)] == list(POSE_COLUMNS)
    assert header[len(POSE_COLUMNS) : len(POSE_COLUMNS) + 21] == list(COV_COLUMNS)
    assert COV_COLUMNS[0] == "cov_x_x" and COV_COLUMNS[1] == "cov_x_y"
    assert COV_COLUMNS[-1] == "cov_yaw_yaw"
    traj = read_trajectory(out)
    log = read_log(logdir)
    assert len(traj) == len(log.flow.t)
    np.testing.assert_allclose(np.linalg.norm(traj.quat_wxyz, axis=1), 1.0, atol=1e-12)
    # The yaw column agrees with the quaternion and with the integrated gyro.
    assert traj.yaw[-1] == pytest.approx(0.02 * traj.t[-1], rel=1e-6)


def test_run_tum(logdir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "traj.tum"
    code, _, _ = _run(capsys, "run", str(logdir), "-o", str(out), "--format", "tum")
    assert code == 0
    rows = np.loadtxt(out)
    assert rows.shape[1] == 8
    traj_q = rows[:, 4:8]  # qx qy qz qw
    assert np.allclose(np.linalg.norm(traj_q, axis=1), 1.0)
    assert abs(traj_q[-1, 3]) > 0.9  # small rotation: qw near 1, last in TUM


def _rewrite(path: Path, line_no: int, field: str, value: str) -> None:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[line_no - 1].split(",")
    cells[header.index(field)] = value
    lines[line_no - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    ("file", "line", "field", "value", "expect"),
    [
        ("imu.csv", 5, "gx", "abc", ["imu.csv", "row 5", "gx", "non-numeric"]),
        ("imu.csv", 7, "az", "nan", ["imu.csv", "row 7", "az", "not finite"]),
        ("flow.csv", 9, "vy", "inf", ["flow.csv", "row 9", "vy", "not finite"]),
        ("flow.csv", 4, "height", "0", ["flow.csv", "row 4", "height", "> 0"]),
        ("flow.csv", 4, "height", "-0.2", ["flow.csv", "row 4", "height"]),
        ("imu.csv", 12, "gz", "57.3", ["imu.csv", "row 12", "gz", "deg/s"]),
    ],
)
def test_bad_cells(logdir, tmp_path, capsys, file, line, field, value, expect) -> None:
    _rewrite(logdir / file, line, field, value)
    out = tmp_path / "traj.csv"
    code, _, err = _run(capsys, "run", str(logdir), "-o", str(out))
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    for word in expect:
        assert word in err
    assert not out.exists() and not list(tmp_path.glob(".traj.csv*"))


def test_non_increasing_and_duplicated_time(logdir, tmp_path, capsys) -> None:
    lines = (logdir / "flow.csv").read_text().splitlines()
    t_prev = lines[9].split(",")[0]
    _rewrite(logdir / "flow.csv", 11, "t", t_prev)  # line 11 gets line 10's time
    code, _, err = _run(capsys, "run", str(logdir), "-o", str(tmp_path / "o.csv"))
    assert code == 2 and "flow.csv, row 11, field 't'" in err and "duplicated" in err
    _rewrite(logdir / "flow.csv", 11, "t", "0.0")
    code, _, err = _run(capsys, "run", str(logdir), "-o", str(tmp_path / "o.csv"))
    assert code == 2 and "row 11" in err and "decreasing" in err


def test_missing_file_column_and_empty_stream(logdir, tmp_path, capsys) -> None:
    out = str(tmp_path / "o.csv")
    flow = (logdir / "flow.csv").read_text()
    (logdir / "flow.csv").write_text(flow.splitlines()[0] + "\n")
    code, _, err = _run(capsys, "run", str(logdir), "-o", out)
    assert code == 2 and "flow.csv" in err and "no data rows" in err
    (logdir / "flow.csv").write_text(flow.replace("height", "h", 1))
    code, _, err = _run(capsys, "run", str(logdir), "-o", out)
    assert code == 2 and "flow.csv" in err and "missing column(s) height" in err
    (logdir / "imu.csv").unlink()
    code, _, err = _run(capsys, "run", str(logdir), "-o", out)
    assert code == 2 and "imu.csv" in err and "not found" in err


def test_truncated_csv_line(logdir, tmp_path, capsys) -> None:
    text = (logdir / "imu.csv").read_text()
    (logdir / "imu.csv").write_text(text[: len(text) // 2 + 3])  # cut inside a line
    code, _, err = _run(capsys, "run", str(logdir), "-o", str(tmp_path / "o.csv"))
    assert code == 2 and "imu.csv" in err and "row" in err


def test_accelerometer_in_g_is_refused(logdir, tmp_path, capsys) -> None:
    p = logdir / "imu.csv"
    lines = p.read_text().splitlines()
    head = lines[0].split(",")
    k = head.index("az")
    for i in range(1, len(lines)):
        c = lines[i].split(",")
        c[k] = str(float(c[k]) / 9.80665)
        lines[i] = ",".join(c)
    p.write_text("\n".join(lines) + "\n")
    code, _, err = _run(capsys, "run", str(logdir), "-o", str(tmp_path / "o.csv"))
    assert code == 2 and "looks like g" in err


def test_unknown_config_key(logdir, tmp_path, capsys) -> None:
    out = tmp_path / "o.csv"
    code, _, err = _run(capsys, "run", str(logdir), "-o", str(out), "--set", "motion.modle=x")
    assert code == 2 and "unknown key motion.modle" in err
    cfg = tmp_path / "c.toml"
    cfg.write_text("[nosuch]\na = 1\n")
    code, _, err = _run(capsys, "run", str(logdir), "-o", str(out), "--config", str(cfg))
    assert code == 2 and "c.toml" in err and "unknown section [nosuch]" in err
    code, _, err = _run(capsys, "run", str(logdir), "-o", str(out), "--set", "motion.model=x")
    assert code == 2 and "not one of" in err
    assert not out.exists()


def test_config_prints_every_key_and_round_trips(capsys) -> None:
    code, out, _ = _run(capsys, "config")
    assert code == 0
    parsed = tomllib.loads(out)
    assert parsed.keys() == default_config().keys()
    assert render_toml(parsed) == out  # every value survives the round trip (nan included)
    for section, (_, keys) in SCHEMA.items():
        assert f"[{section}]" in out
        for key in keys:
            assert f"\n{key} = " in out
    assert out.count("\n# ") >= sum(len(k) for _, k in SCHEMA.values())
    assert render_toml() == out


def test_set_overrides_in_order(capsys) -> None:
    code, out, _ = _run(
        capsys, "config", "--set", "noise.speed_density=0.5", "--set", "noise.speed_density=0.1"
    )
    assert code == 0 and tomllib.loads(out)["noise"]["speed_density"] == 0.1


def test_console_script_exit_status(tmp_path: Path) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "flowodom", "run", str(tmp_path / "nothing"), "-o", "x.csv"],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 2 and "Traceback" not in res.stderr and "nothing" in res.stderr


def test_no_windows_file_without_wheels(logdir: Path, tmp_path: Path, capsys) -> None:
    code, stdout, _ = _run(capsys, "run", str(logdir), "-o", str(tmp_path / "t.csv"))
    assert code == 0 and "calibration windows" not in stdout
    assert not (tmp_path / "calibration_windows.csv").exists()


def test_evaluate_takes_a_raw_recording_as_reference(tmp_path: Path, capsys) -> None:
    import os

    data = os.environ.get("FLOWODOM_REAL_DATA")
    log = Path(data or "/nonexistent") / "crazyflie-flowdeck" / "0425-traj11"
    if not log.exists():
        pytest.skip("FLOWODOM_REAL_DATA/crazyflie-flowdeck/0425-traj11 not available")
    traj = tmp_path / "cf.csv"
    assert main(["run", str(log), "-o", str(traj), "--set", "motion.model=holonomic"]) == 0
    code, out, err = _run(
        capsys, "evaluate", str(traj), "--reference", str(log), "-o", str(tmp_path / "eval")
    )
    assert code == 0, err
    assert "final position error (m)" in out
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["final_error_percent_of_distance"] < 2.0


def test_outputs_get_the_usual_file_mode(logdir: Path, tmp_path: Path, capsys) -> None:
    import os
    import stat

    out = tmp_path / "traj.csv"
    assert _run(capsys, "run", str(logdir), "-o", str(out))[0] == 0
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~umask
