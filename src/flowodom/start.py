"""Where dead reckoning starts, and with what: the set-up the batch and streaming paths share.

The parameter vector of the compiled step, the initial pose from `[initial]` (the configuration,
the first accelerometer samples, or the reference at the start) and the initial state. Both
`batch.run` and `stream.Odometer` call these with the same start-up window (the first
`initial.accel_window_s` seconds of IMU samples), so they start from the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import attitude, speed, stationary
from . import parameters as P
from . import state as S
from .calibration import online, scale
from .calibration.curves import Calibration
from .errors import ConfigError, InputError
from .log import Log
from .quat import slerp_at
from .rotations import matrix_from_quat, quat_from_rpy

Array = NDArray[np.float64]
Settings = Mapping[str, Mapping[str, Any]]


def nominal_imu_rate(cfg: Settings, imu_t: Array) -> float:
    """The IMU rate the tilt filter is designed for (Hz): `[attitude] imu_rate_hz`, or from
    the time stamps of the first samples (the start-up window)."""
    rate = float(cfg["attitude"]["imu_rate_hz"])
    if rate > 0.0 or not cfg["attitude"]["gravity_tilt"]:
        return rate
    if len(imu_t) < 2:
        raise ConfigError(
            "attitude.gravity_tilt needs the IMU rate: too few IMU samples in the first "
            "initial.accel_window_s seconds; set attitude.imu_rate_hz"
        )
    return 1.0 / float(np.median(np.diff(imu_t)))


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
    prm[P.GYRO_VAR] = cfg["noise"]["gyro_density"] ** 2
    fl = cfg["flow"]
    prm[P.ANGULAR] = 1.0 if fl["kind"] == "angular" else 0.0
    prm[P.ANG_SCALE] = fl["angular_scale"]
    prm[P.ANG_GYRO] = 1.0 if fl["gyro_compensation"] else 0.0
    if fl["height_source"] == "fixed":
        if not fl["fixed_height_m"] > 0.0:
            raise ConfigError("flow.height_source = 'fixed' needs flow.fixed_height_m > 0")
        prm[P.FIXED_HEIGHT] = fl["fixed_height_m"]
    prm[P.MIN_HEIGHT] = fl["min_height_m"]
    slip = calibration.wheels.slip if calibration and calibration.wheels else math.nan
    speed.fill_params(prm, cfg, slip)
    scale.fill_params(prm, cfg, calibration)
    online.fill_params(prm, cfg)
    attitude.fill_params(prm, cfg, imu_rate_hz)
    stationary.fill_params(prm, cfg)
    return prm


@dataclass(frozen=True)
class InitialPose:
    """Where dead reckoning starts: position (ENU m), attitude qw qx qy qz, covariance 6x6."""

    position: Array
    quat: Array
    cov: Array


def initial_pose(
    cfg: Settings,
    accel: Array | None = None,
    reference_position: Array | None = None,
    reference_quat: Array | None = None,
) -> InitialPose:
    """Resolve `[initial]`: from config, the first accelerometer samples (m/s^2, (N, 3), the
    first `accel_window_s` seconds) or the reference pose at the start."""
    ini = cfg["initial"]
    mode = ini["attitude"]
    roll, pitch, yaw = np.radians(ini["rpy_deg"])
    if mode == "reference" or (mode == "auto" and reference_quat is not None):
        if reference_quat is None:
            raise InputError("[initial] attitude", "'reference' needs a reference with qw..qz")
        quat = np.asarray(reference_quat, dtype=np.float64)
        quat = quat / np.linalg.norm(quat)
    elif mode == "config":
        quat = quat_from_rpy(roll, pitch, yaw)
    else:
        if accel is None or len(accel) == 0:
            raise InputError("[initial] attitude", "needs accelerometer samples for the tilt")
        # In the body frame, as the compiled step sees every sample (`attitude.imu_to_body`).
        roll, pitch = attitude.tilt_from_accel(np.atleast_2d(accel) @ attitude.imu_rotation(cfg).T)
        quat = quat_from_rpy(roll, pitch, yaw)
    pmode = ini["position"]
    if pmode == "reference" or (pmode == "auto" and reference_position is not None):
        if reference_position is None:
            raise InputError("[initial] position", "'reference' needs a reference stream")
        position = np.asarray(reference_position, dtype=np.float64)
    else:
        position = np.asarray(ini["xyz_m"], dtype=np.float64)
    # Starting on the reference inherits its noise: a fix's error stays in every later pose.
    ref = cfg["reference"]
    from_ref_pos = pmode == "reference" or (pmode == "auto" and reference_position is not None)
    from_ref_att = mode == "reference" or (mode == "auto" and reference_quat is not None)
    sxy = sz = ini["sigma_xyz_m"]
    if from_ref_pos:
        sxy, sz = max(sxy, ref["sigma_xy_m"]), max(sz, ref["sigma_z_m"])
    syaw = max(ini["sigma_yaw_deg"], ref["sigma_yaw_deg"]) if from_ref_att else ini["sigma_yaw_deg"]
    cov = np.diag([sxy**2, sxy**2, sz**2, 0.0, 0.0, math.radians(syaw) ** 2])
    cov[3, 3] = cov[4, 4] = math.radians(ini["sigma_tilt_deg"]) ** 2
    return InitialPose(position, quat, cov)


def initial_state(pose: InitialPose) -> Array:
    """The state vector at the start (`state` layout)."""
    st = np.zeros(S.SIZE)
    st[S.Q : S.Q + 4] = pose.quat
    st[S.QG : S.QG + 4] = pose.quat
    st[S.STAT_T0] = np.nan
    st[S.COND_T0] = np.nan
    st[S.POS : S.POS + 3] = pose.position
    st[S.COV : S.COV + 36] = pose.cov.ravel()
    # Until the first flow sample, speed noise acts along the initial heading.
    r = matrix_from_quat(pose.quat)
    st[S.AXES : S.AXES + 3] = r[:, 0]
    st[S.AXES + 3 : S.AXES + 6] = r[:, 1]
    st[S.T_COV] = np.nan
    st[S.HEIGHT] = np.nan
    st[S.QUALITY] = np.nan
    st[S.ANG_H] = np.nan
    st[S.RATE_LP] = np.nan
    st[S.GROUND_Z] = np.nan
    st[S.Z_VAR0] = pose.cov[2, 2]
    return st


def reference_at(log: Log, t: float) -> tuple[Array | None, Array | None]:
    """The log's reference position (ENU m) and attitude (qw qx qy qz, slerped) at time t (s),
    each None when the log has none."""
    ref = log.reference
    if ref is None:
        return None, None
    pos = np.array([np.interp(t, ref.t, ref.position[:, i]) for i in range(3)])
    quat = None if ref.quat is None else slerp_at(ref.t, ref.quat, t)
    return pos, quat


def start_window(cfg: Settings, imu_t: Array) -> NDArray[np.bool_]:
    """Which IMU samples (times s) are in the start-up window: the first accel_window_s s."""
    return np.asarray(imu_t <= imu_t[0] + cfg["initial"]["accel_window_s"])
