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

# ---- state vector -------------------------------------------------------------------------
S_T_IMU = 0  # time of the last IMU sample (s)
S_HAS_IMU = 1  # 1 once an IMU sample was processed
S_Q = 2  # attitude quaternion body->world, qw qx qy qz (4)
S_W = 6  # last corrected body angular rate (rad/s, 3)
S_T_FLOW = 9  # time of the last flow sample used (s)
S_HAS_FLOW = 10
S_POS = 11  # position, ENU m (3)
S_VEL = 14  # world velocity at the last flow sample (m/s, 3)
S_SPEED = 17  # signed body speed at the last flow sample (m/s)
S_T_COV = 18  # time the covariance refers to (s)
S_COV = 19  # 6x6 covariance of [position (3), attitude error (3, world-frame small angles)]
S_NOUT = 55  # number of output rows written
S_HEIGHT = 56  # last flow height (m)
S_QUALITY = 57  # last flow quality
S_WHEEL_SPEED = 58  # mean wheel speed of the last wheel sample (m/s)
S_T_WHEELS = 59
S_STATIONARY_LOG = 60  # the log's own stationary flag (0/1)
S_STATIONARY = 61  # the estimator's stationary verdict (0/1) used by every clamp
# Scratch space for the compiled step (so the inner loop never allocates); keep it last.
S_WORK = 62
W_ROW_J = S_WORK  # Euler Jacobian (9)
W_ROW_C = S_WORK + 9  # output covariance (36)
W_VB = S_WORK + 45  # body velocity (3)
W_Q = S_WORK + 48  # attitude at the flow time (4)
W_R = S_WORK + 52  # its rotation matrix (9)
W_VW = S_WORK + 61  # world velocity (3)
W_COV = S_WORK + 64  # covariance propagation (27)
S_SIZE = S_WORK + 91

# ---- parameter vector ---------------------------------------------------------------------
P_HOLONOMIC = 0  # 1: holonomic velocity model
P_R_BS = 1  # rotation sensor->body, row-major 3x3 (9)
P_LEVER = 10  # sensor lever arm in the body frame (m, 3)
P_FWD = 13  # body-frame direction of the sensor axis most nearly aligned with forward (3)
P_MIN_QUALITY = 16
P_SPEED_VAR = 17  # speed noise density squared (m^2/s^2 per Hz)
P_GYRO_VAR = 18  # gyro noise density squared (rad^2/s^2 per Hz)
P_SIZE = 19
