"""Acceptance of the velocity scale calibration (issue 5) on the simulator's presets, shortened
where the criterion allows; truth from `flowodom.sim`."""

from __future__ import annotations

import numpy as np
import pytest

from flowodom import calibration as cal
from flowodom.config import build_config
from flowodom.odometry import run_detailed

sim = pytest.importorskip("flowodom.sim")
from flowodom.sim.params import DEFAULTS  # noqa: E402

# Four of mixed-surfaces' surfaces (the last two barely track), 330 s of driving each.
MIXED = {"duration_s": 1500.0, "path.surfaces": ["asphalt", "grass", "sand", "mud"]}


def _window_truth(w: cal.Windows, truth) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per window: any truth slip/turn label, any parked sample, mean true scale."""
    slip, parked, scale = [], [], []
    for a, b in zip(w.column("t_start"), w.column("t_end"), strict=True):
        m = (truth.t >= a) & (truth.t < b)
        slip.append(truth.slip[m].any())
        parked.append(truth.stationary[m].any())
        scale.append(truth.flow_scale[m].mean())
    return np.array(slip), np.array(parked), np.array(scale)


def _late_errors(res, truth) -> list[float]:
    """Per surface: error of the mean scale over the samples 5 minutes or more after the
    surface began (the mean, so the texture's wander about the surface's scale averages)."""
    tr = res.trajectory
    true = np.interp(tr.t, truth.t, truth.flow_scale)
    surf = np.interp(tr.t, truth.t, truth.surface).round()
    errors = []
    for k in np.unique(surf):
        on = surf == k
        late = on & (tr.t >= tr.t[on][0] + 300.0)
        if late.sum() > 1000:
            errors.append(float(np.mean(tr.extra["scale"][late]) / np.mean(true[late]) - 1))
    return errors


@pytest.fixture(scope="module")
def mixed():
    return sim.simulate("mixed-surfaces", seed=1, overrides=MIXED)


def test_manual_fit_recovers_the_day_and_night_curves():
    runs = sim.simulate_runs(
        "calibration-heights", seed=0, overrides={"path.start_stop_s": 5, "path.end_stop_s": 5}
    )
    scales = [
        cal.run_scale(
            r.log, build_config(r.log.meta, sets=[f"speed.condition={r.info['lighting']}"])
        )
        for r in runs
    ]
    curves = cal.fit_manual(scales)
    assert set(curves) == {"day", "night"}
    sand = DEFAULTS["surface"]["sand"]["scale"]
    for cond, c in curves.items():
        h = np.linspace(*c.height_range, 41)
        k = DEFAULTS["flow"][f"{cond}_curve"]
        true = (k[0] + k[1] * h + k[2] * h * h) * sand
        err = c(h) / true - 1
        assert np.max(np.abs(err)) < 0.01, cond
        # ... and the reported uncertainty covers the error.
        assert np.all(np.abs(c(h) - true) < 3 * c.std(h)), cond
        assert c.height_range[1] - c.height_range[0] == pytest.approx(0.4, abs=0.01)


def test_mixed_surfaces_online_and_batch_scale(mixed):
    online = run_detailed(mixed.log, build_config(mixed.log.meta))
    batch = run_detailed(mixed.log, build_config(mixed.log.meta, sets=["speed.scale=batch"]))
    e_online = _late_errors(online, mixed.truth)
    e_batch = _late_errors(batch, mixed.truth)
    assert len(e_online) >= 3
    assert max(abs(e) for e in e_online) < 0.02
    # Wheels over-report distance by their base slip (grass 0.8 %, sand 1 %, mud 1.2 % in the
    # simulator), which calibration against wheel odometry cannot see: the batch fit is held to
    # the online bound here, and to 1 % without the base slip (next test).
    assert max(abs(e) for e in e_batch) < 0.02


def test_mixed_surfaces_batch_within_one_percent_without_base_slip():
    no_slip = {**MIXED, **{f"surface.{s}.slip": 0.0 for s in MIXED["path.surfaces"]}}
    r = sim.simulate("mixed-surfaces", seed=1, overrides=no_slip)
    batch = run_detailed(r.log, build_config(r.log.meta, sets=["speed.scale=batch"]))
    errors = np.abs(_late_errors(batch, r.truth))
    # What remains is the texture's 1 % wander where a surface has few accepted windows (the
    # first surface here: 13 windows within 40 s) and the slopes' slip.
    assert len(errors) >= 3 and errors.mean() < 0.01 and errors.max() < 0.015


def test_heuristics_refuse_turns_and_slip_and_accept_clean_windows(mixed):
    res = run_detailed(mixed.log, build_config(mixed.log.meta))
    w = res.windows
    slip, parked, true = _window_truth(w, mixed.truth)
    clean = ~slip & ~parked
    assert slip.sum() > 100 and clean.sum() > 100
    assert 1.0 - w.accepted[slip].mean() >= 0.95
    assert w.accepted[clean].mean() >= 0.5
    # An accepted window's scale is the true one but for the wheels' slip.
    err = w.column("scale")[w.accepted] / true[w.accepted] - 1
    assert abs(np.median(err)) < 0.01 and np.percentile(np.abs(err), 95) < 0.025


def test_moses_lake_night_distance_with_online_calibration():
    r = sim.simulate("moses-lake-night", seed=0, scale=0.5)
    dist = {}
    for scale in ("none", "online"):
        tr = run_detailed(r.log, build_config(r.log.meta, sets=[f"speed.scale={scale}"]))
        d = np.trapezoid(np.abs(tr.trajectory.speed), tr.trajectory.t)
        dist[scale] = abs(d / r.info["distance_m"] - 1)
    # The sand's 1 % base wheel slip biases the learned scale by about that much (see
    # docs/calibration.md): within 1.5 % here, and many times better than uncalibrated.
    assert dist["online"] < 0.015
    assert dist["none"] > 5 * dist["online"]


def test_fallback_when_driving_at_a_height_without_data():
    over = {"path.heights_m": [0.4, 0.7], "path.length_m": 200.0, "path.stop_every": 3}
    r = sim.simulate("moses-lake-night", seed=2, overrides=over)
    res = run_detailed(r.log, build_config(r.log.meta))
    tr = res.trajectory
    src = tr.extra["scale_source"]
    h = tr.extra["height"]
    low = np.median(h[: len(h) // 4])
    at_new = np.abs(h - low) > 0.2
    assert at_new.any()
    # The first samples at the new height have no local points: scale 1, with a warning.
    first = np.flatnonzero(at_new)[:100]
    assert (src[first] == cal.SRC_UNIT).all()
    assert any("used scale 1" in m for m in res.warnings)
