"""flowodom's pose as a MAVLink ODOMETRY message: ENU / FLU turned into the NED-like local
frame and FRD body frame that PX4 and ArduPilot take from external odometry.

frame_id is MAV_FRAME_LOCAL_FRD (z down; its heading is wherever flowodom's started, as
ArduPilot requires and PX4 accepts), child_frame_id MAV_FRAME_BODY_FRD. Positions are
(north, east, down) = (y, x, -z) of flowodom's ENU; roll stays, pitch and yaw change sign
(yaw then measured from the north-like axis: pi/2 - yaw); the covariance goes through the same
signed permutation. Velocity and rates are in the body FRD frame.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..pose import Pose
from ..quat import mul
from ..rotations import matrix_from_quat
from ..trajectory import COV_PAIRS

MAV_FRAME_LOCAL_FRD = 20
MAV_FRAME_BODY_FRD = 12
MAV_ESTIMATOR_TYPE_VIO = 3

# The state (x, y, z, roll, pitch, yaw) in the message's frames from flowodom's: element i is
# SIGN[i] * flowodom's element PERM[i].
PERM = (1, 0, 2, 3, 4, 5)
SIGN = (1.0, 1.0, -1.0, 1.0, -1.0, -1.0)
_UPPER = [(PERM[i], PERM[j], SIGN[i] * SIGN[j]) for i, j in COV_PAIRS]
_H = math.sqrt(0.5)
_X_HALF = np.array([0.0, 1.0, 0.0, 0.0])  # a half turn about x, qw first


def quat_enu_flu_to_ned_frd(q: tuple[float, ...]) -> tuple[float, float, float, float]:
    """FLU-body-to-ENU quaternion (qw first) -> FRD body to NED: C_ned_enu q C_flu_frd, with
    C_ned_enu a half turn about (1, 1, 0)/sqrt(2) and C_flu_frd a half turn about x."""
    turned = mul(mul(np.array([0.0, _H, _H, 0.0]), np.asarray(q, dtype=np.float64)), _X_HALF)
    w, x, y, z = (float(v) for v in turned[0])
    return (w, x, y, z) if w >= 0.0 else (-w, -x, -y, -z)


def pose_covariance(cov: np.ndarray) -> list[float]:
    """The 21 upper-triangle entries (row-major, as ODOMETRY wants) of the 6x6 covariance
    over (x, y, z, roll, pitch, yaw) in the message's frames."""
    return [s * float(cov[i, j]) for i, j, s in _UPPER]


QUALITY_FLOW = 100
# MAVLink's quality runs 1 (worst) to 100 (best): a pose only grown to the IMU's time while the
# flow is silent has no new position information.
QUALITY_PREDICTED = 1


def odometry_fields(
    pose: Pose,
    previous: Pose | None,
    speed_var: float,
    rate_var: float,
    quality: int = QUALITY_FLOW,
) -> dict[str, Any]:
    """The keyword arguments of pymavlink's `odometry_send` for a pose: velocity from the
    position change since `previous` in the body frame (the signed speed along body x for the
    first pose), rates from its attitude change; twist variances `speed_var` (m^2/s^2) and
    `rate_var` (rad^2/s^2) on the diagonal; `quality` QUALITY_FLOW for a pose the flow made,
    QUALITY_PREDICTED for one grown while the flow is silent."""
    x, y, z = (float(v) for v in pose.position)
    q = quat_enu_flu_to_ned_frd(tuple(float(v) for v in pose.quat_wxyz))
    vel = (pose.speed, 0.0, 0.0)
    rates = (0.0, 0.0, 0.0)
    if previous is not None and pose.t > previous.t:
        dt = pose.t - previous.t
        r = matrix_from_quat(pose.quat_wxyz)
        vb = r.T @ ((pose.position - previous.position) / dt)  # FLU body
        vel = (float(vb[0]), -float(vb[1]), -float(vb[2]))
        d = np.unwrap(np.stack([previous.rpy, pose.rpy]), axis=0)
        dr = (d[1] - d[0]) / dt
        rates = (float(dr[0]), -float(dr[1]), -float(dr[2]))
    vcov = [0.0] * 21
    for k, (i, j) in enumerate(COV_PAIRS):
        if i == j:
            vcov[k] = speed_var if i < 3 else rate_var
    return {
        "time_usec": int(round(pose.t * 1e6)),
        "frame_id": MAV_FRAME_LOCAL_FRD,
        "child_frame_id": MAV_FRAME_BODY_FRD,
        "x": y,
        "y": x,
        "z": -z,
        "q": list(q),
        "vx": vel[0],
        "vy": vel[1],
        "vz": vel[2],
        "rollspeed": rates[0],
        "pitchspeed": rates[1],
        "yawspeed": rates[2],
        "pose_covariance": pose_covariance(pose.cov),
        "velocity_covariance": vcov,
        "reset_counter": 0,
        "estimator_type": MAV_ESTIMATOR_TYPE_VIO,
        "quality": quality,
    }
