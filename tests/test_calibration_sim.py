"""Acceptance of the velocity scale calibration (issue 5) on the simulator's presets, shortened
where the criterion allows; truth from `flowodom.sim`."""

from __future__ import annotations

import numpy as np
import pytest

from flowodom import calibration as cal
from flowodom import run, sim
from flowodom.batch import fit_scale
from flowodom.calibrate import runs
from flowodom.calibration import online, scale
from flowodom.config import build_config
from flowodom.sim.params import DEFAULTS

# Four of mixed-surfaces' surfaces (the last two barely track), 330 s of driving each.
MIXED = {"duration_s": 1500.0, "path.surfaces": ["asphalt", "grass", "sand", "mud"]}


def _window_truth(w: online.Windows, truth) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


@pytest.fixture(scope="module")
def sand_calibration(tmp_path_factory):
    """`flowodom calibrate manual` on the night runs of calibration-heights (on sand, with a
    reference and wheels): the night curve and the wheels' slip, through the file."""
    logs = sim.simulate_runs("calibration-heights", 5, {"calibration.lightings": ["night"]})
    scales = [runs.run_scale(r.log, build_config(r.log.meta), label=r.name) for r in logs]
    path = tmp_path_factory.mktemp("cal") / "calibration.toml"
    fitted = cal.with_curves(None, runs.fit_manual(scales), runs.fit_wheel_slip(scales))
    cal.write_calibration(path, fitted)
    # The runs' true slip: the simulator's slip ratio weighted by the distance driven.
    true = []
    for r in logs:
        speed = np.linalg.norm(np.gradient(r.truth.position[:, :2], r.truth.t, axis=0), axis=1)
        true.append(np.sum(speed * r.truth.slip_ratio) / np.sum(speed))
    return cal.read_calibration(path), float(np.mean(true))


def test_wheel_slip_from_the_calibration_runs(sand_calibration):
    calibration, true = sand_calibration
    w = calibration.wheels
    assert w is not None and w.runs.size == 10
    # Wheel over true distance, seen through each run's wheel radius errors (0.3 % static and
    # 0.4 % wander per wheel): the mean within its 3 sigma of the true slip.
    assert 0.004 < true < 0.007  # sand's base slip and the terrain's small slopes
    assert abs(w.slip - true) < 3 * w.std
    assert w.std == pytest.approx(np.std(w.runs, ddof=1) / np.sqrt(10))


def test_manual_fit_recovers_the_day_and_night_curves():
    logs = sim.simulate_runs(
        "calibration-heights", seed=0, overrides={"path.start_stop_s": 5, "path.end_stop_s": 5}
    )
    scales = [
        runs.run_scale(
            r.log, build_config(r.log.meta, sets=[f"speed.condition={r.info['lighting']}"])
        )
        for r in logs
    ]
    curves = runs.fit_manual(scales)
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


def _span_errors(res, truth) -> list[float]:
    """Per surface: error of the mean scale over the moving samples on it (a batch fit has no
    time to converge: its scale stands for the whole span; parked, the scale is unused)."""
    tr = res.trajectory
    true = np.interp(tr.t, truth.t, truth.flow_scale)
    surf = np.interp(tr.t, truth.t, truth.surface).round()
    moving = np.interp(tr.t, truth.t, truth.stationary.astype(float)) < 0.5
    errors = []
    for k in np.unique(surf):
        on = moving & (surf == k)
        if on.sum() > 1000:
            errors.append(float(np.mean(tr.extra["scale"][on]) / np.mean(true[on]) - 1))
    return errors


def test_mixed_surfaces_online_scale(mixed):
    online = run(mixed.log, build_config(mixed.log.meta))
    e_online = _late_errors(online, mixed.truth)
    assert len(e_online) >= 3
    assert max(abs(e) for e in e_online) < 0.02


def test_mixed_surfaces_batch_within_one_percent(sand_calibration):
    """Batch calibration with the wheel slip measured on sand, over five drives: every
    surface's scale within 1 %. The wheels' slip differs by surface (0.1-0.6 % base), which
    one terrain's value corrects only partly; the rest is the texture's wander."""
    slip_only = cal.Calibration(wheels=sand_calibration[0].wheels)
    errors, plain = [], []
    for seed in range(5):
        r = sim.simulate("mixed-surfaces", seed=seed, overrides=MIXED)
        cfg = build_config(r.log.meta, sets=["speed.scale=batch"])
        errors += _span_errors(run(r.log, cfg, calibration=slip_only), r.truth)
        plain += _span_errors(run(r.log, cfg), r.truth)
    e, p = np.abs(errors), np.abs(plain)
    assert len(e) >= 18
    assert e.max() < 0.01 and e.mean() < 0.006
    # Without the slip the wheels' over-reading stays in the scale.
    assert p.max() < 0.015 and e.mean() < 0.9 * p.mean()


def test_batch_pieces_follow_the_surfaces_and_their_uncertainty_is_honest():
    """Without base slip (the wheels then read true distance but for slopes and bursts) the
    pieces' reported level uncertainty (the texture's wander between the windows fitted and
    the span they stand for) covers their error."""
    no_slip = {**MIXED, **{f"surface.{s}.slip": 0.0 for s in MIXED["path.surfaces"]}}
    z, span = [], []
    for seed in range(5):
        r = sim.simulate("mixed-surfaces", seed=seed, overrides=no_slip)
        res = run(r.log, build_config(r.log.meta, sets=["speed.scale=batch"]))
        span += _span_errors(res, r.truth)
        changes = r.truth.t[np.flatnonzero(np.diff(r.truth.surface)) + 1]
        segs = res.calibration.segments
        # One piece per surface here, each boundary within a minute of the true change (the
        # texture can carry one surface towards the next, and refused windows read off by a
        # few tenths of a percent).
        assert len(segs) == len(changes) + 1
        np.testing.assert_allclose([s.t_start for s in segs[1:]], changes, atol=60.0)
        moving = ~r.truth.stationary
        for s in segs:
            on = moving & (r.truth.t >= s.t_start) & (r.truth.t < s.t_end)
            c0 = s.curve.coefficients[0]
            rel_std = np.sqrt(s.curve.covariance[0, 0]) / c0
            z.append((c0 / r.truth.flow_scale[on].mean() - 1) / rel_std)
    z = np.asarray(z)
    assert np.abs(span).max() < 0.01
    assert np.sqrt(np.mean(z**2)) < 1.6 and np.abs(z).max() < 3.5


def test_heuristics_refuse_turns_and_slip_and_accept_clean_windows(mixed):
    res = run(mixed.log, build_config(mixed.log.meta))
    w = res.windows
    slip, parked, true = _window_truth(w, mixed.truth)
    clean = ~slip & ~parked
    assert slip.sum() > 100 and clean.sum() > 100
    assert 1.0 - w.accepted[slip].mean() >= 0.95
    assert w.accepted[clean].mean() >= 0.5
    # An accepted window's scale is the true one but for the wheels' slip.
    err = w.column("scale")[w.accepted] / true[w.accepted] - 1
    assert abs(np.median(err)) < 0.01 and np.percentile(np.abs(err), 95) < 0.025


def test_moses_lake_night_distance_with_online_calibration(sand_calibration):
    """The paper's workflow: manual calibration runs on the terrain first (their curve is the
    fallback, their wheel slip corrects the wheels), then online calibration while driving."""
    errors = []
    for seed in (0, 1):
        r = sim.simulate("moses-lake-night", seed=seed, scale=0.5)
        dist = {}
        for method, calib in (("none", None), ("online", None), ("online", sand_calibration[0])):
            cfg = build_config(r.log.meta, sets=[f"speed.scale={method}"])
            tr = run(r.log, cfg, calibration=calib)
            d = np.trapezoid(np.abs(tr.trajectory.speed), tr.trajectory.t)
            dist[method, calib is not None] = abs(d / r.info["distance_m"] - 1)
        assert dist["online", True] <= 0.01
        assert dist["none", False] > 10 * dist["online", True]
        errors.append(dist["online", False] - dist["online", True])
    # Without the slip the wheels' over-reading passes into the scale.
    assert np.mean(errors) > 0.003


def test_fallback_when_driving_at_a_height_without_data():
    over = {"path.heights_m": [0.4, 0.7], "path.length_m": 200.0, "path.stop_every": 3}
    r = sim.simulate("moses-lake-night", seed=2, overrides=over)
    res = run(r.log, build_config(r.log.meta))
    tr = res.trajectory
    src = tr.extra["scale_source"]
    h = tr.extra["height"]
    low = np.median(h[: len(h) // 4])
    at_new = np.abs(h - low) > 0.2
    assert at_new.any()
    # The first samples at the new height have no local points: scale 1, with a warning.
    first = np.flatnonzero(at_new)[:100]
    assert (src[first] == scale.SRC_UNIT).all()
    assert any("used scale 1" in m for m in res.warnings)


def test_batch_scale_uncertainty_includes_the_wheel_slip(sand_calibration):
    """The batch fit learns against the wheels less the calibration file's slip, so that
    slip's standard error is every piece's too. Here half of moses-lake-night (seed 0) with
    the seed-5 sand calibration; on the demo's full run with its own runs' slip (0.50 +- 0.13
    %) the fit is 1.1015 against a true 1.1059: -2.9 sigma on the texture's +- 0.0015 alone,
    -2.1 with the slip's (+- 0.0021); without a slip 1.0961 (-6.5 sigma)."""
    r = sim.simulate("moses-lake-night", seed=0, scale=0.5)
    true = r.info["scale_true"]
    calibration = sand_calibration[0]
    w = calibration.wheels
    with_slip, _ = fit_scale(r.log, calibration=calibration)
    bare, _ = fit_scale(r.log, calibration=cal.Calibration(calibration.curves))
    h = np.array([r.info["sensor_height_m"]])
    c, b = with_slip.segments[0].curve, bare.segments[0].curve
    # The slip's share: its standard error times the level, in quadrature.
    extra = c.std(h)[0] ** 2 - b.std(h)[0] ** 2
    assert extra == pytest.approx((c(h)[0] * w.std) ** 2, rel=0.3)
    assert abs(c(h)[0] - true) < 2.5 * c.std(h)[0]
    # The file's slip takes out the wheels' over-reading: the bare fit is low by about it.
    assert (c(h)[0] - b(h)[0]) / c(h)[0] == pytest.approx(w.slip, abs=2 * w.std)


def test_fit_scale_is_the_fit_a_batch_run_makes(sand_calibration):
    """`fit_scale` (`calibrate batch`) sets the log up as `run` does: from `initial.time_s`
    too, with the same sources, so its fit is the one `run` with `speed.scale = batch` makes
    and applies."""
    r = sim.simulate("moses-lake-night", seed=0, scale=0.25)
    calibration = sand_calibration[0]
    sets = ["initial.time_s=60"]
    fit, first = fit_scale(r.log, sets=sets, calibration=calibration)
    res = run(r.log, sets=[*sets, "speed.scale=batch"], calibration=calibration)
    assert res.calibration is not None and first.trajectory.t[0] >= 60.0
    h = np.array([r.info["sensor_height_m"]])
    for got, made in zip(fit.segments, res.calibration.segments, strict=True):
        assert got.curve(h)[0] == made.curve(h)[0] and got.curve.std(h)[0] == made.curve.std(h)[0]
