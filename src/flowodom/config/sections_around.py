"""The configuration table's sections around the estimator: the reference, evaluation, where
dead reckoning starts, the live path, static frames and the readers' topic choice
(`schema.SCHEMA`)."""

from __future__ import annotations

import math

from .key import SIGMA_DEG, TIME_S, Key

AROUND: dict[str, tuple[str, dict[str, Key]]] = {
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
            "sigma_yaw_deg": Key(0.0, "reference heading noise, 1 sigma (deg)", domain=SIGMA_DEG),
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
                1.0, "reference gaps longer than this are not interpolated (s)", domain=TIME_S
            ),
            "drift_window_step_s": Key(
                30.0, "drift window lengths are multiples of this (s)", domain=TIME_S
            ),
            "drift_max_window_s": Key(
                600.0,
                "longest drift window (s); at most a third of the run is used",
                domain=TIME_S,
            ),
            "drift_floor": Key(
                True,
                "fit sigma^2 = k^2 T + c^2: the constant c absorbs the reference's own noise; "
                "false: sigma = k sqrt(T) (exact references)",
            ),
            "drift_sample_s": Key(
                1.0, "drift series are averaged over bins of this length (s)", domain=TIME_S
            ),
            "drift_blocks": Key(
                10, "time blocks of the jackknife giving drift intervals", domain="[2, 1000]"
            ),
            "rpe_delta_s": Key(10.0, "time-based relative pose error interval (s)", domain=TIME_S),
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
                0.2, "initial roll and pitch standard deviation (deg)", domain=SIGMA_DEG
            ),
            "sigma_yaw_deg": Key(
                0.5,
                "initial yaw standard deviation (deg); starting on a reference attitude takes "
                "at least its [reference] sigma_yaw_deg",
                domain=SIGMA_DEG,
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
                0.5, "a stream silent this long (s) is reported on the status line", domain=TIME_S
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
                "message types, a GPS fix (the site, reference origin) and the attitude aids "
                "the configuration may use before starting",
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
                "the IMU's or autopilot's own attitude (initial.attitude = imu, an attitude "
                "aid): ATTITUDE_QUATERNION, ATTITUDE or ATT (MAVLink, DataFlash); '-': none. ROS "
                "bags use the IMU message's orientation, ULog vehicle_attitude",
            ),
            "mag": Key(
                "",
                "magnetometer: sensor_msgs/MagneticField topic; sensor_mag, "
                "vehicle_magnetometer (ULog); SCALED_IMU, SCALED_IMU2, SCALED_IMU3, RAW_IMU, "
                "HIGHRES_IMU (MAVLink); '-': none",
            ),
            "tf_static": Key("/tf_static", "static transforms giving the sensor mountings"),
            "base_frame": Key("base_link", "the body frame that mountings are relative to"),
        },
    ),
}
