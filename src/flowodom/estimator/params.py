"""The parameter vector of the compiled step from a configuration (`make_params`: each
block filled by its module's `fill_params`, `parameters.py` its layout) and the IMU rate the
tilt filter is designed for (`nominal_imu_rate`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import parameters as P
from ..calibration import online, scale
from ..calibration.curves import Calibration
from ..checks import Origin
from ..config import key_error
from ..numfmt import sig
from ..rotations import matrix_from_quat, quat_from_rpy
from . import aiding, attitude, gaps, saturation, speed, stationary, tilt

Array = NDArray[np.float64]
Settings = Mapping[str, Mapping[str, Any]]


def nominal_imu_rate(
    cfg: Settings, imu_t: Array, origin: Origin | None = None, after: float = math.nan
) -> float:
    """The IMU rate the tilt filter is designed for (Hz): `[attitude] imu_rate_hz`, or from
    the time stamps of the first samples (the start-up window). With the stream's `origin`
    (a file's) and the time of its first sample `after` the window, a window too short to
    tell is that file's error, at that sample."""
    rate = float(cfg["attitude"]["imu_rate_hz"])
    if rate > 0.0 or not tilt.gravity_on(cfg["attitude"]):
        return rate
    if len(imu_t) < 2:
        message = (
            "attitude.gravity_tilt needs the IMU rate: too few IMU samples in the first "
            f"initial.accel_window_s = {sig(cfg['initial']['accel_window_s'])} s"
        )
        if origin is None:
            raise key_error(cfg, "attitude.imu_rate_hz", f"{message}; set attitude.imu_rate_hz")
        # An IMU in ms beside a flow in s has its samples 1000 times as far apart.
        later = len(imu_t) == 1 and after > imu_t[0]
        gap = f" (the next is {sig(after - imu_t[0])} s after the first: times in ms?)"
        gap = gap if later else ""
        raise origin.error(f"{message}{gap}; set attitude.imu_rate_hz", len(imu_t), "t")
    return 1.0 / float(np.median(np.diff(imu_t)))


UNLEARNED_OFFSET = 2.0e-3  # rad/s: a MEMS gyro's turn-on bias (0.11 deg/s), issue 25 item 7


def make_params(
    cfg: Settings, calibration: Calibration | None = None, imu_rate_hz: float = 0.0
) -> Array:
    """The parameter vector of `step` from a configuration (and a calibration file's curves);
    imu_rate_hz is the nominal IMU rate (see `nominal_imu_rate`)."""
    prm = np.zeros(P.SIZE)
    prm[P.HOLONOMIC] = 1.0 if cfg["motion"]["model"] == "holonomic" else 0.0
    prm[P.VERTICAL] = speed.VERTICAL[cfg["motion"]["vertical"]]
    prm[P.RANGE_VAR] = cfg["flow"]["range_sigma_m"] ** 2
    roll, pitch, yaw = np.radians(cfg["flow"]["mount_rpy_deg"])
    r_bs = matrix_from_quat(quat_from_rpy(roll, pitch, yaw))
    prm[P.R_BS : P.R_BS + 9] = r_bs.ravel()
    prm[P.LEVER : P.LEVER + 3] = cfg["flow"]["lever_arm_m"]
    prm[P.FWD : P.FWD + 3] = speed.forward_axis(r_bs)
    prm[P.MIN_QUALITY] = cfg["flow"]["min_quality"]
    prm[P.SPEED_VAR] = cfg["noise"]["speed_density"] ** 2
    noise = cfg["noise"]
    # A constant offset integrates to an angle of variance sigma^2 t^2; as a Gauss-Markov
    # error of correlation time tau it is white noise of density^2 2 tau sigma^2 over t >> tau
    # (the scale error's treatment, docs/calibration.md).
    offset = noise["gyro_offset_sigma"]
    if math.isfinite(noise["gyro_offset_carried_sigma"]):
        offset = noise["gyro_offset_carried_sigma"]  # what a bias carried leaves (headbias)
    two_tau = 2.0 * noise["gyro_offset_correlation_s"]
    # nan: an offset of UNLEARNED_OFFSET while no stop has averaged the bias (a run that
    # never stands still must not claim the gyro's white noise alone).
    offset_var = 0.0 if math.isnan(offset) else two_tau * offset**2
    prm[P.GYRO_VAR] = noise["gyro_density"] ** 2 + offset_var
    prm[P.GYRO_UNLEARNED_VAR] = two_tau * UNLEARNED_OFFSET**2 if math.isnan(offset) else 0.0
    fl = cfg["flow"]
    prm[P.ANGULAR] = 1.0 if fl["kind"] == "angular" else 0.0
    prm[P.FLOW_INTERVAL] = 1.0 if fl["integration"] == "interval" else 0.0
    prm[P.ANG_SCALE] = fl["angular_scale"]
    prm[P.ANG_GYRO] = 1.0 if fl["gyro_compensation"] else 0.0
    if fl["height_source"] == "fixed":
        if not fl["fixed_height_m"] > 0.0:
            message = "flow.height_source = 'fixed' needs flow.fixed_height_m > 0"
            raise key_error(cfg, "flow.height_source", message)
        prm[P.FIXED_HEIGHT] = fl["fixed_height_m"]
    prm[P.MIN_HEIGHT] = fl["min_height_m"]
    slip = calibration.wheels.slip if calibration and calibration.wheels else math.nan
    speed.fill_params(prm, cfg, slip)
    scale.fill_params(prm, cfg, calibration)
    online.fill_params(prm, cfg)
    attitude.fill_params(prm, cfg, imu_rate_hz)
    a = cfg["attitude"]
    mag = calibration.mag if calibration is not None else None
    iron = (mag.hard_iron_uT, mag.soft_iron) if mag is not None else None
    aiding.fill_params(prm, cfg, a["heading_source"], a["roll_pitch_source"], iron)
    stationary.fill_params(prm, cfg)
    gaps.fill_params(prm, cfg)
    saturation.fill_params(prm, cfg)
    return prm
