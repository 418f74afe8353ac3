"""The configuration: every key, its default and its meaning, in one table.

Precedence, lowest first: these defaults, the log's own `meta.toml`, each `--config FILE` in
order, then each `--set section.key=value`. Unknown sections or keys are an error, so a typo
never silently does nothing. `flowodom config` prints this table as commented TOML.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ConfigError


@dataclass(frozen=True)
class Key:
    default: Any
    doc: str
    choices: tuple[str, ...] | None = None


# One place documents every key. Later features add their sections here, next to their doc.
SCHEMA: dict[str, tuple[str, dict[str, Key]]] = {
    "motion": (
        "How flow speed becomes a velocity (paper section 2.1).",
        {
            "model": Key(
                "nonholonomic",
                "nonholonomic: v = speed * body x axis (eq. 3); holonomic: v = the full 2-D flow "
                "vector in the body frame, for platforms that slide sideways",
                ("nonholonomic", "holonomic"),
            ),
        },
    ),
    "flow": (
        "The optical-flow sensor and its mounting on the body.",
        {
            "kind": Key(
                "metric",
                "metric: the sensor reports ground velocity in m/s (the paper's unit); angular: it "
                "reports image-motion rate in rad/s (PMW3901, PAA5100, PX4FLOW)",
                ("metric", "angular"),
            ),
            "mount_rpy_deg": Key(
                [0.0, 0.0, 0.0],
                "rotation from sensor frame to body frame as roll, pitch, yaw (deg, ZYX)",
            ),
            "lever_arm_m": Key(
                [0.0, 0.0, 0.0],
                "sensor position in the body frame (m); its rotational velocity is removed",
            ),
            "min_quality": Key(
                -math.inf,
                "flow samples with quality below this are dropped as tracking failures",
            ),
            "angular_scale": Key(
                1.0,
                "angular flow: factor on the logged image-motion rate; nominal counts-per-radian "
                "over the true one calibrates a sensor (docs/angular-flow.md)",
            ),
            "gyro_compensation": Key(
                True,
                "angular flow: remove the body rotation rate (gyro) from the image motion",
            ),
            "height_source": Key(
                "range",
                "angular flow: range: the log's height column, distance along the optical axis "
                "(range finder, time of flight, the sensor's own); fixed: fixed_height_m above "
                "flat ground, turned into the range along the tilted optical axis",
                ("range", "fixed"),
            ),
            "fixed_height_m": Key(
                0.0,
                "angular flow: height above the ground (m) when height_source = fixed, for "
                "sensors without a range finder",
            ),
            "min_height_m": Key(
                0.0,
                "angular flow: samples whose range along the optical axis is below this (m) are "
                "dropped (the sensor cannot focus; PMW3901: about 0.08)",
            ),
        },
    ),
    "noise": (
        "Noise densities for covariance propagation (eq. 6). Defaults are the paper's measured "
        "drift rates: 1.2 m/sqrt(h) in distance and 2.5 deg/sqrt(h) in heading.",
        {
            "speed_density": Key(0.02, "speed white-noise density, m/s per sqrt(Hz)"),
            "gyro_density": Key(
                7.27e-4, "angular-rate white-noise density, rad/s per sqrt(Hz) (all axes)"
            ),
            "gyro_bias_sigma": Key(
                4.8e-6,
                "gyro bias left after calibration (rad/s; 1 deg/h, an HG1700): bounds the "
                "gyrocompass heading accuracy",
            ),
        },
    ),
    "site": (
        "Where the vehicle is: the planet's rotation and gravity (paper section 2.2).",
        {
            "planet": Key(
                "earth",
                "earth (7.292115e-5 rad/s, 9.80665 m/s^2) or moon (2.6617e-6 rad/s, 1.62 m/s^2); "
                "custom: use rotation_rate and gravity",
                ("earth", "moon", "custom"),
            ),
            "latitude_deg": Key(
                math.nan,
                "site latitude (deg, north positive); nan: from the log's geodetic reference, "
                "else unknown (planet-rate removal and gyrocompassing then stay off)",
            ),
            "rotation_rate": Key(7.292115e-5, "planet rotation rate when planet = custom (rad/s)"),
            "gravity": Key(9.80665, "gravity when planet = custom (m/s^2)"),
        },
    ),
    "attitude": (
        "Improved attitude estimation (paper section 2.2). Every switch off gives exactly the "
        "section 2.1 estimator.",
        {
            "remove_planet_rate": Key(
                True,
                "subtract the planet's rotation (rotated into the body frame with the current "
                "attitude); needs [site] latitude_deg or a geodetic reference",
            ),
            "estimate_gyro_bias": Key(
                True, "average the gyro while stationary (planet rate removed) and subtract it"
            ),
            "bias_min_s": Key(2.0, "a stop must last this long (s) before its mean is the bias"),
            "gravity_tilt": Key(
                True,
                "merge accelerometer roll/pitch (low-pass) with gyro roll/pitch (the exactly "
                "complementary high-pass): a matched Butterworth pair",
            ),
            "tilt_cutoff_hz": Key(0.05, "cutoff of the complementary pair (Hz)"),
            "tilt_order": Key(2, "Butterworth order of the low-pass (second-order sections)"),
            "tilt_reset_s": Key(
                2.0,
                "after this long stationary (s), roll/pitch are reset to the accelerometer's "
                "(the paper's stationary tilt reset)",
            ),
            "tilt_sigma_deg": Key(
                0.1, "accelerometer tilt error floor (deg): linear acceleration, accel bias"
            ),
            "imu_rate_hz": Key(
                0.0, "nominal IMU rate for the filter design (Hz); 0: from the first samples"
            ),
            "clamp_rate_when_stationary": Key(
                True, "hold the attitude (angular rate = 0) while stationary"
            ),
            "gyrocompass": Key(
                False,
                "while stationary before the first motion, estimate heading from the sensed "
                "planet rate (needs a tactical-grade gyro) and start from it",
            ),
            "gyrocompass_min_s": Key(60.0, "minimum parked time (s) before gyrocompassing"),
        },
    ),
    "stationary": (
        "Deciding that the vehicle is parked (used by every clamp and by the bias estimate).",
        {
            "source": Key(
                "auto",
                "auto: the log's stationary stream if it has one, else wheels, else imu; "
                "wheels: every wheel still and no rotation; imu: IMU windows (and the flow "
                "speed, when use_flow)",
                ("auto", "log", "wheels", "imu"),
            ),
            "time_constant_s": Key(0.2, "averaging time of the IMU window statistics (s)"),
            "gyro_threshold": Key(
                0.005, "largest |mean rate| per axis, bias removed (rad/s); a 1 deg/s turn fails"
            ),
            "gyro_std_threshold": Key(0.01, "largest rate standard deviation per axis (rad/s)"),
            "accel_std_threshold": Key(
                0.05, "largest accelerometer standard deviation per axis (m/s^2)"
            ),
            "use_flow": Key(
                True,
                "imu source also needs the flow speed below flow_threshold: an IMU cannot tell "
                "parked from smooth straight driving",
            ),
            "flow_threshold": Key(0.01, "largest flow speed when stationary (m/s)"),
            "wheel_threshold": Key(0.005, "largest wheel speed when stationary (m/s)"),
            "enter_s": Key(0.3, "the condition must hold this long (s) to declare stationary"),
        },
    ),
    "speed": (
        "Where the speed comes from and how the flow's velocity scale is calibrated (paper "
        "section 2.3, eq. 8: v_measured = s(h) v_actual + b + noise; docs/calibration.md).",
        {
            "source": Key(
                "flow",
                "flow: the optical-flow sensor; wheels: the mean wheel speed (wheel odometry, for "
                "the paper's comparison)",
                ("flow", "wheels"),
            ),
            "scale": Key(
                "online",
                "none: s = 1; manual: the calibration file's curve s(h) for `condition`; online: "
                "learned while driving against trusted wheel odometry ([autocal]), the manual "
                "curve (else 1, with a warning) where there are no local data; batch: fitted from "
                "all accepted windows of the log at once, then the log is run again",
                ("none", "manual", "online", "batch"),
            ),
            "calibration": Key(
                "",
                "calibration file (TOML, from `flowodom calibrate`; relative to the working "
                "directory); empty: none",
            ),
            "condition": Key(
                "day", "which of the calibration file's curves applies (day, night, ...)"
            ),
            "clamp_when_stationary": Key(
                True, "speed = 0 while the vehicle is stationary (removes the bias b of eq. 8)"
            ),
            "uncalibrated_sigma": Key(
                0.1,
                "relative scale error assumed where no calibration applies (scale 1 used): "
                "commodity flow sensors are often 10% off, so the covariance says so",
            ),
            "scale_correlation_s": Key(
                60.0,
                "correlation time (s) of the calibration's scale error: it adds "
                "2 tau var(s)/s^2 V^2 to the speed noise density squared (docs/calibration.md)",
            ),
        },
    ),
    "autocal": (
        "Online scale auto-calibration (paper section 2.3): every window, trust heuristics decide "
        "whether the wheel odometry is good enough to learn a (height, scale) point from.",
        {
            "window_s": Key(3.0, "window length (s)"),
            "wheel_tolerance": Key(
                0.05, "every wheel within this fraction of the mean wheel speed (slip, turns)"
            ),
            "noise_floor": Key(0.03, "the mean wheel speed must stay above this (m/s)"),
            "max_yaw_rate": Key(
                0.008, "the low-passed (0.2 s) IMU yaw rate must stay below this (rad/s)"
            ),
            "max_pitch": Key(
                0.025, "|pitch| must stay below this (rad): wheels slip uphill, skid downhill"
            ),
            "bandwidth_m": Key(0.05, "Gaussian kernel bandwidth over height (m)"),
            "min_points": Key(
                3.0, "kernel-weighted count of local points needed, else the fallback is used"
            ),
            "min_quality": Key(-math.inf, "every flow sample's quality in a window at least this"),
            "memory_s": Key(
                60.0,
                "old points are forgotten with this time constant (s of moving time, applied as "
                "new points arrive), so the scale follows surface changes; inf: never",
            ),
            "height_max_m": Key(2.56, "heights above this share the top height bin (m)"),
            "wheel_slip": Key(
                math.nan,
                "the wheels' base slip on this terrain (surface speed over ground speed, minus 1; "
                "sand ~0.005): their speed is divided by 1 + slip before it calibrates the flow "
                "or stands in for it; nan: from the calibration file, else 0",
            ),
        },
    ),
    "reference": (
        "The reference (GPS-INS, motion capture): its use in place of integrated attitude and "
        "its own noise, which evaluation adds to the predicted error bounds.",
        {
            "use_attitude": Key(
                False,
                "use the reference attitude (slerped to each flow time) instead of the integrated "
                "one, as the paper's 'INS attitude' runs; isolates the flow sensor's error",
            ),
            "sigma_xy_m": Key(0.0, "reference horizontal position noise, 1 sigma per axis (m)"),
            "sigma_z_m": Key(0.0, "reference vertical position noise, 1 sigma (m)"),
            "sigma_yaw_deg": Key(0.0, "reference heading noise, 1 sigma (deg)"),
        },
    ),
    "evaluate": (
        "Evaluation against a reference (docs/metrics.md).",
        {
            "align": Key(
                "none",
                "none: as estimated (dead reckoning starts at the reference's first pose); "
                "origin: first poses made equal; yaw: best rotation about z + translation; "
                "se3: best rotation + translation (Umeyama)",
                ("none", "origin", "yaw", "se3"),
            ),
            "max_gap_s": Key(1.0, "reference gaps longer than this are not interpolated (s)"),
            "drift_window_step_s": Key(30.0, "drift window lengths are multiples of this (s)"),
            "drift_max_window_s": Key(
                600.0, "longest drift window (s); at most a third of the run is used"
            ),
            "drift_floor": Key(
                True,
                "fit sigma^2 = k^2 T + c^2: the constant c absorbs the reference's own noise; "
                "false: sigma = k sqrt(T) (exact references)",
            ),
            "drift_sample_s": Key(1.0, "drift series are averaged over bins of this length (s)"),
            "drift_blocks": Key(10, "time blocks of the jackknife giving drift intervals"),
            "rpe_delta_s": Key(10.0, "time-based relative pose error interval (s)"),
            "rpe_delta_m": Key(10.0, "distance-based relative pose error interval (m)"),
            "path_bin_s": Key(1.0, "path length: positions averaged over bins of this (s)"),
            "path_min_step_m": Key(
                0.5, "path length: a point counts once this far from the last counted one (m)"
            ),
            "jump_threshold_m": Key(0.05, "smoothness: per-step jumps above this are counted (m)"),
        },
    ),
    "initial": (
        "Where dead reckoning starts.",
        {
            "attitude": Key(
                "auto",
                "auto: the reference's first attitude if the log has one, else roll and pitch "
                "from the first accelerometer samples and yaw from rpy_deg; accel: tilt from the "
                "accelerometer, yaw from rpy_deg; reference; config: rpy_deg as given",
                ("auto", "accel", "reference", "config"),
            ),
            "rpy_deg": Key([0.0, 0.0, 0.0], "initial roll, pitch, yaw (deg, ZYX, body to ENU)"),
            "accel_window_s": Key(
                0.5, "how many seconds of accelerometer samples give the initial tilt"
            ),
            "position": Key(
                "auto",
                "auto: the reference's first position if the log has one, else xyz_m",
                ("auto", "reference", "config"),
            ),
            "xyz_m": Key([0.0, 0.0, 0.0], "initial position (m, ENU)"),
            "sigma_xyz_m": Key(
                0.0,
                "initial position standard deviation (m, each axis); starting on the "
                "reference takes at least its [reference] sigma_xy_m / sigma_z_m",
            ),
            "sigma_tilt_deg": Key(0.2, "initial roll and pitch standard deviation (deg)"),
            "sigma_yaw_deg": Key(
                0.5,
                "initial yaw standard deviation (deg); starting on a reference attitude takes "
                "at least its [reference] sigma_yaw_deg",
            ),
        },
    ),
    "topics": (
        "Which topics (ROS bags, MCAP) or messages (ULog, MAVLink, DataFlash) a reader maps to "
        "each stream (docs/readers.md). Empty: the reader's default for that format; '-': none.",
        {
            "imu": Key("", "IMU: sensor_msgs/Imu topic, or sensor_combined, RAW_IMU, IMU, ..."),
            "flow": Key(
                "",
                "flow: a TwistStamped, TwistWithCovarianceStamped or Odometry topic used as a "
                "body-frame velocity source (metric flow), or an optical-flow message (angular)",
            ),
            "height": Key("", "height above ground: sensor_msgs/Range, distance_sensor, RFND"),
            "wheels": Key(
                "", "wheel odometry: a nav_msgs/Odometry topic whose forward speed is one wheel"
            ),
            "reference": Key(
                "",
                "reference pose: PoseStamped, Odometry or NavSatFix topic; vehicle_local_position, "
                "vehicle_attitude, GPS message",
            ),
            "tf_static": Key("/tf_static", "static transforms giving the sensor mountings"),
            "base_frame": Key("base_link", "the body frame that mountings are relative to"),
        },
    ),
}


def default_config() -> dict[str, dict[str, Any]]:
    """A fresh nested dict of every default."""
    return {
        s: {k: copy.deepcopy(v.default) for k, v in keys.items()} for s, (_, keys) in SCHEMA.items()
    }


def _coerce(section: str, key: str, value: Any, where: str) -> Any:
    spec = SCHEMA[section][1][key]
    d = spec.default
    name = f"{section}.{key}"
    if isinstance(d, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: {name} must be true or false, got {value!r}")
        return value
    if isinstance(d, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: {name} must be a number, got {value!r}")
        return float(value)
    if isinstance(d, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: {name} must be an integer, got {value!r}")
        return value
    if isinstance(d, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where}: {name} must be a string, got {value!r}")
        if spec.choices is not None and value not in spec.choices:
            raise ConfigError(
                f"{where}: {name} = {value!r} is not one of {', '.join(spec.choices)}"
            )
        return value
    if isinstance(d, list):
        if not isinstance(value, list) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in value
        ):
            raise ConfigError(f"{where}: {name} must be a list of numbers, got {value!r}")
        if d and len(value) != len(d):
            raise ConfigError(f"{where}: {name} needs {len(d)} numbers, got {len(value)}")
        return [float(x) for x in value]
    raise AssertionError(f"schema default of {name} has unsupported type")


def merge(cfg: dict[str, dict[str, Any]], fragment: Mapping[str, Any], where: str) -> None:
    """Apply a config fragment in place, rejecting unknown sections and keys."""
    for section, body in fragment.items():
        if section not in SCHEMA:
            raise ConfigError(f"{where}: unknown section [{section}] (known: {', '.join(SCHEMA)})")
        if not isinstance(body, Mapping):
            raise ConfigError(f"{where}: [{section}] must be a table")
        for key, value in body.items():
            if key not in SCHEMA[section][1]:
                known = ", ".join(SCHEMA[section][1])
                raise ConfigError(f"{where}: unknown key {section}.{key} (known: {known})")
            cfg[section][key] = _coerce(section, key, value, where)


def parse_set(item: str) -> dict[str, dict[str, Any]]:
    """`section.key=value` (value in TOML syntax; a bare word is taken as a string)."""
    lhs, sep, rhs = item.partition("=")
    section, dot, key = lhs.strip().partition(".")
    if not sep or not dot or not section or not key:
        raise ConfigError(f"--set {item!r}: expected section.key=value")
    rhs = rhs.strip()
    try:
        value = tomllib.loads(f"v = {rhs}")["v"]
    except tomllib.TOMLDecodeError:
        value = rhs
    return {section: {key: value}}


def read_toml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{p}: config file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None


def build_config(
    meta: Mapping[str, Any] | None = None,
    files: Iterable[str | Path] = (),
    sets: Iterable[str] = (),
    meta_source: str = "meta.toml",
) -> dict[str, dict[str, Any]]:
    """Defaults, then the log's meta, then config files, then --set overrides."""
    cfg = default_config()
    if meta:
        merge(cfg, meta, meta_source)
    for f in files:
        merge(cfg, read_toml(f), str(f))
    for s in sets:
        merge(cfg, parse_set(s), f"--set {s}")
    return cfg


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "-inf" if v < 0 else "inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


def render_toml(cfg: Mapping[str, Mapping[str, Any]] | None = None) -> str:
    """The configuration as TOML with a comment per key (defaults when `cfg` is None)."""
    cfg = cfg if cfg is not None else default_config()
    out: list[str] = []
    for section, (doc, keys) in SCHEMA.items():
        out.append(f"# {doc}")
        out.append(f"[{section}]")
        for key, spec in keys.items():
            choices = f" [{' | '.join(spec.choices)}]" if spec.choices else ""
            out.append(f"# {spec.doc}{choices}")
            out.append(f"{key} = {_toml_value(cfg[section][key])}")
        out.append("")
    return "\n".join(out)
