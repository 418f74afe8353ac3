"""Layout of the compiled estimator's state and parameter vectors.

The estimator is one event-driven state machine (`odometry.step`) compiled with numba; batch
replay loops over a merged event table and streaming calls the same step once per sample, so the
two give identical numbers. Its state and parameters are flat float64 vectors so that one call
crosses the Python/numba boundary cheaply; the offsets below name their fields. Each concept's
module (attitude, speed, covariance, odometry) reads and writes only its own fields.
"""

from __future__ import annotations

# Event kinds, in the order they are processed when time stamps tie.
EV_IMU = 0
EV_FLOW = 1
EV_WHEELS = 2
EV_STATIONARY = 3
EVENT_WIDTH = 8  # payload columns of an event row (wheels: up to 8)


class _Layout:
    """Hands out consecutive offsets, so fields can be added without renumbering."""

    def __init__(self) -> None:
        self.size = 0

    def field(self, size: int = 1) -> int:
        offset = self.size
        self.size += size
        return offset


# ---- state vector -------------------------------------------------------------------------
# Offsets are handed out in order by _Layout.field(size): add a field on a line of its own.
_s = _Layout()
S_T_IMU = _s.field(1)  # time of the last IMU sample (s)
S_HAS_IMU = _s.field(1)  # 1 once an IMU sample was processed
S_Q = _s.field(4)  # attitude quaternion body->world, qw qx qy qz (4)
S_W = _s.field(3)  # last corrected body angular rate (rad/s, 3)
S_T_FLOW = _s.field(1)  # time of the last flow sample used (s)
S_HAS_FLOW = _s.field(1)
S_POS = _s.field(3)  # position, ENU m (3)
S_VEL = _s.field(3)  # world velocity at the last flow sample (m/s, 3)
S_SPEED = _s.field(1)  # signed body speed at the last flow sample (m/s)
S_AXES = _s.field(6)  # world directions of body x and y at the last flow sample (speed noise)
S_T_COV = _s.field(1)  # time the covariance refers to (s)
# 6x6 covariance of [position (3), attitude error (3, world-frame small angles)], row-major
S_COV = _s.field(36)
S_NOUT = _s.field(1)  # number of output rows written
S_HEIGHT = _s.field(1)  # last flow height (m)
S_QUALITY = _s.field(1)  # last flow quality
S_WHEEL_SPEED = _s.field(1)  # mean wheel speed of the last wheel sample (m/s)
S_T_WHEELS = _s.field(1)
S_STATIONARY_LOG = _s.field(1)  # the log's own stationary flag (0/1)
S_STATIONARY = _s.field(1)  # the estimator's stationary verdict (0/1) used by every clamp
# Scratch space for the compiled step (so the inner loop never allocates); keep it last.
S_WORK = _s.field(91)
W_ROW_J = S_WORK  # Euler Jacobian (9)
W_ROW_C = S_WORK + 9  # output covariance (36)
W_VB = S_WORK + 45  # body velocity (3)
W_Q = S_WORK + 48  # attitude at the flow time (4)
W_R = S_WORK + 52  # its rotation matrix (9)
W_VW = S_WORK + 61  # world velocity (3)
W_COV = S_WORK + 64  # covariance propagation (27)
S_SIZE = _s.size

# ---- parameter vector ---------------------------------------------------------------------
_p = _Layout()
P_HOLONOMIC = _p.field(1)  # 1: holonomic velocity model
P_R_BS = _p.field(9)  # rotation sensor->body, row-major 3x3 (9)
P_LEVER = _p.field(3)  # sensor lever arm in the body frame (m, 3)
P_FWD = _p.field(3)  # body-frame direction of the sensor axis nearest to forward (3)
P_MIN_QUALITY = _p.field(1)
P_SPEED_VAR = _p.field(1)  # speed noise density squared (m^2/s^2 per Hz)
P_GYRO_VAR = _p.field(1)  # gyro noise density squared (rad^2/s^2 per Hz)
P_SIZE = _p.size
