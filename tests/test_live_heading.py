"""The heading's aids live (issue 30): a replayed log's magnetometer and orientation stream
reach the streaming estimator as the batch run's do, sample for sample."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom import build_config, read_log, run
from flowodom.cli import main
from flowodom.io import write_log_dir
from flowodom.live import Pipeline, ReplaySource
from flowodom.live.reorder import MAG, ORIENTATION
from flowodom.live.sink import SinkBase
from flowodom.sim import simulate

# A short drive that turns (turns in place up to 180 deg), with a magnetometer free of iron
# and motors (the site's field, which the run's model knows) and an AHRS.
SIM = {
    "mag.enabled": True,
    "ahrs.enabled": True,
    "path.length_m": 12.0,
    "path.turn_max_deg": 180.0,
    "mag.hard_iron_uT": [0.0, 0.0, 0.0],
    "mag.soft_iron_diag": [1.0, 1.0, 1.0],
    "mag.soft_iron_offdiag": [0.0, 0.0, 0.0],
    "mag.motor_uT": [0.0, 0.0, 0.0],
}
WRONG_DEG = 40.0  # the start's heading guess off the truth's


class Poses(SinkBase):
    """Every pose the pipeline makes, and the aids' samples it applied."""

    wants_samples = True

    def __init__(self) -> None:
        self.poses: list[Any] = []
        self.aids: list[Any] = []

    def pose(self, pose: Any, received: float) -> None:
        self.poses.append(pose)

    def sample(self, sample: Any) -> None:
        if sample[1] in (MAG, ORIENTATION):
            self.aids.append(sample)

    def equal_to(self, traj: Any) -> None:
        """The poses are `traj`'s exactly: times, positions, attitudes, covariances."""
        for got, want in (
            ([p.t for p in self.poses], traj.t),
            ([p.position for p in self.poses], traj.position),
            ([p.quat_wxyz for p in self.poses], traj.quat_wxyz),
            ([p.cov for p in self.poses], traj.cov),
        ):
            np.testing.assert_array_equal(np.array(got), want)


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    r = simulate("moses-lake-night", 3, SIM)
    path = tmp_path_factory.mktemp("heading") / "log"
    write_log_dir(r.log, path)
    return path, r.truth


def _yaw_error_deg(t: np.ndarray, yaw: np.ndarray, truth: Any) -> np.ndarray:
    true = Rotation.from_quat(truth.quat[:, [1, 2, 3, 0]]).as_euler("ZYX")[:, 0]
    return np.degrees(np.angle(np.exp(1j * (yaw - np.interp(t, truth.t, np.unwrap(true))))))


@pytest.mark.parametrize("heading", ["mag", "gyro"])
def test_a_replay_with_mag_and_orientation_is_the_batch_run(
    sim: tuple[Path, Any], heading: str
) -> None:
    """The start's heading is a guess 40 deg off: the magnetometer's first heading replaces
    it (within a degree of the truth), the gyro alone keeps it; either way the replay's
    poses are the batch run's, and the orientation stream holds roll and pitch in both."""
    path, truth = sim
    log = read_log(path)
    assert log.mag is not None and log.orientation is not None
    yaw0 = math.degrees(Rotation.from_quat(truth.quat[0, [1, 2, 3, 0]]).as_euler("ZYX")[0])
    sets = [
        f"attitude.heading_source={heading}",
        "initial.attitude=accel",
        f"initial.rpy_deg=[0, 0, {yaw0 + WRONG_DEG}]",
    ]
    cfg = build_config(log.meta, sets=sets)
    batch = run(log, cfg)
    sink = Poses()
    summary = Pipeline(ReplaySource(log, cfg), [sink], cfg).run()
    traj = batch.trajectory
    assert summary.arrived[MAG] == len(log.mag.t) > 1000
    assert summary.arrived[ORIENTATION] == len(log.orientation.t) > 1000
    assert len(sink.aids) == len(log.mag.t) + len(log.orientation.t)  # every one applied
    assert len(sink.poses) == len(traj) > 5000
    sink.equal_to(traj)
    assert summary.warnings == batch.warnings and summary.notes == batch.notes
    assert "roll and pitch from the orientation stream" in summary.notes[0]
    err = _yaw_error_deg(traj.t, traj.rpy[:, 2], truth)
    if heading == "mag":
        assert np.abs(err[len(err) // 10 :]).max() < 1.5
    else:
        assert np.abs(err - WRONG_DEG).max() < 1.0


def test_live_replay_prints_the_notes_run_prints(
    sim: tuple[Path, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = sim
    capsys.readouterr()

    def notes(args: list[str]) -> list[str]:
        assert main(args) == 0
        return [n for n in capsys.readouterr().err.splitlines() if "note: attitude" in n]

    ran = notes(["run", str(path), "-o", str(tmp_path / "run.csv")])
    lived = notes(["live", "--replay", str(path), "--rate", "max", "-o", str(tmp_path / "l.csv")])
    assert len(ran) == 1 and "heading from the magnetometer (the log has" in ran[0]
    assert lived == ran
