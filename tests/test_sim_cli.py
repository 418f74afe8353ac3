"""The simulate and demo commands, and the estimator cross-checked on simulated drives."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid
from scipy.spatial.transform import Rotation

from flowodom import run
from flowodom.cli import main
from flowodom.config import build_config
from flowodom.io import read_log, read_trajectory
from flowodom.quat import rpy_from_quat
from flowodom.sim import IDEAL, read_truth, simulate

# Paper section 2.1 only: every section 2.2 / 2.3 improvement off.
SECTION_2_1 = (
    "speed.scale=none",
    "speed.clamp_when_stationary=false",
    "attitude.remove_planet_rate=false",
    "attitude.estimate_gyro_bias=false",
    "attitude.gravity_tilt=false",
    "attitude.clamp_rate_when_stationary=false",
)


def _yaw_error_deg(quat_est: np.ndarray, quat_true: np.ndarray) -> np.ndarray:
    d = rpy_from_quat(quat_est)[:, 2] - rpy_from_quat(quat_true)[:, 2]
    return np.degrees(np.angle(np.exp(1j * d)))


def test_simulate_writes_a_log_that_reads_and_runs(tmp_path, capsys):
    out = tmp_path / "log"
    code = main(
        ["simulate", "moses-lake-night", "-o", str(out), "--seed", "3", "--set", "scale=0.05"]
    )
    assert code == 0
    assert "moses-lake-night:" in capsys.readouterr().out
    for name in ("imu", "flow", "wheels", "stationary", "reference", "truth"):
        assert (out / f"{name}.csv").exists()
    log = read_log(out)
    assert log.meta["site"]["latitude_deg"] == 47.1
    assert abs(len(log.imu.t) - 10 * len(log.wheels.t)) < 10  # 200 Hz IMU, 20 Hz wheels
    truth = read_truth(out)
    assert set(truth["surface"]) == {"sand"} and set(truth["lighting"]) == {"night"}
    assert np.all(np.isin(truth["slip"], (0, 1))) and truth["stationary"].any()
    assert main(["run", str(out), "-o", str(tmp_path / "traj.csv")]) == 0
    traj = read_trajectory(tmp_path / "traj.csv")
    assert len(traj) == len(log.flow.t[log.flow.quality >= log.meta["flow"]["min_quality"]])
    # Uncalibrated, the distance run over the files is the true distance times the true scale.
    args = ["run", str(out), "-o", str(tmp_path / "raw.csv"), "--set", "speed.scale=none"]
    assert main(args) == 0
    raw = read_trajectory(tmp_path / "raw.csv")
    pos = np.column_stack([truth[k] for k in "xyz"])
    distance = np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=1))
    driving = np.abs(truth["speed"]) > 0.05
    estimated = np.sum(np.abs(raw.speed[1:]) * np.diff(raw.t))
    assert estimated / distance == pytest.approx(np.mean(truth["flow_scale"][driving]), rel=0.01)
    # The truth file is a reference for `evaluate` (its text columns are not in the way), and
    # the same as the log's reference where that has no error: the final errors agree.
    capsys.readouterr()
    ev = ["evaluate", str(tmp_path / "traj.csv"), "--reference", str(out / "truth.csv")]
    assert main([*ev, "-o", str(tmp_path / "ev")]) == 0
    metrics = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    end = np.array([truth[k][-1] for k in "xyz"])
    err = np.linalg.norm(traj.position[-1, :2] - end[:2])
    assert metrics["final_position_error_m"] == pytest.approx(err, abs=0.05)


def test_simulate_rejects_unknown_parameters_in_one_line(tmp_path, capsys):
    code = main(["simulate", "drift-2h", "-o", str(tmp_path / "x"), "--set", "imu.grate=mems"])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "unknown parameter 'imu.grate'" in err and "imu.grade" in err
    assert not (tmp_path / "x").exists()
    assert main(["simulate", "drift-2h", "-o", str(tmp_path / "x"), "--set", "scale=abc"]) == 2
    assert "scale must be a number" in capsys.readouterr().err
    (tmp_path / "file").write_text("")
    for cmd in (["simulate", "lunar-crater"], ["demo", "--scale", "0.01"]):
        assert main([*cmd, "-o", str(tmp_path / "file")]) == 2
        assert "is not a directory" in capsys.readouterr().err


def test_show_params_lists_the_resolved_preset(capsys):
    assert main(["simulate", "lunar-crater", "--show-params", "--set", "imu.grade=mems"]) == 0
    text = capsys.readouterr().out
    assert 'planet = "moon"' in text
    assert "gyro_arw_deg_sqrt_h = 0.5" in text  # the MEMS grade filled in


def test_simulate_calibration_heights_writes_one_directory_per_run(tmp_path, capsys):
    args = ["simulate", "calibration-heights", "-o", str(tmp_path)]
    args += ["--set", "calibration.repeats=1", "--set", "calibration.heights_m=[0.25, 0.55]"]
    assert main(args) == 0
    runs = sorted(p.name for p in tmp_path.iterdir() if p.is_dir())
    assert runs == [
        "run-01-day-h0.25-1",
        "run-02-day-h0.55-1",
        "run-03-night-h0.25-1",
        "run-04-night-h0.55-1",
    ]
    index = (tmp_path / "runs.csv").read_text().splitlines()
    assert index[0].startswith("name,lighting,surfaces,distance_m")
    assert len(index) == 5
    # Shortest round-trip numbers of the parameters, not their sums' float noise.
    assert not any("99999" in line or "00000" in line for line in index[1:])
    log = read_log(tmp_path / runs[3])
    assert np.median(log.flow.height) == pytest.approx(0.55 - 0.12, abs=0.011)


def test_demo_runs_end_to_end_and_prints_real_numbers(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out), "--scale", "0.05"]) == 0
    text = capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    # The printed and stored numbers are the trajectory's real error against the truth.
    traj = read_trajectory(out / "trajectory.csv")
    truth = read_truth(out)
    end = np.array([np.interp(traj.t[-1], truth["t"], truth[k]) for k in "xyz"])
    err = float(np.linalg.norm(traj.position[-1] - end))
    assert metrics["final_position_error_m"] == pytest.approx(err, rel=1e-3, abs=1e-3)
    assert f"{err:.3f}" in text
    assert metrics["path_length_m"] == pytest.approx(35.0, rel=0.1)
    assert "final heading error (deg)" in text and "path length (m)" in text


def test_estimator_reproduces_a_noise_free_drive():
    # Ideal sensors, section 2.1 estimator: the result is the non-holonomic integral of the
    # true speed along the true heading, which differs from the truth only by the sway of the
    # body origin (body height above the ground contact) as the rover rolls on the hill.
    r = simulate("moses-lake-night", scale=0.3, overrides=IDEAL)
    cfg = build_config(r.log.meta, sets=SECTION_2_1)
    traj = run(r.log, cfg).trajectory
    t = r.truth
    i = np.searchsorted(t.t, traj.t)
    assert np.array_equal(t.t[i], traj.t)
    assert np.abs(_yaw_error_deg(traj.quat_wxyz, t.quat[i])).max() < 1e-4
    assert np.abs(traj.speed - np.sign(t.speed[i]) * np.hypot(*t.vel_body[i, :2].T)).max() < 1e-9
    # Independent non-holonomic integration of the truth (trapezoid at the IMU rate).
    rot = Rotation.from_quat(t.quat[:, [1, 2, 3, 0]]).as_matrix()
    speed = np.sign(t.speed) * np.hypot(t.vel_body[:, 0], t.vel_body[:, 1])
    dt = 1.0 / r.params["imu"]["rate_hz"]
    nh = t.position[0] + cumulative_trapezoid(
        speed[:, None] * rot[:, :, 0], dx=dt, axis=0, initial=0.0
    )
    assert np.abs(traj.position - nh[i]).max() < 1e-4
    err = np.linalg.norm(traj.position[-1] - t.position[-1])
    assert err < 5e-4 * t.distance  # 0.05 % of the 210 m driven


def test_estimator_error_on_the_default_noisy_drive_is_paper_like():
    # Section 2.1 alone drifts with the Earth's rotation (about 11 deg/h of yaw at 47 N) and the
    # uncalibrated night-on-sand scale (about +10 %): the sizes the later sections remove.
    r = simulate("moses-lake-night", scale=0.3)
    traj = run(r.log, build_config(r.log.meta, sets=SECTION_2_1)).trajectory
    t = r.truth
    i = np.searchsorted(t.t, traj.t)
    hours = (t.t[-1] - t.t[0]) / 3600.0
    lat = math.radians(47.1)
    earth_yaw = math.degrees(7.292115e-5 * math.sin(lat)) * 3600.0 * hours
    assert _yaw_error_deg(traj.quat_wxyz[-1:], t.quat[i[-1:]])[0] == pytest.approx(
        earth_yaw, abs=0.5
    )
    s_est = np.sum(np.abs(traj.speed[1:]) * np.diff(traj.t))
    assert s_est / t.distance == pytest.approx(r.info["scale_true"], rel=0.01)


def test_the_drive_length_has_one_spelling_in_simulate_study_and_demo(tmp_path, capsys):
    """`--scale F` shortens the drive in all three commands: in simulate it is `--set scale=F`,
    in study `--set sim.scale=F` (the simulator's parameter the study's seeds get)."""
    from flowodom.cli import build_parser
    from flowodom.cli.common import with_scale
    from flowodom.fleet import engine, study

    assert main(["simulate", "drift-2h", "--show-params", "--scale", "0.05"]) == 0
    by_option = capsys.readouterr().out
    assert main(["simulate", "drift-2h", "--show-params", "--set", "scale=0.05"]) == 0
    assert by_option == capsys.readouterr().out and "scale = 0.05" in by_option
    parser = build_parser()
    for argv in (["demo", "--scale", "0.2"], ["study", "drift-2h", "-o", "x", "--scale", "0.2"]):
        assert parser.parse_args(argv).scale == 0.2
    scale = parser.parse_args(["study", "drift-2h", "-o", "x", "--scale", "0.2"]).scale
    frags = engine.user_fragments([], with_scale([], scale, "sim.scale"))
    (task,) = study.plan("drift-2h", [0], tmp_path, frags)
    assert study.split(task.fragments)[0] == {"scale": 0.2}


@pytest.mark.parametrize("bad", ["inf", "nan", "0", "-1", "x"])
def test_a_drive_scale_that_is_no_length_is_refused_in_one_line(bad, capsys, tmp_path):
    """--scale inf ran until killed (a drive that never ends), nan blamed --set."""
    with pytest.raises(SystemExit) as stop:  # argparse's own exit, with its one line
        main(["simulate", "drift-2h", "--show-params", "--scale", bad])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--scale" in err[0] and "finite number > 0" in err[0], err
    assert main(["simulate", "drift-2h", "-o", str(tmp_path / "x"), "--set", "scale=inf"]) == 2
    assert "finite number > 0" in capsys.readouterr().err


def test_scale_given_twice_is_refused(capsys):
    argv = ["simulate", "drift-2h", "--show-params", "--scale", "0.1", "--set", "scale=0.2"]
    assert main(argv) == 2
    assert "--scale: --set scale= gives the drive's length too" in capsys.readouterr().err
