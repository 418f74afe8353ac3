"""Section 2.2 improvements, each against an analytic or statistical expectation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal
from scipy.spatial.transform import Rotation

from flowodom import build_config, run, sim
from flowodom import parameters as P
from flowodom import state as S
from flowodom.estimator.params import make_params
from flowodom.estimator.start import StartInputs, initial_pose, initial_state
from flowodom.estimator.tilt import _sos_step, refresh, tilt_filter
from flowodom.estimator.tilt import update as tilt_update
from flowodom.log import FlowStream, ImuStream, Log, StationaryStream, WheelStream
from flowodom.rotations import (
    euler_jacobian,
    fast_atan2,
    matrix_from_quat,
    quat_from_rpy,
    quat_mul_rotvec,
)
from synth import G, planar_log

EARTH = 7.292115e-5
LAT = 47.1
ALL_OFF = [
    "attitude.remove_planet_rate=false",
    "attitude.estimate_gyro_bias=false",
    "attitude.gravity_tilt=false",
    "attitude.clamp_rate_when_stationary=false",
    "attitude.gyrocompass=false",
]
ARW = math.radians(0.125) / 60.0  # HG1700: 0.125 deg/sqrt(h) in rad/s/sqrt(Hz)


def _earth_in_body(yaw: float, lat_deg: float) -> np.ndarray:
    lat = math.radians(lat_deg)
    w_enu = EARTH * np.array([0.0, math.cos(lat), math.sin(lat)])
    return Rotation.from_euler("z", yaw).inv().apply(w_enu)


def _parked_log(
    duration: float,
    yaw: float,
    rng: np.random.Generator,
    bias: np.ndarray | None = None,
    arw: float = 0.0,
    rate: float = 100.0,
) -> Log:
    t = np.arange(0.0, duration, 1.0 / rate)
    gyro = np.tile(_earth_in_body(yaw, LAT), (len(t), 1))
    if bias is not None:
        gyro += bias
    if arw:
        gyro += rng.normal(0.0, arw * math.sqrt(rate), gyro.shape)
    accel = np.tile([0.0, 0.0, G], (len(t), 1))
    tf = np.arange(0.005, duration, 0.1)
    flow = FlowStream(tf, np.zeros((len(tf), 2)), np.full(len(tf), 0.4), np.full(len(tf), np.nan))
    meta = {"site": {"latitude_deg": LAT}, "initial": {"attitude": "config"}}
    return Log(ImuStream(t, gyro, accel), flow, meta=meta).validate()


def test_every_switch_off_is_section_2_1() -> None:
    """Against an independent implementation of eq. 3-5 (scipy rotations, plain loops)."""
    rng = np.random.default_rng(5)
    log = planar_log(
        duration=12.0,
        speed=lambda t: 0.2 + 0.1 * np.sin(t),
        yaw_rate=0.05,
        pitch=0.1,
        mount_yaw_deg=20.0,
        speed_noise=0.01,
        gyro_noise=2e-3,
        rng=rng,
    )
    cfg = build_config(log.meta, sets=ALL_OFF + ["site.latitude_deg=47"])
    traj = run(log, cfg).trajectory
    # Independent: merge by time (IMU first), mid-point rate, exp map, trapezoid on v.
    q = Rotation.from_euler("ZYX", [0.0, 0.1, 0.0])
    r_bs = Rotation.from_euler("z", 20.0, degrees=True)
    fwd = r_bs.apply([1.0, 0.0, 0.0])
    w_prev, t_imu = None, None
    pos, v_prev, t_prev = np.zeros(3), None, None
    out = []
    events = sorted(
        [(t, 0, i) for i, t in enumerate(log.imu.t)] + [(t, 1, i) for i, t in enumerate(log.flow.t)]
    )
    for t, kind, i in events:
        if kind == 0:
            w = log.imu.gyro[i]
            if w_prev is not None:
                q = q * Rotation.from_rotvec(0.5 * (w_prev + w) * (t - t_imu))
            w_prev, t_imu = w, t
        else:
            qf = q * Rotation.from_rotvec(w_prev * (t - t_imu))
            vb = r_bs.apply([*log.flow.v[i], 0.0])
            speed = math.hypot(vb[0], vb[1]) * math.copysign(1.0, vb @ fwd)
            v = speed * qf.apply([1.0, 0.0, 0.0])
            if v_prev is not None:
                pos = pos + 0.5 * (t - t_prev) * (v + v_prev)
            v_prev, t_prev = v, t
            out.append(np.r_[pos, qf.as_quat()[[3, 0, 1, 2]]])
    ref = np.array(out)
    np.testing.assert_allclose(traj.position, ref[:, :3], rtol=0, atol=1e-9)
    sign = np.sign(ref[:, 3:4] * traj.quat_wxyz[:, :1])
    np.testing.assert_allclose(traj.quat_wxyz, sign * ref[:, 3:], rtol=0, atol=1e-9)


@pytest.mark.parametrize("yaw0", [0.0, 2.0])
def test_earth_rate_removal_over_an_hour_parked(yaw0: float) -> None:
    log = _parked_log(3600.0, yaw0, np.random.default_rng(0))
    sets = [
        f"initial.rpy_deg=[0, 0, {math.degrees(yaw0)}]",
        "attitude.clamp_rate_when_stationary=false",
        "attitude.estimate_gyro_bias=false",
    ]
    on = run(log, build_config(log.meta, sets=sets)).trajectory
    off = run(
        log, build_config(log.meta, sets=[*sets, "attitude.remove_planet_rate=false"])
    ).trajectory
    drift_on = math.degrees(abs(on.yaw[-1] - yaw0))
    drift_off = math.degrees(abs(off.yaw[-1] - yaw0))
    assert drift_on < 0.01
    # Off, the gyro frame turns about the sensed (constant) rate; its yaw is the drift, about
    # 11 deg: the vertical part, plus a little coupled in from the horizontal part's tilt.
    turned = Rotation.from_euler("z", yaw0) * Rotation.from_rotvec(
        _earth_in_body(yaw0, LAT) * off.t[-1]
    )
    exact = math.degrees(abs(turned.as_euler("ZYX")[0] - yaw0))
    assert drift_off == pytest.approx(exact, abs=1e-6)
    vertical = math.degrees(EARTH * math.sin(math.radians(LAT)) * 3600.0)  # 11.0 deg
    assert drift_off == pytest.approx(vertical, rel=0.05)
    # Gravity keeps roll and pitch while the horizontal part of the rate would tilt them.
    assert np.max(np.abs(np.degrees(on.rpy[:, :2]))) < 0.01


def _bias_trial(estimate: bool, seed: int) -> float:
    """2 h: a 5-minute stop every 30 minutes, straight drives between; returns |yaw error|."""
    rng = np.random.default_rng(seed)
    rate, duration = 100.0, 7200.0
    t = np.arange(0.0, duration, 1.0 / rate)
    moving = (t % 1800.0) >= 300.0
    bias = math.radians(5.0) / 3600.0
    gyro = rng.normal(0.0, ARW * math.sqrt(rate), (len(t), 3))
    gyro[:, 2] += bias
    gyro += _earth_in_body(0.0, LAT)
    accel = np.tile([0.0, 0.0, G], (len(t), 1))
    accel[moving] += rng.normal(0.0, 0.2, (int(moving.sum()), 3))  # driving vibration
    tf = t[::5] + 0.001
    vx = np.where((tf % 1800.0) >= 300.0, 0.3, 0.0)
    flow = FlowStream(
        tf,
        np.column_stack([vx, np.zeros_like(vx)]),
        np.full(len(tf), 0.4),
        np.full(len(tf), np.nan),
    )
    log = Log(
        ImuStream(t, gyro, accel),
        flow,
        meta={"site": {"latitude_deg": LAT}, "initial": {"attitude": "config"}},
    )
    cfg = build_config(log.meta, sets=[f"attitude.estimate_gyro_bias={str(estimate).lower()}"])
    traj = run(log.validate(), cfg).trajectory
    if estimate:
        got = traj.extra["bias_gz"][-1]
        assert got == pytest.approx(bias, abs=3 * ARW / math.sqrt(290.0) + 1e-7)
        assert set(np.unique(traj.extra["stationary"])) == {0.0, 1.0}
    return abs(math.degrees(traj.yaw[-1]))


def test_gyro_bias_estimation_cuts_yaw_error_fivefold() -> None:
    for seed in (1, 2):
        on, off = _bias_trial(True, seed), _bias_trial(False, seed)
        assert off > 5.0 * on, (on, off)
        assert off == pytest.approx(5.0 * (7200.0 - 4 * 300.0) / 3600.0, rel=0.1)


def test_gyrocompass_error_within_three_sigma() -> None:
    inside, sigmas = 0, []
    seeds = range(20)
    for seed in seeds:
        rng = np.random.default_rng(100 + seed)
        yaw = rng.uniform(-math.pi, math.pi)
        bias = rng.normal(0.0, math.radians(1.0) / 3600.0, 3)
        log = _parked_log(600.0, yaw, rng, bias=bias, arw=ARW, rate=50.0)
        cfg = build_config(
            log.meta,
            sets=[
                "attitude.gyrocompass=true",
                f"noise.gyro_density={ARW}",
                "attitude.gyrocompass_min_s=60",
            ],
        )
        traj = run(log, cfg).trajectory
        err = (traj.yaw[-1] - yaw + math.pi) % (2 * math.pi) - math.pi
        sigma = math.sqrt(traj.cov_entry("yaw", "yaw")[-1])
        sigmas.append(sigma)
        inside += abs(err) <= 3 * sigma
    assert inside >= 19
    # The reported sigma is the bias-limited one: 1 deg/h over the horizontal Earth rate.
    horiz = EARTH * math.cos(math.radians(LAT))
    expected = math.sqrt((math.radians(1) / 3600) ** 2 + ARW**2 / 600) / horiz
    assert np.median(sigmas) == pytest.approx(expected, rel=0.05)


def test_complementary_pair_sums_to_one_and_cuts_at_fc() -> None:
    fs, fc = 200.0, 0.05
    log = planar_log(duration=1.0)
    cfg = build_config(log.meta, sets=[f"attitude.tilt_cutoff_hz={fc}"])
    prm = make_params(cfg, None, fs)
    n = 1 << 16
    responses = []
    for path in ("accel", "gyro"):
        st = initial_state(initial_pose(cfg, StartInputs(accel=log.imu.accel)))
        h = np.empty(n)
        amp = 1e-4
        for k in range(n):
            x = amp if k == 0 else 0.0
            roll_g = x if path == "gyro" else 0.0
            roll_a = x if path == "accel" else 0.0
            st[S.QG : S.QG + 4] = quat_from_rpy(roll_g, 0.0, 0.0)
            tilt_update(
                st, prm, float(k) / fs, 0.0, G * math.sin(roll_a), G * math.cos(roll_a), False
            )
            h[k] = (roll_g + st[S.TILT_D]) / amp
        responses.append(np.fft.rfft(h))
    total = responses[0] + responses[1]
    np.testing.assert_allclose(total, 1.0, atol=1e-9)
    f, h_ref = signal.sosfreqz(tilt_filter(fc, 2, fs)[0], worN=np.fft.rfftfreq(n, 1 / fs), fs=fs)
    # The implemented low-pass is scipy's design, and its -3 dB point is the cutoff.
    tail = np.abs(h_ref) > 1e-6
    np.testing.assert_allclose(responses[0][tail], h_ref[tail], rtol=1e-6, atol=1e-9)
    _, h_fc = signal.sosfreqz(tilt_filter(fc, 2, fs)[0], worN=[fc], fs=fs)
    assert abs(h_fc[0]) == pytest.approx(1 / math.sqrt(2), rel=1e-9)
    assert f[0] == 0.0 and abs(responses[0][0]) == pytest.approx(1.0, abs=1e-9)


def test_kernel_rotations_match_scipy() -> None:
    """The kernel's trigonometry-free shortcuts against scipy on random attitudes: the
    exponential map (series for small steps), the tilt-corrected attitude (two small rotations
    instead of Euler angles), atan2 (half-angle series) and the Euler-rate Jacobian."""
    rng = np.random.default_rng(3)
    st = np.zeros(S.SIZE)
    prm = np.zeros(P.SIZE)
    prm[P.TILT_ON] = 1.0
    worst_exp = worst_tilt = worst_atan = worst_jac = 0.0
    for _ in range(500):
        ypr = rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi])
        rot = Rotation.from_euler("ZYX", ypr)
        st[S.QG : S.QG + 4] = np.roll(rot.as_quat(), 1)
        q = quat_from_rpy(ypr[2], ypr[1], ypr[0])
        assert abs(abs(q @ st[S.QG : S.QG + 4]) - 1.0) < 1e-14
        np.testing.assert_allclose(matrix_from_quat(q), rot.as_matrix(), atol=1e-14)
        rv = rng.normal(0.0, 10.0 ** rng.uniform(-9, 0), 3)  # series and closed form
        quat_mul_rotvec(st, S.QG, rv[0], rv[1], rv[2], st, S.Q)
        got = Rotation.from_quat(np.roll(st[S.Q : S.Q + 4], -1))
        worst_exp = max(worst_exp, ((rot * Rotation.from_rotvec(rv)).inv() * got).magnitude())
        dr, dp = rng.normal(0.0, 0.2, 2)
        st[S.TILT_D : S.TILT_D + 2] = dr, dp
        refresh(st, prm)
        want = Rotation.from_euler("ZYX", [ypr[0], ypr[1] + dp, ypr[2] + dr])
        got = Rotation.from_quat(np.roll(st[S.Q : S.Q + 4], -1))
        worst_tilt = max(worst_tilt, (want.inv() * got).magnitude())
        y, x = rng.normal(0.0, 1.0, 2) * [10.0 ** rng.uniform(-6, 1), 1.0]
        worst_atan = max(worst_atan, abs(fast_atan2(y, x) - math.atan2(y, x)))
        # J maps a small world-frame rotation to Euler-angle changes (finite difference).
        m = rot.as_matrix()
        j = np.array(euler_jacobian(m[0, 0], m[1, 0], m[2, 0])).reshape(3, 2)
        for axis in (0, 1):
            e = np.zeros(3)
            e[axis] = 1e-7
            d = (Rotation.from_rotvec(e) * rot).as_euler("ZYX")[::-1] - ypr[::-1]
            d = (d + np.pi) % (2 * np.pi) - np.pi
            worst_jac = max(worst_jac, float(np.max(np.abs(d / 1e-7 - j[:, axis]))))
    assert worst_exp < 1e-14
    assert worst_tilt < 1e-14
    assert worst_atan < 1e-15
    assert worst_jac < 1e-5 / math.cos(1.5)


def test_tilt_filter_design_cached_exactly() -> None:
    """The design comes from scipy once, then from the cache, bit for bit."""
    import uuid

    from flowodom.estimator.tilt import cached_design

    want = signal.butter(3, 0.07, fs=123.0, output="sos")
    for rate in (123.0, 123.0000001):  # the rate to 6 digits
        sos, zi = tilt_filter(0.07, 3, rate)
        np.testing.assert_array_equal(sos, want)
        np.testing.assert_array_equal(zi, signal.sosfilt_zi(want))
    key, calls = uuid.uuid4().hex, []

    def design() -> list[list[float]]:
        calls.append(1)
        return [[0.1, 1 / 3]]

    assert cached_design(key, design) == cached_design(key, design) == [[0.1, 1 / 3]]
    assert len(calls) == 1


def test_tilt_filter_design_cache_follows_numba_cache_dir(monkeypatch, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """With NUMBA_CACHE_DIR set (a read-only install), the design cache goes there too, not
    into the package's own __pycache__."""
    import uuid

    from flowodom import _kernel
    from flowodom.estimator.tilt import cached_design

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    package = _kernel._PACKAGE / "estimator" / "__pycache__" / "designs.json"
    before = package.read_bytes() if package.exists() else None
    key = uuid.uuid4().hex
    assert cached_design(key, lambda: [[0.25]]) == [[0.25]]
    home = _kernel.numba_cache_dir(_kernel._PACKAGE / "estimator")
    assert home is not None and tmp_path in home.parents
    assert key in (home / "designs.json").read_text()
    assert (package.read_bytes() if package.exists() else None) == before


def test_sos_is_stable_for_long_runs_at_200_hz() -> None:
    prm = make_params(build_config(None), None, 200.0)
    st = initial_state(
        initial_pose(build_config(None), StartInputs(accel=np.array([[0.0, 0.0, G]])))
    )
    for _ in range(200_000):
        y = _sos_step(st, prm, 0, 1.0)
    assert y == pytest.approx(1.0, abs=1e-9)


def test_tilt_across_the_wrap_around() -> None:
    """Upside down (roll near 180 deg): the filter follows the wrapped difference."""
    cfg = build_config(None, sets=["attitude.tilt_cutoff_hz=1.0"])
    prm = make_params(cfg, None, 100.0)
    st = initial_state(initial_pose(cfg, StartInputs(accel=np.array([[0.0, 0.0, G]]))))
    roll_a = math.radians(179.0)
    for k in range(2000):
        st[S.QG : S.QG + 4] = quat_from_rpy(math.radians(-179.0), 0.0, 0.0)
        tilt_update(st, prm, k / 100.0, 0.0, G * math.sin(roll_a), G * math.cos(roll_a), False)
    fused = math.radians(-179.0) + st[S.TILT_D]
    assert math.degrees((fused - roll_a + math.pi) % (2 * math.pi) - math.pi) == pytest.approx(
        0.0, abs=1e-6
    )


def test_tilt_filter_bounds_roll_pitch_error_and_variance() -> None:
    """A biased gyro tilts the pure integration; the pair keeps roll/pitch within the bound."""
    rng = np.random.default_rng(9)
    log = planar_log(
        duration=1200.0, speed=0.3, imu_rate=100.0, flow_rate=20.0, gyro_noise=1e-3, rng=rng
    )
    g = log.imu.gyro.copy()
    g[:, 0] += math.radians(20.0) / 3600.0  # 20 deg/h roll bias
    log = Log(ImuStream(log.imu.t, g, log.imu.accel), log.flow, meta=log.meta)
    on = run(log, build_config(log.meta)).trajectory
    off = run(log, build_config(log.meta, sets=["attitude.gravity_tilt=false"])).trajectory
    assert np.max(np.abs(np.degrees(on.rpy[:, 0]))) < 0.5
    assert abs(math.degrees(off.rpy[-1, 0])) > 3.0
    var_roll = on.cov_entry("roll", "roll")
    var_yaw = on.cov_entry("yaw", "yaw")
    bound = (7.27e-4**2) / (2 * math.pi * 0.05) + math.radians(0.1) ** 2
    # The bound holds on the world-frame tilt; Euler roll differs from it at second order.
    assert var_roll.max() <= bound * (1 + 1e-3)
    assert var_yaw[-1] > 10 * bound  # yaw is not bounded
    eig = np.linalg.eigvalsh(on.cov[::500])
    assert eig.min() >= -1e-15


def _turn_and_stop_log(
    rng: np.random.Generator, stop_at: float = 60.0, duration: float = 90.0
) -> tuple[Log, np.ndarray]:
    """Turn in place at 1 deg/s until `stop_at`, then parked; vibration while moving."""
    rate = 100.0
    t = np.arange(0.0, duration, 1.0 / rate)
    moving = t < stop_at
    gyro = rng.normal(0.0, 2e-4, (len(t), 3))
    gyro[moving, 2] += math.radians(1.0)
    accel = np.tile([0.0, 0.0, G], (len(t), 1)) + rng.normal(0.0, 0.005, (len(t), 3))
    accel[moving] += rng.normal(0.0, 0.2, (int(moving.sum()), 3))
    tf = t[::2] + 0.003
    flow = FlowStream(
        tf, rng.normal(0.0, 1e-3, (len(tf), 2)), np.full(len(tf), 0.4), np.full(len(tf), np.nan)
    )
    wheels_t = t[::5] + 0.004
    side = np.where(wheels_t < stop_at, 0.25 * math.radians(1.0), 0.0)  # skid-steer turn
    wheels = WheelStream(
        wheels_t, np.column_stack([-side, side, -side, side]), ("fl", "fr", "rl", "rr")
    )
    # The gyro is white noise about zero: its offset is known (0), the paper's eq. 7 alone.
    meta = {"initial": {"attitude": "config"}, "noise": {"gyro_offset_sigma": 0.0}}
    log = Log(ImuStream(t, gyro, accel), flow, wheels, meta=meta)
    return log.validate(), tf


@pytest.mark.parametrize("source", ["imu", "wheels", "auto"])
def test_stationary_detection_turn_in_place_and_stop(source: str) -> None:
    log, _ = _turn_and_stop_log(np.random.default_rng(4))
    traj = run(log, build_config(log.meta, sets=[f"stationary.source={source}"])).trajectory
    flag = traj.extra["stationary"]
    turning = traj.t < 60.0
    assert not flag[turning].any()  # no false detection during the 1 deg/s turn
    first = traj.t[np.flatnonzero(flag)[0]]
    assert 60.0 < first <= 61.0
    assert flag[traj.t > 61.0].all()
    # While parked the clamp holds the attitude: yaw after the stop stays put.
    after = traj.yaw[traj.t > 61.0]
    assert np.ptp(after) < 1e-12


def test_stationary_from_the_log_stream() -> None:
    log, _ = _turn_and_stop_log(np.random.default_rng(4))
    st = StationaryStream(np.array([0.0, 60.0]), np.array([False, True]))
    log = Log(log.imu, log.flow, log.wheels, st, meta=log.meta).validate()
    traj = run(log, build_config(log.meta)).trajectory
    flag = traj.extra["stationary"]
    assert not flag[traj.t < 60.0].any() and flag[traj.t >= 60.0].all()


def test_covariance_does_not_grow_while_parked_and_clamped() -> None:
    log, _ = _turn_and_stop_log(np.random.default_rng(4))
    traj = run(log, build_config(log.meta, sets=["stationary.source=wheels"])).trajectory
    parked = traj.t > 62.0
    yaw_var = traj.cov_entry("yaw", "yaw")[parked]
    # Only the Euler-angle view moves (roll/pitch follow gravity): no growth.
    assert np.ptp(yaw_var) < 1e-6 * yaw_var[0]
    moving = traj.cov_entry("yaw", "yaw")[traj.t < 60.0]
    assert moving[-1] - moving[0] == pytest.approx(
        7.27e-4**2 * (traj.t[traj.t < 60][-1] - traj.t[0]), rel=1e-3
    )


def test_roll_pitch_under_a_degree_on_moses_lake_night() -> None:
    """The paper: roll and pitch errors 'typically much less than a degree at all times'."""
    from scipy.spatial.transform import Slerp

    result = sim.simulate("moses-lake-night", 0)
    traj = run(result.log, build_config(result.log.meta)).trajectory
    truth = result.truth
    rot = Slerp(truth.t, Rotation.from_quat(truth.quat[:, [1, 2, 3, 0]]))(traj.t)
    true_rp = rot.as_euler("ZYX")[:, [2, 1]]
    err = np.degrees(np.abs((traj.rpy[:, :2] - true_rp + np.pi) % (2 * np.pi) - np.pi))
    assert np.degrees(np.abs(true_rp)).max() > 2.0  # the drive does climb and lean
    assert err.max() < 1.0, err.max()
    # The HG1700 alone keeps under half a degree on this drive too; gravity cuts its mean
    # error (measured: 0.02/0.05 deg against 0.13/0.14 deg roll/pitch).
    off = run(
        result.log, build_config(result.log.meta, sets=["attitude.gravity_tilt=false"])
    ).trajectory
    err_off = np.degrees(np.abs((off.rpy[:, :2] - true_rp + np.pi) % (2 * np.pi) - np.pi))
    assert err.mean() < 0.5 * err_off.mean()
