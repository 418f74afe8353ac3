"""The rover's sensors, driven by its true `Motion`: IMU, optical-flow unit, wheel encoders,
GPS-INS reference and the vehicle's own stationary flag. Every error process is vectorised
(Gauss-Markov processes through `scipy.signal.lfilter`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..errors import ConfigError
from ..log import FlowStream, ImuStream, ReferenceStream, StationaryStream, WheelStream
from ..rotations import quat_from_rpy
from .params import Params
from .vehicle import Motion

Array = NDArray[np.float64]

DEG = math.pi / 180.0
ARW_UNIT = DEG / 60.0  # deg/sqrt(h) -> rad/s/sqrt(Hz)
DEG_H = DEG / 3600.0  # deg/h -> rad/s
ALLAN_FLICKER = 0.664  # Allan deviation floor of flicker noise per unit bias instability
WHEEL_NAMES = ("fl", "fr", "rl", "rr")


def gauss_markov(
    n: int,
    dt: float,
    sigma: float | Array,
    tau: float | Array,
    rng: np.random.Generator,
    width: int = 1,
) -> Array:
    """(n, width) stationary first-order Gauss-Markov samples: std `sigma` (per column),
    correlation time `tau` (s), exact discretisation at step dt (s). Several `tau`: the sum of
    independent processes with those time constants, each with std `sigma`.

    Slow processes (tau > 100 dt) are drawn every k = min(tau) / (100 dt) steps and linearly
    interpolated: the correlation between draws is at least exp(-0.01), so interpolation lowers
    the variance by at most 0.5 % between them, and the cost drops by k."""
    taus = np.atleast_1d(np.asarray(tau, dtype=np.float64))
    s = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (width,))
    k = max(1, int(taus.min() / (100.0 * dt)))
    m = (n - 1) // k + 2 if k > 1 else n
    # Imported here: scipy.signal takes 0.5-1 s to import, which every `report` and `compare`
    # would pay for reading a truth.csv through this package.
    from scipy.signal import lfilter

    coarse = np.zeros((m, width))
    for t in taus:
        a = math.exp(-k * dt / t) if t > 0.0 else 0.0
        w = rng.standard_normal((m, width)) * (s * math.sqrt(1.0 - a * a))
        zi = (a * s * rng.standard_normal(width))[None, :]
        coarse += lfilter([1.0], [1.0, -a], w, axis=0, zi=zi)[0]
    if k == 1:
        return coarse
    f = (np.arange(k) / k)[None, :, None]
    fine = coarse[:-1, None, :] * (1.0 - f) + coarse[1:, None, :] * f
    return np.asarray(fine.reshape(-1, width)[:n])


def gm_integral_var(sigma: float | Array, tau: float | Array, horizon: float) -> Array:
    """Variance of the integral over `horizon` s of a Gauss-Markov process (std sigma, time
    constant tau): 2 sigma^2 tau (T - tau (1 - exp(-T / tau)))."""
    s, tau = np.asarray(sigma, dtype=np.float64), np.asarray(tau, dtype=np.float64)
    x = horizon / tau
    return np.asarray(2.0 * s * s * tau * (horizon - tau * -np.expm1(-x)))


def gm_allan_var(sigma: float | Array, tau: float | Array, t: Array) -> Array:
    """Allan variance at averaging times t (s) of a Gauss-Markov process."""
    x = np.asarray(t, dtype=np.float64) / tau
    s2 = np.asarray(sigma, dtype=np.float64) ** 2
    return np.asarray(s2 * tau / t * (2.0 - (3.0 - 4.0 * np.exp(-x) + np.exp(-2.0 * x)) / x))


@dataclass(frozen=True)
class FlickerBank:
    """Bias instability as a sum of Gauss-Markov processes with log-spaced time constants, each
    with the same std: its Allan deviation is flat (within 4%) at 0.664 B over
    [10 tau_min, tau_max / 10], the flicker floor that datasheets quote as bias instability B."""

    taus: Array
    sigma_per_unit: float  # std of each process per unit of B

    def allan_dev(self, t: Array, b: float) -> Array:
        s = self.sigma_per_unit * b
        return np.sqrt(sum(gm_allan_var(s, tau, t) for tau in self.taus))

    def integral_var(self, b: float, horizon: float) -> float:
        return float(np.sum(gm_integral_var(self.sigma_per_unit * b, self.taus, horizon)))


def flicker_bank(tau_min: float, tau_max: float) -> FlickerBank:
    k = max(2, int(math.ceil(2.0 * math.log10(tau_max / tau_min))) + 1)
    taus = np.geomspace(tau_min, tau_max, k)
    band = np.geomspace(10.0 * tau_min, tau_max / 10.0, 25)
    unit = np.sqrt(sum(gm_allan_var(1.0, tau, band) for tau in taus))
    return FlickerBank(taus, float(ALLAN_FLICKER / np.exp(np.mean(np.log(unit)))))


@dataclass(frozen=True)
class ImuErrors:
    """Gyro and accelerometer errors (rad/s, m/s^2) of one realisation."""

    gyro_bias: Array  # (3,) constant turn-on bias
    gyro_drift: Array  # (N, 3) bias instability
    gyro_white: Array  # (N, 3) angle random walk
    gyro_scale: Array  # (3,) scale-factor error (fraction)
    accel_bias: Array  # (3,)
    accel_white: Array  # (N, 3)


def imu_errors(
    n: int, rate_hz: float, imu: Mapping[str, Any], rng: np.random.Generator
) -> ImuErrors:
    """One realisation of the IMU error model of `imu` (the `imu` parameter table)."""
    dt = 1.0 / rate_hz
    arw = imu["gyro_arw_deg_sqrt_h"] * ARW_UNIT
    b = imu["gyro_bias_instability_deg_h"] * DEG_H
    bank = flicker_bank(imu["flicker_tau_min_s"], imu["flicker_tau_max_s"])
    drift = (
        gauss_markov(n, dt, bank.sigma_per_unit * b, bank.taus, rng, 3)
        if b > 0.0
        else np.zeros((n, 3))
    )
    return ImuErrors(
        gyro_bias=rng.standard_normal(3) * imu["gyro_bias_deg_h"] * DEG_H,
        gyro_drift=drift,
        gyro_white=rng.standard_normal((n, 3)) * (arw * math.sqrt(rate_hz)),
        gyro_scale=rng.standard_normal(3) * imu["gyro_scale_ppm"] * 1e-6,
        accel_bias=rng.standard_normal(3) * imu["accel_bias_mps2"],
        accel_white=rng.standard_normal((n, 3))
        * (imu["accel_noise_mps2_sqrt_hz"] * math.sqrt(rate_hz)),
    )


def planet(p: Params) -> tuple[float, float]:
    """(rotation rate rad/s, gravity m/s^2) of the site's planet."""
    return p["site"]["rotation_rate"], p["site"]["gravity"]


def planet_rate_body(p: Params, rot: Array) -> Array:
    """(N, 3) the planet's angular velocity in the body frame: R^T Omega (0, cos lat, sin lat)."""
    rate, _ = planet(p)
    lat = math.radians(p["site"]["latitude_deg"])
    w_enu = rate * np.array([0.0, math.cos(lat), math.sin(lat)])
    return np.einsum("nji,j->ni", rot, w_enu)


def imu(m: Motion, p: Params, rng: np.random.Generator) -> tuple[ImuStream, ImuErrors]:
    """Gyro = (1 + k) (omega + R^T Omega_planet) + b0 + drift + ARW; accel = R^T (a + g up) +
    bias + white noise."""
    e = imu_errors(len(m.t), p["imu"]["rate_hz"], p["imu"], rng)
    _, g = planet(p)
    rate = m.omega_body + planet_rate_body(p, m.rot)
    gyro = rate * (1.0 + e.gyro_scale) + e.gyro_bias + e.gyro_drift + e.gyro_white
    f = np.einsum("nji,nj->ni", m.rot, m.acc_world + np.array([0.0, 0.0, g]))
    accel = f + e.accel_bias + e.accel_white
    return ImuStream(m.t, gyro, accel), e


def flow_curve(p: Params, lighting: str) -> Array:
    """Coefficients c0, c1, c2 of s(h) = c0 + c1 h + c2 h^2 for a lighting class."""
    return np.asarray(p["flow"][f"{lighting}_curve"], dtype=np.float64)


def mounting(p: Params) -> tuple[Array, Array]:
    """(declared, true) sensor->body rotation matrices."""
    declared = Rotation.from_quat(
        _scalar_last(quat_from_rpy(*np.radians(p["flow"]["mount_rpy_deg"])))
    )
    error = Rotation.from_quat(
        _scalar_last(quat_from_rpy(*np.radians(p["flow"]["mount_error_deg"])))
    )
    return declared.as_matrix(), (declared * error).as_matrix()


def _scalar_last(q: Array) -> Array:
    return np.array([q[1], q[2], q[3], q[0]])


def _every(m: Motion, rate_hz: float, what: str, p: Params) -> NDArray[np.int64]:
    """Indices into the IMU-rate motion of a stream at `rate_hz` (a divisor of the IMU rate)."""
    k = p["imu"]["rate_hz"] / rate_hz
    if rate_hz <= 0.0 or abs(k - round(k)) > 1e-9:
        # The simulator's own guard (`sim._check` names where the rates were set).
        raise ConfigError(
            "simulator",
            f"{what} = {rate_hz:g} Hz must divide imu.rate_hz = {p['imu']['rate_hz']:g} Hz",
            key=what,
        )
    return np.arange(0, len(m.t), int(round(k)))


@dataclass(frozen=True)
class FlowTruth:
    scale: Array  # (N,) true flow scale at the IMU rate
    sensor_height: Array  # (N,) m
    quality: Array  # (N,) tracking quality before the sensor reports it


def sensor_height(m: Motion, p: Params) -> Array:
    """True distance from the flow sensor to the ground along its optical axis (m), for the
    ground plane under the body: (body height + lever z) / |cos(axis tilt in the body)|."""
    _, r_true = mounting(p)
    return (m.body_height + p["flow"]["lever_arm_m"][2]) / abs(r_true[2, 2])


def flow(
    m: Motion, p: Params, lighting: str, rng: np.random.Generator
) -> tuple[FlowStream, FlowTruth]:
    """Eq. 8 per axis of the sensor frame: v = s v_true + b + noise, with v_true the sensor's
    velocity (body velocity plus omega x lever arm) and s = s_lighting(h) * surface scale *
    (1 + texture wander). Quantised, clipped; lost tracking reports 0 with quality 0."""
    fp = p["flow"]
    n = len(m.t)
    dt = 1.0 / p["imu"]["rate_hz"]
    _, r_true = mounting(p)
    h = sensor_height(m, p)
    if np.any(h <= 0.0):
        raise ConfigError(
            "simulator",
            f"flow.lever_arm_m z = {fp['lever_arm_m'][2]} puts the sensor below the ground at "
            f"body height {m.body_height.min():.2f} m",
            key="flow.lever_arm_m",
        )
    names = m.surfaces
    s_scale = np.array([p["surface"][s]["scale"] for s in names])[m.surface]
    s_quality = np.array([p["surface"][s]["quality"] for s in names])[m.surface]
    c0, c1, c2 = flow_curve(p, lighting)
    wander = gauss_markov(n, dt, fp["scale_wander"], fp["scale_wander_tau_s"], rng)[:, 0]
    scale = (c0 + c1 * h + c2 * h * h) * s_scale * (1.0 + wander)
    quality = np.clip(
        s_quality + gauss_markov(n, dt, fp["quality_noise"], fp["quality_tau_s"], rng)[:, 0],
        0.0,
        1.0,
    )
    truth = FlowTruth(scale, h, quality)

    i = _every(m, fp["rate_hz"], "flow.rate_hz", p)
    lever = np.asarray(fp["lever_arm_m"])
    v_sensor = (m.vel_body[i] + np.cross(m.omega_body[i], lever)) @ r_true
    q = quality[i]
    bias = rng.standard_normal(2) * fp["bias_mps"]
    noise = rng.standard_normal((len(i), 2)) * (fp["noise_mps"] / np.maximum(q, 0.1))[:, None]
    v = scale[i, None] * v_sensor[:, :2] + bias + noise
    lost = q < fp["fail_quality"]
    v[lost] = 0.0
    res = fp["resolution_mps"]
    v = np.clip(np.round(v / res) * res, -fp["range_mps"], fp["range_mps"])
    hr = fp["height_resolution_m"]
    h_meas = h[i] + rng.standard_normal(len(i)) * fp["height_noise_m"]
    h_meas = np.clip(np.round(h_meas / hr) * hr, hr, fp["height_max_m"])
    q_rep = np.where(lost, 0.0, np.round(q, 2))
    keep = rng.uniform(size=len(i)) >= fp["missing_fraction"]
    keep[0] = True
    return FlowStream(m.t[i][keep], v[keep], h_meas[keep], q_rep[keep]), truth


@dataclass(frozen=True)
class WheelTruth:
    slip_ratio: Array  # (N,) longitudinal slip ratio of the mean wheel
    slip: NDArray[np.bool_]  # (N,) truth label: slipping or skidding


def _bursts(m: Motion, p: Params, rng: np.random.Generator) -> tuple[Array, Array]:
    """Slip bursts while driving: (N,) extra slip on the left and on the right wheels."""
    w = p["wheels"]
    n = len(m.t)
    left = np.zeros(n)
    right = np.zeros(n)
    driving = m.speed_cmd != 0.0
    t_drive = float(np.count_nonzero(driving)) / p["imu"]["rate_hz"]
    k = rng.poisson(w["burst_per_h"] * t_drive / 3600.0)
    idx = np.flatnonzero(driving)
    if k == 0 or idx.size == 0:
        return left, right
    starts = rng.choice(idx, size=k)
    for s in starts:
        end = np.searchsorted(m.t, m.t[s] + w["burst_s"] * rng.uniform(0.5, 1.5))
        slip = w["burst_slip"] * rng.uniform(0.5, 1.5)
        side = rng.integers(0, 3)  # left, right or both
        if side in (0, 2):
            left[s:end] += slip
        if side in (1, 2):
            right[s:end] += slip
    return left * driving, right * driving


def wheels(m: Motion, p: Params, rng: np.random.Generator) -> tuple[WheelStream, WheelTruth]:
    """Skid-steer encoders: side ground speed v -/+ omega_z chi track / 2 (chi > 1: the wheels
    skid in turns), times (1 + slip) with slip from the surface, the uphill slope and bursts,
    divided by each soft wheel's varying radius ratio; noisy and quantised surface speed."""
    w = p["wheels"]
    n = len(m.t)
    dt = 1.0 / p["imu"]["rate_hz"]
    v = m.vel_body[:, 0]
    wz = m.omega_body[:, 2]
    driving = m.speed_cmd != 0.0
    base = np.array([p["surface"][s]["slip"] for s in m.surfaces])[m.surface]
    per_slope = np.array([p["surface"][s]["slope_slip"] for s in m.surfaces])[m.surface]
    uphill = m.rot[:, 2, 0] * np.sign(m.speed_cmd)
    slope = per_slope * (np.maximum(uphill, 0.0) - 0.5 * np.maximum(-uphill, 0.0))
    common = (base + slope) * driving
    b_left, b_right = _bursts(m, p, rng)
    half = 0.5 * w["skid_factor"] * w["track_m"] * wz
    side = np.column_stack([(v - half), (v + half)])
    slip_side = np.column_stack([common + b_left, common + b_right])
    surface_speed = side + v[:, None] * slip_side
    radius = (
        1.0
        + rng.standard_normal(4) * w["radius_static"]
        + gauss_markov(n, dt, w["radius_wander"], w["radius_tau_s"], rng, 4)
    )
    i = _every(m, w["rate_hz"], "wheels.rate_hz", p)
    # Columns fl, fr, rl, rr: front and rear wheels of a side share its surface speed.
    per_wheel = surface_speed[i][:, [0, 1, 0, 1]] / radius[i]
    per_wheel += rng.standard_normal(per_wheel.shape) * w["noise_mps"]
    res = w["resolution_mps"]
    per_wheel = np.round(per_wheel / res) * res
    ratio = common + 0.5 * (b_left + b_right)
    moving = ~m.parked
    slip = moving & (
        (np.abs(ratio) > w["slip_flag_ratio"])
        | (np.abs(m.yaw_rate_cmd) > math.radians(w["slip_flag_yaw_dps"]))
    )
    return WheelStream(m.t[i], per_wheel, WHEEL_NAMES), WheelTruth(ratio, slip)


def reference(m: Motion, p: Params, rng: np.random.Generator) -> ReferenceStream:
    """GPS-INS: truth plus Gauss-Markov and white position noise, occasional position jumps
    that hold for a while, and an INS attitude with small Gauss-Markov errors."""
    r = p["reference"]
    i = _every(m, r["rate_hz"], "reference.rate_hz", p)
    t = m.t[i]
    n = len(i)
    dt = 1.0 / r["rate_hz"]
    sig = np.array([r["noise_m"], r["noise_m"], r["noise_up_m"]])
    err = gauss_markov(n, dt, sig, r["noise_tau_s"], rng, 3)
    err += rng.standard_normal((n, 3)) * r["white_m"]
    k = rng.poisson(r["jumps_per_h"] * (t[-1] - t[0]) / 3600.0)
    for t0 in rng.uniform(t[0], t[-1], k):
        a = rng.uniform(0.0, 2.0 * math.pi)
        size = r["jump_m"] * rng.uniform(0.5, 1.5)
        hold = (t >= t0) & (t < t0 + r["jump_s"] * rng.uniform(0.5, 1.5))
        err[hold] += size * np.array([math.cos(a), math.sin(a), 0.5 * rng.standard_normal()])
    att = gauss_markov(n, dt, np.radians(r["attitude_noise_deg"]), r["attitude_tau_s"], rng, 3)
    rot = Rotation.from_rotvec(att[:, 2:3] * np.array([0.0, 0.0, 1.0]))
    rot = rot * Rotation.from_quat(m.quat[i][:, [1, 2, 3, 0]])
    rot = rot * Rotation.from_rotvec(np.column_stack([att[:, :2], np.zeros(n)]))
    q = rot.as_quat()[:, [3, 0, 1, 2]]
    q *= np.where(q[:, :1] < 0.0, -1.0, 1.0)
    return ReferenceStream(t, m.position[i] + err, q)


def stationary(m: Motion, p: Params) -> StationaryStream:
    """The vehicle's own knowledge: parked from `delay_s` after a stop (from power-on at the
    start) until the last parked sample before it moves again. Change points only."""
    parked = m.parked
    edges = np.flatnonzero(np.diff(parked.astype(np.int8))) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [len(parked)]]) - 1
    delay = p["stationary"]["delay_s"]
    times: list[float] = []
    flags: list[bool] = []
    for a, b in zip(starts, ends, strict=True):
        if not parked[a]:
            continue
        on = m.t[a] + (0.0 if a == 0 else delay)
        if on >= m.t[b]:
            continue
        times.append(float(on))
        flags.append(True)
        if b < len(parked) - 1:
            times.append(float(m.t[b]))
            flags.append(False)
    if not times or times[0] > m.t[0]:
        times.insert(0, float(m.t[0]))
        flags.insert(0, False)
    return StationaryStream(np.array(times), np.array(flags, dtype=bool))


def honest_densities(m: Motion, p: Params) -> tuple[float, float]:
    """(speed m/s/sqrt(Hz), gyro rad/s/sqrt(Hz)) white-noise densities whose random walk has,
    at the end of the log, the variance the simulated errors give there.

    Speed: the texture wander of the scale (Gauss-Markov, over the driving time, times the mean
    square speed), white flow noise at the surfaces' mean quality and the constant bias
    (T_drive^2).
    Gyro: angle random walk, the scale factor times the net heading change (its mean square
    over the log, doubled: the random walk of the same mean variance), and the bias
    wander (bias-instability bank) over each stretch between stops, where the default
    estimator measures the bias; the turn-on bias only when the log never stops. Deterministic
    errors the default estimator removes (the scale curve s(h), the planet's rotation) are not
    in it.
    """
    fp, ip = p["flow"], p["imu"]
    horizon = float(m.t[-1] - m.t[0])
    driving = m.speed_cmd != 0.0
    t_drive = float(np.count_nonzero(driving)) / ip["rate_hz"]
    v2 = float(np.mean(m.vel_body[driving, 0] ** 2)) if driving.any() else 0.0
    quality = np.array([p["surface"][s]["quality"] for s in m.surfaces])[m.surface]
    white2 = float(np.mean((fp["noise_mps"] / np.maximum(quality, 0.1)) ** 2))
    var_v = (
        v2 * float(gm_integral_var(fp["scale_wander"], fp["scale_wander_tau_s"], t_drive))
        if t_drive > 0.0
        else 0.0
    )
    var_v += white2 / fp["rate_hz"] * horizon
    var_v += (fp["bias_mps"] * t_drive) ** 2
    # A scale-factor error turns the heading by itself times the net (unwrapped) heading
    # change, which comes back as the vehicle turns back; as a random walk with the same mean
    # variance over the log, twice the mean square.
    heading_change = np.cumsum(m.yaw_rate_cmd) / ip["rate_hz"]
    net2 = 2.0 * float(np.mean(heading_change**2))
    bank = flicker_bank(ip["flicker_tau_min_s"], ip["flicker_tau_max_s"])
    var_w = (ip["gyro_arw_deg_sqrt_h"] * ARW_UNIT) ** 2 * horizon
    # The default estimator measures the bias at every stop, so the slow bias wander and the
    # turn-on bias only accumulate over each stretch between stops.
    b = ip["gyro_bias_instability_deg_h"] * DEG_H
    stretches, stops = _stretches_between_stops(m, ip["rate_hz"])
    for stretch in stretches:
        var_w += bank.integral_var(b, stretch)
    if not stops:
        var_w += (ip["gyro_bias_deg_h"] * DEG_H * horizon) ** 2
    var_w += (ip["gyro_scale_ppm"] * 1e-6) ** 2 * net2
    return math.sqrt(var_v / horizon), math.sqrt(var_w / horizon)


def _stretches_between_stops(
    m: Motion, rate_hz: float, min_stop_s: float = 5.0
) -> tuple[list[float], int]:
    """Lengths (s) of the stretches between stops of at least min_stop_s, and the number of
    such stops (0: the one stretch is the whole log)."""
    parked = np.r_[0, (m.speed_cmd == 0.0).astype(np.int8), 0]
    edges = np.flatnonzero(np.diff(parked))
    long_stops = [
        (a, b)
        for a, b in zip(edges[::2], edges[1::2], strict=True)
        if (b - a) >= min_stop_s * rate_hz
    ]
    cuts = [0, *(i for stop in long_stops for i in stop), len(m.speed_cmd)]
    lengths = [(b - a) / rate_hz for a, b in zip(cuts[::2], cuts[1::2], strict=True) if b > a]
    return lengths, len(long_stops)


def flow_scale(
    h: float | Sequence[float] | Array,
    lighting: str = "night",
    surface: str = "sand",
    p: Params | None = None,
) -> Array:
    """The simulator's true mean flow scale s(h) (eq. 8) at sensor heights h (m), for a
    lighting class and surface (texture wander excluded). `p`: a resolved parameter tree
    (default: the defaults)."""
    from .params import resolve

    params = p if p is not None else resolve(None)
    c0, c1, c2 = flow_curve(params, lighting)
    hh = np.asarray(h, dtype=np.float64)
    return np.asarray((c0 + c1 * hh + c2 * hh * hh) * params["surface"][surface]["scale"])
