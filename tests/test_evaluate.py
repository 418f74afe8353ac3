"""Evaluation: association, alignment, errors/NEES, drift rates, ATE/RPE, metrics.json."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom.config import build_config
from flowodom.errors import InputError
from flowodom.evaluate import associate, evaluate, read_reference, write_metrics
from flowodom.evaluate.align import align, umeyama
from flowodom.evaluate.associate import Associated
from flowodom.evaluate.drift import drift
from flowodom.evaluate.errors import RefNoise, chi2_ppf, error_series, error_summary
from flowodom.evaluate.metrics import (
    ate,
    jump_measure,
    pairs_by_distance,
    pairs_by_time,
    path_length,
    rpe,
    savgol2,
    smoothness,
)
from flowodom.evaluate.result import Metrics
from flowodom.log import ReferenceStream
from flowodom.trajectory import COV_PAIRS, Trajectory, pairs_from_cov


def wxyz(r: Rotation) -> np.ndarray:
    return r.as_quat()[..., [3, 0, 1, 2]]


def make_traj(t: np.ndarray, pos: np.ndarray, quat: np.ndarray, cov: np.ndarray) -> Trajectory:
    rpy = Rotation.from_quat(quat[:, [1, 2, 3, 0]]).as_euler("ZYX")[:, ::-1]
    upper = np.column_stack([cov[:, i, j] for i, j in COV_PAIRS])
    return Trajectory(t, pos, quat, rpy, np.zeros(len(t)), upper)


def assoc_of(
    t: np.ndarray,
    est_pos: np.ndarray,
    est_quat: np.ndarray,
    ref_pos: np.ndarray,
    ref_quat: np.ndarray | None,
    cov: np.ndarray | None = None,
) -> Associated:
    n = len(t)
    return Associated(
        t=t,
        index=np.arange(n),
        est_pos=est_pos,
        est_quat=est_quat,
        est_cov_upper=np.zeros((n, 21)) if cov is None else pairs_from_cov(cov),
        est_speed=np.zeros(n),
        ref_pos=ref_pos,
        ref_quat=ref_quat,
    )


# ---- association ---------------------------------------------------------------------------


def test_association_interpolates_exactly_and_skips_gaps() -> None:
    tr = np.arange(0.0, 20.0, 0.1)
    tr = tr[(tr < 10.0) | (tr > 13.0)]  # a 3 s reference outage
    rate = 0.2  # rad/s about a fixed tilted axis: slerp is exact for a constant rate
    axis = np.array([0.3, -0.2, 0.9]) / np.linalg.norm([0.3, -0.2, 0.9])
    ref = ReferenceStream(
        tr,
        np.column_stack([2.0 * tr, -tr + 1.0, 0.5 * tr]),
        wxyz(Rotation.from_rotvec(np.outer(rate * tr, axis))),
    )
    te = np.arange(-1.0, 21.0, 0.037)
    traj = make_traj(
        te, np.zeros((len(te), 3)), np.tile([1.0, 0, 0, 0], (len(te), 1)), np.zeros((len(te), 6, 6))
    )
    a = associate(traj, ref, max_gap_s=1.0)
    assert a.t[0] >= tr[0] and a.t[-1] <= tr[-1]
    assert not np.any((a.t > 10.0) & (a.t < 13.0))
    np.testing.assert_allclose(
        a.ref_pos, np.column_stack([2 * a.t, 1 - a.t, 0.5 * a.t]), atol=1e-12
    )
    expect = Rotation.from_rotvec(np.outer(rate * a.t, axis))
    got = Rotation.from_quat(a.ref_quat[:, [1, 2, 3, 0]])
    assert np.max((expect.inv() * got).magnitude()) < 1e-9
    np.testing.assert_array_equal(te[a.index], a.t)


def test_association_without_overlap_is_an_input_error() -> None:
    ref = ReferenceStream(np.array([100.0, 101.0]), np.zeros((2, 3)))
    t = np.array([0.0, 1.0, 2.0])
    traj = make_traj(t, np.zeros((3, 3)), np.tile([1.0, 0, 0, 0], (3, 1)), np.zeros((3, 6, 6)))
    with pytest.raises(InputError, match="share fewer than 2 poses"):
        associate(traj, ref)


def test_read_reference_tum_csv_and_logdir(tmp_path: Path) -> None:
    t = np.arange(5.0)
    q = wxyz(Rotation.from_euler("z", 0.1 * t[:, None]))
    rows = np.column_stack([t, t, 2 * t, 0 * t, q[:, 1], q[:, 2], q[:, 3], q[:, 0]])
    np.savetxt(tmp_path / "ref.tum", rows, header="t tx ty tz qx qy qz qw")
    r = read_reference(tmp_path / "ref.tum")
    np.testing.assert_allclose(r.quat, q, atol=1e-15)
    np.testing.assert_allclose(r.position[:, 1], 2 * t)
    d = tmp_path / "log"
    d.mkdir()
    (d / "reference.csv").write_text("t,x,y,z\n" + "\n".join(f"{v},{v},0,0" for v in t) + "\n")
    assert read_reference(d).quat is None
    np.testing.assert_allclose(read_reference(d / "reference.csv").position[:, 0], t)
    (tmp_path / "bad.tum").write_text("0 1 2\n")
    with pytest.raises(InputError, match="bad.tum"):
        read_reference(tmp_path / "bad.tum")
    with pytest.raises(InputError, match="no reference.csv"):
        read_reference(tmp_path)


# ---- alignment -----------------------------------------------------------------------------


def test_se3_alignment_recovers_a_known_transform() -> None:
    rng = np.random.default_rng(1)
    ref = rng.normal(0, 20, (500, 3))
    r_true = Rotation.from_rotvec([0.3, -0.5, 1.2]).as_matrix()
    t_true = np.array([5.0, -3.0, 2.0])
    # est = T^-1 ref, so aligning est onto ref must find T.
    est = (ref - t_true) @ r_true
    r, t = umeyama(est, ref)
    np.testing.assert_allclose(r, r_true, atol=1e-12)
    np.testing.assert_allclose(t, t_true, atol=1e-10)
    q_ref = wxyz(Rotation.from_rotvec(rng.normal(0, 1, (500, 3))))
    q_est = wxyz(Rotation.from_matrix(r_true).inv() * Rotation.from_quat(q_ref[:, [1, 2, 3, 0]]))
    a = assoc_of(np.arange(500.0), est, q_est, ref, q_ref)
    b, _, _ = align(a, "se3")
    np.testing.assert_allclose(b.est_pos, ref, atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(b.est_quat * q_ref, axis=1)), 1.0, atol=1e-12)


def test_yaw_alignment_recovers_yaw_and_ignores_tilt_rotation() -> None:
    rng = np.random.default_rng(2)
    ref = rng.normal(0, 10, (300, 3))
    yaw = 0.7
    r_true = Rotation.from_euler("z", yaw).as_matrix()
    est = (ref - [1.0, 2.0, 3.0]) @ r_true + rng.normal(0, 1e-3, ref.shape)
    r, t = umeyama(est, ref, yaw_only=True)
    assert math.isclose(math.atan2(r[1, 0], r[0, 0]), yaw, abs_tol=1e-3)
    np.testing.assert_allclose(t, [1.0, 2.0, 3.0], atol=1e-2)
    assert r[2, 2] == 1.0


def test_origin_alignment_matches_first_pose_and_rotates_covariance() -> None:
    t = np.arange(10.0)
    ref = np.column_stack([t, 0 * t, 0 * t])
    q_ref = np.tile([1.0, 0, 0, 0], (10, 1))
    q_est = np.tile(wxyz(Rotation.from_euler("z", math.pi / 2)), (10, 1))
    est = np.column_stack([5 + 0 * t, 5 + t, 0 * t])  # same motion, rotated by 90 deg
    cov = np.zeros((10, 6, 6))
    cov[:, 1, 1] = 4.0  # along the estimate's own track (y)
    b, _, _ = align(assoc_of(t, est, q_est, ref, q_ref, cov), "origin")
    np.testing.assert_allclose(b.est_pos, ref, atol=1e-12)
    np.testing.assert_allclose(b.est_cov[:, 0, 0], 4.0, atol=1e-12)  # now along x
    np.testing.assert_allclose(b.est_cov[:, 1, 1], 0.0, atol=1e-12)


# ---- errors, 3 sigma, NEES -----------------------------------------------------------------


def test_chi2_quantiles_equal_scipy_stats() -> None:
    from scipy import stats

    for dof in (2, 3, 30.5, 1000):
        for q in (0.025, 0.5, 0.975, 0.9973):
            assert math.isclose(float(chi2_ppf(q, dof)), stats.chi2.ppf(q, dof), rel_tol=1e-10)


def random_covariances(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(0, 1, (n, 6, 6)) * np.array([1.0, 1.0, 0.5, 0.01, 0.01, 0.02])[:, None]
    return a @ np.swapaxes(a, 1, 2) + 1e-6 * np.eye(6)


def gaussian_case(scale: float, n: int = 20000, seed: int = 3) -> tuple[Associated, RefNoise]:
    """Errors drawn from the predicted covariance (times `scale`) plus reference noise."""
    rng = np.random.default_rng(seed)
    cov = random_covariances(rng, n)
    e = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.normal(0, 1, (n, 6))) * scale
    noise = RefNoise(xy=0.3, z=0.1, yaw=math.radians(0.5))
    ref_pos = rng.normal(0, 50, (n, 3))
    ref_yaw = rng.uniform(-math.pi, math.pi, n)
    ref_r = Rotation.from_euler("z", ref_yaw[:, None])
    ref_noise = np.column_stack([rng.normal(0, 0.3, (n, 2)), rng.normal(0, 0.1, n)]) * scale
    yaw_noise = rng.normal(0, noise.yaw, n) * scale
    est_r = Rotation.from_euler("z", (e[:, 5] + yaw_noise)[:, None]) * ref_r
    a = assoc_of(
        np.arange(n) * 0.1,
        ref_pos + e[:, :3] + ref_noise,
        wxyz(est_r),
        ref_pos,
        wxyz(ref_r),
        cov,
    )
    return a, noise


def test_consistent_gaussian_errors_give_theoretical_fractions_and_nees() -> None:
    a, noise = gaussian_case(1.0)
    s = error_series(a, noise)
    summary = error_summary(s)
    n = len(a)
    p3 = 0.9973
    tol3 = 5 * math.sqrt(p3 * (1 - p3) / n)
    for k in ("east", "north", "up", "heading", "along", "cross"):
        assert abs(summary[k]["fraction_inside_3sigma"] - p3) < tol3, k
    nees = summary["nees"]
    assert nees["dof"] == 3 and nees["samples"] == n
    assert nees["mean_within_bounds"]
    assert abs(nees["mean"] - 3.0) < 5 * math.sqrt(6.0 / n)
    assert abs(nees["fraction_within_sample_bounds"] - 0.95) < 5 * math.sqrt(0.95 * 0.05 / n)
    assert abs(nees["fraction_below_3sigma_bound"] - p3) < tol3
    assert nees["effective_samples"] > 0.8 * n  # independent samples: tau near 1


def test_overconfident_covariance_fails_nees() -> None:
    a, noise = gaussian_case(1.5)
    nees = error_summary(error_series(a, noise))["nees"]
    assert not nees["mean_within_bounds"]
    assert nees["mean"] > 3.0 * 1.5**2 * 0.95


def test_along_cross_track_projection() -> None:
    t = np.arange(3.0)
    yaw = math.radians(30.0)
    q = np.tile(wxyz(Rotation.from_euler("z", yaw)), (3, 1))
    ref = np.zeros((3, 3))
    est = np.tile(
        [math.cos(yaw) * 2.0 - math.sin(yaw) * 1.0, math.sin(yaw) * 2.0 + math.cos(yaw) * 1.0, 0.0],
        (3, 1),
    )
    cov = np.zeros((3, 6, 6))
    cov[:, 0, 0] = cov[:, 1, 1] = 1.0
    cov[:, 5, 5] = 1e-4
    s = error_series(assoc_of(t, est, q, ref, q, cov))
    np.testing.assert_allclose(s.error["along"], 2.0, atol=1e-12)
    np.testing.assert_allclose(s.error["cross"], 1.0, atol=1e-12)
    np.testing.assert_allclose(s.sigma["along"], 1.0, atol=1e-12)
    np.testing.assert_allclose(s.nees, 5.0, atol=1e-9)


# ---- drift rates (Fig. 3) ------------------------------------------------------------------


def random_walk_case(
    k_dist: float,
    k_head_deg: float,
    hours: float,
    seed: int,
    ref_noise: float = 0.0,
    rate: float = 2.0,
) -> Associated:
    """A vehicle driving a slow circle; the estimate's distance and heading errors are random
    walks with the given rates (m/sqrt(h), deg/sqrt(h)); optional white reference noise."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate
    t = np.arange(0.0, hours * 3600.0, dt)
    n = len(t)
    v = 0.3
    yaw_true = 0.002 * t
    sd = k_dist / 60.0 * math.sqrt(dt)
    sh = math.radians(k_head_deg) / 60.0 * math.sqrt(dt)
    ds_est = v * dt + rng.normal(0, sd, n)
    yaw_est = yaw_true + np.cumsum(rng.normal(0, sh, n))
    step_ref = v * dt * np.column_stack([np.cos(yaw_true), np.sin(yaw_true), np.zeros(n)])
    step_est = ds_est[:, None] * np.column_stack([np.cos(yaw_est), np.sin(yaw_est), np.zeros(n)])
    ref = np.cumsum(step_ref, axis=0) + rng.normal(0, ref_noise, (n, 3))
    est = np.cumsum(step_est, axis=0)
    return assoc_of(
        t,
        est,
        wxyz(Rotation.from_euler("z", yaw_est[:, None])),
        ref,
        wxyz(Rotation.from_euler("z", yaw_true[:, None])),
    )


@pytest.mark.parametrize(
    ("hours", "ref_noise", "ref_rate", "floor"), [(8.0, 0.0, 1.0, False), (48.0, 0.3, 5.0, True)]
)
def test_drift_recovers_random_walk_rates_within_10_percent(
    hours: float, ref_noise: float, ref_rate: float, floor: bool
) -> None:
    # The relative standard error is about 2.5% (exact reference) and 3% (0.3 m white noise,
    # floor fitted): 10% is over 3 standard errors.
    k_d, k_h = 1.2, 2.5  # the paper's rates
    a = random_walk_case(k_d, k_h, hours=hours, seed=4, ref_noise=ref_noise, rate=ref_rate)
    summary = drift(a, step_s=30.0, max_window_s=600.0, floor=floor).summary()
    assert abs(summary["distance_m_per_sqrt_h"] / k_d - 1) < 0.10
    assert abs(summary["heading_deg_per_sqrt_h"] / k_h - 1) < 0.10
    lo, hi = summary["distance_ci95_m_per_sqrt_h"]
    assert lo < summary["distance_m_per_sqrt_h"] < hi
    if ref_noise:
        # The reference's noise appears as the floor, not as drift: both window ends carry
        # 0.3 m noise averaged over the 5 samples of a 1 s bin: sqrt(2 * 0.3^2 / 5) = 0.19 m.
        assert abs(summary["distance_floor_m"] - 0.19) < 0.04
    assert summary["windows_s"][:3] == [30.0, 60.0, 90.0]


def test_drift_intervals_cover_the_true_rate() -> None:
    k_d, k_h = 1.2, 2.5
    hits_d = hits_h = 0
    runs = 24
    for seed in range(runs):
        s = drift(random_walk_case(k_d, k_h, hours=2.0, seed=100 + seed, rate=1.0)).summary()
        lo, hi = s["distance_ci95_m_per_sqrt_h"]
        hits_d += lo <= k_d <= hi
        lo, hi = s["heading_ci95_deg_per_sqrt_h"]
        hits_h += lo <= k_h <= hi
    # Nominal 95%; 24 runs: fewer than 19 hits has probability < 1% for a true 95% interval.
    assert hits_d >= 19 and hits_h >= 19


# ---- ATE, RPE, path length, jumps ----------------------------------------------------------


def se3(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()
    m[:3, 3] = p
    return m


def test_ate_and_rpe_equal_an_independent_matrix_computation() -> None:
    rng = np.random.default_rng(5)
    n = 400
    t = np.arange(n) * 0.5
    ref_p = np.cumsum(rng.normal(0, 0.3, (n, 3)), axis=0)
    ref_q = wxyz(Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0)))
    est_p = ref_p + np.cumsum(rng.normal(0, 0.02, (n, 3)), axis=0)
    est_q = wxyz(
        Rotation.from_rotvec(rng.normal(0, 0.01, (n, 3)))
        * Rotation.from_quat(ref_q[:, [1, 2, 3, 0]])
    )
    a = assoc_of(t, est_p, est_q, ref_p, ref_q)
    res = ate(a)
    d = np.linalg.norm(est_p - ref_p, axis=1)
    assert math.isclose(res["translation"]["rmse_m"], math.sqrt(np.mean(d**2)), rel_tol=1e-12)
    ang = [
        np.degrees(
            np.arccos(
                np.clip(
                    (
                        np.trace(
                            se3(ref_q[k], ref_p[k])[:3, :3].T @ se3(est_q[k], est_p[k])[:3, :3]
                        )
                        - 1
                    )
                    / 2,
                    -1,
                    1,
                )
            )
        )
        for k in range(n)
    ]
    assert math.isclose(
        res["rotation"]["rmse_deg"], math.sqrt(np.mean(np.square(ang))), rel_tol=1e-6
    )

    s_ref = path_length(t, ref_p, window_s=1e-3, min_step_m=0.0)
    out = rpe(a, delta_s=5.0, delta_m=10.0, s_ref=s_ref)
    i, j = pairs_by_time(t, 5.0)
    np.testing.assert_array_equal(j - i, 10)  # uniform 0.5 s sampling
    tr, rot = [], []
    for a_i, b_j in zip(i, j, strict=True):
        q_rel = np.linalg.inv(se3(ref_q[a_i], ref_p[a_i])) @ se3(ref_q[b_j], ref_p[b_j])
        p_rel = np.linalg.inv(se3(est_q[a_i], est_p[a_i])) @ se3(est_q[b_j], est_p[b_j])
        e = np.linalg.inv(q_rel) @ p_rel
        tr.append(np.linalg.norm(e[:3, 3]))
        rot.append(np.degrees(np.arccos(np.clip((np.trace(e[:3, :3]) - 1) / 2, -1, 1))))
    assert math.isclose(out["time"]["rmse_m"], math.sqrt(np.mean(np.square(tr))), rel_tol=1e-9)
    assert math.isclose(out["time"]["rmse_deg"], math.sqrt(np.mean(np.square(rot))), rel_tol=1e-5)
    i, j = pairs_by_distance(s_ref, 10.0)
    assert np.all(s_ref[j] - s_ref[i] >= 10.0)
    assert np.all(s_ref[j - 1] - s_ref[i] < 10.0)
    assert out["distance"]["pairs"] == len(i)


def test_rpe_equals_evo_when_installed() -> None:
    pytest.importorskip("evo")  # optional: never a dependency
    from evo.core import metrics, sync  # type: ignore[import-not-found]
    from evo.core.trajectory import PoseTrajectory3D  # type: ignore[import-not-found]

    rng = np.random.default_rng(6)
    n = 300
    t = np.arange(n) * 0.1
    ref_p = np.cumsum(rng.normal(0, 0.3, (n, 3)), axis=0)
    ref_q = wxyz(Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0)))
    est_p = ref_p + rng.normal(0, 0.05, (n, 3))
    est_q = wxyz(
        Rotation.from_rotvec(rng.normal(0, 0.02, (n, 3)))
        * Rotation.from_quat(ref_q[:, [1, 2, 3, 0]])
    )
    traj_ref, traj_est = sync.associate_trajectories(
        PoseTrajectory3D(ref_p, ref_q, t), PoseTrajectory3D(est_p, est_q, t)
    )
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((traj_ref, traj_est))
    rpe_m = metrics.RPE(
        metrics.PoseRelation.translation_part, 10, metrics.Unit.frames, all_pairs=True
    )
    rpe_m.process_data((traj_ref, traj_est))
    a = assoc_of(t, est_p, est_q, ref_p, ref_q)
    assert math.isclose(
        ate(a)["translation"]["rmse_m"],
        ape.get_statistic(metrics.StatisticsType.rmse),
        rel_tol=1e-9,
    )
    ours = rpe(a, 1.0, 1e9, np.zeros(n))["time"]["rmse_m"]
    assert math.isclose(ours, rpe_m.get_statistic(metrics.StatisticsType.rmse), rel_tol=1e-9)


@pytest.mark.parametrize("n", [5, 7, 31, 101])
@pytest.mark.parametrize("extra", [1, 6, 3000])
def test_savgol2_gives_scipy_signal_s_numbers(n: int, extra: int) -> None:
    """Interior and both edges ("interp": the quadratic of the first / last window)."""
    from scipy.signal import savgol_filter

    rng = np.random.default_rng(n + extra)
    y = np.cumsum(rng.normal(size=(n + extra, 3)), axis=0) * 10.0 + 1e4
    want = savgol_filter(y, n, 2, axis=0, mode="interp")
    np.testing.assert_allclose(savgol2(y, n), want, rtol=0, atol=1e-11 * np.abs(y).max())


def test_savgol2_refuses_a_window_it_cannot_fit() -> None:
    y = np.zeros((9, 3))
    for n in (1, 4, 11):
        with pytest.raises(ValueError, match="window"):
            savgol2(y, n)


def test_evaluating_imports_no_scipy_signal() -> None:
    """scipy.signal imports scipy's stats, spatial, interpolate and optimize (1-1.5 s)."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np; from flowodom.evaluate.metrics import path_length;"
        "t = np.arange(0.0, 60.0, 0.01); p = np.column_stack([t, np.sin(t), 0 * t]);"
        "path_length(t, p + np.random.default_rng(0).normal(0, 0.01, p.shape));"
        "print(sorted(m for m in ('scipy.signal', 'scipy.stats') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_path_length_ignores_noise_at_rest_and_counts_motion() -> None:
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 600.0, 0.02)
    x = np.clip(t - 200.0, 0.0, 100.0) * 0.5  # 200 s parked, 200 s at 0.5 m/s, then parked
    pos = np.column_stack([x, 0 * t, 0 * t]) + rng.normal(0, 0.3, (len(t), 3))
    s = path_length(t, pos)
    assert abs(s[-1] - 50.0) < 1.0
    assert s[np.searchsorted(t, 190.0)] < 0.5


def test_jump_measure_sees_a_pose_jump_on_a_smooth_path() -> None:
    t = np.arange(0.0, 10.0, 0.1)
    pos = np.column_stack([0.3 * t, np.sin(0.1 * t), 0 * t])
    assert jump_measure(t, pos).max() < 1e-4
    pos[50:, 1] += 0.4
    j = jump_measure(t, pos)
    assert abs(j.max() - 0.2) < 1e-3  # half the jump at each of the two samples around it
    assert set(np.flatnonzero(j > 0.1)) == {49, 50}


def test_jumps_count_only_beyond_the_streams_own_noise() -> None:
    """A 100 Hz reference with 15 cm of white noise on x and y: no fix counts as a jump, and
    three 3 m leaps count twice each (half of each at the two samples around it)."""
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 600.0, 0.01)
    pos = np.column_stack([0.5 * t, 0 * t, 0 * t])
    pos[:, :2] += rng.normal(0.0, 0.15, (len(t), 2))
    quiet = smoothness(t, pos, 0.05)
    # The median of a 2-D jump of variance 1.5 sigma^2 per axis is sqrt(1.5 * 2 ln 2) sigma.
    assert quiet["median_m"] == pytest.approx(0.15 * math.sqrt(3.0 * math.log(2.0)), rel=0.02)
    assert quiet["jumps"] == 0
    assert quiet["threshold_m"] == pytest.approx(5.0 * quiet["median_m"])
    for k in (10_000, 30_000, 50_000):
        pos[k:, 0] += 3.0
    assert smoothness(t, pos, 0.05)["jumps"] == 6
    smooth = np.column_stack([0.5 * t, np.sin(0.1 * t), 0 * t])
    assert smoothness(t, smooth, 0.05)["threshold_m"] == 0.05  # the fixed threshold for smooth


# ---- evaluate end to end -------------------------------------------------------------------


def test_evaluate_writes_every_documented_metric(tmp_path: Path) -> None:
    a = random_walk_case(1.2, 2.5, hours=0.5, seed=8, rate=10.0)
    cov = np.zeros((len(a), 6, 6))
    cov[:, 0, 0] = cov[:, 1, 1] = 1.0
    cov[:, 5, 5] = 1e-3
    traj = make_traj(a.t, a.est_pos, a.est_quat, cov)
    ref = ReferenceStream(a.t, a.ref_pos, a.ref_quat)
    ev = evaluate(traj, ref, build_config())
    write_metrics(tmp_path / "metrics.json", ev.result)
    back = json.loads((tmp_path / "metrics.json").read_text())
    # The file is the typed result's JSON, key for key and in its order, and reads back to it.
    assert list(back) == list(ev.result.to_json())
    assert Metrics.from_json(back).to_json() == back
    for key in (
        "final_position_error_m",
        "path_length_m",
        "final_heading_error_deg",
        "heading_error_deg_per_m",
        "final_error_percent_of_distance",
    ):
        assert back[key] is not None, key
    assert back["drift"]["distance_m_per_sqrt_h"] > 0
    assert back["drift"]["heading_deg_per_sqrt_h"] > 0
    assert {"time", "distance"} <= set(back["rpe"])
    assert back["errors"]["nees"]["dof"] == 3
    assert math.isclose(back["path_length_m"], 0.3 * 1800, rel_tol=0.01)
    e_end = a.est_pos[-1] - a.ref_pos[-1]
    assert math.isclose(back["final_position_error_m"], float(np.linalg.norm(e_end)), rel_tol=1e-12)


def test_evaluate_without_reference_attitude_drops_heading() -> None:
    a = random_walk_case(1.2, 2.5, hours=0.25, seed=9, rate=10.0)
    cov = np.zeros((len(a), 6, 6))
    cov[:, 0, 0] = cov[:, 1, 1] = 1.0
    traj = make_traj(a.t, a.est_pos, a.est_quat, cov)
    m = evaluate(traj, ReferenceStream(a.t, a.ref_pos), build_config()).result.to_json()
    assert "heading" not in m["errors"] and "final_heading_error_deg" not in m
    assert m["errors"]["nees"]["dof"] == 2
    assert m["drift"]["heading_deg_per_sqrt_h"] is None
    assert m["drift"]["distance_m_per_sqrt_h"] > 0
    assert "rotation" not in m["ate"] and "rmse_deg" not in m["rpe"]["time"]


@pytest.mark.parametrize("n", [0, 1])
def test_evaluating_an_empty_trajectory_is_an_input_error(n: int) -> None:
    """A run that started after its last flow sample (initial.time_s) has no poses."""
    ref = ReferenceStream(np.array([0.0, 1.0]), np.zeros((2, 3)))
    t = np.arange(n, dtype=float)
    traj = make_traj(t, np.zeros((n, 3)), np.tile([1.0, 0, 0, 0], (n, 1)), np.zeros((n, 6, 6)))
    with pytest.raises(InputError, match=f"the trajectory has {n} poses"):
        evaluate(traj, ref, build_config(None))
