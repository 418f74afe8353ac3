"""The fleet commands' pieces without a cluster: configuration fragments and grids, names,
URL inputs, the Monte Carlo consistency statistics and tune's likelihood."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from covariance_oracles import propagate_planar
from flowodom.errors import ConfigError, InputError
from flowodom.fleet import batch, engine, inputs, study
from flowodom.fleet.consistency import Accumulator, summarise
from flowodom.fleet.tune import Model, check_keys, joint_cov


def test_fragments_keep_precedence_and_never_change_a_config() -> None:
    frags = engine.user_fragments((), ["noise.speed_density=0.05", "motion.model=holonomic"])
    meta = {"noise": {"speed_density": 0.01, "gyro_density": 1e-4}}
    cfg = engine.config(meta, frags)
    assert cfg["noise"]["speed_density"] == 0.05  # --set over meta
    assert cfg["noise"]["gyro_density"] == 1e-4
    derived = engine.derive(cfg, engine.EXACT_REFERENCE)
    assert derived["reference"]["sigma_xy_m"] == 0.0
    assert derived is not cfg and cfg["motion"]["model"] == "holonomic"
    with pytest.raises(ConfigError, match="unknown key"):
        engine.check_fragments(engine.user_fragments((), ["noise.bogus=1"]))


def test_grid_is_the_cross_product_with_readable_names() -> None:
    vs = batch.variants(
        ["full", "ins-attitude"], ["speed.scale=none,online", "noise.gyro_density=1e-3"]
    )
    assert [v.name for v in vs] == [
        "speed.scale=none+noise.gyro_density=0.001",
        "speed.scale=online+noise.gyro_density=0.001",
        "ins-attitude+speed.scale=none+noise.gyro_density=0.001",
        "ins-attitude+speed.scale=online+noise.gyro_density=0.001",
    ]
    assert batch.variants(None, [])[0].name == "full"
    with pytest.raises(ConfigError, match="unknown variant"):
        batch.variants(["ins-atitude"], [])
    with pytest.raises(ConfigError, match="expected section.key=v1"):
        engine.parse_grid(["speed.scale"])


def test_log_names_are_unique_and_stable(tmp_path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "a" / "log00").mkdir()
    (tmp_path / "b" / "log00").mkdir()
    (tmp_path / "flight.ulg").write_bytes(b"ULog")
    urls = [
        str(tmp_path / "a" / "log00"),
        str(tmp_path / "b" / "log00"),
        str(tmp_path / "flight.ulg"),
    ]
    assert inputs.log_names(urls) == ["a-log00", "b-log00", "flight"]
    assert inputs.log_names([urls[0], urls[0]]) == ["a-log00-1", "a-log00-2"]
    with pytest.raises(InputError, match="no such file"):
        inputs.sources([str(tmp_path / "missing")])


def test_flatten_makes_one_level_of_floats() -> None:
    flat = engine.flatten({"a": {"b": 1, "c": [2.0, math.nan]}, "ok": True, "s": "x"})
    assert flat == {"a.b": 1.0, "a.c.0": 2.0, "a.c.1": None, "ok": True, "s": "x"}


def test_urls_are_fetched_and_hashed_like_the_files(tmp_path) -> None:
    fsspec = pytest.importorskip("fsspec")
    fs = fsspec.filesystem("memory")
    fs.pipe("/fleet-test/log/imu.csv", b"t,gx\n0,1\n")
    fs.pipe("/fleet-test/log/flow.csv", b"t,vx\n0,2\n")
    local = tmp_path / "log"
    local.mkdir()
    (local / "imu.csv").write_bytes(b"t,gx\n0,1\n")
    (local / "flow.csv").write_bytes(b"t,vx\n0,2\n")
    with engine.fetched("memory://fleet-test/log") as p:
        assert sorted(f.name for f in p.iterdir()) == ["flow.csv", "imu.csv"]
        assert engine.content_hash(p) == engine.content_hash(local)
    assert not p.exists()  # the copy is gone
    with pytest.raises(InputError, match="cannot fetch"):
        with engine.fetched("memory://fleet-test/nothing-here"):
            pass


def test_seeds() -> None:
    assert study.parse_seeds("0-3,7,2") == [0, 1, 2, 3, 7]
    with pytest.raises(ConfigError):
        study.parse_seeds("5-2")


def _runs(scale: float, n_runs: int, rng: np.random.Generator) -> Accumulator:
    """Runs whose errors are Gaussian with sigma growing as sqrt(t), scaled by `scale`."""
    acc = Accumulator(step_s=1.0)
    t = np.arange(50) + 1.0
    sigma = 0.1 * np.sqrt(t)
    for _ in range(n_runs):
        e = scale * sigma[:, None] * rng.standard_normal((len(t), 3))
        s = {"dof": 3, "nees": np.sum((e / sigma[:, None]) ** 2, axis=1).tolist()}
        for i, a in enumerate(("east", "north", "heading")):
            s[f"{a}_error"] = e[:, i].tolist()
            s[f"{a}_sigma"] = sigma.tolist()
        acc.add(s, {"distance_m_per_sqrt_h": 1.0 + 0.1 * rng.standard_normal()})
    return acc


def test_average_nees_bounds_and_verdicts() -> None:
    rng = np.random.default_rng(1)
    good = summarise(_runs(1.0, 40, rng))
    lo, hi = good["bounds"]
    assert lo[0] == pytest.approx(stats.chi2.ppf(0.025, 120) / 40, rel=1e-9)
    assert hi[0] == pytest.approx(stats.chi2.ppf(0.975, 120) / 40, rel=1e-9)
    assert good["verdict"] == "consistent"
    assert good["fraction_of_times"]["inside"] >= 0.85  # 95 % expected, times independent
    assert good["axes"]["east"]["overall_inside_3sigma"] == pytest.approx(0.9973, abs=0.005)
    rate = good["drift_rates"]["distance_m_per_sqrt_h"]
    assert rate["ci95"][0] < 1.0 < rate["ci95"][1]
    # Halved sigmas: the errors are twice what is predicted, NEES four times dof.
    bad = summarise(_runs(2.0, 40, rng))
    assert bad["verdict"] == "optimistic" and bad["fraction_of_times"]["above"] == 1.0
    assert np.mean(bad["average_nees"]) == pytest.approx(12.0, rel=0.05)
    assert summarise(_runs(0.5, 40, rng))["verdict"] == "pessimistic"


def test_joint_covariance_matches_a_monte_carlo_of_eq_6() -> None:
    """Errors of a planar dead reckoning driven by white speed and gyro noise: the empirical
    covariance between times j < k is joint_cov's Phi_kj P_j."""
    rng = np.random.default_rng(2)
    dt, steps, speed, rate = 0.5, 80, 1.0, 0.04
    sv, sw = 0.05, 0.01
    n = 20000
    p = np.diag([1e-4, 1e-4, 1e-5])
    x = rng.multivariate_normal(np.zeros(3), p, n)
    yaw, pos = 0.0, np.zeros(2)
    keep = [0, 20, 45, 80]
    ps, xs, xy = [], [], []
    for k in range(steps + 1):
        if k in keep:
            ps.append(p.copy())
            xs.append(x.copy())
            xy.append(pos.copy())
        if k == steps:
            break
        c, s = math.cos(yaw), math.sin(yaw)
        nv = rng.standard_normal(n) * sv / math.sqrt(dt)
        w = rng.standard_normal(n) * sw * math.sqrt(dt)  # the step's heading noise
        # Its integral over the step (mean w dt / 2, variance sw^2 dt^3 / 3 in all).
        iw = w * dt / 2 + rng.standard_normal(n) * sw * math.sqrt(dt**3 / 12)
        # The error one step later (eq. 6): a heading error turns the step.
        x[:, 0] += -s * speed * (dt * x[:, 2] + iw) + c * nv * dt
        x[:, 1] += c * speed * (dt * x[:, 2] + iw) + s * nv * dt
        x[:, 2] += w
        p = propagate_planar(p, speed, yaw, dt, sv, sw)
        pos += speed * dt * np.array([c, s])
        yaw += rate * dt
    sigma = joint_cov(np.array(ps), np.array(xy), (0.0, 0.0, 0.0), 3)
    stacked = np.concatenate(xs, axis=1)
    emp = stacked.T @ stacked / n
    scale = np.sqrt(np.outer(np.diag(sigma), np.diag(sigma)))
    assert np.max(np.abs(emp - sigma) / scale) < 0.03  # 20000 samples: ~0.01 per entry


def test_likelihood_recovers_variances_of_a_linear_model() -> None:
    """Errors drawn from Sigma(q) = R + q1 A1 + q2 A2 (random walks in two directions): the
    fit from a wrong start finds q within its statistical error."""
    rng = np.random.default_rng(3)
    k = 15
    t = np.arange(1, k + 1, dtype=np.float64)
    walk = np.minimum.outer(t, t)  # Cov of a unit random walk at times t
    a1 = np.kron(walk, np.diag([1.0, 0.0]))
    a2 = np.kron(walk**1.5, np.diag([0.2, 1.0]))
    rest = 1e-3 * np.eye(2 * k)
    true = np.array([0.04, 0.01])
    sig = rest + true[0] * a1 + true[1] * a2
    q0 = np.array([0.5, 0.5])
    probes = []
    for _ in range(100):
        e = rng.multivariate_normal(np.zeros(2 * k), sig).reshape(k, 2)
        s0 = rest + q0[0] * a1 + q0[1] * a2
        probes.append(
            {"values": np.sqrt(q0).tolist(), "e": e.tolist(), "S": s0.tolist(), "A": [a1, a2]}
        )
    q = Model.of(probes).fit()
    assert q == pytest.approx(true, rel=0.08)


def test_errors_that_are_no_random_walk_are_fitted_per_time() -> None:
    """Errors that grow and shrink again (a scale error on a flight that returns): the joint
    likelihood wants large increments, so its q leaves the errors far inside their predicted
    variance; the per-time fit is the analytic mean of e_k^2 / k for Sigma_kk = q k."""
    k = 20
    t = np.arange(1, k + 1, dtype=np.float64)
    walk = np.minimum.outer(t, t)
    e = (0.3 * np.sin(t * 1.3))[:, None]  # out and back, every few samples
    probe = {"values": [1.0], "e": e.tolist(), "S": walk.tolist(), "A": [walk]}
    model = Model.of([probe])
    joint = model.fit()
    assert model.dof == 1.0 and model.mean_nees(joint) < model.dof / 2.0
    per_time = model.per_time().fit()
    assert per_time[0] == pytest.approx(np.mean(e[:, 0] ** 2 / t), rel=1e-4)
    assert model.mean_nees(per_time) == pytest.approx(1.0, rel=1e-4)


def test_tune_keys_are_numbers() -> None:
    assert check_keys(["noise.speed_density"]) == [("noise", "speed_density")]
    with pytest.raises(ConfigError, match="not a numeric"):
        check_keys(["motion.model"])


def test_a_refitted_calibration_is_a_new_task_input(tmp_path) -> None:
    """The calibration a task's --set names, and the ones shipped with flowodom, are hashed
    by content: a refitted file (same name) makes a different task hash, so a resumed batch
    runs it again; an unchanged one the same."""
    from flowodom.calibration import Calibration, fit_curve, write_calibration

    path = tmp_path / "cal.toml"
    write_calibration(path, Calibration({"day": fit_curve([0.2, 0.3, 0.4], [1.0, 1.1, 1.2])}))
    frags = engine.user_fragments(sets=[f"speed.calibration='{path}'"])
    first = engine.calibrations_digest(frags)
    assert first == engine.calibrations_digest(frags)
    assert len(first) == 2  # the file and the built-in Flow deck curve
    write_calibration(path, Calibration({"day": fit_curve([0.2, 0.3, 0.4], [1.0, 1.1, 1.3])}))
    assert engine.calibrations_digest(frags) != first
    assert engine.task_hash(first) != engine.task_hash(engine.calibrations_digest(frags))
    assert len(engine.calibrations_digest([])) == 1
    # Named by the log's own meta.toml: hashed too, and a refit changes it.
    meta = {"speed": {"calibration": str(path)}}
    before = engine.calibrations_digest([], meta)
    write_calibration(path, Calibration({"day": fit_curve([0.2, 0.3, 0.4], [1.0, 1.2, 1.3])}))
    assert engine.calibrations_digest([], meta) != before
    # A name that is no file (a directory, a typo) is hashed by its name, never walked: the
    # run says what is wrong, or the variant never reads it.
    for bad in (str(tmp_path), str(tmp_path / "missing.toml")):
        frag = engine.user_fragments(sets=[f"speed.calibration='{bad}'"])
        assert engine.calibrations_digest(frag)[-1] == f"not a file: {bad}"


def test_a_log_dirs_meta_is_read_alone_for_the_hash(tmp_path) -> None:
    """`inputs.meta`: a log directory's meta.toml without reading its tables; None for a
    recording or a meta.toml the run will refuse (the run gives the error)."""
    d = tmp_path / "log"
    d.mkdir()
    assert inputs.meta(d) is None
    (d / "meta.toml").write_text('[speed]\ncalibration = "cal.toml"\n')
    assert inputs.meta(d) == {"speed": {"calibration": "cal.toml"}}
    (d / "meta.toml").write_text("[speed\n")
    assert inputs.meta(d) is None


def test_box_names_are_numbered_with_a_key_when_they_would_overlap() -> None:
    from flowodom.fleet.summary import PANEL_LABEL_CHARS, box_key, box_labels

    short = ["full", "ins-attitude"]
    assert box_labels(short) == short and box_key(short) == ""
    long = ["full", "x" * PANEL_LABEL_CHARS + "<b>"]
    assert box_labels(long) == ["1", "2"]
    key = box_key(long)
    assert key.index("<li>full</li>") < key.index("&lt;b&gt;")
    many = ["full", "ins-attitude", "scale-online", "scale-batch", "no-gyro-bias"]
    assert box_labels(many) == ["1", "2", "3", "4", "5"]  # 5 x 12 characters


def test_the_summary_shows_inside_3_sigma_in_percent(tmp_path) -> None:
    """As `evaluate` prints it: a fleet where 0.95 and 1.0 of the times were inside."""
    from flowodom.fleet.summary import write_batch_summary

    rows = [
        {"log": f"l{i}", "variant": "full", "status": "ok", "errors.east.fraction_inside_3sigma": f}
        for i, f in enumerate([0.95, 1.0])
    ]
    text = write_batch_summary(rows, [], tmp_path / "summary.html").read_text()
    assert "<td>east inside 3 sigma (%)</td><td>full</td><td>2</td><td>97.5</td>" in text


def test_the_nees_panel_labels_its_log_axis_with_plain_numbers() -> None:
    """The NEES panel's ticks: the log axis's default choice of labels (decades across a
    wide range, some minor ticks across a narrow one), each the plain number at its tick."""
    from flowodom.fleet.summary import box_plots

    def labels(nees: list[float]) -> dict[float, str]:
        rows = [{"variant": "full", "errors.nees.mean": v} for v in nees]
        fig = box_plots(rows, ["full"])
        assert fig is not None
        fig.draw_without_rendering()
        ax = fig.axes[0]
        ticks = [*ax.yaxis.get_major_ticks(), *ax.yaxis.get_minor_ticks()]
        lo, hi = ax.get_ylim()
        return {
            t.get_loc(): t.label1.get_text()
            for t in ticks
            if lo <= t.get_loc() <= hi and t.label1.get_text()
        }

    wide = labels([0.05, 0.3, 2.0, 30.0, 110.0])
    assert wide == {0.1: "0.1", 1.0: "1", 10.0: "10", 100.0: "100"}
    huge = labels([2e-6, 1.0, 3e6])
    assert {1e-6: "1e-6", 1.0: "1", 1e6: "1e6"}.items() <= huge.items()
    narrow = labels([0.95, 1.7, 2.6, 4.5, 6.0])
    assert {1.0: "1", 2.0: "2", 3.0: "3"}.items() <= narrow.items()
    assert all(float(text) == pytest.approx(loc) for loc, text in narrow.items())


def test_the_report_and_study_nees_figures_label_their_log_axes_with_plain_numbers() -> None:
    from flowodom import plots
    from flowodom.fleet.report_study import nees_figure

    t = np.linspace(0.0, 100.0, 50)
    values = 3.0 * np.exp(np.sin(t / 10.0))
    report = plots.nees(t, values, 3, 3.2, (2.5, 3.6), (0.2, 9.3))
    runs = {"t_s": list(t), "bounds": [[2.0] * 50, [4.2] * 50], "runs": 20, "dof": 3}
    study = nees_figure({"default": {**runs, "average_nees": list(values)}})
    for fig in (report, study):
        fig.draw_without_rendering()
        ax = fig.axes[0]
        ticks = [*ax.yaxis.get_major_ticks(), *ax.yaxis.get_minor_ticks()]
        shown = [(t.get_loc(), t.label1.get_text()) for t in ticks if t.label1.get_text()]
        assert shown and all(float(text) == pytest.approx(loc) for loc, text in shown)


@pytest.mark.parametrize("cached", [True, False])
def test_the_client_compiles_the_kernel_only_without_a_cache(monkeypatch, cached: bool) -> None:  # type: ignore[no-untyped-def]
    """A fresh install: the client says so and compiles once, so that workers starting
    together load the cache instead of each compiling; with a cache it leaves the loading to
    the workers."""
    from flowodom import _kernel
    from flowodom.estimator import odometry
    from flowodom.fleet import cluster

    calls: list[str] = []
    monkeypatch.setattr(_kernel, "cached", lambda: cached)
    monkeypatch.setattr(odometry, "preload", lambda: calls.append("compiled"))
    cluster._warm_kernel(calls.append)
    assert calls == ([] if cached else [_kernel.COMPILE_NOTICE, "compiled"])
