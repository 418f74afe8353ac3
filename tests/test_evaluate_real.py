"""Evaluation on a real path: the CMU Plaza ground vehicle's own dead reckoning (delta distance,
delta heading) against its ground truth (FLOWODOM_REAL_DATA/plaza/Plaza2_.mat)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom.config import build_config
from flowodom.evaluate import evaluate
from flowodom.log import ReferenceStream
from flowodom.trajectory import COV_PAIRS, Trajectory


@pytest.fixture(scope="module")
def plaza() -> tuple[Trajectory, ReferenceStream]:
    root = os.environ.get("FLOWODOM_REAL_DATA")
    path = Path(root or "/nonexistent") / "plaza" / "Plaza2_.mat"
    if not root or not path.exists():
        pytest.skip("FLOWODOM_REAL_DATA/plaza/Plaza2_.mat not available")
    from scipy.io import loadmat

    m = loadmat(path)
    dr, gt = m["DR"], m["GT"]
    t = gt[:, 0]
    # Integrate the vehicle's dead reckoning from the first true pose (mid-point heading).
    yaw = gt[0, 3] + np.concatenate([[0.0], np.cumsum(dr[:, 2])])
    mid = 0.5 * (yaw[1:] + yaw[:-1])
    step = dr[:, 1:2] * np.column_stack([np.cos(mid), np.sin(mid)])
    xy = gt[0, 1:3] + np.vstack([[0.0, 0.0], np.cumsum(step, axis=0)])
    n = len(t)
    pos = np.column_stack([xy, np.zeros(n)])
    quat = Rotation.from_euler("z", yaw[:, None]).as_quat()[:, [3, 0, 1, 2]]
    cov = np.zeros((n, 6, 6))
    cov[:, 0, 0] = cov[:, 1, 1] = 0.01 * (t - t[0]) + 1e-4  # a plain growing bound
    cov[:, 5, 5] = 1e-5 * (t - t[0]) + 1e-6
    upper = np.column_stack([cov[:, i, j] for i, j in COV_PAIRS])
    rpy = np.column_stack([np.zeros(n), np.zeros(n), yaw])
    traj = Trajectory(t, pos, quat, rpy, np.zeros(n), upper)
    ref_q = Rotation.from_euler("z", gt[:, 3:4]).as_quat()[:, [3, 0, 1, 2]]
    ref = ReferenceStream(t, np.column_stack([gt[:, 1:3], np.zeros(n)]), ref_q)
    return traj, ref


def test_plaza_metrics_match_direct_computation(plaza: tuple[Trajectory, ReferenceStream]) -> None:
    traj, ref = plaza
    m = evaluate(traj, ref, build_config()).result.to_json()
    e = traj.position - ref.position
    # The README's "about 1.35 km" (sum of the true steps: 1353.9 m); 0.5 m point spacing
    # shortens curves by a little.
    true_length = float(np.sum(np.linalg.norm(np.diff(ref.position, axis=0), axis=1)))
    assert abs(m["path_length_m"] / true_length - 1) < 0.01
    assert math.isclose(m["final_position_error_m"], float(np.linalg.norm(e[-1])), rel_tol=1e-9)
    d = np.linalg.norm(e, axis=1)
    assert math.isclose(m["ate"]["translation"]["rmse_m"], math.sqrt(np.mean(d**2)), rel_tol=1e-9)
    ref_yaw = 2.0 * np.arctan2(ref.quat[:, 3], ref.quat[:, 0])  # rotations about z only
    final_h = (traj.yaw[-1] - ref_yaw[-1] + math.pi) % (2 * math.pi) - math.pi
    assert math.isclose(m["final_heading_error_deg"], math.degrees(final_h), abs_tol=1e-6)
    assert m["drift"]["distance_m_per_sqrt_h"] > 0 and m["drift"]["heading_deg_per_sqrt_h"] > 0
    assert m["errors"]["nees"]["samples"] > 0.9 * len(traj)
