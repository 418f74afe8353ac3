"""Layout of the compiled estimator's state and parameter vectors.

The estimator is one event-driven state machine (`odometry.step`) compiled with numba; batch
replay loops over a merged event table and streaming calls the same step once per sample, so the
two give identical numbers. Its state and parameters are flat float64 vectors so that one call
crosses the Python/numba boundary cheaply; the offsets below name their fields. Each concept's
module (attitude, speed, covariance, odometry) reads and writes only its own fields.
"""

from __future__ import annotations

from ._kernel import invalidate_if_changed

invalidate_if_changed()

# Event kinds, in the order they are processed when time stamps tie.
EV_IMU = 0
EV_FLOW = 1
EV_WHEELS = 2
EV_STATIONARY = 3
EVENT_WIDTH = 12  # payload columns of an event row (wheels: up to 8)
# Flow payload columns 8..11: the reference attitude (qw qx qy qz) at the flow time, used in
# place of the integrated attitude with [reference] use_attitude (batch); NaN otherwise.
FLOW_REF_Q = 8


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
# Improved attitude (attitude.py) and stationary detection (stationary.py), paper section 2.2.
S_QG = _s.field(4)  # gyro-only attitude (no tilt correction), qw qx qy qz
S_BIAS = _s.field(3)  # gyro bias estimate (rad/s)
S_BIAS_SUM = _s.field(3)  # sum of planet-free gyro samples in the current stop
S_BIAS_N = _s.field(1)
S_STAT_T0 = _s.field(1)  # start of the current stationary period (s), nan while moving
S_STAT_HELD = _s.field(1)  # stationary verdict at the last flow sample (covariance)
S_EMA_INIT = _s.field(1)  # 1 once the IMU window statistics are seeded
S_EMA_G = _s.field(3)  # windowed mean gyro (rad/s)
S_EMA_G2 = _s.field(3)  # windowed mean squared gyro
S_EMA_A = _s.field(3)  # windowed mean accel (m/s^2)
S_EMA_A2 = _s.field(3)
S_COND_T0 = _s.field(1)  # since when the detector's condition holds (s), nan if not
S_HAS_LOG_STAT = _s.field(1)  # 1 once the log's stationary stream was seen
S_HAS_WHEELS = _s.field(1)
S_WHEELS_STILL = _s.field(1)  # 1: every wheel below the threshold at the last wheel sample
S_FLOW_RAW_SPEED = _s.field(1)  # |flow speed| before scale and clamps (m/s)
S_TILT_Z = _s.field(16)  # low-pass states: 2 channels (roll, pitch) x 4 sections x 2
S_TILT_D = _s.field(2)  # last low-passed accel-minus-gyro roll, pitch (rad)
S_TILT_SUM = _s.field(2)  # sum of accel-minus-gyro roll, pitch in the current stop
S_TILT_N = _s.field(1)
S_MOVED = _s.field(1)  # 1 once the vehicle has left its first stop
S_GC_SUM = _s.field(2)  # level-frame horizontal gyro sum while parked (gyrocompass)
S_GC_N = _s.field(1)
# Velocity scale calibration (calibration.py, paper section 2.3).
CAL_BINS = 256  # height bins of the online fit's sufficient statistics
CAL_BIN_STATS = 8  # per bin: sum w, w^2, w h, w h^2, w s, w h s, w s^2, and the count
CAL_WINDOW = 16  # the open window's accumulators (calibration.py names them)
CAL_RECORD = 8  # a closed window: t_start t_end height wheel flow scale accepted reason
S_SCALE = _s.field(1)  # velocity scale applied to the last flow sample
S_SCALE_VAR = _s.field(1)  # its variance
S_SCALE_SRC = _s.field(1)  # where it came from (calibration.SRC_*)
S_CAL_N_FALLBACK = _s.field(1)  # flow samples that fell back to the manual curve
S_CAL_N_UNIT = _s.field(1)  # flow samples that used scale 1 for want of any calibration
S_CAL_YAW_LP = _s.field(1)  # low-passed body yaw rate (rad/s) for the turn heuristic
S_CAL_WIN = _s.field(CAL_WINDOW)
S_CAL_LAST = _s.field(CAL_RECORD)  # the last closed window
S_CAL_NWIN = _s.field(1)  # windows closed so far
S_CAL_VER = _s.field(1)  # version of the learned data, bumped on every change
S_CAL_FORGET_DT = _s.field(1)  # moving time (s) not yet forgotten (applied at the next point)
S_CAL_STATS = _s.field(CAL_BINS * CAL_BIN_STATS)
S_CAL_CACHE = _s.field(CAL_BINS * 4)  # per bin centre: version + 1, scale, variance, source
# Angular flow (speed.py): height above ground at the last angular sample, for its rate.
S_ANG_H = _s.field(1)  # height above ground (m), nan before the first sample
S_ANG_T = _s.field(1)  # its time (s)
S_ANG_VZ = _s.field(1)  # vertical velocity from the height change (m/s)
# Scratch space for the compiled step (so the inner loop never allocates); keep it last.
S_WORK = _s.field(19)
W_VB = S_WORK  # body velocity (3)
W_Q = S_WORK + 3  # attitude at the flow time (4)
W_R = S_WORK + 7  # its rotation matrix (9)
W_VW = S_WORK + 16  # world velocity (3)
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
# [attitude], [site] (attitude.py)
P_PLANET_W = _p.field(3)  # planet rotation in the world frame (rad/s), 0 when not removed
P_BIAS_ON = _p.field(1)
P_BIAS_MIN_S = _p.field(1)
P_TILT_ON = _p.field(1)
P_TILT_NSEC = _p.field(1)  # number of second-order sections
P_TILT_SOS = _p.field(24)  # up to 4 sections of b0 b1 b2 a0 a1 a2
P_TILT_ZI = _p.field(8)  # their steady-state states for a unit input
P_TILT_RESET_S = _p.field(1)
P_TILT_VAR = _p.field(1)  # roll/pitch variance bound with the tilt filter on (rad^2)
P_CLAMP_RATE = _p.field(1)
P_GC_ON = _p.field(1)
P_GC_MIN_S = _p.field(1)
P_GC_HORIZ = _p.field(1)  # horizontal planet rate, rate * cos(latitude) (rad/s)
P_GC_BIAS_VAR = _p.field(1)  # residual gyro bias variance (rad^2/s^2)
# [stationary] (stationary.py)
P_STAT_SOURCE = _p.field(1)  # stationary.SOURCE_*
P_STAT_TAU = _p.field(1)
P_STAT_GYRO = _p.field(1)
P_STAT_GYRO_VAR = _p.field(1)  # gyro variance threshold (rad^2/s^2)
P_STAT_ACC_VAR = _p.field(1)  # accel variance threshold (m^2/s^4)
P_STAT_USE_FLOW = _p.field(1)
P_STAT_FLOW = _p.field(1)
P_STAT_WHEEL = _p.field(1)
P_STAT_ENTER_S = _p.field(1)
# [speed] and [autocal] (calibration.py)
P_SPEED_SOURCE = _p.field(1)  # 0: flow, 1: wheels
P_SCALE_MODE = _p.field(1)  # calibration.MODE_*
P_CLAMP_STATIONARY = _p.field(1)  # 1: speed = 0 while st[S_STATIONARY]
P_SCALE_TAU = _p.field(1)  # correlation time of the scale error (s), for the covariance
P_UNIT_VAR = _p.field(1)  # scale variance where no calibration applies (scale 1 used)
P_MAN_OK = _p.field(1)  # 1: a manual curve s(h) = c0 + c1 h + c2 h^2 is loaded
P_MAN_C = _p.field(3)
P_MAN_COV = _p.field(9)  # its coefficient covariance, row-major
P_MAN_VAR0 = _p.field(1)  # its residual variance (run-to-run scatter)
P_MAN_H = _p.field(2)  # its height range (m), evaluation is clamped into it
P_AC_ON = _p.field(1)  # 1: collect windows and learn (online, batch)
P_AC_WINDOW = _p.field(1)  # window length (s)
P_AC_WHEEL_TOL = _p.field(1)  # max |wheel - mean| / |mean|
P_AC_NOISE_FLOOR = _p.field(1)  # min |mean wheel speed| (m/s)
P_AC_MAX_YAW = _p.field(1)  # max |low-passed yaw rate| (rad/s)
P_AC_BW = _p.field(1)  # kernel bandwidth over height (m)
P_AC_MIN_POINTS = _p.field(1)  # min kernel-weighted count of local points
P_AC_MIN_QUALITY = _p.field(1)  # min flow quality in a window
P_AC_MEMORY = _p.field(1)  # forgetting time constant over moving time (s); inf: none
P_AC_BIN = _p.field(1)  # height bin width (m)
P_AC_MAX_PITCH = _p.field(1)  # max |sin pitch| (wheels slip uphill)
P_WHEEL_SLIP = _p.field(1)  # wheels' base slip ratio: ground speed = wheel / (1 + slip)
# [flow] kind = angular (speed.py)
P_ANGULAR = _p.field(1)  # 1: the flow payload is image-motion rate (rad/s), made metric
P_ANG_SCALE = _p.field(1)  # multiplies the logged rate (calibration)
P_ANG_GYRO = _p.field(1)  # 1: remove the body rotation rate (gyro compensation)
P_FIXED_HEIGHT = _p.field(1)  # fixed height above ground (m); 0: the logged range
P_MIN_HEIGHT = _p.field(1)  # range along the optical axis below which a sample is dropped (m)
P_SIZE = _p.size
