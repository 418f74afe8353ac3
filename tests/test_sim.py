"""The simulator: kinematic consistency, terrain following, sensor statistics, determinism."""

from __future__ import annotations

import math

import allantools
import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid
from scipy.ndimage import binary_erosion
from scipy.spatial.transform import Rotation

from flowodom.config import build_config
from flowodom.errors import ConfigError
from flowodom.sim import IDEAL, flow_scale, imu_errors, read_truth, resolve, simulate, write_sim
from flowodom.sim.sensors import (
    ARW_UNIT,
    DEG_H,
    flicker_bank,
    gauss_markov,
    gm_integral_var,
    honest_densities,
    planet_rate_body,
)
from flowodom.sim.sensors import flow as flow_sensor
from flowodom.sim.vehicle import motion, plan_drive

SHORT = 0.05  # moses-lake-night at 5%: 35 m, about three minutes


def _rot(quat: np.ndarray) -> Rotation:
    return Rotation.from_quat(quat[:, [1, 2, 3, 0]])


def _integrate_rates(q0: Rotation, omega: np.ndarray, dt: float) -> np.ndarray:
    """Attitude error (rad) at every sample of mid-point body-rate integration from q0."""
    inc = Rotation.from_rotvec(0.5 * (omega[1:] + omega[:-1]) * dt)
    out = [q0]
    for k in range(len(inc)):
        out.append(out[-1] * inc[k])
    return Rotation.concatenate(out)


def _kinematic_errors(rate: float) -> tuple[float, float]:
    r = simulate(
        "moses-lake-night",
        scale=SHORT,
        overrides={
            "imu.rate_hz": rate,
            "flow.rate_hz": 50.0,
            "wheels.rate_hz": 10.0,
            "reference.rate_hz": 10.0,
            "truth.rate_hz": rate,
        },
    )
    t = r.truth
    dt = 1.0 / rate
    rot = _rot(t.quat)
    vel = np.einsum("nij,nj->ni", rot.as_matrix(), t.vel_body)
    pos = t.position[0] + cumulative_trapezoid(vel, dx=dt, axis=0, initial=0.0)
    att = _integrate_rates(rot[0], t.omega_body, dt)
    return float(np.abs(pos - t.position).max()), float((rot.inv() * att).magnitude().max())


def test_body_velocity_and_rates_integrate_to_the_truth(tmp_path):
    # From truth.csv at the IMU rate: trapezoid of R v_body and mid-point rotation of omega.
    r = simulate("moses-lake-night", scale=SHORT, overrides={"truth.rate_hz": 200.0})
    write_sim(r, tmp_path)
    c = read_truth(tmp_path)
    assert len(c["t"]) == len(r.log.imu.t)
    quat = np.column_stack([c[k] for k in ("qw", "qx", "qy", "qz")])
    pos = np.column_stack([c[k] for k in "xyz"])
    vb = np.column_stack([c[k] for k in ("vx", "vy", "vz")])
    wb = np.column_stack([c[k] for k in ("wx", "wy", "wz")])
    dt = float(np.median(np.diff(c["t"])))
    rot = _rot(quat)
    vel = np.einsum("nij,nj->ni", rot.as_matrix(), vb)
    p_int = pos[0] + cumulative_trapezoid(vel, dx=dt, axis=0, initial=0.0)
    assert np.abs(p_int - pos).max() < 1e-5  # m, over 35 m with a hill, turns and stops
    att = _integrate_rates(rot[0], wb, dt)
    assert (rot.inv() * att).magnitude().max() < 5e-6  # rad
    # Truth speed is the signed forward body velocity; the vehicle moved.
    assert np.allclose(c["speed"], vb[:, 0])
    assert r.truth.distance == pytest.approx(35.0, rel=0.02)


def test_kinematic_residual_is_second_order_in_the_step():
    # Halving the step quarters both residuals: they are discretisation, not modelling, errors.
    p1, a1 = _kinematic_errors(100.0)
    p2, a2 = _kinematic_errors(200.0)
    assert 3.0 < p1 / p2 < 5.0
    assert 3.0 < a1 / a2 < 5.0


def test_body_sits_on_the_terrain_along_its_normal():
    r = simulate("moses-lake-night", scale=0.2)
    t = r.truth
    assert r.terrain is not None
    rot = _rot(t.quat).as_matrix()
    normal = rot[:, :, 2]
    ground = t.position - t.body_height[:, None] * normal
    z, gx, gy = r.terrain.height_and_gradient(ground[:, 0], ground[:, 1])
    assert np.abs(ground[:, 2] - z).max() < 1e-9
    n = np.column_stack([-gx, -gy, np.ones_like(gx)]) / np.sqrt(1 + gx**2 + gy**2)[:, None]
    assert np.abs(normal - n).max() < 1e-9
    # Body x is level across the slope (tangent plane) and the hill gives real pitch.
    assert np.abs(np.einsum("ni,ni->n", rot[:, :, 0], n)).max() < 1e-12
    pitch = np.degrees(np.arcsin(rot[:, 2, 0]))
    assert 2.0 < np.abs(pitch).max() < 15.0
    # Non-holonomic at the ground: the body's sideways and vertical velocity are tiny (sway of
    # the body origin H above the contact point as it rolls).
    moving = np.abs(t.speed) > 0.05
    assert np.abs(t.vel_body[moving, 1]).max() < 0.01 * np.abs(t.speed[moving]).max()
    assert np.abs(t.vel_body[:, 2]).max() < 1e-6


def test_gyro_and_accel_sense_planet_rotation_and_gravity_exactly():
    ideal_imu = {k: v for k, v in IDEAL["imu"].items()}
    for preset, rate, g in (
        ("moses-lake-night", 7.292115e-5, 9.80665),
        ("lunar-crater", 2.6617e-6, 1.62),
    ):
        r = simulate(preset, scale=0.02, overrides={"imu": ideal_imu})
        t = r.truth
        rot = _rot(t.quat).as_matrix()
        expect = t.omega_body + planet_rate_body(r.params, rot)
        assert np.abs(r.log.imu.gyro - expect).max() < 1e-15
        parked = t.stationary
        assert np.allclose(np.linalg.norm(r.log.imu.gyro[parked], axis=1), rate, rtol=1e-9)
        lat = math.radians(r.params["site"]["latitude_deg"])
        # The vertical component: rate sin(lat) along the world up axis.
        up = np.einsum("nij,nj->ni", rot, r.log.imu.gyro)[:, 2]
        assert np.allclose(up[parked], rate * math.sin(lat), rtol=1e-9)
        # Parked (away from the differentiation stencil at the edges of motion): the specific
        # force is gravity up, rotated into the body.
        still = binary_erosion(parked, iterations=3)
        f_world = np.einsum("nij,nj->ni", rot, r.log.imu.accel)
        assert np.allclose(f_world[still], [0.0, 0.0, g], atol=1e-6)


def test_gyro_angle_random_walk_matches_configuration():
    # Parked for 20 minutes with the HG1700 model: Allan deviation at 1 s is the ARW.
    r = simulate("moses-lake-night", overrides={"path.length_m": 0.0, "duration_s": 1200.0})
    t = r.truth
    err = r.log.imu.gyro - planet_rate_body(r.params, _rot(t.quat).as_matrix())
    n = r.params["imu"]["gyro_arw_deg_sqrt_h"] * ARW_UNIT
    for axis in range(3):
        taus, adev, _, _ = allantools.oadev(err[:, axis], rate=200.0, data_type="freq", taus=[1.0])
        assert adev[0] == pytest.approx(n, rel=0.1)
    # The MEMS grade is four times noisier in ARW.
    mems = resolve("moses-lake-night", {"imu.grade": "mems"})["imu"]["gyro_arw_deg_sqrt_h"]
    assert mems == 0.5


def test_gyro_bias_instability_matches_configuration():
    # The bias-instability process alone, 111 hours at 1 Hz: its Allan floor is 0.664 B.
    imu = dict(resolve(None)["imu"])
    imu["gyro_arw_deg_sqrt_h"] = 0.0
    b = imu["gyro_bias_instability_deg_h"] * DEG_H
    e = imu_errors(400_000, 1.0, imu, np.random.default_rng(7))
    taus = [20.0, 60.0, 200.0, 600.0, 2000.0]
    measured = []
    for axis in range(3):
        _, adev, _, _ = allantools.oadev(
            e.gyro_drift[:, axis], rate=1.0, data_type="freq", taus=taus
        )
        measured.append(adev / 0.664)
    mean = np.mean(measured, axis=0)
    assert np.all(np.abs(mean / b - 1.0) < 0.1)
    # The model's own analytic Allan deviation is flat there too.
    bank = flicker_bank(imu["flicker_tau_min_s"], imu["flicker_tau_max_s"])
    flat = bank.allan_dev(np.geomspace(20.0, 1e4, 30), b) / 0.664
    assert np.all(np.abs(flat / b - 1.0) < 0.04)


def test_gauss_markov_integral_variance_matches_monte_carlo():
    # The building block of the honest noise densities written to meta.toml.
    rng = np.random.default_rng(3)
    sigma, tau, dt, n = 0.02, 15.0, 0.5, 400
    x = gauss_markov(n, dt, sigma, tau, rng, width=4000)
    assert np.std(x) == pytest.approx(sigma, rel=0.03)
    lag = int(tau / dt)
    rho = np.mean(x[:-lag] * x[lag:]) / np.mean(x * x)
    assert rho == pytest.approx(math.exp(-1.0), abs=0.03)
    integral = np.sum(0.5 * (x[1:] + x[:-1]) * dt, axis=0)
    horizon = (n - 1) * dt
    assert np.var(integral) == pytest.approx(float(gm_integral_var(sigma, tau, horizon)), rel=0.08)
    # A slow process is drawn coarsely and interpolated: same statistics.
    y = gauss_markov(20_000, 0.005, sigma, 20.0, rng, width=400)
    assert np.std(y) == pytest.approx(sigma, rel=0.03)
    lag = int(20.0 / 0.005)
    rho = np.mean(y[:-lag] * y[lag:]) / np.mean(y * y)
    assert rho == pytest.approx(math.exp(-1.0), abs=0.05)


def test_meta_noise_densities_are_honest_for_the_gyro():
    # Heading error of the gyro errors over the log's length: its variance is what the random
    # walk of gyro_density predicts at the end (Monte Carlo over 600 axis realisations).
    r = simulate("lunar-crater", scale=0.05, overrides={"imu.gyro_scale_ppm": 0.0})
    horizon = r.truth.t[-1] - r.truth.t[0]
    density = r.log.meta["noise"]["gyro_density"]
    imu = r.params["imu"]
    rate = 2.0
    n = int(horizon * rate) + 1
    angles = []
    for seed in range(200):
        e = imu_errors(n, rate, imu, np.random.default_rng(seed))
        err = e.gyro_bias + e.gyro_drift + e.gyro_white
        angles.append(np.sum(0.5 * (err[1:] + err[:-1]), axis=0) / rate)
    var = np.var(np.concatenate(angles))
    assert var == pytest.approx(density**2 * horizon, rel=0.15)


def test_meta_gyro_density_counts_the_scale_factor_over_the_net_heading_change():
    # With only a scale-factor error, the heading error is that error times the net heading
    # change, which turning back undoes: the density's random walk has the same variance on
    # average over the log as the simulated error (independent of the plan: the truth's own
    # unwrapped yaw), well below what the total angle turned would give.
    quiet = {
        "imu.gyro_arw_deg_sqrt_h": 0.0,
        "imu.gyro_bias_instability_deg_h": 0.0,
        "imu.gyro_bias_deg_h": 0.0,
    }
    r = simulate("moses-lake-night", overrides=quiet)
    t = r.truth.t
    yaw = _rot(r.truth.quat).as_euler("ZYX")[:, 0]
    psi = np.unwrap(yaw) - np.unwrap(yaw)[0]
    sigma = r.params["imu"]["gyro_scale_ppm"] * 1e-6
    density = r.log.meta["noise"]["gyro_density"]
    horizon = t[-1] - t[0]
    assert density**2 * horizon / 2 == pytest.approx(sigma**2 * np.mean(psi**2), rel=0.05)
    turned = np.sum(np.abs(np.diff(np.unwrap(yaw))))
    assert density**2 * horizon < 0.25 * (sigma * turned) ** 2


def test_flow_scale_noise_quantisation_and_height_match_configuration():
    over = {
        "flow.scale_wander": 0.0,
        "flow.quality_noise": 0.0,
        "flow.noise_mps": 0.004,
        "flow.bias_mps": 0.0,
        "surface.sand.quality": 1.0,
        "flow.lever_arm_m": [0.0, 0.0, -0.12],
    }
    r = simulate("moses-lake-night", scale=0.2, overrides=over)
    t, f = r.truth, r.log.flow
    i = np.searchsorted(t.t, f.t)
    # True sensor velocity: body velocity rotated into the sensor (declared + mounting error).
    rot = Rotation.from_euler("ZYX", np.radians([91.0, 0.0, 0.0])).as_matrix()
    v_true = (t.vel_body[i] @ rot)[:, :2]
    s_curve = flow_scale(t.sensor_height[i], "night", "sand")
    assert np.allclose(t.flow_scale[i], s_curve)
    assert np.allclose(t.sensor_height, t.body_height - 0.12)
    resid = f.v - s_curve[:, None] * v_true
    assert np.std(resid) == pytest.approx(0.004, rel=0.05)
    assert abs(np.mean(resid)) < 1e-4
    # Regressing the flow on the true velocity recovers the scale.
    moving = np.linalg.norm(v_true, axis=1) > 0.1
    fit = np.sum(f.v[moving] * v_true[moving]) / np.sum(v_true[moving] ** 2)
    assert fit == pytest.approx(float(np.mean(s_curve[moving])), rel=2e-3)
    # 0.3 mm/s velocity and 1 cm height resolution.
    assert np.allclose(f.v / 3e-4, np.round(f.v / 3e-4), atol=1e-6)
    assert np.allclose(f.height / 0.01, np.round(f.height / 0.01), atol=1e-6)
    assert np.abs(f.height - t.sensor_height[i]).max() < 0.005 * 5 + 0.005


def test_day_and_night_curves_are_distinct_quadratics():
    h = np.linspace(0.1, 0.5, 5)
    day, night = flow_scale(h, "day", "dirt"), flow_scale(h, "night", "dirt")
    assert np.abs(night - day).min() > 0.01
    assert np.allclose(np.polyfit(h, night, 2), [0.875, -0.75, 1.18625])
    assert flow_scale(0.3, "night", "sand") == pytest.approx(
        1.06 * flow_scale(0.3, "night", "dirt")
    )


def test_tracking_fails_on_painted_concrete_and_not_on_sand():
    over = {"path.surfaces": ["sand", "painted_concrete"], "path.surface_change_s": 30.0}
    r = simulate("moses-lake-night", scale=0.3, overrides=over)
    t, f = r.truth, r.log.flow
    surf = np.array(t.surfaces)[t.surface[np.searchsorted(t.t, f.t)]]
    lost = f.quality == 0.0
    assert np.all(f.v[lost] == 0.0)
    assert lost[surf == "sand"].mean() < 0.001
    assert lost[surf == "painted_concrete"].mean() > 0.6
    assert np.median(f.quality[surf == "sand"]) == pytest.approx(0.70, abs=0.05)
    # The log tells the estimator to drop them.
    assert r.log.meta["flow"]["min_quality"] > 0.0


def test_wheels_skid_in_turns_and_slip_flags_it():
    r = simulate("moses-lake-night", scale=0.2)
    t, w = r.truth, r.log.wheels
    i = np.searchsorted(t.t, w.t)
    turning = (np.abs(t.omega_body[i, 2]) > math.radians(5.0)) & (np.abs(t.speed[i]) < 1e-6)
    assert turning.any()
    left, right = w.speed[turning][:, [0, 2]], w.speed[turning][:, [1, 3]]
    # Left and right turn opposite ways, faster than the ideal track geometry (skid).
    assert np.all(np.sign(left.mean(axis=1)) == -np.sign(right.mean(axis=1)))
    ideal = 0.5 * 0.7 * np.abs(t.omega_body[i[turning], 2])
    assert np.median(np.abs(right.mean(axis=1)) / ideal) == pytest.approx(1.6, rel=0.05)
    assert t.slip[i[turning]].all()
    # Straight driving without slip: the mean wheel speed is the true speed within the soft
    # wheels' radius variation.
    straight = (~t.slip[i]) & (np.abs(t.speed[i]) > 0.2)
    ratio = w.speed[straight].mean(axis=1) / t.speed[i[straight]]
    assert np.median(ratio) == pytest.approx(1.0 + 0.005, abs=0.01)
    assert r.log.wheels.names == ("fl", "fr", "rl", "rr")


def test_stationary_flag_means_parked_and_reference_noise_is_tens_of_cm():
    r = simulate("moses-lake-night", scale=0.3)
    t, s = r.truth, r.log.stationary
    k = np.searchsorted(s.t, t.t, side="right") - 1
    flag = s.stationary[k]
    assert np.all(t.stationary[flag])  # the vehicle never claims a stop while moving
    assert flag.mean() > 0.5 * t.stationary.mean()
    ref = r.log.reference
    j = np.searchsorted(t.t, ref.t)
    err = ref.position - t.position[j]
    assert 0.03 < np.std(err[:, 0]) < 0.5
    yaw_err = (_rot(ref.quat).inv() * _rot(t.quat[j])).magnitude()
    assert np.degrees(yaw_err).max() < 1.0


def test_same_seed_same_log_other_seed_other_noise():
    a = simulate("mixed-surfaces", seed=4, scale=0.02)
    b = simulate("mixed-surfaces", seed=4, scale=0.02)
    c = simulate("mixed-surfaces", seed=5, scale=0.02)
    for name in ("imu", "flow", "wheels", "reference"):
        sa, sb = getattr(a.log, name), getattr(b.log, name)
        for field in ("t", "gyro", "accel", "v", "speed", "position", "quat"):
            if hasattr(sa, field):
                assert np.array_equal(getattr(sa, field), getattr(sb, field))
    assert np.array_equal(a.truth.position, b.truth.position)
    assert not np.array_equal(a.truth.position, c.truth.position)
    assert not np.array_equal(a.log.imu.gyro[:100], c.log.imu.gyro[:100])


def test_meta_uses_known_config_keys_and_describes_the_platform():
    r = simulate("lunar-crater", scale=0.02)
    cfg = build_config(r.log.meta)
    assert cfg["site"]["planet"] == "moon"
    assert cfg["site"]["latitude_deg"] == -85.0
    assert cfg["flow"]["mount_rpy_deg"] == [0.0, 0.0, 90.0]
    assert cfg["flow"]["lever_arm_m"] == [0.35, 0.0, -0.12]
    assert 0.0 < cfg["noise"]["speed_density"] < 0.1
    assert r.log.reference is None  # no GPS on the Moon
    assert r.info["lighting"] == "night"


def test_parameters_are_checked():
    with pytest.raises(ConfigError, match="unknown parameter 'imu.grde'.*grade"):
        simulate("moses-lake-night", overrides={"imu.grde": "mems"})
    with pytest.raises(ConfigError, match="must be a number"):
        simulate("moses-lake-night", overrides={"duration_s": "long"})
    with pytest.raises(ConfigError, match="not one of"):
        resolve(None, {"imu.grade": "tactical"})
    with pytest.raises(ConfigError, match="unknown 'ice'"):
        resolve(None, {"path.surfaces": ["sand", "ice"]})
    with pytest.raises(ConfigError, match="unknown preset"):
        resolve("mars")
    with pytest.raises(ConfigError, match="must divide"):
        simulate("moses-lake-night", scale=SHORT, overrides={"flow.rate_hz": 30.0})
    with pytest.raises(ConfigError, match="would not end"):
        simulate("drift-2h", overrides={"duration_s": 0.0})
    # Duration presets honour duration_s and scale.
    r = simulate("drift-2h", overrides={"duration_s": 600.0})
    assert r.info["duration_s"] == pytest.approx(600.0, abs=0.01)
    assert simulate("drift-2h", scale=0.05).info["duration_s"] == pytest.approx(360.0, abs=0.01)


def test_calibration_runs_one_log_per_height_and_lighting(tmp_path):
    from flowodom.sim import simulate_runs

    runs = simulate_runs(
        "calibration-heights",
        overrides={
            "calibration.repeats": 1,
            "calibration.heights_m": [0.3, 0.5],
            "flow.scale_wander": 0.0,
        },
    )
    assert [r.info["lighting"] for r in runs] == ["day", "day", "night", "night"]
    assert [r.info["body_height_m"] for r in runs] == pytest.approx([0.3, 0.5, 0.3, 0.5])
    for r in runs:
        assert 10.0 <= r.info["distance_m"] <= 30.5
        h = r.info["sensor_height_m"]
        assert r.info["scale_true"] == pytest.approx(
            float(flow_scale(h, r.info["lighting"], "sand")), rel=1e-9
        )
    dirs = write_sim(runs, tmp_path)
    assert all((d / "truth.csv").exists() for d in dirs)
    assert (tmp_path / "runs.csv").exists()
    with pytest.raises(ConfigError, match="simulate_runs"):
        simulate("calibration-heights")


def test_meta_noise_densities_are_honest_for_the_flow_speed():
    # Distance error of the flow after a perfect calibration (divided by the true mean curve
    # and surface scale) over one drive, across 150 noise realisations of the flow unit on the
    # same motion: its variance is what the random walk of speed_density predicts at the end.
    p = resolve("moses-lake-night", {"scale": 0.1, "flow.lever_arm_m": [0.0, 0.0, -0.12]})
    m = motion(plan_drive(p, np.random.default_rng(1)), p, 200.0, np.random.default_rng(2))
    density, _ = honest_densities(m, p)
    horizon = m.t[-1] - m.t[0]
    s_mean = flow_scale(0.4 - 0.12, "night", "sand")
    dt = 1.0 / p["flow"]["rate_hz"]
    true_distance = np.sum(m.vel_body[::2, 0]) * dt
    errors = []
    for seed in range(150):
        f, _ = flow_sensor(m, p, "night", np.random.default_rng(100 + seed))
        # The estimator's signed speed: sensor -y is body forward (mounted at 90 deg yaw).
        speed = -np.sign(f.v[:, 1]) * np.hypot(f.v[:, 0], f.v[:, 1]) / s_mean
        errors.append(np.sum(speed) * dt - true_distance)
    assert np.var(errors) == pytest.approx(density**2 * horizon, rel=0.3)
    assert abs(np.mean(errors)) < 4.0 * np.std(errors) / np.sqrt(len(errors))  # unbiased


def test_suspension_changes_body_height_only_while_parked():
    r = simulate("lunar-crater", scale=0.1)
    t = r.truth
    rate = np.gradient(t.body_height, t.t)
    assert set(np.round(np.unique(t.body_height[~t.stationary]), 6)) == {0.25, 0.45}
    assert np.abs(rate[~t.stationary]).max() < 1e-9
    assert np.abs(rate).max() == pytest.approx(0.02, rel=0.01)  # 2 cm/s suspension
    # The flow unit reports the new height (sensor 0.12 m below the body origin).
    low = np.abs(t.body_height - 0.25) < 1e-9
    f = r.log.flow
    k = np.searchsorted(t.t, f.t)
    assert np.median(f.height[low[k]]) == pytest.approx(0.13, abs=0.006)


def test_mixed_surfaces_drives_five_minutes_on_every_surface_with_slip():
    r = simulate("mixed-surfaces")
    t = r.truth
    driving = t.speed != 0.0
    for i, name in enumerate(t.surfaces):
        assert np.count_nonzero(driving & (t.surface == i)) / 200.0 >= 300.0, name
    straight = driving & (np.abs(t.omega_body[:, 2]) < 1e-3)
    assert 0.0 < t.slip[straight].mean() < 0.2  # slip bursts, mostly clean driving
    assert (t.speed < -0.1).any()  # reversing legs


def test_reference_jumps_are_occasional_and_large():
    r = simulate("moses-lake-night", scale=0.3, overrides={"reference.jumps_per_h": 30.0})
    t, ref = r.truth, r.log.reference
    err = np.linalg.norm((ref.position - t.position[np.searchsorted(t.t, ref.t)])[:, :2], axis=1)
    assert np.percentile(err, 50) < 0.4
    assert err.max() > 0.8
