"""Simulator parameters: one tree of defaults, the presets as overrides of it, and `--set` parsing.

Every leaf of `DEFAULTS` can be overridden by its dotted name (`imu.grade`, `path.length_m`,
`surface.sand.scale`, `duration_s`). An unknown name or a value of the wrong type is an error
that lists what is known; values are checked by the configuration's own rules
(`flowodom.config.coerce`). IMU keys left at NaN take the value of the chosen `imu.grade`.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable, Mapping
from typing import Any

from ..config import coerce, parse_value
from ..constants import PLANETS  # rotation rate (rad/s) and gravity (m/s^2)
from ..errors import ConfigError

Params = dict[str, Any]

NAN = math.nan


# IMU grades: the values an `imu.*` key takes when left at NaN.
GRADES: dict[str, dict[str, float]] = {
    # Honeywell HG1700 (AG58): tactical-grade ring-laser gyros.
    "hg1700": {
        "gyro_arw_deg_sqrt_h": 0.125,
        "gyro_bias_instability_deg_h": 1.0,
        "gyro_bias_deg_h": 0.5,
        "gyro_scale_ppm": 150.0,
        "accel_noise_mps2_sqrt_hz": 5e-4,
        "accel_bias_mps2": 0.01,
    },
    # A consumer MEMS part (MPU-6000 / BMI088 class).
    "mems": {
        "gyro_arw_deg_sqrt_h": 0.5,
        "gyro_bias_instability_deg_h": 10.0,
        "gyro_bias_deg_h": 360.0,
        "gyro_scale_ppm": 3000.0,
        "accel_noise_mps2_sqrt_hz": 2e-3,
        "accel_bias_mps2": 0.3,
    },
}


def _surface(scale: float, quality: float, slip: float, slope_slip: float) -> dict[str, float]:
    return {"scale": scale, "quality": quality, "slip": slip, "slope_slip": slope_slip}


DEFAULTS: Params = {
    "kind": "drive",  # drive: one log; calibration: one log per straight calibration run
    "duration_s": 0.0,  # 0: until path.length_m is driven; else the log lasts this long
    "scale": 1.0,  # shortens a preset: multiplies length, duration and stop lengths
    "t0_s": 0.0,  # time of the first sample (s)
    # Without a reference the rover is told its start pose (meta.toml [initial]): the position
    # exactly (the map origin), the heading with this error (e.g. from a star tracker).
    "initial_heading_sigma_deg": 0.5,
    "lighting": "day",  # day | night: selects the flow scale curve
    "site": {
        "planet": "earth",
        "latitude_deg": 47.1,
        "longitude_deg": -119.3,  # with the date: the magnetic field (IGRF-14) of an Earth site
        "date": "2009-05-15",
        "rotation_rate": NAN,  # planet = custom: rotation rate (rad/s)
        "gravity": NAN,  # planet = custom: gravity (m/s^2)
    },
    "path": {
        "length_m": 300.0,  # total distance driven
        "leg_min_m": 10.0,  # straight legs between waypoints
        "leg_max_m": 40.0,
        "turn_min_deg": 20.0,  # turns in place between legs (random sign)
        "turn_max_deg": 150.0,
        "turn_rate_dps": 8.0,
        "turn_accel_dps2": 4.0,
        "speed_mps": 0.3,  # cruise speed
        "speed_jitter": 0.15,  # per-leg speed varies by up to this fraction
        "accel_mps2": 0.05,
        "arc_fraction": 0.2,  # fraction of legs driven as arcs rather than straight
        "arc_rate_dps": 1.5,  # yaw rate on an arc at cruise speed
        "reverse_fraction": 0.0,  # fraction of legs driven backwards
        "stop_every": 4,  # a stop (recharging) after every N legs; 0: never
        "stop_min_s": 30.0,
        "stop_max_s": 120.0,
        "start_stop_s": 30.0,  # parked at the start (for tilt and bias estimation)
        "end_stop_s": 20.0,
        "heights_m": [0.4],  # body heights, cycled at successive stops
        "height_rate_mps": 0.02,  # active-suspension speed
        "surfaces": ["sand"],  # surfaces in order of driving
        "surface_change_s": 0.0,  # driving time on one surface before the next; 0: never
    },
    "terrain": {
        "hills": 1,  # Gaussian hills placed across the path
        "hill_height_m": 1.5,
        "hill_sigma_m": 10.0,
        "undulation_m": 0.1,  # amplitude of gentle random undulations
        "undulation_wavelength_m": 30.0,
        "crater_depth_m": 0.0,  # a bowl under the whole path (lunar-crater)
        "crater_radius_m": 60.0,
    },
    "calibration": {  # kind = calibration
        "heights_m": [0.2, 0.3, 0.4, 0.5, 0.6],
        "lightings": ["day", "night"],
        "repeats": 2,
        "run_min_m": 10.0,
        "run_max_m": 30.0,
    },
    "surface": {
        # scale: multiplies the height curve; quality: mean tracking quality (0..1);
        # slip: base longitudinal wheel slip ratio; slope_slip: extra slip ratio per unit sine
        # of the uphill slope (half that, negative, downhill). moses-lake-night's loose sand
        # slips more (its preset).
        "sand": _surface(1.06, 0.70, 0.005, 0.3),
        "dirt": _surface(1.00, 0.85, 0.002, 0.3),
        "mud": _surface(0.98, 0.80, 0.006, 0.3),
        "grass": _surface(1.03, 0.75, 0.004, 0.3),
        "asphalt": _surface(0.99, 0.90, 0.001, 0.3),
        "poured_concrete": _surface(1.02, 0.32, 0.001, 0.3),
        "painted_concrete": _surface(0.95, 0.10, 0.001, 0.3),
    },
    "flow": {
        "rate_hz": 100.0,
        "mount_rpy_deg": [0.0, 0.0, 90.0],  # declared sensor->body rotation (meta.toml)
        "mount_error_deg": [0.0, 0.0, 1.0],  # true minus declared (an uncalibrated offset)
        "lever_arm_m": [0.35, 0.0, -0.12],  # sensor position in the body frame
        # s(h) = c0 + c1 h + c2 h^2, h the sensor's height over the ground (m).
        "day_curve": [0.87875, 0.45, -0.375],
        "night_curve": [1.18625, -0.75, 0.875],
        "scale_wander": 0.01,  # Gauss-Markov texture variation of the scale (fraction)
        "scale_wander_tau_s": 20.0,
        "bias_mps": 1e-4,  # std of the constant per-axis bias b of eq. 8
        "noise_mps": 0.004,  # per-sample white noise std at quality 1 (grows as 1/quality)
        "quality_noise": 0.08,  # Gauss-Markov variation of the tracking quality
        "quality_tau_s": 1.0,
        "fail_quality": 0.15,  # below this the sensor loses track: reports 0 with quality 0
        "missing_fraction": 0.0,  # samples lost entirely (serial frame loss)
        "resolution_mps": 3e-4,
        "range_mps": 10.0,
        "height_noise_m": 0.005,
        "height_resolution_m": 0.01,
        "height_max_m": 2.5,
        "min_quality": 0.05,  # written to meta.toml: drop the tracking failures
    },
    "imu": {
        "grade": "hg1700",
        "rate_hz": 200.0,
        "gyro_arw_deg_sqrt_h": NAN,  # angle random walk
        "gyro_bias_instability_deg_h": NAN,  # flicker floor B (Allan minimum = 0.664 B)
        "gyro_bias_deg_h": NAN,  # std of the constant turn-on bias per axis
        "gyro_scale_ppm": NAN,  # std of the per-axis scale-factor error
        "accel_noise_mps2_sqrt_hz": NAN,
        "accel_bias_mps2": NAN,  # std of the constant per-axis bias
        "flicker_tau_min_s": 2.0,  # flat Allan floor from 10 tau_min to tau_max / 10
        "flicker_tau_max_s": 1e5,
    },
    "wheels": {
        "rate_hz": 20.0,
        "track_m": 0.7,  # distance between the left and right wheels
        "skid_factor": 1.6,  # turning in place spins the wheels this much faster than ideal
        "burst_per_h": 6.0,  # slip bursts (a wheel pair digs in) per hour of driving
        "burst_s": 4.0,
        "burst_slip": 0.2,
        "radius_static": 0.003,  # std of each wheel's fixed radius error (fraction)
        "radius_wander": 0.004,  # Gauss-Markov radius variation of soft wheels
        "radius_tau_s": 120.0,
        "noise_mps": 0.002,
        "resolution_mps": 0.001,
        "slip_flag_ratio": 0.02,  # truth label: slip when the ratio exceeds this
        "slip_flag_yaw_dps": 0.5,  # ... or the body turns faster than this (skid)
    },
    "reference": {
        "enabled": True,
        "rate_hz": 10.0,
        "noise_m": 0.15,  # Gauss-Markov horizontal error (std per axis)
        "noise_up_m": 0.25,
        "noise_tau_s": 30.0,
        "white_m": 0.02,
        "jumps_per_h": 4.0,  # position jumps (multipath, re-convergence)
        "jump_m": 1.0,
        "jump_s": 40.0,
        "attitude_noise_deg": [0.02, 0.02, 0.1],  # roll, pitch, yaw Gauss-Markov std
        "attitude_tau_s": 60.0,
    },
    # The magnetometer (sim/magnetic.py): the site's field through the vehicle's iron,
    # m = A b + h (A soft iron, symmetric: diag and xy, xz, yz), motors, steel, noise.
    "mag": {
        "enabled": False,
        "rate_hz": 20.0,
        "mount_rpy_deg": [0.0, 0.0, 0.0],  # sensor -> body (meta.toml [mag] mount_rpy_deg)
        "hard_iron_uT": [8.0, -5.0, 12.0],
        "soft_iron_diag": [1.04, 0.97, 1.0],
        "soft_iron_offdiag": [0.02, 0.0, 0.0],
        "noise_uT": 0.3,  # white, per axis
        "motor_uT": [0.0, 0.4, 1.2],  # body-frame field of the motors at cruise (or turn) rate
        "steel_per_h": 0.0,  # spans beside steel (a fence, a culvert): a fixed world offset
        "steel_uT": 20.0,  # its size
        "steel_s": 20.0,  # its length
    },
    # An AHRS's own attitude (the orientation stream): the truth with slow and white errors.
    "ahrs": {
        "enabled": False,
        "rate_hz": 50.0,
        "noise_deg": [0.1, 0.1, 0.5],  # white roll, pitch, yaw
        "bias_deg": [0.3, 0.3, 2.0],  # Gauss-Markov roll, pitch, yaw std
        "tau_s": 300.0,
        "north": "true",  # true | magnetic: its yaw from magnetic north (turned by declination)
    },
    "stationary": {"delay_s": 0.5},  # the vehicle flags a stop this long after stopping
    "truth": {"rate_hz": 50.0},  # rows of truth.csv (the in-memory truth is at the IMU rate)
}

CHOICES: dict[str, tuple[str, ...]] = {
    "kind": ("drive", "calibration"),
    "lighting": ("day", "night"),
    "site.planet": (*PLANETS, "custom"),
    "imu.grade": tuple(GRADES),
    "ahrs.north": ("true", "magnetic"),
}
_LIST_CHOICES: dict[str, tuple[str, ...]] = {
    "path.surfaces": tuple(DEFAULTS["surface"]),
    "calibration.lightings": ("day", "night"),
}

PRESETS: dict[str, tuple[str, Params]] = {
    "moses-lake-night": (
        "about 700 m at night on sand at Moses Lake (47.1 N): straight runs, turns in place, "
        "recharging stops and two hills (the paper's representative run)",
        {
            "lighting": "night",
            "site": {"latitude_deg": 47.1},
            "path": {"length_m": 700.0, "stop_every": 5, "stop_min_s": 60.0},
            "terrain": {"hills": 2, "hill_height_m": 2.0},
            # Loose sand shears under the drawbar pull a slope asks for: about 12 % slip up a
            # 7 deg flank. Assumed, not from the paper: at the default 0.3 the wheels' only
            # unlearnable slip here was 0.3 % of the distance and they beat the flow
            # (docs/simulator.md, "Wheels against flow").
            "surface": {"sand": {"slope_slip": 1.0}},
        },
    ),
    "drift-2h": (
        "a two-hour trial (like the paper's Fig. 3): continuous driving, stops and body-height "
        "changes on dirt in daylight",
        {
            "duration_s": 7200.0,
            "path": {
                "length_m": math.inf,
                "surfaces": ["dirt"],
                "heights_m": [0.4, 0.3, 0.5],
                "stop_every": 6,
            },
            "terrain": {"hills": 4},
        },
    ),
    "calibration-heights": (
        "straight 10-30 m runs at body heights 0.2-0.6 m, day and night, on sand (like Fig. 9): "
        "one log per run",
        {
            "kind": "calibration",
            "terrain": {"hills": 0, "undulation_m": 0.02},
            "reference": {"noise_m": 0.03, "noise_up_m": 0.05, "jumps_per_h": 0.0},
            "wheels": {"burst_per_h": 0.0},
        },
    ),
    "mixed-surfaces": (
        "at least five minutes of driving on each of seven surfaces, with turns, arcs, reversing "
        "and slip bursts",
        {
            "duration_s": 3600.0,
            "path": {
                "length_m": math.inf,
                "surfaces": [
                    "asphalt",
                    "grass",
                    "dirt",
                    "mud",
                    "sand",
                    "poured_concrete",
                    "painted_concrete",
                ],
                "surface_change_s": 300.0,
                "arc_fraction": 0.4,
                "reverse_fraction": 0.1,
                "stop_every": 3,
                "stop_min_s": 10.0,
                "stop_max_s": 30.0,
            },
            "wheels": {"burst_per_h": 20.0},
        },
    ),
    "lunar-crater": (
        "inside a permanently shadowed polar crater on the Moon (85 S): darkness, long stops "
        "(recharging, drilling with the body lowered) and short drives",
        {
            "lighting": "night",
            "site": {"planet": "moon", "latitude_deg": -85.0},
            "path": {
                "length_m": 150.0,
                "leg_min_m": 5.0,
                "leg_max_m": 15.0,
                "speed_mps": 0.1,
                "stop_every": 1,
                "stop_min_s": 300.0,
                "stop_max_s": 900.0,
                "heights_m": [0.45, 0.25],
                "surfaces": ["sand"],
            },
            "terrain": {"hills": 0, "crater_depth_m": 6.0, "crater_radius_m": 60.0},
            "reference": {"enabled": False},
        },
    ),
}


# Overrides that switch every sensor error off (ideal sensors, unit flow scale, no planet
# rotation): the estimator on such a log must reproduce the truth.
IDEAL: Params = {
    "site": {"planet": "custom", "rotation_rate": 0.0, "gravity": 9.80665},
    "flow": {
        "day_curve": [1.0, 0.0, 0.0],
        "night_curve": [1.0, 0.0, 0.0],
        "mount_error_deg": [0.0, 0.0, 0.0],
        "scale_wander": 0.0,
        "bias_mps": 0.0,
        "noise_mps": 0.0,
        "quality_noise": 0.0,
        "resolution_mps": 1e-12,
        "height_noise_m": 0.0,
        "height_resolution_m": 1e-9,
    },
    "surface": {
        s: {"scale": 1.0, "quality": 1.0, "slip": 0.0, "slope_slip": 0.0}
        for s in DEFAULTS["surface"]
    },
    "wheels": {
        "skid_factor": 1.0,
        "burst_per_h": 0.0,
        "radius_static": 0.0,
        "radius_wander": 0.0,
        "noise_mps": 0.0,
        "resolution_mps": 1e-12,
    },
    "imu": {
        "gyro_arw_deg_sqrt_h": 0.0,
        "gyro_bias_instability_deg_h": 0.0,
        "gyro_bias_deg_h": 0.0,
        "gyro_scale_ppm": 0.0,
        "accel_noise_mps2_sqrt_hz": 0.0,
        "accel_bias_mps2": 0.0,
    },
    "reference": {
        "noise_m": 0.0,
        "noise_up_m": 0.0,
        "white_m": 0.0,
        "jumps_per_h": 0.0,
        "attitude_noise_deg": [0.0, 0.0, 0.0],
    },
}


def preset_names() -> tuple[str, ...]:
    return tuple(PRESETS)


def leaves(tree: Mapping[str, Any], prefix: str = "") -> Iterable[tuple[str, Any]]:
    for k, v in tree.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            yield from leaves(v, name + ".")
        else:
            yield name, v


def _coerce(name: str, default: Any, value: Any, where: str) -> Any:
    # Vectors of a fixed size (angles, positions, a curve's coefficients) keep their length.
    fixed = isinstance(default, list) and len(default) == 3
    fixed = fixed and name.endswith(("_deg", "_m", "_curve"))
    if isinstance(default, list) and default and not value:
        raise ConfigError(where, f"{name} must be a non-empty list, got {value!r}")
    return coerce(
        name,
        default,
        value,
        where,
        choices=CHOICES.get(name) or _LIST_CHOICES.get(name),
        length=3 if fixed else None,
    )


def _set(tree: Params, name: str, value: Any) -> None:
    *path, leaf = name.split(".")
    node = tree
    for p in path:
        node = node[p]
    node[leaf] = value


def _known(name: str, known: Mapping[str, Any]) -> str:
    section = name.rpartition(".")[0]
    near = [k for k in known if k.rpartition(".")[0] == section] if section else []
    near = near or [k for k in known if "." not in k] + sorted({k.split(".")[0] for k in known})
    return ", ".join(dict.fromkeys(near))


def resolve(
    preset: str | None,
    overrides: Mapping[str, Any] | None = None,
    where: str = "simulator parameter",
) -> Params:
    """The full parameter tree of a preset (None: the defaults) with `overrides` applied.

    `overrides` maps dotted names (or nested tables) to values; IMU NaNs are filled from the
    grade afterwards, so `imu.grade = "mems"` changes every IMU figure not given explicitly.
    """
    params = copy.deepcopy(DEFAULTS)
    known = dict(leaves(DEFAULTS))
    layers: list[tuple[str, Mapping[str, Any]]] = []
    if preset is not None:
        if preset not in PRESETS:
            raise ConfigError(repr(preset), f"unknown preset (known: {', '.join(PRESETS)})")
        layers.append((f"preset {preset}", PRESETS[preset][1]))
    layers.append((where, overrides or {}))
    for source, layer in layers:
        for name, value in dict(leaves(layer)).items():
            if name not in known:
                raise ConfigError(
                    source, f"unknown parameter {name!r} (known: {_known(name, known)})"
                )
            _set(params, name, _coerce(name, known[name], value, source))
    site = params["site"]
    if site["planet"] == "custom":
        if math.isnan(site["rotation_rate"]) or math.isnan(site["gravity"]):
            raise ConfigError(
                where, "site.planet = custom needs site.rotation_rate and site.gravity"
            )
    else:
        site["rotation_rate"], site["gravity"] = PLANETS[site["planet"]]
    grade = GRADES[params["imu"]["grade"]]
    for key, value in grade.items():
        if math.isnan(params["imu"][key]):
            params["imu"][key] = value
    return params


def parse_set(items: Iterable[str]) -> dict[str, Any]:
    """`name=value` strings (value in TOML syntax; a bare word is a string) as overrides."""
    out: dict[str, Any] = {}
    for item in items:
        lhs, sep, rhs = item.partition("=")
        name = lhs.strip()
        if not sep or not name:
            raise ConfigError(f"--set {item!r}", "expected name=value, e.g. imu.grade=mems")
        out[name] = parse_value(rhs)
    return out


def parameter_table() -> list[tuple[str, Any]]:
    """Every parameter with its default (for documentation and error messages)."""
    return list(leaves(DEFAULTS))
