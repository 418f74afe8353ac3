"""Issue 13's estimator features against analytic cases: the IMU's mounting, the altitude
held or set by the range, the scale error as a Gauss-Markov state (bounded on a loop), and
the scale calibrated against a reference (simulator with a known s(h); real flights)."""

from __future__ import annotations

import dataclasses
import math
import os
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom import FlowodomWarning, run, sim
from flowodom.calibrate.reference import fit_reference
from flowodom.calibration import Calibration, write_calibration
from flowodom.config import for_log
from flowodom.log import FlowStream, ImuStream, Log
from synth import G, planar_log
from test_angular_flow import CF_MOUNT, PLAIN, angular_log

REAL = os.environ.get("FLOWODOM_REAL_DATA")


def test_a_rotated_imu_with_its_mounting_gives_the_unrotated_run() -> None:
    log = planar_log(duration=20.0, speed=0.3, yaw_rate=0.05, pitch=0.04)
    mount = Rotation.from_euler("ZYX", [90.0, 0.0, 180.0], degrees=True)  # yaw 90, roll 180
    # What an IMU mounted that way reads: the body's vectors in its own frame.
    imu = ImuStream(log.imu.t, mount.inv().apply(log.imu.gyro), mount.inv().apply(log.imu.accel))
    rotated = dataclasses.replace(log, imu=imu)
    sets = ["initial.attitude=accel"]
    plain = run(log, sets=sets).trajectory
    fixed = run(rotated, sets=[*sets, "imu.mount_rpy_deg=[180, 0, 90]"]).trajectory
    np.testing.assert_allclose(fixed.position, plain.position, atol=1e-9)
    np.testing.assert_allclose(fixed.rpy, plain.rpy, atol=1e-9)
    # Unmounted, the 90 deg yaw puts the nose-up pitch into roll: the climb is lost.
    wrong = run(rotated, sets=sets).trajectory
    assert plain.position[-1, 2] == pytest.approx(-6.0 * math.sin(0.04), rel=1e-3)  # nose down
    assert abs(wrong.position[-1, 2]) < 1e-9


def test_the_imus_lever_arm_removes_its_centripetal_acceleration() -> None:
    """A turn at 0.5 rad/s seen by an accelerometer 0.4 m ahead of the centre reads
    w^2 r = 0.1 m/s^2 towards the centre; with the lever arm the tilt filter sees level."""
    log = planar_log(duration=30.0, speed=0.0, yaw_rate=0.5)
    acc = log.imu.accel + [-(0.5**2) * 0.4, 0.0, 0.0]
    moved = dataclasses.replace(log, imu=dataclasses.replace(log.imu, accel=acc))
    sets = ["initial.attitude=accel", "attitude.clamp_rate_when_stationary=false"]
    level = run(moved, sets=[*sets, "imu.lever_arm_m=[0.4, 0, 0]"]).trajectory
    tilted = run(moved, sets=sets).trajectory
    assert np.abs(level.rpy[:, 1]).max() < 1e-9
    # 0.1 m/s^2 over g: 0.6 deg of false tilt, turning with the body.
    assert np.abs(tilted.rpy[:, :2]).max() > 0.8 * 0.1 / G


def test_vertical_hold_keeps_the_altitude_and_its_variance() -> None:
    log = planar_log(duration=30.0, speed=0.5, pitch=-0.05)  # nose up: climbs when integrated
    climbs = run(log).trajectory
    held = run(log, sets=["motion.vertical=hold"]).trajectory
    assert climbs.position[-1, 2] == pytest.approx(0.5 * climbs.t[-1] * math.sin(0.05), rel=1e-3)
    np.testing.assert_array_equal(held.position[:, 2], held.position[0, 2])
    np.testing.assert_allclose(held.position[:, :2], climbs.position[:, :2], atol=1e-12)
    cov = held.cov
    np.testing.assert_array_equal(cov[:, 2, 2], cov[0, 2, 2])
    np.testing.assert_array_equal(cov[:, 2, [0, 1, 3, 4, 5]], 0.0)
    assert np.linalg.eigvalsh(cov).min() > -1e-12


def test_vertical_range_follows_the_ground_under_a_flyer() -> None:
    """A flyer climbing at 0.2 m/s, tilted 10 deg while it moves: the range along the tilted
    optical axis, times its cosine, minus the sensor's offset below the centre, is the
    altitude; its variance is one reading's and the ground's."""
    v = np.array([0.3, 0.0, 0.2])
    log = angular_log(np.zeros(3), v, 0.5, CF_MOUNT, (0.0, 10.0, 0.0), duration=5.0)
    # angular_log keeps a constant range; make it climb: the range grows with the altitude.
    h = 0.5 + 0.2 * log.flow.t
    cos_tilt = math.cos(math.radians(10.0))
    rng = h / cos_tilt
    trans = log.flow.v * (0.5 / cos_tilt) / rng[:, None]  # the same speed, seen farther away
    flow = FlowStream(log.flow.t, trans, rng, log.flow.quality, kind="angular")
    climb = dataclasses.replace(log, flow=flow)
    sets = [*PLAIN, f"flow.mount_rpy_deg={CF_MOUNT}", "initial.rpy_deg=[0, 10, 0]"]
    sets += ["motion.vertical=range", "flow.range_sigma_m=0.01", "flow.lever_arm_m=[0, 0, -0.04]"]
    tr = run(climb, sets=sets).trajectory
    # The ground is placed at the first reading: altitude changes with the height alone.
    lever_z = -0.04 * cos_tilt  # the sensor below the centre, tilted with the body
    np.testing.assert_allclose(tr.position[:, 2] - tr.position[0, 2], h - h[0], atol=1e-9)
    assert tr.position[0, 2] == pytest.approx(0.0, abs=1e-12)
    assert lever_z < 0.0
    var = tr.cov[:, 2, 2]
    np.testing.assert_allclose(var[1:], 2 * (0.01 * cos_tilt) ** 2, rtol=1e-9)


def test_the_scale_error_is_bounded_on_a_loop() -> None:
    """A constant scale error moves a loop's points by the error times their displacement
    from the start: back at the start it is gone. A random-walk model would keep growing."""
    w, v = 0.1, 0.3
    period = 2 * math.pi / w
    log = planar_log(duration=period + 1.0, speed=v, yaw_rate=w)
    manual = Calibration()
    from flowodom.calibration import fit_curve

    curve = fit_curve([0.3, 0.5], [1.0, 1.0], degree=0)
    curve = dataclasses.replace(curve, covariance=np.diag([1e-4, 0.0, 0.0]), residual_std=0.0)
    manual = Calibration({"day": curve})
    sets = [
        "speed.scale=manual",
        "speed.scale_correlation_s=1e7",
        "noise.speed_density=0",
        "noise.gyro_density=0",
        "initial.sigma_yaw_deg=0",
    ]
    tr = run(log, sets=sets, calibration=manual).trajectory
    d = tr.position - tr.position[0]
    want = 1e-4 * np.einsum("ni,nj->nij", d, d)[:, :2, :2]
    # Within one flow step's displacement (0.3 m/s x 10 ms) of d d^T var.
    np.testing.assert_allclose(tr.cov[:, :2, :2], want, atol=1e-4 * 2 * 6.0 * 0.003)
    k = int(np.argmin(np.abs(tr.t - tr.t[0] - period)))
    assert tr.cov[k, 0, 0] + tr.cov[k, 1, 1] < 1e-6  # back at the start
    assert tr.cov[k // 2, 1, 1] == pytest.approx(1e-4 * (2 * v / w) ** 2, rel=1e-2)


def test_calibrate_reference_recovers_a_known_scale_within_its_sigma() -> None:
    """The simulator's straight calibration runs at five heights with a GPS-INS reference:
    the curve fitted against the reference is the true s(h) within its reported sigma."""
    runs = sim.simulate_runs(
        "calibration-heights",
        2,
        {"calibration.lightings": ["night"], "calibration.repeats": 1, "path.start_stop_s": 5},
    )
    logs = [r.log for r in runs]
    cfgs = [for_log(log, None, ["speed.condition=night"]) for log in logs]
    curve, windows = fit_reference(logs, cfgs, "night")
    assert curve.variable == "height" and sum(int(w.accepted.sum()) for w in windows) > 20
    h = np.array([r.info["sensor_height_m"] for r in runs])
    true = sim.flow_scale(h, "night", "sand")
    sigma = np.hypot(curve.std(h), curve.residual_std)
    assert np.all(np.abs(curve(h) - true) < 3.0 * sigma), (curve(h) - true, sigma)
    assert np.all(np.abs(curve(h) - true) < 0.02)


@pytest.mark.skipif(not REAL, reason="FLOWODOM_REAL_DATA not set")
def test_reference_calibration_on_real_flights(tmp_path: Path) -> None:
    """Calibrated on four shared Crazyflie flights, three others run within 3 sigma of the
    curve's reported error of the motion capture's distance (5 to 10 % short without), and
    their east, north and up errors inside 3 sigma, with a sigma neither far too small nor
    far too large (a Gaussian's 3 sigma is 4.45 median errors; the band is a factor 2.7)."""
    from flowodom.evaluate import evaluate
    from flowodom.io import read_log

    base = Path(str(REAL)) / "crazyflie-flowdeck"
    names = ["0425-traj2", "0425-traj3", "0425-traj7", "0425-traj10"]
    tests = ["0425-traj12", "0422-log00", "0425-traj5"]
    if not all((base / n).exists() for n in [*names, *tests]):
        pytest.skip("Crazyflie flights missing")
    logs = [read_log(base / n) for n in names]
    curve, _ = fit_reference(logs, [for_log(log) for log in logs], "day")
    assert curve.variable == "rate" and 0.005 < curve.residual_std < 0.03
    path = tmp_path / "cf.toml"
    write_calibration(path, Calibration({"day": curve}))
    for name in tests:
        log = read_log(base / name)
        assert log.reference is not None
        res = run(log, sets=["speed.scale=manual", f"speed.calibration='{path}'"])
        m = evaluate(res.trajectory, log.reference, res.config).result.to_json()
        with pytest.warns(FlowodomWarning, match="no calibration"):
            uncal = run(log, sets=["speed.scale=online", "speed.calibration=''"]).trajectory
        m0 = evaluate(uncal, log.reference, res.config).result.to_json()
        rate = float(np.nanmedian(res.trajectory.extra["flow_rate"]))
        bound = 300.0 * math.hypot(float(curve.std(np.array([rate]))[0]), curve.residual_std)
        assert abs(m["distance_error_percent"]) < bound < abs(m0["distance_error_percent"])
        for axis in ("east", "north", "up"):
            err = m["errors"][axis]
            assert err["fraction_inside_3sigma"] >= 0.95
            assert 2.0 < err["median_3sigma_m"] / err["median_abs_m"] < 12.0


def test_the_imu_rotation_is_in_the_initial_tilt() -> None:
    """The start-up tilt from the accelerometer is taken in the body frame too."""
    t = np.arange(0.0, 2.0, 0.005)
    g = np.tile([0.0, 0.0, G], (len(t), 1))
    mount = Rotation.from_euler("x", 90.0, degrees=True)
    imu = ImuStream(t, np.zeros((len(t), 3)), mount.inv().apply(g))
    tf = t[::2] + 0.001
    flow = FlowStream(tf, np.zeros((len(tf), 2)), np.full(len(tf), 0.4), np.full(len(tf), np.nan))
    log = Log(imu, flow).validate()
    tr = run(log, sets=["imu.mount_rpy_deg=[90, 0, 0]", "speed.scale=none"]).trajectory
    np.testing.assert_allclose(tr.rpy[:, :2], 0.0, atol=1e-12)


@pytest.mark.skipif(not REAL, reason="FLOWODOM_REAL_DATA not set")
@pytest.mark.parametrize("integration", ["interval", "trapezoid"])
def test_online_reference_windows_follow_the_flow_integration(integration: str) -> None:
    """Learning against the motion capture while flying (`[online] source = reference`), the
    windows' median scale is the one `calibrate reference` measures on the same flight, under
    either `[flow] integration` (they integrate the flow as the position is integrated)."""
    from flowodom.calibrate.reference import reference_windows
    from flowodom.io import read_log

    path = Path(str(REAL)) / "crazyflie-flowdeck" / "0422-log00"
    if not path.exists():
        pytest.skip("Crazyflie flight missing")
    log = read_log(path)
    sets = ["speed.scale=online", "online.source=reference", "speed.calibration=''"]
    res = run(log, sets=[*sets, f"flow.integration={integration}"])
    online = res.windows
    assert online.accepted.sum() >= 8
    learned = float(np.median(online.column("scale")[online.accepted]))
    ref = reference_windows(log, res.config)
    measured = float(np.median(ref.column("scale")[ref.accepted]))
    assert learned == pytest.approx(measured, abs=0.02)


@pytest.mark.skipif(not REAL, reason="FLOWODOM_REAL_DATA not set")
def test_an_indoor_flight_s_calibration_is_the_default_condition_s(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """`calibrate reference` on a Crazyflie flight (indoors, no day or night) writes the curve
    of the default condition, and a run of another flight with the file applies it as it is
    (the same trajectory as the curve handed in), with no note of another curve standing in."""
    from flowodom.calibration import read_calibration
    from flowodom.cli import main
    from flowodom.io import read_log, read_trajectory

    base = Path(str(REAL)) / "crazyflie-flowdeck"
    if not (base / "0425-traj9").exists() or not (base / "0425-traj1").exists():
        pytest.skip("Crazyflie flights missing")
    path, traj = tmp_path / "cf.toml", tmp_path / "traj.csv"
    assert main(["calibrate", "reference", str(base / "0425-traj9"), "-o", str(path)]) == 0
    assert "\n[default] s(r) = " in "\n" + capsys.readouterr().out
    written = read_calibration(path)
    assert set(written.curves) == {"default"} and "[condition.day]" not in path.read_text()
    other = base / "0425-traj1"
    assert main(["run", str(other), "-o", str(traj), "--set", f"speed.calibration={path}"]) == 0
    err = capsys.readouterr().err
    assert f"calibration {path} [default]" in err and "has no [condition." not in err
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        handed = run(read_log(other), calibration=written).trajectory
    np.testing.assert_allclose(read_trajectory(traj).position, handed.position, atol=1e-5)


@pytest.mark.skipif(not REAL, reason="FLOWODOM_REAL_DATA not set")
def test_reference_calibration_on_a_gps_flight_uses_looser_windows_and_says_why() -> None:
    """quad122a (400 s, a 1 m GPS): too few windows are 20 times their noise (1 of 22), so
    the windows are 10 times it; the curve from them, run on the other flight (quad123), cuts
    its distance error (+42 % without; the GPS's own path length is the yardstick) and its
    mean NEES against scale 1 taken as exact. quad123 alone (mostly a hover) has too little
    straight travel even at 5 times: the error says how much a window needs."""
    from flowodom.calibrate.reference import NOISE_RATIO, RELAXED_RATIOS
    from flowodom.errors import InputError
    from flowodom.evaluate import evaluate
    from flowodom.io import read_log

    base = Path(str(REAL)) / "px4flow-quad"
    fly, other = read_log(base / "quad122a"), read_log(base / "quad123")
    curve, windows = fit_reference([fly], [for_log(fly)], "day")
    assert windows[0].noise_ratio == RELAXED_RATIOS[0] < NOISE_RATIO
    assert int(windows[0].accepted.sum()) >= 3 and curve.variable == "rate"
    assert curve.std(np.array([0.3]))[0] < 0.1
    scored = {}
    # Scale 1 as if it were known, and the range too (its error is the speed's): the curve's
    # variance against none.
    exact = ["speed.uncalibrated_sigma=0", "flow.range_sigma_m=0"]
    for name, sets in (("none", exact), ("curve", ["speed.scale=manual"])):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FlowodomWarning)
            res = run(other, sets=sets, calibration=Calibration({"day": curve}))
        assert other.reference is not None
        scored[name] = evaluate(res.trajectory, other.reference, res.config).result.to_json()
    dist = {k: abs(m["distance_error_percent"]) for k, m in scored.items()}
    assert dist["curve"] < dist["none"] - 3.0, dist
    nees = {k: m["errors"]["nees"]["mean"] for k, m in scored.items()}
    assert nees["curve"] < nees["none"], nees
    with pytest.raises(InputError, match=r"needs 7\.1 m of straight travel"):
        fit_reference([other], [for_log(other)], "day")
