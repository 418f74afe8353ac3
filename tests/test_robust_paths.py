"""Issue 28, outputs and the last tracebacks: `convert` leaves nothing of an earlier log a
reader would take; `batch` never writes outside -o and checks a finished task's outputs;
past-the-limits input (TOML depth, huge integers, a CSV cell over the csv module's limit,
trajectories out of order or NaN, pipes) is one line, exit 2 (docs/robustness.md)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cli_checks import fails, logdir
from flowodom.cli import main
from flowodom.config import read_toml
from flowodom.errors import ConfigError, InputError
from flowodom.fleet import engine
from flowodom.fleet.inputs import log_names, sources
from flowodom.fleet.study import parse_seeds
from flowodom.io import read_log, read_trajectory, write_log_dir
from synth import planar_log

__all__ = ["logdir"]  # the fixture


def test_convert_into_a_filled_directory_keeps_nothing_of_the_old_log(logdir, tmp_path) -> None:
    """An earlier log's reference.csv (and a Parquet twin, a truth.csv) was read as the new
    log's; now the directory holds exactly what the new log has."""
    d = tmp_path / "out"
    old = planar_log(duration=3.0, speed=0.3, yaw_rate=0.02)
    write_log_dir(old, d)
    (d / "reference.csv").write_text("t,x,y,z\n0,0,0,0\n1,1,1,1\n")
    (d / "imu.parquet").write_bytes(b"stale")
    (d / "truth.csv").write_text("stale\n")
    (d / "notes.txt").write_text("the user's")
    write_log_dir(read_log(logdir), d)
    assert sorted(p.name for p in d.iterdir()) == ["flow.csv", "imu.csv", "meta.toml", "notes.txt"]
    assert read_log(d).reference is None


@pytest.mark.parametrize(
    ("name", "expect"),
    [("..", "%2E%2E"), (".", "%2E"), ("", "%00"), ("a/../b", "a%2F..%2Fb"), ("x", "x")],
)
def test_result_names_stay_one_path_component(name, expect) -> None:
    assert engine.path_name(name) == expect


@given(st.text(max_size=12))
@settings(max_examples=200, derandomize=True)
def test_any_name_lands_inside_the_results_directory(text) -> None:
    """Property: whatever a log or --grid value is called, its directory is one level inside
    the results directory."""
    out = Path("/results")
    d = Path(os.path.normpath(out / engine.path_name(text) / "v"))
    assert d.parent.parent == out and "\0" not in str(d)


def test_log_and_url_names_ending_in_dotdot(tmp_path) -> None:
    (tmp_path / "logs" / "a").mkdir(parents=True)
    assert log_names([str(tmp_path / "logs" / "a" / "..")]) == ["logs"]
    (name,) = log_names(["s3://bucket/logs/.."])
    assert name not in ("", ".", "..") and "/" not in name


def test_batch_never_writes_outside_o(logdir, tmp_path, capsys) -> None:
    """A --grid value with '../' made a variant directory outside the results."""
    from flowodom.fleet import batch

    srcs = sources([str(logdir)])
    tasks = batch.plan(srcs, tmp_path / "res", None, ["speed.calibration=../../x"])
    out = (tmp_path / "res").resolve()
    for t in tasks:
        assert out in Path(os.path.realpath(t.directory)).parents


@pytest.mark.parametrize("template", ["{0}", "{nope}", "{log.x}", "{"])
def test_reference_from_templates_are_checked(logdir, template) -> None:
    with pytest.raises(ConfigError, match="--reference-from"):
        sources([str(logdir)], reference_from=template)


def test_a_finished_task_is_checked_against_its_record(tmp_path) -> None:
    """A deleted or truncated traj.csv of a finished task was taken as done."""
    d = tmp_path / "task"
    d.mkdir()
    (d / "traj.csv").write_text("t,x\n0,1\n1,2\n")
    engine.mark_finished(d, {"hash": "k", "status": "ok"}, ["traj.csv"])
    assert engine.finished(d, "k") == {"hash": "k", "status": "ok"}
    (d / "traj.csv").write_text("t,x\n0,1\n")
    assert engine.finished(d, "k") is None
    (d / "traj.csv").unlink()
    assert engine.finished(d, "k") is None


def test_toml_past_the_parsers_limits(tmp_path) -> None:
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 600 + "]" * 600 + "\n")
    with pytest.raises(ConfigError, match="nested too deep"):
        read_toml(deep)
    big = tmp_path / "big.toml"
    big.write_text("[noise]\nspeed_density = " + "9" * 5000 + "\n")
    with pytest.raises(ConfigError, match="4300 digits"):
        read_toml(big)


def test_huge_integers_and_deep_nesting_on_the_command_line(logdir, tmp_path, capsys) -> None:
    out = tmp_path / "t.csv"
    assert "--set value" in fails(capsys, "run", logdir, "-o", out, "--set", "a.b=" + "9" * 5000)
    nested = "a.b=" + "[" * 600 + "]" * 600
    assert "nested too deep" in fails(capsys, "run", logdir, "-o", out, "--set", nested)


def test_a_csv_cell_over_the_field_limit(logdir, tmp_path, capsys) -> None:
    lines = (logdir / "imu.csv").read_text().splitlines()
    cells = lines[5].split(",")
    cells[2] = "x" * 140_000
    lines[5] = ",".join(cells)
    (logdir / "imu.csv").write_text("\n".join(lines) + "\n")
    err = fails(capsys, "run", logdir, "-o", tmp_path / "t.csv")
    assert "imu.csv, row 6" in err and len(err) < 300


def test_study_seeds_beyond_what_can_run() -> None:
    with pytest.raises(ConfigError, match="more than"):
        parse_seeds("0-99999999999")
    assert parse_seeds("0-3,2-5") == [0, 1, 2, 3, 4, 5]


@pytest.fixture()
def trajectory(logdir, tmp_path) -> Path:
    out = tmp_path / "t.csv"
    assert main(["run", str(logdir), "-o", str(out)]) == 0
    return out


def _edit(path: Path, column: str, row: int, value: str) -> Path:
    lines = path.read_text().splitlines()
    k = lines[0].split(",").index(column)
    cells = lines[row - 1].split(",")
    cells[k] = value
    lines[row - 1] = ",".join(cells)
    out = path.with_name(f"edited-{column}.csv")
    out.write_text("\n".join(lines) + "\n")
    return out


@pytest.mark.parametrize(
    ("column", "value", "expect"),
    [
        ("x", "nan", "field 'x': value nan is not finite"),
        ("qw", "3.0", "quaternion norm"),
        ("t", "-5", "is decreasing"),
        ("cov_y_y", "-1.0", "field 'cov_y_y': variance -1.0"),
    ],
)
def test_evaluate_validates_the_trajectory(trajectory, capsys, column, value, expect) -> None:
    """A NaN cell was a traceback; non-unit quaternions, rows out of order and negative
    variances were accepted with exit 0."""
    bad = _edit(trajectory, column, 7, value)
    with pytest.raises(InputError, match="row 7"):
        read_trajectory(bad)
    err = fails(capsys, "evaluate", bad, "--reference", trajectory, "-o", bad.parent / "m")
    assert expect in err


def test_evaluate_refuses_a_pipe_as_reference(trajectory, tmp_path, capsys) -> None:
    fifo = tmp_path / "ref.fifo"
    os.mkfifo(fifo)
    err = fails(capsys, "evaluate", trajectory, "--reference", fifo, "-o", tmp_path / "m")
    assert "is a named pipe" in err
    assert np.isfinite(read_trajectory(trajectory).position).all()
