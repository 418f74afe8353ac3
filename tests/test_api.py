"""The Python API: `run(log, sets=...)`, `flowodom run LOG --set ...` and `Odometer.for_log`
give the same numbers on a log whose meta.toml sets a mounting and noise; results carry
their warnings; trajectories name their quaternion order."""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom import FlowodomWarning, Odometer, build_config, read_log, read_trajectory, run
from flowodom.cli import main
from flowodom.errors import InputError
from flowodom.io import write_log_dir
from flowodom.pose import Pose
from synth import feed, planar_log

SETS = ["motion.model=holonomic", "initial.sigma_yaw_deg=2.0"]


@pytest.fixture(scope="module")
def logdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A log directory whose meta.toml sets the flow sensor's mounting, lever arm and noise
    (the values a run must not lose), with a turn and a sideways slide."""
    rng = np.random.default_rng(7)
    log = planar_log(
        duration=20.0,
        speed=0.3,
        yaw_rate=0.05,
        lateral=0.05,
        mount_yaw_deg=90.0,
        speed_noise=0.005,
        gyro_noise=5e-4,
        rng=rng,
    )
    meta = {
        **log.meta,
        "flow": {"mount_rpy_deg": [0.0, 0.0, 90.0], "lever_arm_m": [0.2, 0.0, -0.1]},
        "noise": {"speed_density": 0.05, "gyro_density": 2e-3},
    }
    d = tmp_path_factory.mktemp("api") / "log"
    write_log_dir(dataclasses.replace(log, meta=meta), d)
    return d


def test_python_cli_and_streaming_agree_with_the_logs_own_settings(
    logdir: Path, tmp_path: Path
) -> None:
    log = read_log(logdir)
    result = run(log, sets=SETS)
    traj = result.trajectory
    # The log's settings were kept under the --set ones.
    assert result.config["flow"]["mount_rpy_deg"] == [0.0, 0.0, 90.0]
    assert result.config["noise"]["speed_density"] == 0.05
    assert result.config["motion"]["model"] == "holonomic"
    # A configuration built without the log keeps the log's settings too.
    via_config = run(log, build_config(sets=SETS)).trajectory
    np.testing.assert_array_equal(via_config.position, traj.position)
    np.testing.assert_array_equal(via_config.cov_upper, traj.cov_upper)

    out = tmp_path / "traj.csv"
    assert main(["run", str(logdir), "-o", str(out), *(f"--set={s}" for s in SETS)]) == 0
    cli = read_trajectory(out)
    np.testing.assert_allclose(cli.position, traj.position, rtol=0, atol=1e-9)
    # Every other column is written with float32's 7 significant digits.
    np.testing.assert_allclose(cli.cov_upper, traj.cov_upper, rtol=1e-6, atol=1e-12)

    odo = Odometer.for_log(log, sets=SETS, history=None)
    feed(odo, log)
    stream = odo.trajectory()
    assert len(stream) == len(traj)
    for a, b in (
        (stream.position, traj.position),
        (stream.quat_wxyz, traj.quat_wxyz),
        (stream.cov_upper, traj.cov_upper),
    ):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    # The settings matter: without them the same samples give another path.
    plain = run(dataclasses.replace(log, meta={}), sets=SETS).trajectory
    assert np.linalg.norm(plain.position[-1] - traj.position[-1]) > 1.0


def test_run_issues_its_warnings_and_returns_them() -> None:
    log = planar_log(duration=5.0, speed=0.3)
    bare = dataclasses.replace(log, meta={"initial": log.meta["initial"]})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = run(bare)
    messages = [str(w.message) for w in caught if issubclass(w.category, FlowodomWarning)]
    assert result.warnings and messages == list(result.warnings)
    assert "used scale 1" in messages[0]


def test_run_validates_a_hand_built_log() -> None:
    log = planar_log(duration=2.0)
    t = log.flow.t.copy()
    t[5] = t[4]  # a repeated time stamp
    broken = dataclasses.replace(log, flow=dataclasses.replace(log.flow, t=t))
    with pytest.raises(InputError, match="duplicated"):
        run(broken)


def test_trajectory_and_pose_name_their_quaternion_order() -> None:
    log = planar_log(duration=10.0, speed=0.3, yaw_rate=0.1)
    traj = run(log).trajectory
    yaw = traj.rotation.as_euler("ZYX")[:, 0]
    np.testing.assert_allclose(np.unwrap(yaw), np.unwrap(traj.yaw), atol=1e-12)
    q = Rotation.from_quat(traj.quat_wxyz[-1], scalar_first=True)
    assert q.approx_equal(traj.rotation[-1])
    pose = Pose(1.0, np.zeros(3), traj.quat_wxyz[-1], traj.rpy[-1], 0.3, np.eye(6))
    assert pose.rotation.magnitude() == pytest.approx(abs(traj.yaw[-1]), abs=1e-12)
    assert math.isclose(float(np.linalg.norm(pose.quat_wxyz)), 1.0, abs_tol=1e-12)
