"""The configuration table: every key, its default, its meaning and its domain.

One place documents and checks every key: the CLI, meta.toml, `--config` files and the Python
API all go through it (`flowodom.config`). A key's `domain` is an interval such as "[0, 10]"
or "(0, inf)" (each number of a list must lie in it); a number outside it, NaN, or infinity
(unless the interval includes it) is refused. NaN is a value only where the default is NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..constants import PLANETS, STANDARD_GRAVITY


@dataclass(frozen=True)
class Key:
    """One configuration key: default, meaning, allowed strings or numeric interval."""

    default: Any
    doc: str
    choices: tuple[str, ...] | None = None
    domain: str | None = None


# Numeric limits shared by many keys: a density or sigma this large (squared, it must stay far
# from overflow) means a unit mistake, not a sensor.
_DENSITY = "[0, 1e3]"
_SIGMA_DEG = "[0, 180]"
_TIME_S = "(0, 1e7]"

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
            "vertical": Key(
                "integrate",
                "integrate: the altitude follows the 3-D velocity (the paper's 6-D model, hills); "
                "hold: it stays at the start's (robot_localization's two_d_mode, flat sites); "
                "range: the flow sensor's range over flat ground sets it (multirotors)",
                ("integrate", "hold", "range"),
            ),
        },
    ),
    "imu": (
        "The IMU's mounting on the body: gyro and accelerometer are rotated (and the "
        "accelerometer's lever-arm rotation removed) before anything else; its clipped axes.",
        {
            "mount_rpy_deg": Key(
                [0.0, 0.0, 0.0],
                "rotation from IMU frame to body frame as roll, pitch, yaw (deg, ZYX); "
                "`flowodom check-axes --imu` finds it from the data",
                domain="[-360, 360]",
            ),
            "lever_arm_m": Key(
                [0.0, 0.0, 0.0],
                "IMU position in the body frame (m); its centripetal acceleration is removed",
                domain="[-100, 100]",
            ),
            "clip_run": Key(
                10,
                "an axis reading one value for this many samples in a row, at its highest or "
                "lowest, while the other axes change, is clipped (docs/gaps.md, Clipped IMU)",
                domain="[2, 1e6]",
            ),
            "gyro_range_rad_s": Key(
                math.inf,
                "gyro full scale (rad/s, the reading it saturates at): readings at or beyond it "
                "are clipped at once; inf: unknown, found from runs of equal readings",
                domain="(0, inf]",
            ),
            "accel_range_m_s2": Key(
                math.inf,
                "accelerometer full scale (m/s^2), as gyro_range_rad_s",
                domain="(0, inf]",
            ),
            "clip_excess": Key(
                1.0,
                "1-sigma of the true rate beyond a clipped gyro reading c, as a fraction of |c|: "
                "the attitude variance about that axis grows by (clip_excess c T)^2 over a "
                "clipped span of T s",
                domain="[0, 1e3]",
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
                domain="[-360, 360]",
            ),
            "lever_arm_m": Key(
                [0.0, 0.0, 0.0],
                "sensor position in the body frame (m); its rotational velocity is removed",
                domain="[-100, 100]",
            ),
            "min_quality": Key(
                -math.inf,
                "flow samples with quality below this are dropped as tracking failures",
                domain="[-inf, 255]",
            ),
            "angular_scale": Key(
                1.0,
                "angular flow: factor on the logged image-motion rate; nominal counts-per-radian "
                "over the true one calibrates a sensor (docs/angular-flow.md)",
                domain="(0, 100]",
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
                domain="[0, 1e4]",
            ),
            "range_sigma_m": Key(
                0.01,
                "noise of one range reading, 1 sigma (m): the altitude's with motion.vertical = "
                "range",
                domain="[0, 100]",
            ),
            "min_height_m": Key(
                0.0,
                "angular flow: samples whose range along the optical axis is below this (m) are "
                "dropped (the sensor cannot focus; PMW3901: about 0.08)",
                domain="[0, 1e4]",
            ),
        },
    ),
    "noise": (
        "Noise densities for covariance propagation (eq. 6). Defaults are the paper's measured "
        "drift rates: 1.2 m/sqrt(h) in distance and 2.5 deg/sqrt(h) in heading.",
        {
            "speed_density": Key(
                0.02, "speed white-noise density, m/s per sqrt(Hz)", domain=_DENSITY
            ),
            "gyro_density": Key(
                7.27e-4,
                "angular-rate white-noise density, rad/s per sqrt(Hz) (all axes)",
                domain=_DENSITY,
            ),
            "gyro_offset_sigma": Key(
                0.0,
                "gyro offset a run cannot remove (rad/s, each axis): a MEMS gyro's turn-on "
                "bias where the log has no stop to average it, 1.7e-3 to 9e-3 (0.1 to 0.5 "
                "deg/s); the covariance carries it as a Gauss-Markov error of correlation time "
                "gyro_offset_correlation_s (docs/metrics.md)",
                domain=_DENSITY,
            ),
            "gyro_offset_correlation_s": Key(
                30.0,
                "correlation time of that offset (s): the variance is exact at twice this "
                "time and conservative before it",
                domain=_TIME_S,
            ),
            "gyro_bias_sigma": Key(
                4.8e-6,
                "gyro bias left after calibration (rad/s; 1 deg/h, an HG1700): bounds the "
                "gyrocompass heading accuracy",
                domain=_DENSITY,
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
                domain="[-90, 90]",
            ),
            "rotation_rate": Key(
                PLANETS["earth"][0],
                "planet rotation rate when planet = custom (rad/s)",
                domain="[-1, 1]",
            ),
            "gravity": Key(
                STANDARD_GRAVITY, "gravity when planet = custom (m/s^2)", domain="(0, 1e3]"
            ),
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
            "bias_min_s": Key(
                2.0,
                "a stop must last this long (s) before its mean is the bias",
                domain="[0, 1e7]",
            ),
            "gravity_tilt": Key(
                True,
                "merge accelerometer roll/pitch (low-pass) with gyro roll/pitch (the exactly "
                "complementary high-pass): a matched Butterworth pair",
            ),
            "tilt_cutoff_hz": Key(0.05, "cutoff of the complementary pair (Hz)", domain="(0, 1e3]"),
            "tilt_order": Key(
                2, "Butterworth order of the low-pass (second-order sections)", domain="[1, 8]"
            ),
            "tilt_reset_s": Key(
                2.0,
                "after this long stationary (s), roll/pitch are reset to the accelerometer's "
                "(the paper's stationary tilt reset)",
                domain="[0, 1e7]",
            ),
            "tilt_sigma_deg": Key(
                0.1,
                "accelerometer tilt error floor (deg): linear acceleration, accel bias",
                domain=_SIGMA_DEG,
            ),
            "imu_rate_hz": Key(
                0.0,
                "nominal IMU rate for the filter design (Hz); 0: from the first samples",
                domain="[0, 1e5]",
            ),
            "clamp_rate_when_stationary": Key(
                True, "hold the attitude (angular rate = 0) while stationary"
            ),
            "gyrocompass": Key(
                False,
                "while stationary before the first motion, estimate heading from the sensed "
                "planet rate (needs a tactical-grade gyro) and start from it",
            ),
            "gyrocompass_min_s": Key(
                60.0, "minimum parked time (s) before gyrocompassing", domain=_TIME_S
            ),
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
            "time_constant_s": Key(
                0.2, "averaging time of the IMU window statistics (s)", domain=_TIME_S
            ),
            "gyro_threshold": Key(
                0.005,
                "largest |mean rate| per axis, bias removed (rad/s); a 1 deg/s turn fails",
                domain="[0, 100]",
            ),
            "gyro_std_threshold": Key(
                0.01, "largest rate standard deviation per axis (rad/s)", domain="[0, 100]"
            ),
            "accel_std_threshold": Key(
                0.05,
                "largest accelerometer standard deviation per axis (m/s^2)",
                domain="[0, 1e3]",
            ),
            "use_flow": Key(
                True,
                "imu source also needs the flow speed below flow_threshold: an IMU cannot tell "
                "parked from smooth straight driving",
            ),
            "flow_threshold": Key(
                0.01, "largest flow speed when stationary (m/s)", domain="[0, 100]"
            ),
            "wheel_threshold": Key(
                0.005, "largest wheel speed when stationary (m/s)", domain="[0, 100]"
            ),
            "enter_s": Key(
                0.3,
                "the condition must hold this long (s) to declare stationary",
                domain="[0, 1e7]",
            ),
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
                "learned while driving against trusted wheel odometry ([online]), the manual "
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
                domain="[0, 10]",
            ),
            "scale_correlation_s": Key(
                60.0,
                "correlation time (s) of the calibration's scale error, a first-order "
                "Gauss-Markov state of the covariance: a constant error over shorter drives, a "
                "random walk of density 2 tau var(s) over longer ones (docs/calibration.md)",
                domain=_TIME_S,
            ),
        },
    ),
    "wheels": (
        "The wheel encoders.",
        {
            "slip": Key(
                math.nan,
                "the wheels' base slip on this terrain (surface speed over ground speed, minus 1; "
                "sand ~0.005): their speed is divided by 1 + slip before it calibrates the flow "
                "or stands in for it; nan: from the calibration file, else 0",
                domain="(-1, 1)",
            ),
        },
    ),
    "gaps": (
        "Gaps in the IMU or flow stream (docs/gaps.md): a silence longer than max_imu_s or "
        "max_flow_s is reported (one warning per gap), marked in the trajectory's `gap` column "
        "and grows the covariance by what was not measured; one longer than split_s stops the "
        "run or restarts dead reckoning, as on_split says.",
        {
            "max_imu_s": Key(
                0.5,
                "an IMU silence longer than this (s) is a gap (the Crazyflie's uSD logs: at most "
                "0.04 s between samples)",
                domain=_TIME_S,
            ),
            "max_flow_s": Key(
                1.0,
                "a flow silence (no usable sample: missing, or quality below flow.min_quality) "
                "longer than this (s) is a gap (the Crazyflie's flow deck: up to 0.27 s)",
                domain=_TIME_S,
            ),
            "split_s": Key(
                60.0,
                "a gap longer than this (s) splits the log: nothing is known of the motion over "
                "it (time jumps, a logger restarted)",
                domain=_TIME_S,
            ),
            "on_split": Key(
                "error",
                "error: refuse the log (exit 2) at the first split; restart: hold the position "
                "and attitude across it, grow the covariance by the gap and dead-reckon on",
                ("error", "restart"),
            ),
            "rate_sigma": Key(
                0.1,
                "1-sigma (rad/s, each axis) of the unmeasured angular rate's departure from the "
                "one held across an IMU gap: the attitude variance grows by (rate_sigma T)^2 "
                "over a gap of T s",
                domain=_DENSITY,
            ),
            "speed_sigma": Key(
                0.5,
                "1-sigma (m/s, each axis) of the unmeasured velocity's departure from the one "
                "extrapolated across a flow gap: the position variance grows by "
                "(speed_sigma T)^2 over a gap of T s",
                domain=_DENSITY,
            ),
        },
    ),
    "online": (
        "Online scale calibration (paper section 2.3, the paper's auto-calibration): every "
        "window, trust heuristics decide whether the wheel odometry (or the reference) is good "
        "enough to learn a (height, scale) point from.",
        {
            "source": Key(
                "wheels",
                "what the windows are judged against: wheels (the wheel odometry's speed, the "
                "paper's); reference (the log's reference, motion capture or a GPS, while it is "
                "there: each window's horizontal displacement, by [calibrate]'s rules and "
                "[reference] sigma_xy_m; with initial.time_s the log before it is the "
                "reference's stretch and the learned scale carries on from the start; "
                "docs/calibration.md)",
                ("wheels", "reference"),
            ),
            "window_s": Key(
                3.0,
                "window length (s); against a noisy reference each window needs 28 times "
                "[reference] sigma_xy_m of travel",
                domain="[0.1, 1e5]",
            ),
            "wheel_tolerance": Key(
                0.05,
                "every wheel within this fraction of the mean wheel speed (slip, turns)",
                domain="[0, 10]",
            ),
            "noise_floor": Key(
                0.03, "the mean wheel speed must stay above this (m/s)", domain="[0, 100]"
            ),
            "max_yaw_rate": Key(
                0.008,
                "the low-passed (0.2 s) IMU yaw rate must stay below this (rad/s)",
                domain="[0, 100]",
            ),
            "max_pitch": Key(
                0.025,
                "|pitch| must stay below this (rad): wheels slip uphill, skid downhill",
                domain="[0, 1.5708]",
            ),
            "bandwidth_m": Key(
                0.05, "Gaussian kernel bandwidth over height (m)", domain="[0.001, 100]"
            ),
            "min_points": Key(
                3.0,
                "kernel-weighted count of local points needed, else the fallback is used",
                domain="[0, 1e6]",
            ),
            "min_quality": Key(
                -math.inf,
                "every flow sample's quality in a window at least this",
                domain="[-inf, 255]",
            ),
            "memory_s": Key(
                60.0,
                "old points are forgotten with this time constant (s of moving time, applied as "
                "new points arrive), so the scale follows surface changes; inf: never",
                domain="[1, inf]",
            ),
            "height_max_m": Key(
                2.56, "heights above this share the top height bin (m)", domain="[0.01, 1e4]"
            ),
        },
    ),
    "calibrate": (
        "Calibrating the flow's scale against a reference (`flowodom calibrate reference`; "
        "docs/calibration.md): windows of the log with scale 1 against the reference.",
        {
            "window_s": Key(
                1.0,
                "shortest window (s); longer where the reference's noise needs it (a window's "
                "displacement at least 28 times [reference] sigma_xy_m)",
                domain="[0.1, 1e5]",
            ),
            "min_distance_m": Key(
                0.3, "a window's reference displacement at least this (m)", domain="[0, 1e6]"
            ),
            "max_rotation_rate": Key(
                3.0,
                "the body's rotation rate must stay below this (rad/s): an angular sensor's "
                "gyro compensation errs most while it spins",
                domain="(0, 1e3]",
            ),
            "variable": Key(
                "auto",
                "what the curve is a function of: height (m, the paper's s(h)); rate (image-"
                "motion rate, rad/s, which an angular sensor's response bends with); auto: rate "
                "for angular flow, else height",
                ("auto", "height", "rate"),
            ),
        },
    ),
    "batch": (
        "The post-hoc batch scale fit (paper Fig. 12, `[speed] scale = batch`, `flowodom "
        "calibrate batch`; docs/calibration.md).",
        {
            "min_windows": Key(
                5,
                "a piece between surface changes needs this many accepted windows for its own "
                "curve; with fewer it is fitted to its refused moving windows and untrusted",
                domain="[1, 1e6]",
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
            "sigma_xy_m": Key(
                0.0, "reference horizontal position noise, 1 sigma per axis (m)", domain="[0, 1e6]"
            ),
            "sigma_z_m": Key(
                0.0, "reference vertical position noise, 1 sigma (m)", domain="[0, 1e6]"
            ),
            "sigma_yaw_deg": Key(0.0, "reference heading noise, 1 sigma (deg)", domain=_SIGMA_DEG),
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
            "max_gap_s": Key(
                1.0, "reference gaps longer than this are not interpolated (s)", domain=_TIME_S
            ),
            "drift_window_step_s": Key(
                30.0, "drift window lengths are multiples of this (s)", domain=_TIME_S
            ),
            "drift_max_window_s": Key(
                600.0,
                "longest drift window (s); at most a third of the run is used",
                domain=_TIME_S,
            ),
            "drift_floor": Key(
                True,
                "fit sigma^2 = k^2 T + c^2: the constant c absorbs the reference's own noise; "
                "false: sigma = k sqrt(T) (exact references)",
            ),
            "drift_sample_s": Key(
                1.0, "drift series are averaged over bins of this length (s)", domain=_TIME_S
            ),
            "drift_blocks": Key(
                10, "time blocks of the jackknife giving drift intervals", domain="[2, 1000]"
            ),
            "rpe_delta_s": Key(10.0, "time-based relative pose error interval (s)", domain=_TIME_S),
            "rpe_delta_m": Key(
                10.0, "distance-based relative pose error interval (m)", domain="(0, 1e7]"
            ),
            "path_window_s": Key(
                0.0,
                "path length: positions smoothed (Savitzky-Golay, order 2) over this (s); 0: "
                "from their own noise, so that it inflates the length by under 0.5 %",
                domain="[0, 1e5]",
            ),
            "path_min_step_m": Key(
                0.0,
                "path length: a point counts once this far from the last counted one (m); 0: "
                "from the smoothed noise (a noisy fix at rest adds nothing)",
                domain="[0, 1e6]",
            ),
            "distance_window_s": Key(
                2.0,
                "distance error: both paths smoothed alike over at least this (s), so that "
                "neither one's jitter counts as distance",
                domain="[0, 1e5]",
            ),
            "nees_skip_s": Key(
                10.0,
                "NEES is also averaged after this long (s): at the start a covariance that "
                "starts exact is tiny, and a few errors there would swamp the mean",
                domain="[0, 1e7]",
            ),
            "jump_threshold_m": Key(
                0.05,
                "smoothness: per-step jumps above this and above five times the stream's own "
                "median jump are counted (m)",
                domain="[0, 1e6]",
            ),
        },
    ),
    "initial": (
        "Where dead reckoning starts.",
        {
            "attitude": Key(
                "auto",
                "auto: the reference's first attitude if the log has one, else roll and pitch "
                "from the first accelerometer samples and yaw from rpy_deg; accel: tilt from the "
                "accelerometer, yaw from rpy_deg; reference; config: rpy_deg as given; imu: the "
                "IMU's own orientation (its AHRS, a magnetometer's heading) with its covariance; "
                "track: tilt from the accelerometer, heading from the reference's course over "
                "its first track_m (GPS-only references)",
                ("auto", "accel", "reference", "config", "imu", "track"),
            ),
            "track_m": Key(
                10.0,
                "attitude = track: the reference's course is fitted over this distance (m)",
                domain="(0, 1e6]",
            ),
            "time_s": Key(
                math.nan,
                "start dead reckoning at this time (s, the log's clock) from the reference's "
                "state there, as a GPS outage begins (with attitude = track, the course "
                "before it); nan: at the log's start",
                domain="[-1e12, 1e12]",
            ),
            "rpy_deg": Key(
                [0.0, 0.0, 0.0],
                "initial roll, pitch, yaw (deg, ZYX, body to ENU)",
                domain="[-360, 360]",
            ),
            "accel_window_s": Key(
                0.5,
                "how many seconds of accelerometer samples give the initial tilt",
                domain="[0, 1e4]",
            ),
            "position": Key(
                "auto",
                "auto: the reference's first position if the log has one, else xyz_m",
                ("auto", "reference", "config"),
            ),
            "xyz_m": Key([0.0, 0.0, 0.0], "initial position (m, ENU)", domain="[-1e9, 1e9]"),
            "sigma_xyz_m": Key(
                0.0,
                "initial position standard deviation (m, each axis); starting on the "
                "reference takes at least its [reference] sigma_xy_m / sigma_z_m",
                domain="[0, 1e6]",
            ),
            "sigma_tilt_deg": Key(
                0.2, "initial roll and pitch standard deviation (deg)", domain=_SIGMA_DEG
            ),
            "sigma_yaw_deg": Key(
                0.5,
                "initial yaw standard deviation (deg); starting on a reference attitude takes "
                "at least its [reference] sigma_yaw_deg",
                domain=_SIGMA_DEG,
            ),
        },
    ),
    "live": (
        "`flowodom live`: streams from a MAVLink link or a replayed log (docs/live.md).",
        {
            "max_latency_s": Key(
                0.05,
                "reorder buffer: samples are held this long (s, vehicle clock) to merge the "
                "streams in time order; a sample arriving later than that is counted and dropped",
                domain="[0, 10]",
            ),
            "stale_s": Key(
                0.5, "a stream silent this long (s) is reported on the status line", domain=_TIME_S
            ),
            "odometry_rate_hz": Key(
                30.0, "--send-odometry: MAVLink ODOMETRY messages per second", domain="(0, 1e3]"
            ),
            "flush_s": Key(
                0.5,
                "the trajectory file is written and synced to disk at least this often (s)",
                domain="(0, 1]",
            ),
            "view_rate_hz": Key(
                30.0, "--view: messages per second on each Foxglove channel", domain="(0, 1e3]"
            ),
            "start_wait_s": Key(
                1.0,
                "MAVLink: how long (s) after the first IMU message to wait for the link's other "
                "message types and a GPS fix (latitude, reference origin) before starting",
                domain="[0, 60]",
            ),
            "system_id": Key(1, "MAVLink system id flowodom sends as", domain="[1, 255]"),
            "component_id": Key(
                197,
                "MAVLink component id flowodom sends as (197: visual-inertial odometry)",
                domain="[1, 255]",
            ),
        },
    ),
    "frames": (
        "Coordinate frames the recording lacks (a launch file's static transforms).",
        {
            "static": Key(
                [],
                "static transforms, each 'x y z yaw pitch roll parent child' (m, rad; the order "
                "of ROS's static_transform_publisher) or 'x y z qx qy qz qw parent child'; "
                "merged with a bag's /tf_static, these win (`flowodom inspect` says which was "
                "used for each sensor)",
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
            "orientation": Key(
                "",
                "the IMU's or autopilot's own attitude, for initial.attitude = imu: "
                "ATTITUDE_QUATERNION, ATTITUDE or ATT (MAVLink, DataFlash); '-': none. ROS "
                "bags use the IMU message's orientation, ULog vehicle_attitude",
            ),
            "tf_static": Key("/tf_static", "static transforms giving the sensor mountings"),
            "base_frame": Key("base_link", "the body frame that mountings are relative to"),
        },
    ),
}

# Keys that moved, old (section, key) -> new; configuration files written before still work.
RENAMED: dict[tuple[str, str], tuple[str, str]] = {
    **{("autocal", k): ("online", k) for k in SCHEMA["online"][1]},
    ("autocal", "wheel_slip"): ("wheels", "slip"),
}
