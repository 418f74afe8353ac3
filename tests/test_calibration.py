"""Velocity scale calibration (paper section 2.3) on exact synthetic logs: analytic results and
independent computations."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace

import numpy as np
import pytest

from flowodom import Odometer, run
from flowodom import calibration as cal
from flowodom import state as S
from flowodom.calibrate import runs
from flowodom.calibration import batch as cbatch
from flowodom.calibration import online, scale
from flowodom.config import build_config
from flowodom.errors import ConfigError, InputError
from flowodom.estimator.params import make_params
from flowodom.log import FlowStream, ImuStream, Log, StationaryStream, WheelStream
from synth import feed

G = 9.80665
TRACK = 0.7
# Every section 2.2 switch off, so the attitude is the plain gyro integration.
PLAIN = [
    "attitude.remove_planet_rate=false",
    "attitude.estimate_gyro_bias=false",
    "attitude.gravity_tilt=false",
    "attitude.clamp_rate_when_stationary=false",
    "stationary.source=log",
    "initial.attitude=config",
    "noise.gyro_offset_sigma=0",  # the synthetic gyro is exact: no offset to guess
]


@dataclass
class Seg:
    """A stretch of driving: duration s, speed m/s, yaw rate rad/s, sensor height m, per-wheel
    speed multipliers (slip), parked flag, flow quality."""

    duration: float
    speed: float = 0.5
    yaw_rate: float = 0.0
    height: float = 0.3
    wheels: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    parked: bool = False
    quality: float = 1.0


def drive(segs: list[Seg], scale=lambda h: np.full_like(h, 1.1)) -> Log:
    """IMU 100 Hz, flow 50 Hz (scaled by `scale(h)`), four skid-steer wheels 20 Hz, exact."""
    t_end = sum(s.duration for s in segs)
    bounds = np.cumsum([0.0] + [s.duration for s in segs])

    def per(t: np.ndarray, f) -> np.ndarray:
        i = np.clip(np.searchsorted(bounds, t, side="right") - 1, 0, len(segs) - 1)
        return np.array([f(segs[k]) for k in i], dtype=float)

    ti = np.arange(0.0, t_end, 0.01)
    gyro = np.zeros((len(ti), 3))
    gyro[:, 2] = per(ti, lambda s: s.yaw_rate)
    accel = np.tile([0.0, 0.0, G], (len(ti), 1))
    tf = np.arange(0.004, t_end, 0.02)
    h = per(tf, lambda s: s.height)
    v = per(tf, lambda s: 0.0 if s.parked else s.speed)
    flow = np.column_stack([scale(h) * v, np.zeros_like(v)])
    q = per(tf, lambda s: s.quality)
    tw = np.arange(0.007, t_end, 0.05)
    vw = per(tw, lambda s: 0.0 if s.parked else s.speed)
    wz = per(tw, lambda s: s.yaw_rate)
    mult = np.array(
        [
            segs[k].wheels
            for k in np.clip(np.searchsorted(bounds, tw, "right") - 1, 0, len(segs) - 1)
        ]
    )
    side = np.column_stack([vw - wz * TRACK / 2, vw + wz * TRACK / 2])
    wheels = side[:, [0, 1, 0, 1]] * mult
    ts = np.array([0.0] + list(bounds[1:-1]))
    parked = np.array([s.parked for s in segs])
    return Log(
        ImuStream(ti, gyro, accel),
        FlowStream(tf, flow, h, q),
        WheelStream(tw, wheels, ("fl", "fr", "rl", "rr")),
        StationaryStream(ts, parked),
    ).validate()


def config(*sets: str) -> dict:
    return build_config(None, sets=[*PLAIN, *sets])


def test_online_learns_the_scale_and_dead_reckons_the_true_distance():
    log = drive([Seg(60.0)])
    res = run(log, config())
    tr = res.trajectory
    w = res.windows
    assert len(w) == 19 and w.accepted.all()
    np.testing.assert_allclose(w.column("scale"), 1.1, rtol=1e-9)
    np.testing.assert_allclose(w.column("height"), 0.3, rtol=1e-12)
    online = tr.extra["scale_source"] == scale.SRC_ONLINE
    # min_points = 3 kernel-weighted points, counted at the 1 cm bin centres 0.5 cm away
    # (weight exp(-0.5 (0.5 / 5)^2) < 1 each): learned at the fourth window's end (t = 12 s).
    first = tr.t[np.argmax(online)]
    assert 12.0 <= first < 12.1 and online[tr.t >= 12.1].all()
    np.testing.assert_allclose(tr.extra["scale"][online], 1.1, rtol=1e-9)
    np.testing.assert_allclose(tr.speed[online], 0.5, rtol=1e-9)
    assert tr.extra["scale_std"][online].max() < 1e-6
    # Until then scale 1, and the user is told.
    assert (tr.extra["scale_source"][tr.t < 12.0] == scale.SRC_UNIT).all()
    assert len(res.warnings) == 1 and "used scale 1" in res.warnings[0]
    np.testing.assert_allclose(tr.speed[tr.t < 12.0], 0.55, rtol=1e-9)


def test_streaming_equals_batch():
    log = drive([Seg(20.0), Seg(6.0, yaw_rate=0.2), Seg(10.0, height=0.5), Seg(5.0, parked=True)])
    cfg = config()
    batch = run(log, cfg)
    odo = Odometer(cfg, history=None)
    feed(odo, log)
    s = odo.trajectory()
    b = batch.trajectory
    for name in ("scale", "scale_std", "scale_source"):
        np.testing.assert_allclose(s.extra[name], b.extra[name], rtol=0, atol=1e-9)
    np.testing.assert_allclose(s.position, b.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s.cov_upper, b.cov_upper, rtol=0, atol=1e-9)
    np.testing.assert_allclose(odo.windows.records, batch.windows.records, rtol=0, atol=1e-9)
    assert odo.warnings == batch.warnings


def test_each_heuristic_refuses_its_window():
    segs = [
        Seg(9.0),  # clean: accepted
        Seg(9.0, yaw_rate=0.02, wheels=(1.0, 1.0, 1.0, 1.0)),  # a gentle arc: yaw rate
        Seg(9.0, wheels=(1.0, 1.0, 1.25, 1.0)),  # one wheel slips: disagreement
        Seg(9.0, speed=0.01),  # creeping: below the noise floor
        Seg(9.0, parked=True),  # parked
        Seg(9.0, quality=0.2),  # poor tracking
        Seg(9.0, speed=-0.5, wheels=(1.0, -1.0, 1.0, 1.0)),  # a wheel the other way
        Seg(9.0),
    ]
    res = run(drive(segs), config("online.min_quality=0.5"))
    w = res.windows
    expect = [
        "accepted",
        "yaw rate",
        "wheel speeds disagree",
        "below noise floor",
        "stationary",
        "flow quality",
        "wheels disagree on direction",
        "accepted",
    ]
    mid = 0.5 * (w.column("t_start") + w.column("t_end"))
    for k, reason in enumerate(expect):
        # The window wholly inside segment k (3 windows per 9 s segment; the middle one).
        i = int(np.flatnonzero((mid > 9 * k + 3) & (mid < 9 * k + 6))[0])
        assert w.reasons[i] == reason, (k, w.reasons[i])


def _points_state(points: list[tuple[float, float]], *sets: str):
    cfg = config(*sets)
    prm = make_params(cfg)
    st = np.zeros(S.SIZE)
    for h, s in points:
        online._learn(st, prm, h, s)
    return st, prm


def test_local_fit_equals_weighted_least_squares():
    rng = np.random.default_rng(1)
    # One point per 1 cm bin, so each bin's mean height is the point's own.
    h = 0.2 + 0.01 * np.arange(20) + 0.003
    s = 1.0 + 0.4 * (h - 0.3) + 0.01 * rng.standard_normal(h.size)
    st, prm = _points_state(list(zip(h, s, strict=True)))
    bw = 0.05
    for h0 in (0.25, 0.31, 0.38):
        a, var, count = online.local_fit(st, prm, h0)
        k = np.exp(-0.5 * ((h - h0) / bw) ** 2)
        x = np.column_stack([np.ones_like(h), h - h0])
        xtx = x.T @ (k[:, None] * x) + np.diag([0.0, k.sum() * (online.RIDGE * bw) ** 2])
        coef = np.linalg.solve(xtx, x.T @ (k * s))
        assert a == pytest.approx(coef[0], abs=1e-12)
        assert count == pytest.approx(k.sum(), rel=1e-12)
        r = s - x @ coef
        neff = k.sum() ** 2 / (k**2).sum()
        sigma2 = (k * r * r).sum() / k.sum() * neff / (neff - 2)
        expect = sigma2 * np.linalg.inv(xtx)[0, 0] * (k**2).sum() / k.sum()
        assert var == pytest.approx(expect, rel=1e-9)


def test_forgetting_weighs_points_by_their_age():
    # Ten points at scale 1.0, then 60 s of moving time, then ten at 1.1: constant fit at one
    # height is the weighted mean with weights exp(-age / memory).
    st, prm = _points_state([(0.3, 1.0)] * 10, "online.memory_s=30")
    online._forget(st, prm, 60.0)
    for _ in range(10):
        online._learn(st, prm, 0.3, 1.1)
    a, _, count = online.local_fit(st, prm, 0.3)
    lam = math.exp(-2.0)
    assert a == pytest.approx((10 * lam * 1.0 + 10 * 1.1) / (10 * lam + 10), rel=1e-12)
    assert count == pytest.approx(20.0)


def test_fallback_to_the_manual_curve_and_to_one_at_an_unseen_height():
    log = drive([Seg(30.0, height=0.3), Seg(30.0, height=0.6)])
    res = run(log, config())
    tr = res.trajectory
    # New height from t = 30 s; its own points are enough from the fourth window on (42 s).
    high = (tr.t > 30.0) & (tr.t < 42.0)
    assert (tr.extra["scale_source"][high] == scale.SRC_UNIT).all()
    assert any("used scale 1" in m for m in res.warnings)
    manual = cal.Calibration({"day": cal.fit_curve([0.3, 0.6, 0.9], [1.0, 1.2, 1.4])})
    res = run(log, config(), calibration=manual)
    tr = res.trajectory
    np.testing.assert_allclose(tr.extra["scale"][high], 1.2, rtol=1e-9)
    assert (tr.extra["scale_source"][high] == scale.SRC_MANUAL).all()
    assert any("fell back to the manual curve" in m for m in res.warnings)
    # At the learned height the online scale holds (1.1, not the manual 1.0).
    mid = (tr.t > 12.0) & (tr.t < 29.0)
    np.testing.assert_allclose(tr.extra["scale"][mid], 1.1, rtol=1e-9)


def test_manual_scale_and_its_covariance():
    # A constant curve s = 1.25 with known variance: speed = flow / s, and the along-track
    # variance is sigma_V^2 t plus the Gauss-Markov scale error's integral, stationary from the
    # start: V^2 var(s) / s^2 2 tau^2 (t / tau - 1 + exp(-t / tau)).
    curve = cal.ScaleCurve(
        np.array([1.25, 0.0, 0.0]),
        np.diag([1e-4, 0.0, 0.0]),
        0.01,
        (0.2, 0.4),
        np.array([0.2, 0.4]),
        np.array([1.25, 1.25]),
    )
    log = drive([Seg(30.0)], scale=lambda h: np.full_like(h, 1.25))
    sets = ("speed.scale=manual", "speed.scale_correlation_s=20", "noise.speed_density=0.01")
    res = run(log, config(*sets), calibration=cal.Calibration({"day": curve}))
    tr = res.trajectory
    np.testing.assert_allclose(tr.speed, 0.5, rtol=1e-12)
    var_s = 1e-4 + 0.01**2
    pxx = tr.cov_entry("x", "x")
    moving = tr.speed > 0.0
    t = tr.t[moving] - tr.t[moving][0]
    tau = 20.0
    gm = 2 * tau**2 * (t / tau - 1 + np.exp(-t / tau))
    want = 0.01**2 * t + var_s / 1.25**2 * 0.5**2 * gm
    growth = pxx[moving] - pxx[moving][0]
    # First order in dt / tau (0.01 s / 20 s): the discrete step's only approximation.
    np.testing.assert_allclose(growth[100:], want[100:], rtol=2e-3)
    np.testing.assert_allclose(tr.extra["scale_std"], math.sqrt(var_s), rtol=1e-12)
    assert res.warnings == ()


def test_clamp_when_stationary_and_wheel_speed_source():
    log = drive([Seg(10.0), Seg(10.0, parked=True), Seg(10.0, speed=0.3)])
    # The flow reports motion while parked (a bias b of eq. 8): clamped to zero.
    biased = Log(
        log.imu,
        FlowStream(log.flow.t, log.flow.v + [0.01, 0.0], log.flow.height, log.flow.quality),
        log.wheels,
        log.stationary,
    )
    tr = run(biased, config("speed.scale=none")).trajectory
    parked = (tr.t > 10.0) & (tr.t < 20.0)
    assert np.all(tr.speed[parked] == 0.0)
    assert np.ptp(tr.position[parked, 0]) == 0.0
    free = run(biased, config("speed.scale=none", "speed.clamp_when_stationary=false"))
    assert free.trajectory.speed[parked] == pytest.approx(0.01)
    wheels = run(log, config("speed.source=wheels")).trajectory
    expect = np.array([log.wheels.speed[log.wheels.t <= t][-1].mean() for t in wheels.t[5:]])
    expect[parked[5:]] = 0.0  # clamped while parked, whatever the source
    np.testing.assert_allclose(wheels.speed[5:], expect, rtol=1e-12)
    assert (wheels.extra["scale_source"] == scale.SRC_WHEELS).all()


def test_wheel_slip_divides_the_wheel_speed_and_the_config_overrides_the_file():
    log = drive([Seg(10.0), Seg(10.0, speed=0.3)])
    plain = run(log, config("speed.source=wheels")).trajectory
    slip_file = cal.Calibration(wheels=cal.WheelSlip(0.02, 0.001, np.array([0.02])))
    slipped = run(log, config("speed.source=wheels"), calibration=slip_file)
    np.testing.assert_allclose(slipped.trajectory.speed, plain.speed / 1.02, rtol=1e-12)
    forced = run(log, config("speed.source=wheels", "wheels.slip=0.05"), calibration=slip_file)
    np.testing.assert_allclose(forced.trajectory.speed, plain.speed / 1.05, rtol=1e-12)
    # The online fit compares the flow (scale 1.1 here) with the wheels' ground speed: a
    # declared slip of 2 % says the ground moved 2 % less than these exact wheels turned.
    learned = run(log, config("wheels.slip=0.02")).trajectory
    naive = run(log, config()).trajectory
    moving = learned.t > 15.0
    assert np.median(naive.extra["scale"][moving]) == pytest.approx(1.1, rel=1e-9)
    assert np.median(learned.extra["scale"][moving]) == pytest.approx(1.1 * 1.02, rel=1e-9)
    with pytest.raises(ConfigError, match="wheels.slip = -1.5 is outside"):
        run(log, config("wheels.slip=-1.5"))


def test_wheel_slip_leaves_out_implausible_runs():
    def run(label: str, wheel: float) -> runs.RunScale:
        return runs.RunScale(label, "day", 0.3, 1.0, 10.0, 10.0, wheel)

    w = runs.fit_wheel_slip([run("a", 10.1), run("b", 10.05), run("dead", 0.0), run("n", np.nan)])
    assert w is not None and w.labels == ("a", "b") and w.left_out == ("dead",)
    assert w.slip == pytest.approx(0.0075) and w.std == pytest.approx(0.0025)
    assert runs.fit_wheel_slip([run("dead", 0.0)]) is None


def test_fit_curve_matches_numpy_polyfit():
    rng = np.random.default_rng(2)
    h = np.repeat([0.2, 0.3, 0.4, 0.5, 0.6], 3)
    s = 0.9 + 0.4 * h - 0.3 * h**2 + 0.005 * rng.standard_normal(h.size)
    c = cal.fit_curve(h, s)
    p, cov = np.polyfit(h, s, 2, cov=True)
    np.testing.assert_allclose(c.coefficients, p[::-1], rtol=1e-9)
    np.testing.assert_allclose(c.covariance, cov[::-1, ::-1], rtol=1e-7)
    np.testing.assert_allclose(c.residuals, s - np.polyval(p, h), atol=1e-12)
    # Two distinct heights support a line at most.
    line = cal.fit_curve([0.2, 0.2, 0.4, 0.4], [1.0, 1.02, 1.1, 1.12])
    assert line.coefficients[2] == 0.0 and line.coefficients[1] == pytest.approx(0.5)


def test_calibration_file_round_trip(tmp_path):
    c = cal.fit_curve([0.2, 0.3, 0.4, 0.5], [1.0, 1.05, 1.07, 1.08], ["a", "b", "c", "d"])
    seg = cal.Segment(-math.inf, 100.0, cal.fit_curve([0.3, 0.3, 0.3], [1.0, 1.01, 1.02]))
    slip = cal.WheelSlip(0.011, 0.002, np.array([0.01, 0.012]), ("a", "b"))
    cal.write_calibration(tmp_path / "c.toml", cal.Calibration({"night": c}, (seg,), wheels=slip))
    back = cal.read_calibration(tmp_path / "c.toml")
    assert back.wheels is not None and back.wheels.slip == 0.011 and back.wheels.std == 0.002
    np.testing.assert_array_equal(back.wheels.runs, slip.runs)
    np.testing.assert_allclose(back.curve("night").coefficients, c.coefficients, rtol=1e-15)
    np.testing.assert_allclose(back.curve("night").covariance, c.covariance, rtol=1e-15)
    assert back.curve("night").labels == ("a", "b", "c", "d")
    assert back.segments[0].t_start == -math.inf and back.segments[0].t_end == 100.0
    assert back.segments[0].trusted
    untrusted = cal.Calibration({"night": c}, (cal.Segment(0.0, 5.0, seg.curve, False),))
    cal.write_calibration(tmp_path / "u.toml", untrusted)
    assert not cal.read_calibration(tmp_path / "u.toml").segments[0].trusted
    text = (tmp_path / "u.toml").read_text().replace("trusted = false", 'trusted = "no"')
    (tmp_path / "u.toml").write_text(text)
    with pytest.raises(InputError, match="trusted must be true or false"):
        cal.read_calibration(tmp_path / "u.toml")
    with pytest.raises(InputError, match="no curve for speed.condition = 'day'"):
        back.curve("day")


def test_the_built_in_flow_deck_calibration_is_its_points_fit():
    """`flowodom:crazyflie-flowdeck` is read like a file: a falling s(r) whose points are 14
    flights' windows, centred on the curve, and whose residual std is the scatter of the
    flights' median residuals (what a new flight's scale errs by, recomputed here)."""
    assert "crazyflie-flowdeck" in cal.builtin_calibrations()
    c = cal.read_calibration("flowodom:crazyflie-flowdeck").curve("default")
    assert c.variable == "rate" and c.coefficients[1] < 0.0
    r = np.linspace(*c.height_range, 9)
    assert np.all(np.diff(c(r)) < 0.0) and 0.6 < c(r).min() < c(r).max() < 1.05
    labels = np.array(c.labels)
    assert len(set(c.labels)) == 14 and labels.size == c.heights.size
    medians = [np.median(c.residuals[labels == name]) for name in sorted(set(c.labels))]
    assert abs(np.median(c.residuals)) < 0.01
    assert c.residual_std == pytest.approx(np.std(medians, ddof=1), rel=1e-9)
    with pytest.raises(InputError, match="no such built-in calibration.*flowodom:crazyflie"):
        cal.read_calibration("flowodom:nothing")
    assert cal.calibration_file("cal/flowodom.toml").name == "flowodom.toml"


def _windows(t0: np.ndarray, scale: np.ndarray, reason: np.ndarray, height=0.3) -> online.Windows:
    """Window records at start times t0 (3 s long) with these scales and reasons."""
    rec = np.zeros((len(t0), len(S.WINDOW_COLUMNS)))
    rec[:, 0], rec[:, 1], rec[:, 2], rec[:, 5] = t0, t0 + 3.0, height, scale
    rec[:, 6] = reason == online.R_OK
    rec[:, 7] = reason
    return online.Windows(rec)


def test_batch_fit_splits_where_the_scale_changes():
    rng = np.random.default_rng(3)
    n = 40
    scale = np.where(np.arange(n) < 25, 1.0, 1.06) + 0.002 * rng.standard_normal(n)
    fit = cal.fit_batch(_windows(np.arange(n) * 3.0, scale, np.zeros(n)), "day", 0.05)
    assert len(fit.segments) == 2
    assert fit.segments[1].t_start == 75.0
    assert fit.segments[0].curve.coefficients[0] == pytest.approx(1.0, abs=0.002)
    assert fit.segments[1].curve.coefficients[0] == pytest.approx(1.06, abs=0.002)


def test_batch_fit_finds_a_surface_seen_only_in_refused_windows():
    """Accepted windows on 1.00, then turns only (refused) on 1.05 after a parked gap, then
    accepted windows back on 1.00: three pieces, the middle one untrusted and fitted to the
    turns, with their offset from the accepted windows elsewhere (-0.004 here, measured in the
    two other pieces) in its variance; parked windows are ignored."""
    rng = np.random.default_rng(5)
    t0 = np.arange(120) * 3.0
    piece = np.repeat([0, 1, 2], 40)
    turn = (np.arange(120) % 4 == 0) | (piece == 1)
    reason = np.where(turn, online.R_WHEELS, online.R_OK).astype(float)
    reason[38:42] = online.R_STATIONARY
    scale = np.where(piece == 1, 1.05, 1.0) + 0.002 * rng.standard_normal(120)
    scale[turn] -= 0.004  # turns read a little low
    scale[38:42] = 7.0  # parked: flow over wheel noise
    fit = cal.fit_batch(_windows(t0, scale, reason), "day", 0.05)
    segs = fit.segments
    assert [s.trusted for s in segs] == [True, False, True]
    # The change is in the middle of the parked gap (last window before ends at 114 s).
    assert segs[1].t_start == pytest.approx(0.5 * (114.0 + 126.0))
    assert segs[1].t_end == 240.0 and segs[2].t_start == 240.0
    assert segs[0].curve.coefficients[0] == pytest.approx(1.0, abs=0.002)
    assert segs[1].curve.coefficients[0] == pytest.approx(1.046, abs=0.0015)
    # The offset counts into the untrusted level's variance: about its size, not the 2 %
    # assumed when no piece of the log has both kinds of windows.
    assert 0.0035 < np.sqrt(segs[1].curve.covariance[0, 0]) < 0.006
    assert fit.curve("day").heights.size == (~turn & (reason == online.R_OK)).sum()


def test_batch_fit_takes_a_burst_for_no_surface():
    """Three windows of a slip burst (6, 16 and 6 % low) inside steady driving: pulled to
    their neighbours' median they make no piece of their own (without that, every one of
    these drives splits in three), and the longest piece's level stays within 0.1 %."""
    pieces, levels = [], []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        scale = 1.0 + 0.002 * rng.standard_normal(80)
        scale[40:43] -= [0.06, 0.16, 0.06]
        fit = cal.fit_batch(_windows(np.arange(80) * 3.0, scale, np.zeros(80)), "day", 0.05)
        pieces.append(len(fit.segments))
        longest = max(fit.segments, key=lambda s: s.curve.heights.size)
        levels.append(longest.curve.coefficients[0])
    assert pieces.count(1) >= 15
    np.testing.assert_allclose(levels, 1.0, atol=0.001)


def test_batch_fit_of_degenerate_windows():
    """Identical scales, scales a hundred-thousandth apart (below any sensor's resolution),
    a single window, and windows out of time order: finite fits with positive semi-definite
    covariances, no split made up."""
    one = cal.fit_batch(_windows(np.array([0.0]), np.array([1.02]), np.zeros(1)), "day", 0.05)
    assert len(one.segments) == 1 and one.segments[0].curve.coefficients[0] == 1.02
    assert one.segments[0].trusted  # few windows, but all of them accepted
    flat = cal.fit_batch(_windows(np.arange(60) * 3.0, np.full(60, 1.0), np.zeros(60)), "d", 0.05)
    assert len(flat.segments) == 1
    steps = 1.0 + 1e-5 * np.random.default_rng(0).integers(0, 2, 200)
    fine = cal.fit_batch(_windows(np.arange(200) * 3.0, steps, np.zeros(200)), "day", 0.05)
    assert len(fine.segments) == 1
    rng = np.random.default_rng(8)
    t0 = rng.permutation(60) * 3.0
    scale = np.where(t0 < 90.0, 1.0, 1.05) + 0.001 * rng.standard_normal(60)
    shuffled = cal.fit_batch(_windows(t0, scale, np.zeros(60)), "day", 0.05)
    assert [s.t_start for s in shuffled.segments] == [-math.inf, 90.0]
    for fit in (one, flat, fine, shuffled):
        for s in fit.segments:
            cov = s.curve.covariance
            assert np.all(np.isfinite(cov)) and np.all(np.linalg.eigvalsh(cov) >= -1e-18)


def test_batch_fit_ignores_slip_bursts_and_follows_height():
    """A burst the heuristics let through (three windows reading 8 % low) does not move the
    piece; with heights spread, the fit is linear in height and a height change is no
    surface change."""
    rng = np.random.default_rng(6)
    n = 60
    h = 0.2 + 0.2 * rng.random(n)
    scale = 0.9 + 0.5 * h + 0.002 * rng.standard_normal(n)
    scale[20:23] -= 0.08
    fit = cal.fit_batch(_windows(np.arange(n) * 3.0, scale, np.zeros(n), h), "day", 0.05)
    assert len(fit.segments) == 1
    c = fit.segments[0].curve
    assert c.coefficients[:2] == pytest.approx([0.9, 0.5], abs=0.005)
    assert c.heights.size == n - 3


def test_wander_fit_recovers_a_gauss_markov_texture():
    """Residuals: a 1 %, 20 s first-order Gauss-Markov wander plus 0.2 % white noise sampled
    every 3 s; the variogram fit recovers them within their sampling error."""
    rng = np.random.default_rng(7)
    n, dt, tau, sd = 6000, 3.0, 20.0, 0.01
    phi = math.exp(-dt / tau)
    x = np.empty(n)
    x[0] = sd * rng.standard_normal()
    for i in range(1, n):
        x[i] = phi * x[i - 1] + sd * math.sqrt(1 - phi * phi) * rng.standard_normal()
    t = np.arange(n) * dt
    w = cbatch._fit_wander(t, x + 0.002 * rng.standard_normal(n))
    assert w.var == pytest.approx(sd**2, rel=0.25)
    assert w.tau == pytest.approx(tau, rel=0.3)
    # The white part is only told apart at the shortest lag: the variogram there.
    gamma3 = 0.002**2 + sd**2 * (1 - math.exp(-dt / tau))
    assert w.white_var + w.var * (1 - math.exp(-dt / w.tau)) == pytest.approx(gamma3, rel=0.2)
    # White residuals alone: no wander is made up.
    white = cbatch._fit_wander(t[:400], 0.002 * rng.standard_normal(400))
    assert white.var == 0.0 and white.white_var == pytest.approx(0.002**2, rel=0.25)


def test_wander_level_variance_analytic():
    w = cbatch.Wander(0.0, 1e-4, 20.0)
    # One sample d seconds from the one time it stands for: 2 var (1 - exp(-d / tau)).
    for d in (0.0, 5.0, 60.0):
        v = w.level_var(np.array([0.0]), np.array([d]))
        assert v == pytest.approx(2e-4 * (1 - math.exp(-d / 20.0)), rel=1e-12, abs=1e-18)
    t = np.arange(50) * 3.0
    assert w.level_var(t, t) == pytest.approx(0.0, abs=1e-18)
    # Samples over the first half stand for the whole: less than for the second half alone.
    assert w.level_var(t[:25], t) < w.level_var(t[:25], t[25:])


def test_batch_mode_uses_the_whole_log():
    log = drive([Seg(60.0)])
    res = run(log, config("speed.scale=batch"))
    tr = res.trajectory
    # Every sample, even the first, gets the scale fitted from all windows.
    np.testing.assert_allclose(tr.extra["scale"], 1.1, rtol=1e-9)
    assert (tr.extra["scale_source"] == scale.SRC_BATCH).all()
    assert res.calibration is not None and res.warnings == ()


def test_run_scale_from_reference_and_from_distance():
    from flowodom.log import ReferenceStream

    log = drive([Seg(5.0, parked=True), Seg(40.0), Seg(5.0, parked=True)])
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 50.0, 0.1)
    x = np.clip(t - 5.0, 0.0, 40.0) * 0.5
    pos = np.column_stack([x, np.zeros_like(t), np.zeros_like(t)])
    pos += 0.02 * rng.standard_normal(pos.shape)
    pos[200:210, 1] += 1.5  # a reference position jump
    ref = ReferenceStream(t, pos)
    with_ref = Log(log.imu, log.flow, log.wheels, log.stationary, ref).validate()
    r = runs.run_scale(with_ref, config(), label="run")
    assert r.scale == pytest.approx(1.1, rel=2e-3)
    assert r.height == pytest.approx(0.3)
    d = runs.run_scale(log, config(), distance=20.0)
    assert d.scale == pytest.approx(1.1, rel=1e-3)


def test_batch_carries_a_piece_along_the_logs_height_curve():
    """A piece seen only at 0.33 m, driven at 0.13 m too: its level times the log's curve
    (over all accepted points) from 0.33 to 0.13 m, continuous at the piece's edge, with the
    variance of a Monte Carlo over both curves' coefficients; beyond that curve's heights,
    the manual fallback."""
    rng = np.random.default_rng(10)
    h_all = np.repeat([0.13, 0.33], 6)
    overall = cal.fit_curve(h_all, 1.225 - 0.35 * h_all + 0.003 * rng.standard_normal(12))
    piece = cal.fit_curve(np.full(5, 0.33), 1.05 + 0.004 * rng.standard_normal(5))
    fit = cal.Calibration({"day": overall}, (cal.Segment(-math.inf, math.inf, piece),))
    manual = cal.Calibration({"day": cal.fit_curve([0.3, 0.6, 0.9], [1.0, 1.2, 1.4])})
    prm = make_params(config(), manual)
    heights = np.array([0.33, 0.13, 0.23, 0.33 - 1e-9, 0.9])
    s, var, src = cbatch.batch_scales(fit, np.zeros(5), heights, prm, "day")
    ratio = overall(heights[1:3]) / overall(0.33)
    np.testing.assert_allclose(s[1:3], piece(0.33) * ratio, rtol=1e-12)
    assert s[3] == pytest.approx(s[0], abs=1e-8)
    assert (src[:4] == scale.SRC_BATCH).all()
    assert src[4] == scale.SRC_MANUAL and s[4] == pytest.approx(1.4)
    # Monte Carlo over both curves' coefficients (the overall curve enters twice).
    n = 20000
    co = rng.multivariate_normal(overall.coefficients, overall.covariance, n)
    cp = rng.normal(piece.coefficients[0], np.sqrt(piece.covariance[0, 0]), n)

    def s_of(c: np.ndarray, x: float) -> np.ndarray:
        return c[:, 0] + c[:, 1] * x + c[:, 2] * x * x

    for j, x in ((1, 0.13), (2, 0.23)):
        mc = cp * s_of(co, x) / s_of(co, 0.33)
        assert var[j] == pytest.approx(np.var(mc), rel=0.1)


def test_batch_curve_over_two_heights_is_a_line_and_a_hill_is_no_surface():
    """Accepted windows at two heights fit a line, not a parabola through two clusters
    (straddling rounding bins); a stretch of hill windows alone reading 1.5 % low is a piece
    of its own, but keeps the accepted curve: hill windows among accepted ones have read
    that much low before."""
    rng = np.random.default_rng(9)
    i = np.arange(120)
    h = np.where(i < 60, 0.1125, 0.3125) + 0.001 * rng.standard_normal(120)
    line = 1.2 - 0.35 * h
    reason = np.zeros(120)
    scale = line + 0.002 * rng.standard_normal(120)
    hill = (i >= 100) | (i % 3 == 0)
    reason[hill] = online.R_SLOPE
    scale[hill] -= 0.015
    fit = cal.fit_batch(_windows(i * 3.0, scale, reason, h), "day", 0.05)
    c = fit.curve("day")
    assert c.coefficients[2] == 0.0
    assert c.coefficients[:2] == pytest.approx([1.2, -0.35], abs=0.01)
    last = fit.segments[-1]
    assert not last.trusted and last.t_start > 280.0
    assert last.curve(0.3125) == pytest.approx(1.2 - 0.35 * 0.3125, abs=0.002)
    # ... uncertain by the gap it did not follow.
    assert np.sqrt(last.curve.covariance[0, 0]) > 0.01


def test_batch_falls_back_outside_the_fitted_heights():
    # Only the low stretch has trustworthy windows; the high one turns all along.
    log = drive([Seg(30.0, height=0.3), Seg(30.0, height=0.6, yaw_rate=0.05)])
    manual = cal.Calibration({"day": cal.fit_curve([0.3, 0.6, 0.9], [1.0, 1.2, 1.4])})
    res = run(log, config("speed.scale=batch"), calibration=manual)
    tr = res.trajectory
    high = tr.t > 30.0
    np.testing.assert_allclose(tr.extra["scale"][~high], 1.1, rtol=1e-9)
    assert (tr.extra["scale_source"][high] == scale.SRC_MANUAL).all()
    np.testing.assert_allclose(tr.extra["scale"][high], 1.2, rtol=1e-9)
    assert any("fell back to the manual curve" in m for m in res.warnings)


@pytest.mark.parametrize(
    ("source", "hint"), [("wheels", "no wheels?"), ("reference", "no reference?")]
)
def test_a_batch_fit_without_windows_names_its_source(source: str, hint: str) -> None:
    err = cbatch.nothing_accepted(online.empty_windows(source), "run1")
    assert str(err).startswith("run1: batch calibration: none of 0 windows accepted")
    assert f"(the log has {hint})" in str(err)


@pytest.mark.parametrize("grid", ["height_max_m = 2.56 set (clamped)", "grown to the log"])
def test_online_calibration_applies_above_the_default_grid(grid: str):
    """A vehicle at 3 m, above the default grid's 2.56 m (issue 25): the points it learns are
    used at its height, whether the grid is set (points above it filed at its top, where any
    height above it asks) or grows to cover the log (`config.online_grid`)."""
    log = drive([Seg(60.0, height=3.0)])
    sets = ["online.height_max_m=2.56"] if "set" in grid else []
    res = run(log, config(*sets))
    tr = res.trajectory
    assert res.windows.accepted.all()
    online = tr.extra["scale_source"] == scale.SRC_ONLINE
    assert online[tr.t >= 13.0].all()
    np.testing.assert_allclose(tr.extra["scale"][online], 1.1, rtol=1e-9)
    grown = res.config["online"]["height_max_m"]
    assert grown == (2.56 if "set" in grid else 5.12)
    if "set" not in grid:
        assert res.config["online"]["bandwidth_m"] == pytest.approx(0.1)


def test_rate_curves_are_labelled_in_rad_s(tmp_path):
    curve = cal.fit_curve([0.3, 0.6, 0.9], [1.0, 1.1, 1.3])
    rate = replace(curve, variable="rate")
    p = tmp_path / "c.toml"
    cal.write_calibration(p, cal.Calibration({"day": rate}))
    text = p.read_text()
    assert "rate_range_rad_s" in text and "points_rate_rad_s" in text
    assert "height_range_m" not in text.split("[condition.day]")[1]
    back = cal.read_calibration(p).curves["day"]
    assert back.variable == "rate" and back.height_range == rate.height_range
    np.testing.assert_array_equal(back.heights, rate.heights)


@pytest.mark.parametrize("table", ["condition.day", "wheels"])
def test_points_label_that_is_no_list_is_an_input_error(tmp_path, table) -> None:
    """`points_label = 5` in a curve or the wheels' table names the key (it was a TypeError
    and a traceback)."""
    path = tmp_path / "cal.toml"
    cal.write_calibration(
        path, cal.Calibration({"day": cal.fit_curve([0.2, 0.3, 0.4], [1.08, 1.1, 1.12])})
    )
    text = path.read_text()
    if table == "wheels":
        text += "\n[wheels]\nslip = 0.01\nslip_std = 0.01\npoints_label = 5\n"
    else:
        text = re.sub(r"points_label = \[[^\]]*\]", "points_label = 5", text, count=1)
        assert "points_label = 5" in text
    path.write_text(text)
    with pytest.raises(InputError, match="points_label must be a list of names"):
        cal.read_calibration(path)


def test_errors_survive_pickling_as_a_worker_sends_them() -> None:
    """A Dask worker's error reaches the client pickled: the same line and parts."""
    import pickle

    for e in (
        InputError("imu.csv", "t goes back", row=7, field="t", row_name="line"),
        ConfigError("--set speed.scale=x", "unknown", key="speed.scale"),
    ):
        back = pickle.loads(pickle.dumps(e))
        assert type(back) is type(e) and str(back) == str(e)
        assert vars(back) == vars(e)
