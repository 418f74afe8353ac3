"""Reference glitches: found, named, and left out of the statistics; nothing found on clean
references (noisy motion capture and GPS, the simulator's, the shared flights')."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom.config import build_config
from flowodom.evaluate import evaluate, verdict
from flowodom.evaluate.glitches import find_glitches
from flowodom.log import ReferenceStream
from test_evaluate import make_traj, wxyz

RATE_HZ = 250.0


def circle(
    t: np.ndarray, sigma_m: float, sigma_deg: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """A 1.5 m circle at 1 rad/s, 1.5 m up, banked 10 deg into the turn, with white noise."""
    rng = np.random.default_rng(seed)
    pos = np.column_stack([1.5 * np.cos(t), 1.5 * np.sin(t), np.full(len(t), 1.5)])
    pos += rng.normal(0.0, sigma_m, pos.shape)
    rot = Rotation.from_euler("ZX", np.column_stack([t + math.pi / 2, np.full(len(t), 0.17)]))
    rot = Rotation.from_rotvec(rng.normal(0.0, math.radians(sigma_deg), (len(t), 3))) * rot
    return pos, wxyz(rot)


def glitched(seed: int = 0) -> tuple[ReferenceStream, ReferenceStream]:
    """The clean reference and the same with a 0.2 m one-sample jump at 9.69 s and its roll
    flipped by 170 deg for 13 samples from 14.0 s (as motion capture does on 0425-traj9)."""
    t = np.arange(0.0, 25.0, 1.0 / RATE_HZ)
    pos, q = circle(t, 0.001, 0.3, seed)
    clean = ReferenceStream(t, pos.copy(), q.copy())
    i = int(np.searchsorted(t, 9.69))
    pos[i] += [0.12, -0.16, 0.02]
    j = int(np.searchsorted(t, 14.0))
    flip = Rotation.from_euler("x", math.radians(170.0))
    q[j : j + 13] = wxyz(Rotation.from_quat(q[j : j + 13][:, [1, 2, 3, 0]]) * flip)
    return clean, ReferenceStream(t, pos, q)


def estimate(ref: ReferenceStream, seed: int) -> object:
    """An estimate whose errors are drawn from its own covariance (a consistent one):
    0.05 m and 2 deg per axis."""
    rng = np.random.default_rng(seed + 100)
    t = ref.t[::2]
    n = len(t)
    pos = np.column_stack([1.5 * np.cos(t), 1.5 * np.sin(t), np.full(n, 1.5)])
    sd = np.array([0.05, 0.05, 0.05, 0.035, 0.035, 0.035])
    # Errors that wander slowly (as dead reckoning's do), each sample still N(0, sd^2).
    k = np.ones(25) / 5.0
    e = np.column_stack([np.convolve(rng.normal(0, 1, n + 24), k, "valid") for _ in range(6)])
    e *= sd
    rot = Rotation.from_euler("ZX", np.column_stack([t + math.pi / 2, np.full(n, 0.17)]))
    rot = Rotation.from_euler("z", e[:, 5:6]) * rot
    cov = np.zeros((n, 6, 6))
    cov[:, range(6), range(6)] = sd**2
    return make_traj(t, pos + e[:, :3], wxyz(rot), cov)


def test_a_jump_and_a_flip_are_found_named_and_left_out() -> None:
    clean, bad = glitched()
    g = find_glitches(bad)
    assert [(s.kinds, s.samples) for s in g.spans] == [(("position",), 1), (("attitude",), 13)]
    assert g.spans[0].position_m == pytest.approx(0.2, rel=0.05)
    assert g.spans[1].attitude_deg > 150.0
    text = g.text(0.0)
    assert text is not None and text.startswith("reference jumps at 9.69 s and 14.0-14.0")
    assert "excluded from the statistics" in text

    cfg = build_config()
    traj = estimate(clean, 0)
    with_glitch = evaluate(traj, bad, cfg).result  # type: ignore[arg-type]
    without_glitch = evaluate(traj, clean, cfg).result  # type: ignore[arg-type]
    # The glitched samples leave every statistic as the clean reference gives it.
    n_bad, n_clean = with_glitch.errors.nees, without_glitch.errors.nees
    assert n_bad.mean == pytest.approx(n_clean.mean, rel=0.01)
    assert n_bad.verdict == n_clean.verdict == "inside"
    assert with_glitch.rpe.time is not None and without_glitch.rpe.time is not None
    assert with_glitch.rpe.time.translation.max == pytest.approx(
        without_glitch.rpe.time.translation.max, rel=0.05
    )
    words = verdict(with_glitch, "the reference", [])
    assert any(w.startswith("Warning: reference jumps at 9.69 s") for w in words)
    assert "The run gave no warnings." in words  # the run's own: none; the reference's: named
    assert without_glitch.reference_glitches.samples == 0
    assert verdict(without_glitch, "the reference", [])[-1] == "The run gave no warnings."


def test_the_typed_result_is_metrics_json_both_ways() -> None:
    """`Evaluation.result` holds every entry of metrics.json (here with glitch spans, a
    heading, a rotation and the NEES after the start-up): its JSON is the same, key for key
    in the same order, and reading metrics.json back gives it again."""
    import json

    from flowodom.evaluate.metrics import json_safe
    from flowodom.evaluate.result import Metrics

    clean, bad = glitched()
    cfg = build_config()
    ev = evaluate(estimate(clean, 0), bad, cfg)  # type: ignore[arg-type]
    m = ev.result
    assert m.reference_glitches.spans and m.has_heading and m.ate.rotation is not None
    assert m.errors.nees.after_skip is not None and m.rpe.time is not None
    back = json.loads(json.dumps(json_safe(m.to_json())))
    assert json.dumps(Metrics.from_json(back).to_json()) == json.dumps(back)
    # The typed numbers are the evaluation's own: the ATE from its aligned association.
    a = ev.assoc
    rmse = float(np.sqrt(np.mean(np.sum((a.est_pos - a.ref_pos) ** 2, axis=1))))
    assert m.ate.translation is not None
    assert m.ate.translation.rmse == pytest.approx(rmse, rel=1e-12)
    assert back["ate"]["translation"]["rmse_m"] == m.ate.translation.rmse


@pytest.mark.parametrize(
    ("rate_hz", "sigma_m", "sigma_deg"),
    [(250.0, 0.001, 0.3), (100.0, 0.0, 0.0), (5.0, 1.5, 2.0), (1.0, 3.0, 0.0)],
)
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_clean_references_have_no_glitches(
    rate_hz: float, sigma_m: float, sigma_deg: float, seed: int
) -> None:
    """Motion capture, an exact path, a 5 Hz GPS-INS and a 1 Hz GPS: white noise, however
    large, and the motion, however sampled, are no glitch."""
    t = np.arange(0.0, 300.0 if rate_hz < 10 else 40.0, 1.0 / rate_hz)
    pos, q = circle(t, sigma_m, sigma_deg, seed)
    g = find_glitches(ReferenceStream(t, pos, q), sigma_m, math.radians(sigma_deg))
    assert not g.spans and not g.mask.any()


def test_the_simulators_reference_and_truth_have_no_glitches() -> None:
    from flowodom.sim import simulate

    sim = simulate("moses-lake-night", 0, scale=0.1)
    log, truth = sim.log, sim.truth
    assert log.reference is not None
    cfg = build_config(log.meta)
    r = cfg["reference"]
    g = find_glitches(log.reference, r["sigma_xy_m"], math.radians(r["sigma_yaw_deg"]))
    assert not g.spans
    assert not find_glitches(ReferenceStream(truth.t, truth.position, truth.quat)).spans


# ---- the shared Crazyflie flights ------------------------------------------------------------

REAL = os.environ.get("FLOWODOM_REAL_DATA")


def _flights() -> list[Path]:
    if not REAL:
        pytest.skip("FLOWODOM_REAL_DATA is not set")
    root = Path(REAL) / "crazyflie-flowdeck"
    if not root.is_dir():
        pytest.skip(f"{root} is missing")
    return sorted(p for p in root.iterdir() if p.is_file())


def test_only_0425_traj9s_motion_capture_glitches() -> None:
    """traj9's mocap jumps 0.23 m for one sample at 9.69 s and flips its roll for 13 samples
    at 14.0 s; the other 13 flights' mocap has no sample beyond its noise and the motion."""
    from flowodom.io import read_log

    found = {}
    for p in _flights():
        log = read_log(p)
        assert log.reference is not None
        text = find_glitches(log.reference).text(log.t_start)
        if text:
            found[p.name] = text
    assert list(found) == ["0425-traj9"]
    assert found["0425-traj9"].startswith("reference jumps at 9.69 s and 14.0-14.1 s (14 of")


def test_0425_traj9s_verdict_names_the_glitch_and_is_consistent() -> None:
    """Before, the glitch carried the mean NEES to 21.8 ('too optimistic', median 1.52) and the
    10 s RPE to 5.2 m; left out, the flight's covariance is consistent."""
    from flowodom.batch import run
    from flowodom.io import read_log

    path = next((p for p in _flights() if p.name == "0425-traj9"), None)
    if path is None:
        pytest.skip("0425-traj9 is missing")
    log = read_log(path)
    assert log.reference is not None
    result = run(log)
    m = evaluate(result.trajectory, log.reference, result.config, t_start=log.t_start).result
    nees = m.errors.nees
    assert nees.verdict == "inside" and nees.mean is not None and nees.mean < 4.0
    assert m.rpe.time is not None and m.rpe.time.translation.max < 1.0
    words = verdict(m, "the log's reference", result.warnings)
    assert words[1].startswith("Covariance consistent")
    assert any("reference jumps at 9.69 s and 14.0-14.1 s" in w for w in words)


@pytest.mark.parametrize("method", ["origin", "yaw", "se3"])
def test_consistency_is_judged_on_the_unaligned_errors(method: str) -> None:
    """An alignment moves the estimate off the start its covariance grows from: the NEES and
    the 3-sigma fractions stay those of the estimate as it ran, and the words say so."""
    clean, _ = glitched(4)
    traj = estimate(clean, 4)
    cfg = build_config()
    plain = evaluate(traj, clean, cfg).result  # type: ignore[arg-type]
    moved = evaluate(traj, clean, cfg, method).result  # type: ignore[arg-type]
    assert moved.errors.nees.to_json() == plain.errors.nees.to_json()
    for k in ("east", "north", "heading"):
        frac = moved.errors.axes[k].fraction_inside_3sigma
        assert frac == plain.errors.axes[k].fraction_inside_3sigma
    assert moved.alignment_method == method
    assert moved.errors.consistency_unaligned and not plain.errors.consistency_unaligned
    assert "on the unaligned errors" in verdict(moved, "the reference")[1]


def test_numbers_say_what_they_mean_below_the_floor_and_without_covariance() -> None:
    """A drift rate of 0 is below the reference's floor, and says so; a trajectory without
    covariance says why it has no 3-sigma or NEES rows."""
    from dataclasses import replace

    from flowodom.evaluate import summary_rows
    from flowodom.evaluate.result import DriftRate, Nees

    clean, _ = glitched(5)
    traj = estimate(clean, 5)
    m = evaluate(traj, clean, build_config()).result  # type: ignore[arg-type]
    m = replace(m, drift=replace(m.drift, heading=DriftRate(0.0, [0.0, 0.0], 0.18, 12)))
    rows = dict(summary_rows(m))
    assert rows["drift heading (deg/sqrt h)"].endswith("above the reference's floor of 0.18 deg")
    assert "3 sigma and NEES" not in rows
    m = replace(m, errors=replace(m.errors, nees=Nees(3, 0)))
    rows = dict(summary_rows(m))
    assert "no covariance" in rows["3 sigma and NEES"]
