"""The configuration table's sections of the scale's calibration: the online windows, the
offline fit against a reference and the batch fit (`schema.SCHEMA`)."""

from __future__ import annotations

import math

from .key import Key

CALIBRATION: dict[str, tuple[str, dict[str, Key]]] = {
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
                math.nan,
                "window length (s); nan: 3 s (the paper's), and against a reference with noise "
                "([reference] sigma_xy_m) a window grows 3 s at a time until the flow has moved "
                "1.6 times the 28 sigma_xy_m its verdict needs, to 60 s at most "
                "(docs/calibration.md); a number: windows of that length, against either source",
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
                "every flow sample's quality in a window at least this (quality 0..1)",
                domain="[-inf, 1]",
            ),
            "memory_s": Key(
                60.0,
                "old points are forgotten with this time constant (s of moving time, applied as "
                "new points arrive), so the scale follows surface changes; inf: never",
                domain="[1, inf]",
            ),
            "height_max_m": Key(
                2.56,
                "top of the height grid (m): heights above it share the top bin; unless set, "
                "a log's grid (and online.bandwidth_m) doubles until it covers the log's "
                "flow heights",
                domain="[0.01, 1e4]",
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
}
