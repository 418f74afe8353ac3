"""Evaluation inputs: TUM and KITTI pose files for the estimate and the reference (sniffed by
content), recordings without flow as references, and the path length against evo and the arc
length of circles."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom.cli import main
from flowodom.config import build_config
from flowodom.evaluate import evaluate, load_reference, read_reference
from flowodom.evaluate.metrics import path_length
from flowodom.io import read_trajectory, write_trajectory
from flowodom.io.trajfile import sniff_poses
from flowodom.trajectory import Trajectory

REAL = os.environ.get("FLOWODOM_REAL_DATA")


def _poses(n: int = 400, noise: float = 0.0, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    t = 100.0 + 0.1 * np.arange(n)
    yaw = 0.02 * np.arange(n)
    pos = np.column_stack([5 * np.cos(yaw), 5 * np.sin(yaw), 0.01 * np.arange(n)])
    pos += noise * rng.standard_normal(pos.shape)
    quat = Rotation.from_euler("z", yaw[:, None]).as_quat(scalar_first=True)
    return t, pos, quat


def _write_tum(path: Path, t, pos, quat) -> None:  # type: ignore[no-untyped-def]
    rows = np.column_stack([t, pos, quat[:, [1, 2, 3, 0]]])
    path.write_text(
        "# timestamp tx ty tz qx qy qz qw\n"
        + "\n".join(" ".join(map(repr, r)) for r in rows.tolist())
    )


def test_tum_and_kitti_are_sniffed_by_content(tmp_path: Path) -> None:
    t, pos, quat = _poses(20)
    _write_tum(tmp_path / "a.txt", t, pos, quat)
    m = Rotation.from_quat(quat, scalar_first=True).as_matrix()
    kitti = np.concatenate([m, pos[:, :, None]], axis=2).reshape(-1, 12)
    np.savetxt(tmp_path / "b.txt", kitti)
    assert sniff_poses(tmp_path / "a.txt") == "tum" and sniff_poses(tmp_path / "b.txt") == "kitti"
    a = read_trajectory(tmp_path / "a.txt")
    np.testing.assert_allclose(a.t, t)
    np.testing.assert_allclose(a.quat_wxyz, quat, atol=1e-15)
    b = read_reference(tmp_path / "b.txt")
    np.testing.assert_allclose(b.t, np.arange(20.0))  # KITTI: one pose per frame
    np.testing.assert_allclose(b.position, pos, atol=1e-12)
    assert b.quat is not None
    np.testing.assert_allclose(np.abs(np.sum(b.quat * quat, axis=1)), 1.0, atol=1e-12)


def test_flowodoms_own_tum_output_evaluates(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    t, pos, quat = _poses()
    rpy = Rotation.from_quat(quat, scalar_first=True).as_euler("ZYX")[:, ::-1]
    n = len(t)
    traj = Trajectory(t, pos + [0.1, 0.0, 0.0], quat, rpy, np.zeros(n), np.full((n, 21), np.nan))
    write_trajectory(traj, tmp_path / "est.tum", "tum")
    _write_tum(tmp_path / "ref.txt", t, pos, quat)
    assert (
        main(
            [
                "evaluate",
                str(tmp_path / "est.tum"),
                "--reference",
                str(tmp_path / "ref.txt"),
                "-o",
                str(tmp_path),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "ATE" in out
    m = evaluate(
        read_trajectory(tmp_path / "est.tum"), read_reference(tmp_path / "ref.txt"), build_config()
    ).result.to_json()
    assert m["ate"]["translation"]["rmse_m"] == pytest.approx(0.1, rel=1e-9)
    assert m["errors"]["nees"]["samples"] == 0  # a TUM file has no covariance


def test_ate_equals_evo_ape_on_tum_files(tmp_path: Path) -> None:
    pytest.importorskip("evo")
    from evo.core import metrics, sync  # type: ignore[import-not-found]
    from evo.tools import file_interface  # type: ignore[import-not-found]

    t, pos, quat = _poses(noise=0.0)
    _, noisy, _ = _poses(noise=0.05, seed=3)
    _write_tum(tmp_path / "ref.txt", t, pos, quat)
    _write_tum(tmp_path / "est.txt", t, noisy, quat)
    ref_e = file_interface.read_tum_trajectory_file(str(tmp_path / "ref.txt"))
    est_e = file_interface.read_tum_trajectory_file(str(tmp_path / "est.txt"))
    ref_e, est_e = sync.associate_trajectories(ref_e, est_e, max_diff=0.02)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref_e, est_e))
    evo_rmse = ape.get_statistic(metrics.StatisticsType.rmse)
    ours = evaluate(
        read_trajectory(tmp_path / "est.txt"), read_reference(tmp_path / "ref.txt"), build_config()
    ).result.to_json()["ate"]["translation"]["rmse_m"]
    assert ours == pytest.approx(evo_rmse, rel=1e-3)


def test_path_length_converges_on_noisy_circles() -> None:
    rng = np.random.default_rng(1)
    for rate in (0.4, 1.0):
        t = np.arange(0.0, 4 * np.pi / rate, 1 / 300)
        p = np.column_stack([1.5 * np.cos(rate * t), 1.5 * np.sin(rate * t), 0 * t])
        p = np.round(p + 0.0005 * rng.standard_normal(p.shape), 3)  # 1 mm quantisation
        arc = 4 * np.pi * 1.5
        raw = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
        assert abs(path_length(t, p)[-1] / arc - 1) < 0.005 < raw / arc - 1


@pytest.mark.skipif(not REAL, reason="FLOWODOM_REAL_DATA not set")
def test_path_length_against_evo_on_the_motion_capture() -> None:
    """evo's path length sums every step of the 300 Hz, 1 mm motion capture, noise included
    (1.4-3.5 % over the arc on these circles); ours smooths it away first."""
    from flowodom.io import read_log

    for name in ("0425-traj1", "0425-traj4", "twr-obs-log1"):
        p = Path(str(REAL)) / "crazyflie-flowdeck" / name
        if not p.exists():
            pytest.skip(f"{p} missing")
        ref = read_log(p).reference
        assert ref is not None
        evo_len = float(np.sum(np.linalg.norm(np.diff(ref.position, axis=0), axis=1)))
        ours = float(path_length(ref.t, ref.position)[-1])
        assert 0.94 * evo_len < ours < 0.99 * evo_len


@pytest.mark.skipif(not REAL, reason="FLOWODOM_REAL_DATA not set")
def test_a_ulog_without_flow_is_a_reference(tmp_path: Path) -> None:
    p = Path(str(REAL)) / "px4-ulog" / "sample_log_small.ulg"
    if not p.exists():
        pytest.skip(f"{p} missing")
    ref, meta = load_reference(p)
    assert len(ref.t) > 100
    assert main(["convert", str(p), "-o", str(tmp_path / "d")]) == 0
    assert (tmp_path / "d" / "reference.csv").exists() and not (
        tmp_path / "d" / "flow.csv"
    ).exists()
    assert math.isfinite(read_reference(tmp_path / "d").position[0, 0])
