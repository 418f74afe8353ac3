"""Layout of the compiled estimator's parameter vector (what the configuration fixes).

Read in kernel code as `from .. import parameters as P; prm[P.MIN_QUALITY]` (compile-time
constants, as for `state`). Each block is filled by the named module's set-up function from
the configuration (`estimator.params.make_params` calls them all).
"""

from __future__ import annotations

from .state import _Layout

_p = _Layout()
# Velocity model and flow sensor (odometry.make_params, speed.py).
HOLONOMIC = _p.field("HOLONOMIC")  # 1: holonomic velocity model
VERTICAL = _p.field("VERTICAL")  # [motion] vertical: speed.VERTICAL_*
RANGE_VAR = _p.field("RANGE_VAR")  # variance of a range reading (m^2)
R_BS = _p.field("R_BS", 9)  # rotation sensor->body, row-major 3x3
LEVER = _p.field("LEVER", 3)  # sensor lever arm in the body frame (m)
FWD = _p.field("FWD", 3)  # body-frame direction of the sensor axis nearest to forward
MIN_QUALITY = _p.field("MIN_QUALITY")
# 1: a flow sample is the mean since the previous one (counts), integrated over that interval
FLOW_INTERVAL = _p.field("FLOW_INTERVAL")
SPEED_VAR = _p.field("SPEED_VAR")  # speed noise density squared (m^2/s^2 per Hz)
GYRO_VAR = _p.field("GYRO_VAR")  # gyro noise density squared (rad^2/s^2 per Hz)
# ... added while no stop has averaged the gyro's bias (attitude.BIAS_LEARNED)
GYRO_UNLEARNED_VAR = _p.field("GYRO_UNLEARNED_VAR")
# [flow] kind = angular (speed.py).
ANGULAR = _p.field("ANGULAR")  # 1: the flow payload is image-motion rate (rad/s), made metric
ANG_SCALE = _p.field("ANG_SCALE")  # multiplies the logged rate (calibration)
ANG_GYRO = _p.field("ANG_GYRO")  # 1: remove the body rotation rate (gyro compensation)
FIXED_HEIGHT = _p.field("FIXED_HEIGHT")  # fixed height above ground (m); 0: the logged range
MIN_HEIGHT = _p.field("MIN_HEIGHT")  # range along the optical axis below which a sample drops
# [imu] mounting (attitude.fill_params): applied to every IMU sample first.
IMU_ON = _p.field("IMU_ON")  # 1: rotate (and move) the IMU into the body frame
R_BI = _p.field("R_BI", 9)  # rotation IMU->body, row-major 3x3
IMU_LEVER = _p.field("IMU_LEVER", 3)  # IMU position in the body frame (m)
# The speed measured (speed.fill_params): source and stationary clamp, the wheels' slip.
SPEED_SOURCE = _p.field("SPEED_SOURCE")  # 0: flow, 1: wheels
CLAMP_STATIONARY = _p.field("CLAMP_STATIONARY")  # 1: speed = 0 while stationary
WHEEL_SLIP = _p.field("WHEEL_SLIP")  # wheels' base slip ratio: ground = wheel / (1 + slip)
# [attitude], [site] (attitude.fill_params; the tilt filter: tilt.fill_params).
PLANET_W = _p.field("PLANET_W", 3)  # planet rotation in the world frame (rad/s), 0: not removed
BIAS_ON = _p.field("BIAS_ON")
BIAS_MIN_S = _p.field("BIAS_MIN_S")
CLAMP_RATE = _p.field("CLAMP_RATE")
GC_ON = _p.field("GC_ON")
GC_MIN_S = _p.field("GC_MIN_S")
GC_HORIZ = _p.field("GC_HORIZ")  # horizontal planet rate, rate * cos(latitude) (rad/s)
GC_BIAS_VAR = _p.field("GC_BIAS_VAR")  # residual gyro bias variance (rad^2/s^2)
TILT_ON = _p.field("TILT_ON")
TILT_NSEC = _p.field("TILT_NSEC")  # number of second-order sections
TILT_SOS = _p.field("TILT_SOS", 24)  # up to 4 sections of b0 b1 b2 a0 a1 a2
TILT_ZI = _p.field("TILT_ZI", 8)  # their steady-state states for a unit input
TILT_RESET_S = _p.field("TILT_RESET_S")
TILT_VAR = _p.field("TILT_VAR")  # roll/pitch variance bound with the tilt filter on (rad^2)
# [stationary] (stationary.fill_params).
STAT_SOURCE = _p.field("STAT_SOURCE")  # stationary.SOURCE_*
STAT_TAU = _p.field("STAT_TAU")
STAT_GYRO = _p.field("STAT_GYRO")
STAT_GYRO_VAR = _p.field("STAT_GYRO_VAR")  # gyro variance threshold (rad^2/s^2)
STAT_ACC_VAR = _p.field("STAT_ACC_VAR")  # accel variance threshold (m^2/s^4)
STAT_USE_FLOW = _p.field("STAT_USE_FLOW")
STAT_FLOW = _p.field("STAT_FLOW")
STAT_WHEEL = _p.field("STAT_WHEEL")
STAT_ENTER_S = _p.field("STAT_ENTER_S")
# [speed] scale and the manual curve (calibration.scale.fill_params).
SCALE_MODE = _p.field("SCALE_MODE")  # calibration.scale.MODE_*
SCALE_TAU = _p.field("SCALE_TAU")  # correlation time of the scale error (s), for the covariance
MANUAL_VAR = _p.field("MANUAL_VAR")  # what the manual curve is a function of: curves.VAR_*
UNIT_VAR = _p.field("UNIT_VAR")  # scale variance where no calibration applies (scale 1 used)
MANUAL_OK = _p.field("MANUAL_OK")  # 1: a manual curve s(h) = c0 + c1 h + c2 h^2 is loaded
MANUAL_C = _p.field("MANUAL_C", 3)
MANUAL_COV = _p.field("MANUAL_COV", 9)  # its coefficient covariance, row-major
MANUAL_VAR0 = _p.field("MANUAL_VAR0")  # its residual variance (run-to-run scatter)
MANUAL_H = _p.field("MANUAL_H", 2)  # its height range (m), evaluation is clamped into it
# [online] (calibration.online.fill_params).
ONLINE_ON = _p.field("ONLINE_ON")  # 1: collect windows and learn (online, batch)
ONLINE_WINDOW = _p.field("ONLINE_WINDOW")  # window length (s), the shortest when they grow
# Against a noisy reference: a window grows by ONLINE_WINDOW until the flow has moved this (m);
# 0: windows of ONLINE_WINDOW
ONLINE_TRAVEL = _p.field("ONLINE_TRAVEL")
ONLINE_WHEEL_TOL = _p.field("ONLINE_WHEEL_TOL")  # max |wheel - mean| / |mean|
ONLINE_NOISE_FLOOR = _p.field("ONLINE_NOISE_FLOOR")  # min |mean wheel speed| (m/s)
ONLINE_MAX_YAW = _p.field("ONLINE_MAX_YAW")  # max |low-passed yaw rate| (rad/s)
ONLINE_MAX_PITCH = _p.field("ONLINE_MAX_PITCH")  # max |sin pitch| (wheels slip uphill)
ONLINE_BW = _p.field("ONLINE_BW")  # kernel bandwidth over height (m)
ONLINE_MIN_POINTS = _p.field("ONLINE_MIN_POINTS")  # min kernel-weighted count of local points
ONLINE_MIN_QUALITY = _p.field("ONLINE_MIN_QUALITY")  # min flow quality in a window
ONLINE_MEMORY = _p.field("ONLINE_MEMORY")  # forgetting time constant, moving time (s); inf: none
ONLINE_BIN = _p.field("ONLINE_BIN")  # height bin width (m)
ONLINE_SOURCE = _p.field("ONLINE_SOURCE")  # what windows are judged against: online.SOURCE_*
ONLINE_REF_SIGMA = _p.field("ONLINE_REF_SIGMA")  # the reference's horizontal noise (m)
ONLINE_MIN_DIST = _p.field("ONLINE_MIN_DIST")  # min reference displacement in a window (m)
ONLINE_MAX_SPIN = _p.field("ONLINE_MAX_SPIN")  # max |body rotation rate| in a window (rad/s)
# [gaps] (gaps.fill_params).
GAP_MAX_IMU = _p.field("GAP_MAX_IMU")  # an IMU silence over this (s) is a gap
GAP_MAX_FLOW = _p.field("GAP_MAX_FLOW")  # ... a flow silence
GAP_SPLIT = _p.field("GAP_SPLIT")  # a gap over this (s) splits the log
GAP_RESTART = _p.field("GAP_RESTART")  # 1: restart at a split; 0: refuse the log
GAP_RATE_VAR = _p.field("GAP_RATE_VAR")  # unmeasured angular rate's variance (rad^2/s^2)
GAP_SPEED_VAR = _p.field("GAP_SPEED_VAR")  # unmeasured velocity's variance (m^2/s^2)
# [imu] clipping (saturation.fill_params).
CLIP_RUN = _p.field("CLIP_RUN")  # equal readings in a row that make a clipped span
CLIP_GYRO_RANGE = _p.field("CLIP_GYRO_RANGE")  # gyro full scale (rad/s), inf: unknown
CLIP_ACCEL_RANGE = _p.field("CLIP_ACCEL_RANGE")  # accelerometer full scale (m/s^2), inf: unknown
CLIP_EXCESS = _p.field("CLIP_EXCESS")  # 1-sigma of the rate beyond a clipped one, per its size
# Attitude aids (aiding.fill_params): the magnetometer's heading and the orientation stream.
AID_MAG = _p.field("AID_MAG")  # 1: the magnetometer holds the heading
AID_ORI_YAW = _p.field("AID_ORI_YAW")  # 1: the orientation stream holds the heading
AID_ORI_TILT = _p.field("AID_ORI_TILT")  # 1: ... and roll and pitch
AID_GATE2 = _p.field("AID_GATE2")  # innovation gate, squared sigmas
AID_BIAS_TAU = _p.field("AID_BIAS_TAU")  # the bias loop's time constant (s); 0: off
AID_CONSIDER = _p.field("AID_CONSIDER")  # 1: the position is a consider state of the aids
MAG_OFFSET = _p.field("MAG_OFFSET", 3)  # hard iron (uT, the sensor's frame: mounting folded in)
MAG_SOFT = _p.field("MAG_SOFT", 9)  # soft iron and mounting, row-major: b_body = A (m - offset)
MAG_VAR = _p.field("MAG_VAR")  # one heading's variance (rad^2)
MAG_FLOOR = _p.field("MAG_FLOOR")  # the least variance the headings leave (rad^2)
MAG_INTERVAL = _p.field("MAG_INTERVAL")  # at most one heading per this (s)
MAG_DECL = _p.field("MAG_DECL")  # declination (rad, east positive)
MAG_FIELD = _p.field("MAG_FIELD", 2)  # the site's magnitude (uT) and inclination (rad); nan: learn
MAG_TOL = _p.field("MAG_TOL", 2)  # rejected beyond: magnitude fraction, inclination (rad)
IRON_ON = _p.field("IRON_ON")  # 1: the hard iron is refined while running (iron_online)
IRON_PRIOR_VAR = _p.field("IRON_PRIOR_VAR")  # its starting variance per axis (uT^2)
IRON_NOISE_VAR = _p.field("IRON_NOISE_VAR")  # one field residual's variance (uT^2)
IRON_WALK_VAR = _p.field("IRON_WALK_VAR")  # its random walk (uT^2/s)
ORI_VAR = _p.field("ORI_VAR")  # an orientation angle's variance where none is reported (rad^2)
ORI_NED = _p.field("ORI_NED")  # 1: the orientation is body FRD to NED
ORI_TURN = _p.field("ORI_TURN")  # turn about the world's up applied to it (rad): -declination
ORI_TURN_VAR = _p.field("ORI_TURN_VAR")  # that turn's variance (rad^2): an undated declination's
ORI_MOUNT = _p.field("ORI_MOUNT", 4)  # IMU from body (qw qx qy qz): the stream is the IMU's
SIZE = _p.size
