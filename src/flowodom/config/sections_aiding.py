"""The configuration keys of the attitude aids (`aiding`, issue 30): which source holds the
heading and the roll and pitch, the magnetometer's and the orientation stream's noise and
gates, the AHRS orientation's conventions. Spread into the
`[attitude]` and `[imu]` sections of `sections_estimator`."""

from __future__ import annotations

from .key import Key

# A measurement claiming no error at all would make its update divide by zero.
AID_SIGMA_DEG = "(0, 180]"

ATTITUDE_AIDS: dict[str, Key] = {
    "heading_source": Key(
        "auto",
        "what holds the heading besides the gyro: mag (the magnetometer, tilt-compensated "
        "with the estimator's attitude), orientation (the log's own attitude stream: an "
        "autopilot's or AHRS's), gyro (the integrated gyro alone); auto: mag when the log "
        "has a magnetometer, else orientation when it has one, else gyro (one note says "
        "which)",
        ("auto", "gyro", "mag", "orientation"),
    ),
    "roll_pitch_source": Key(
        "auto",
        "what holds roll and pitch: gravity (the accelerometer through the complementary "
        "filter, gravity_tilt), orientation (the log's attitude stream), gyro (the gyro "
        "alone); auto: orientation when the log has one, else as gravity_tilt says",
        ("auto", "gyro", "gravity", "orientation"),
    ),
    "orientation_sigma_deg": Key(
        3.0,
        "1-sigma of each angle of the orientation stream (deg) where it reports none: an "
        "autopilot's roll and pitch are good to about 1 deg, its compass heading to 2-5",
        domain=AID_SIGMA_DEG,
    ),
    "mag_sigma_deg": Key(
        6.0,
        "1-sigma of one magnetometer heading (deg): noise and the iron and motor fields no "
        "calibration removed (on the shared quadrotor flights its heading scatters 3-10 deg "
        "about the autopilot's)",
        domain=AID_SIGMA_DEG,
    ),
    "mag_floor_deg": Key(
        6.0,
        "the least 1-sigma the magnetometer's headings leave the heading at (deg), however "
        "many: their errors are the iron's and the motors' fields, correlated over minutes, "
        "not white noise that averages away; 0: no floor (a calibrated, undisturbed "
        "magnetometer)",
        domain="[0, 180]",
    ),
    "mag_interval_s": Key(
        0.5,
        "at most one magnetometer heading per this many seconds (s): its errors are the "
        "iron's, correlated over seconds, so faster updates would claim more than they know",
        domain="[0, 1e4]",
    ),
    "aid_gate_sigma": Key(
        4.0,
        "a magnetometer heading or an orientation angle whose innovation exceeds this many "
        "predicted sigmas is rejected (a disturbed field, a glitching AHRS)",
        domain="(0, 1e3]",
    ),
    "aid_position": Key(
        "consider",
        "what a heading or tilt correction does to the position: consider (the position is a "
        "consider state, Schmidt's: it is not moved and its own variance is not reduced, only "
        "its correlation with the attitude is kept; the aids' errors are correlated over "
        "minutes, and a filter that took each sample as news would shrink the position's "
        "variance by every one of them), update (the full Kalman update of the position)",
        ("consider", "update"),
    ),
    "mag_field_tolerance": Key(
        0.15,
        "a magnetometer sample whose field magnitude is off the site's by more than this "
        "fraction is rejected (motors, steel, power lines); the site's is the geomagnetic "
        "model's where [site] gives the place and date, else learned from the samples "
        "accepted",
        domain="(0, 10]",
    ),
    "mag_inclination_tolerance_deg": Key(
        8.0,
        "... or whose inclination is off the site's by more than this (deg)",
        domain="(0, 180]",
    ),
}

IMU_ORIENTATION: dict[str, Key] = {
    "orientation_frame": Key(
        "enu",
        "the world frame of the log's orientation stream: enu (REP-103, body FLU to ENU, the "
        "log format's) or ned (an older driver's: body FRD to NED), converted to ENU",
        ("enu", "ned"),
    ),
    "orientation_north": Key(
        "true",
        "the north of the orientation stream's heading: true, or magnetic (an AHRS that does "
        "not apply the declination: turned by [site] declination_deg)",
        ("true", "magnetic"),
    ),
}
