"""The configuration table's sections of the estimator: the vehicle and its sensors, their
noise, attitude, stationary, speed, wheels and gaps (`schema.SCHEMA`)."""

from __future__ import annotations

import math

from ..constants import PLANETS, STANDARD_GRAVITY
from .key import DATE, DENSITY, SIGMA_DEG, TIME_S, Key
from .sections_aiding import ATTITUDE_AIDS, IMU_ORIENTATION

ESTIMATOR: dict[str, tuple[str, dict[str, Key]]] = {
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
            **IMU_ORIENTATION,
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
            "time_offset_s": Key(
                0.0,
                "how late the flow's stamps are (s) after the motion they show: each flow "
                "sample is taken at its stamp minus this, where a log or link meets its "
                "configuration (run, replay, live, check-axes; an Odometer fed by hand takes "
                "the stamps as given; `flowodom check-axes` estimates it)",
                domain="[-10, 10]",
            ),
            "lag_from_gyro": Key(
                True,
                "an angular sensor's flow carries the body's rotation: a run (and a replay) "
                "adds the lag at which it follows the gyro over the log's first 30 s to "
                "time_offset_s, when the evidence is clear and the lag at least 10 ms, and "
                "says so in a note (a PX4Flow's is about 150 ms; live has no log to find it "
                "in: set time_offset_s from check-axes)",
            ),
            "integration": Key(
                "trapezoid",
                "trapezoid: a sample is the velocity at its time, integrated by the trapezoid "
                "rule between samples (eq. 4); interval: a sample is the mean over the time "
                "since the previous one (motion counts the sensor accumulated, a PMW3901's), "
                "integrated over that interval alone",
                ("trapezoid", "interval"),
            ),
            "min_quality": Key(
                -math.inf,
                "flow samples with quality below this are dropped as tracking failures "
                "(quality 0..1: the readers scale a sensor's 0..255)",
                domain="[-inf, 1]",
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
                "error of one range reading, 1 sigma (m): the altitude's with motion.vertical = "
                "range, and on an angular sensor whose scale no calibration gives, the speed's "
                "relative error sigma / range, correlated as the scale's (a barometer's drift, "
                "ground that is not flat: docs/calibration.md)",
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
                0.02, "speed white-noise density, m/s per sqrt(Hz)", domain=DENSITY
            ),
            "gyro_density": Key(
                7.27e-4,
                "angular-rate white-noise density, rad/s per sqrt(Hz) (all axes)",
                domain=DENSITY,
            ),
            "gyro_offset_sigma": Key(
                math.nan,
                "gyro offset a run cannot remove (rad/s, each axis): a MEMS gyro's turn-on "
                "bias where the log has no stop to average it, 1.7e-3 to 9e-3 (0.1 to 0.5 "
                "deg/s); the covariance carries it as a Gauss-Markov error of correlation time "
                "gyro_offset_correlation_s (docs/metrics.md); nan: 2e-3 until a stop of "
                "attitude.bias_min_s has averaged the bias, 0 after",
                domain="[0, 1e3]",
            ),
            "gyro_offset_carried_sigma": Key(
                math.nan,
                "set by a run that carried a gyro bias across initial.time_s (rad/s): the "
                "1-sigma left of it, which the covariance carries in gyro_offset_sigma's "
                "place; gyro_offset_sigma stays the prior the carry weighs against, so a run "
                "again with this configuration carries the same; nan: none carried",
                domain="[0, 1e3]",
            ),
            "gyro_offset_correlation_s": Key(
                30.0,
                "correlation time of that offset (s): the variance is exact at twice this "
                "time and conservative before it; a run that carries a bias across "
                "initial.time_s sets it to at least half its length (what is left of the bias "
                "is one error for the whole run)",
                domain=TIME_S,
            ),
            "gyro_bias_sigma": Key(
                4.8e-6,
                "gyro bias left after calibration (rad/s; 1 deg/h, an HG1700): bounds the "
                "gyrocompass heading accuracy",
                domain=DENSITY,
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
            "longitude_deg": Key(
                math.nan,
                "site longitude (deg, east positive); nan: from the log's geodetic reference "
                "(with latitude_deg and date: the magnetic field from IGRF-14)",
                domain="[-180, 360]",
            ),
            "date": Key(
                "",
                "the log's date, ISO (2014-08-15), for the magnetic field's model; empty: the "
                "log's own where its reader knows it, else the model of 2020-01-01 with its "
                "declination's change over 2010-2029 as an error (docs/magnetometer.md)",
                domain=DATE,
            ),
            "declination_deg": Key(
                math.nan,
                "magnetic declination (deg, east positive: magnetic north east of true north); "
                "nan: IGRF-14's at the site and date",
                domain="[-180, 180]",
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
                domain=SIGMA_DEG,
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
                60.0, "minimum parked time (s) before gyrocompassing", domain=TIME_S
            ),
            **ATTITUDE_AIDS,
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
                0.2, "averaging time of the IMU window statistics (s)", domain=TIME_S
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
                "directory), or flowodom:NAME, one shipped with flowodom (flowodom:crazyflie-"
                "flowdeck, the Crazyflie reader's); empty: none",
            ),
            "condition": Key(
                "default",
                "which of the calibration file's curves applies: default (a platform calibrated "
                "in one condition, an indoor flight) or a class such as the simulator's day and "
                "night; default and day (its name before) stand in for each other, with a note; "
                "any other condition the file lacks is an error (docs/calibration.md)",
            ),
            "clamp_when_stationary": Key(
                True, "speed = 0 while the vehicle is stationary (removes the bias b of eq. 8)"
            ),
            "uncalibrated_sigma": Key(
                0.1,
                "relative scale error assumed where no calibration applies (scale 1 used, "
                "scale = none too): commodity flow sensors are often 10% off, so the covariance "
                "says so",
                domain="[0, 10]",
            ),
            "scale_correlation_s": Key(
                60.0,
                "correlation time (s) of the calibration's scale error, a first-order "
                "Gauss-Markov state of the covariance: a constant error over shorter drives, a "
                "random walk of density 2 tau var(s) over longer ones (docs/calibration.md)",
                domain=TIME_S,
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
                domain=TIME_S,
            ),
            "max_flow_s": Key(
                1.0,
                "a flow silence (no usable sample: missing, or quality below flow.min_quality) "
                "longer than this (s) is a gap (the Crazyflie's flow deck: up to 0.27 s)",
                domain=TIME_S,
            ),
            "split_s": Key(
                60.0,
                "a gap longer than this (s) splits the log: nothing is known of the motion over "
                "it (time jumps, a logger restarted)",
                domain=TIME_S,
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
                domain=DENSITY,
            ),
            "speed_sigma": Key(
                0.5,
                "1-sigma (m/s, each axis) of the unmeasured velocity's departure from the one "
                "extrapolated across a flow gap: the position variance grows by "
                "(speed_sigma T)^2 over a gap of T s",
                domain=DENSITY,
            ),
        },
    ),
}
