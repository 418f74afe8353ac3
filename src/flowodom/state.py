"""Layout of the compiled estimator's state vector and of the rows it reads and writes.

The estimator is one event-driven state machine (`estimator.odometry.step`) compiled with
numba; batch replay loops over a merged event table and streaming calls the same step once per
sample, so the two give identical numbers. Its state is a flat float64 vector so that one call
crosses the Python/numba boundary cheaply; the offsets below name its fields. Kernel code
reads them as `from .. import state as S; st[S.POS + i]`: numba freezes a module's integers
as compile-time constants, so a name costs nothing (the same machine code as a literal).

Each block below says which module writes its fields; other modules only read them, except
where a field's comment names a second writer. Every layout (the state, its sub-records, the
event payloads and the output rows) is built by `_Layout`, which hands out consecutive offsets
and remembers their names (`describe`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


class _Layout:
    """Hands out consecutive offsets by name, so fields can be added without renumbering."""

    def __init__(self) -> None:
        self.size = 0
        self.fields: dict[str, tuple[int, int]] = {}

    def field(self, name: str, size: int = 1) -> int:
        offset = self.size
        self.fields[name] = (offset, size)
        self.size += size
        return offset


# ---- event kinds and payloads ---------------------------------------------------------------
# Event kinds, in the order they are processed when time stamps tie.
EV_IMU, EV_FLOW, EV_WHEELS, EV_STATIONARY, EV_REFERENCE, EV_MAG, EV_ORIENTATION = range(7)
# The streams, by kind (the magnetometer: mx my mz uT; the orientation: qw qx qy qz, then
# its roll, pitch, yaw 1-sigma in rad, 0 where not reported).
EV_NAMES = ("imu", "flow", "wheels", "stationary", "reference", "mag", "orientation")
N_STREAMS = len(EV_NAMES)
# An IMU event's payload row: its axes, the gyro's then the accelerometer's (per-axis code
# runs over all IMU_AXES; an axis below IMU_ACCEL is a gyro axis).
_imu = _Layout()
IMU_GYRO = _imu.field("IMU_GYRO", 3)  # rad/s, x y z
IMU_ACCEL = _imu.field("IMU_ACCEL", 3)  # m/s^2, x y z
IMU_AXES = _imu.size
# A flow event's payload row (wheels: the speeds; reference: its position x y z, ENU m).
_ev = _Layout()
FLOW_V = _ev.field("FLOW_V", 2)  # sensor-frame velocity m/s (angular: rad/s)
FLOW_H = _ev.field("FLOW_H")  # range along the optical axis (m)
FLOW_QUALITY = _ev.field("FLOW_QUALITY")
FLOW_SCALE = _ev.field("FLOW_SCALE", 3)  # batch mode: scale, its variance, its source
# The reference attitude (qw qx qy qz) at the flow time, used in place of the integrated
# attitude with [reference] use_attitude (batch); NaN otherwise.
FLOW_REF_Q = _ev.field("FLOW_REF_Q", 4)
EVENT_WIDTH = _ev.size  # payload columns of an event row
MAX_WHEELS = 8  # a wheels event's payload: up to this many speeds

# ---- sub-records ------------------------------------------------------------------------------
# The online calibration's open window (calibration/online.py), at st[ONLINE_WIN:].
_win = _Layout()
WIN_STARTED = _win.field("WIN_STARTED")
WIN_T0 = _win.field("WIN_T0")
WIN_PERIODS = _win.field("WIN_PERIODS")  # its length in [online] window_s periods (1 unless grown)
WIN_NF = _win.field("WIN_NF")  # flow samples
WIN_SF = _win.field("WIN_SF")  # sum of raw (unscaled) signed flow speed
WIN_SH = _win.field("WIN_SH")  # sum of height
WIN_QMIN = _win.field("WIN_QMIN")  # lowest flow quality
WIN_NW = _win.field("WIN_NW")  # wheel samples
WIN_SW = _win.field("WIN_SW")  # sum of mean wheel speed
WIN_DEV = _win.field("WIN_DEV")  # largest |wheel - mean| / |mean|
WIN_WMIN = _win.field("WIN_WMIN")  # smallest |mean wheel speed|
WIN_NPOS = _win.field("WIN_NPOS")  # wheel samples with every wheel forward
WIN_NNEG = _win.field("WIN_NNEG")  # ... every wheel backward
WIN_NMIX = _win.field("WIN_NMIX")  # ... wheels disagreeing on direction
WIN_YAW = _win.field("WIN_YAW")  # largest |low-passed yaw rate|
WIN_STAT = _win.field("WIN_STAT")  # 1 if stationary at any time
WIN_PITCH = _win.field("WIN_PITCH")  # largest |sin pitch|
# Against a reference ([online] source = reference): its first and latest sample in the window
# (time, horizontal position) and the flow's unscaled displacement then (ONLINE_DISP).
WIN_SPIN = _win.field("WIN_SPIN")  # largest squared body rotation rate (rad^2/s^2)
WIN_NR = _win.field("WIN_NR")  # reference samples
WIN_TR0 = _win.field("WIN_TR0")
WIN_R0 = _win.field("WIN_R0", 2)
WIN_D0 = _win.field("WIN_D0", 2)
WIN_TR1 = _win.field("WIN_TR1")
WIN_R1 = _win.field("WIN_R1", 2)
WIN_D1 = _win.field("WIN_D1", 2)
WIN_SIZE = _win.size

# A closed window's verdict (`calibration.online.Windows` columns, in this order).
_rec = _Layout()
REC_T_START = _rec.field("REC_T_START")
REC_T_END = _rec.field("REC_T_END")
REC_HEIGHT = _rec.field("REC_HEIGHT")
REC_WHEEL_SPEED = _rec.field("REC_WHEEL_SPEED")
REC_FLOW_SPEED = _rec.field("REC_FLOW_SPEED")
REC_SCALE = _rec.field("REC_SCALE")
REC_ACCEPTED = _rec.field("REC_ACCEPTED")
REC_REASON = _rec.field("REC_REASON")
REC_SIZE = _rec.size
WINDOW_COLUMNS = tuple(name[4:].lower() for name in _rec.fields)

# Per height bin, the online fit's sufficient statistics (sums of w, w^2, w h, w h^2, w s,
# w h s, w s^2, and the count).
_bin = _Layout()
BIN_W = _bin.field("BIN_W")
BIN_W2 = _bin.field("BIN_W2")
BIN_H = _bin.field("BIN_H")
BIN_HH = _bin.field("BIN_HH")
BIN_S = _bin.field("BIN_S")
BIN_HS = _bin.field("BIN_HS")
BIN_SS = _bin.field("BIN_SS")
BIN_N = _bin.field("BIN_N")
BIN_SIZE = _bin.size
ONLINE_BINS = 256  # height bins of the online fit

# ---- output rows (odometry writes one per flow sample: the trajectory's columns) -----------
_out = _Layout()
OUT_T = _out.field("OUT_T")
OUT_POS = _out.field("OUT_POS", 3)
OUT_Q = _out.field("OUT_Q", 4)
OUT_RPY = _out.field("OUT_RPY", 3)
OUT_SPEED = _out.field("OUT_SPEED")
OUT_COV = _out.field("OUT_COV", 21)  # upper triangle over x y z roll pitch yaw
OUT_HEIGHT = _out.field("OUT_HEIGHT")
OUT_QUALITY = _out.field("OUT_QUALITY")
OUT_STATIONARY = _out.field("OUT_STATIONARY")
OUT_BIAS = _out.field("OUT_BIAS", 3)
OUT_SCALE = _out.field("OUT_SCALE")
OUT_SCALE_STD = _out.field("OUT_SCALE_STD")
OUT_SCALE_SOURCE = _out.field("OUT_SCALE_SOURCE")
OUT_FLOW_RATE = _out.field("OUT_FLOW_RATE")
OUT_GAP = _out.field("OUT_GAP")  # gaps.GAP_* bits: what this pose was extrapolated over
OUT_WIDTH = _out.size
OUT_EXTRA = OUT_HEIGHT  # the per-sample extras follow the pose and its covariance
EXTRA_COLUMNS = (
    "height",
    "quality",
    "stationary",
    "bias_gx",
    "bias_gy",
    "bias_gz",
    "scale",
    "scale_std",
    "scale_source",
    "flow_rate",
    "gap",
)

# ---- the state vector -------------------------------------------------------------------------
_s = _Layout()
# Attitude (attitude.py; the tilt filter's fields: tilt.py).
T_IMU = _s.field("T_IMU")  # time of the last IMU sample (s)
HAS_IMU = _s.field("HAS_IMU")  # 1 once an IMU sample was processed
Q = _s.field("Q", 4)  # attitude quaternion body->world, qw qx qy qz
W = _s.field("W", 3)  # last corrected body angular rate (rad/s)
QG = _s.field("QG", 4)  # gyro-only attitude (no tilt correction), qw qx qy qz
BIAS = _s.field("BIAS", 3)  # gyro bias estimate (rad/s)
BIAS_SUM = _s.field("BIAS_SUM", 3)  # sum of planet-free gyro samples in the current stop
BIAS_N = _s.field("BIAS_N")
BIAS_LEARNED = _s.field("BIAS_LEARNED")  # 1 once a stop of bias_min_s averaged the bias
# Seconds of the reference's attitude before initial.time_s the start's bias was learned from
# (estimator.headbias, read by nothing compiled); 0: none.
BIAS_CARRIED = _s.field("BIAS_CARRIED")
GC_SUM = _s.field("GC_SUM", 2)  # level-frame horizontal gyro sum while parked (gyrocompass)
GC_N = _s.field("GC_N")
TILT_Z = _s.field("TILT_Z", 16)  # low-pass states: 2 channels (roll, pitch) x 4 sections x 2
TILT_D = _s.field("TILT_D", 2)  # last low-passed accel-minus-gyro roll, pitch (rad)
TILT_SUM = _s.field("TILT_SUM", 2)  # sum of accel-minus-gyro roll, pitch in the current stop
TILT_N = _s.field("TILT_N")
# Stationary detection (stationary.py).
STATIONARY_LOG = _s.field("STATIONARY_LOG")  # the log's own stationary flag (0/1)
STATIONARY = _s.field("STATIONARY")  # the estimator's stationary verdict (0/1), every clamp's
STAT_T0 = _s.field("STAT_T0")  # start of the current stationary period (s), nan while moving
HAS_LOG_STAT = _s.field("HAS_LOG_STAT")  # 1 once the log's stationary stream was seen
HAS_WHEELS = _s.field("HAS_WHEELS")
WHEELS_STILL = _s.field("WHEELS_STILL")  # 1: every wheel below the threshold at the last sample
EMA_INIT = _s.field("EMA_INIT")  # 1 once the IMU window statistics are seeded
EMA_G = _s.field("EMA_G", 3)  # windowed mean gyro (rad/s)
EMA_G2 = _s.field("EMA_G2", 3)  # windowed mean squared gyro
EMA_A = _s.field("EMA_A", 3)  # windowed mean accel (m/s^2)
EMA_A2 = _s.field("EMA_A2", 3)
COND_T0 = _s.field("COND_T0")  # since when the detector's condition holds (s), nan if not
MOVED = _s.field("MOVED")  # 1 once the vehicle has left its first stop (also odometry: flow)
# Dead reckoning (odometry.py; the covariance is propagated by covariance.py, its attitude
# rows bounded by tilt.py and its yaw reset by the gyrocompass in attitude.py).
T_FLOW = _s.field("T_FLOW")  # time of the last flow sample used (s)
HAS_FLOW = _s.field("HAS_FLOW")
POS = _s.field("POS", 3)  # position, ENU m
VEL = _s.field("VEL", 3)  # world velocity at the last flow sample (m/s)
SPEED = _s.field("SPEED")  # signed body speed at the last flow sample (m/s)
AXES = _s.field("AXES", 6)  # world directions of body x and y at the last flow sample
T_COV = _s.field("T_COV")  # time the covariance refers to (s)
# 6x6 covariance of [position (3), attitude error (3, world-frame small angles)], row-major
COV = _s.field("COV", 36)
# The relative scale error's covariance with position (3) and attitude (3), and its variance:
# the 7th state of the covariance, a first-order Gauss-Markov error (covariance.py).
SCALE_COV = _s.field("SCALE_COV", 7)
Z_VAR0 = _s.field("Z_VAR0")  # [motion] vertical = hold: the altitude's variance at the start
GROUND_Z = _s.field("GROUND_Z")  # vertical = range: the ground plane's height (m), nan: not yet
GROUND_VAR = _s.field("GROUND_VAR")  # its variance (m^2)
STAT_HELD = _s.field("STAT_HELD")  # stationary verdict at the last flow sample (covariance)
NOUT = _s.field("NOUT")  # number of output rows written
HEIGHT = _s.field("HEIGHT")  # last flow height (m)
QUALITY = _s.field("QUALITY")  # last flow quality
FLOW_RAW_SPEED = _s.field("FLOW_RAW_SPEED")  # |flow speed| before scale and clamps (m/s)
WHEEL_SPEED = _s.field("WHEEL_SPEED")  # mean wheel speed over the ground, last sample (m/s)
T_WHEELS = _s.field("T_WHEELS")
SCALE = _s.field("SCALE")  # velocity scale applied to the last flow sample
SCALE_VAR = _s.field("SCALE_VAR")  # its variance
SCALE_SRC = _s.field("SCALE_SRC")  # where it came from (calibration.scale.SRC_*)
# Angular flow (speed.py): height above ground at the last angular sample, for its rate.
ANG_H = _s.field("ANG_H")  # height above ground (m), nan before the first sample
ANG_T = _s.field("ANG_T")  # its time (s)
ANG_VZ = _s.field("ANG_VZ")  # vertical velocity from the height change (m/s)
# The image-motion rate |flow| / range (rad/s), low-passed (speed.py): a calibration variable.
RATE_LP = _s.field("RATE_LP")  # nan before the first flow sample
T_RATE = _s.field("T_RATE")
# The scale for each flow sample (calibration/scale.py): fallbacks counted for the warnings.
SCALE_N_FALLBACK = _s.field("SCALE_N_FALLBACK")  # samples that fell back to the manual curve
SCALE_N_UNIT = _s.field("SCALE_N_UNIT")  # samples that used scale 1 for want of any calibration
# Online calibration (calibration/online.py, paper section 2.3).
ONLINE_YAW_LP = _s.field("ONLINE_YAW_LP")  # low-passed body yaw rate (rad/s), turn heuristic
ONLINE_WIN = _s.field("ONLINE_WIN", WIN_SIZE)  # the open window (WIN_* offsets)
ONLINE_LAST = _s.field("ONLINE_LAST", REC_SIZE)  # the last closed window (REC_* offsets)
ONLINE_NWIN = _s.field("ONLINE_NWIN")  # windows closed so far
ONLINE_VER = _s.field("ONLINE_VER")  # version of the learned data, bumped on every change
ONLINE_FORGET_DT = _s.field("ONLINE_FORGET_DT")  # moving time (s) not yet forgotten
# Against a reference: the flow's horizontal world displacement with scale 1 (m, from the
# start), its velocity at the last flow sample (m/s) and that sample's time (s, nan: none yet).
ONLINE_DISP = _s.field("ONLINE_DISP", 2)
ONLINE_VRAW = _s.field("ONLINE_VRAW", 2)
ONLINE_T_DISP = _s.field("ONLINE_T_DISP")
ONLINE_NREF = _s.field("ONLINE_NREF")  # windows the reference covered
ONLINE_NSHORT = _s.field("ONLINE_NSHORT")  # ... of them too short for the reference's noise
ONLINE_STATS = _s.field("ONLINE_STATS", ONLINE_BINS * BIN_SIZE)  # per bin: BIN_* sums
# Per bin centre, its cached local fit: the data version it is of (+ 1), scale, variance.
ONLINE_CACHE = _s.field("ONLINE_CACHE", ONLINE_BINS * 3)
# Gaps in the IMU and flow streams (gaps.py).
GAP_IMU_VAR = _s.field("GAP_IMU_VAR")  # attitude variance added for the IMU's silence
GAP_FLAGS = _s.field("GAP_FLAGS")  # gaps.GAP_* bits of gaps ended since the last row
GAP_HOLD = _s.field("GAP_HOLD")  # 1: a flow split, the next flow sample does not integrate
GAP_N = _s.field("GAP_N")  # gaps recorded so far
GAP_LONG = _s.field("GAP_LONG", 4)  # the longest: kind + 1, start (s), length (s), split
GAP_REC = _s.field("GAP_REC", 4 * 16)  # the first 16 of them, GAP_LONG's layout
# A split refused (on_split = error): the refused sample's kind + 1, t0, length, and the
# silent stream's kind + 1 (the IMU's at a flow sample while it is silent: `gaps.refuse`).
GAP_STOP = _s.field("GAP_STOP", 4)
# The first flow sample used (s), nan before it: an IMU that starts after it is silent
# from there, a gap like any other.
T_BEGIN = _s.field("T_BEGIN")
# Clipped IMU axes (saturation.py): gyro x y z, then accel x y z, in the IMU's own frame.
CLIP_LAST = _s.field("CLIP_LAST", 6)  # last reading
CLIP_LEN = _s.field("CLIP_LEN", 6)  # consecutive samples with that reading
CLIP_T0 = _s.field("CLIP_T0", 6)  # the run is integrated from: the sample before it (s)
CLIP_CHG0 = _s.field("CLIP_CHG0", 6)  # CLIP_NCHG at the run's first sample (set at its second)
CLIP_HI = _s.field("CLIP_HI", 6)  # highest reading since the axis first changed (nan before)
CLIP_LO = _s.field("CLIP_LO", 6)  # lowest
CLIP_ON = _s.field("CLIP_ON", 6)  # 1: the current run is clipped
CLIP_VAR = _s.field("CLIP_VAR", 3)  # attitude variance added for the current gyro span
CLIP_COUNT = _s.field("CLIP_COUNT")  # clipped spans ended so far
CLIP_LONG = _s.field("CLIP_LONG", 4)  # the longest: axis + 1, start, end (s), reading
CLIP_REC = _s.field("CLIP_REC", 4 * 8)  # the first 8 of them, CLIP_LONG's layout
CLIP_NCHG = _s.field("CLIP_NCHG")  # IMU samples in which some reading changed
CLIP_TPREV = _s.field("CLIP_TPREV")  # time of the IMU sample before the last (s)
CLIP_SLOW = _s.field("CLIP_SLOW")  # 1: some axis is clipped or repeats its reading
# The gyro's unit checked against the accelerometer (gyro_units.py).
UNIT_T0 = _s.field("UNIT_T0")  # start of the open window (s), nan: none open
UNIT_G0 = _s.field("UNIT_G0", 2)  # gravity's body x, y by the gyro-only attitude at its start
UNIT_A0 = _s.field("UNIT_A0", 2)  # ... by the accelerometer
UNIT_SUM = _s.field("UNIT_SUM", 9)  # windows; sums of dg x, y, dg^2 x, y; da the same
# Attitude aids (aiding.py): the magnetometer's heading and the orientation stream.
MAG_T = _s.field("MAG_T")  # time of the last magnetometer sample looked at (s), -inf: none
MAG_REF = _s.field("MAG_REF", 3)  # the site's field: magnitude (uT), inclination (rad), samples
MAG_USED = _s.field("MAG_USED")  # headings used
MAG_ACQUIRE = _s.field("MAG_ACQUIRE")  # 1: the start heading was a guess; the first heading sets it
MAG_SPAN = _s.field("MAG_SPAN", 3)  # the open rejected span: reason (0: none), start, last (s)
MAG_NSPAN = _s.field("MAG_NSPAN")  # rejected spans closed
MAG_LONG = _s.field("MAG_LONG", 3)  # the longest: reason, start (s), length (s)
MAG_REC = _s.field("MAG_REC", 3 * 8)  # the first 8 of them, MAG_LONG's layout
ORI_USED = _s.field("ORI_USED")  # orientation samples used
ORI_NREJ = _s.field("ORI_NREJ")  # ... rejected by the gate
AID_T = _s.field("AID_T")  # time of the last heading correction (s), nan: none (bias loop)
# The hard iron refined while running (iron_online.py).
IRON = _s.field("IRON", 3)  # the offset left after the calibration (uT, body)
IRON_COV = _s.field("IRON_COV", 9)  # its covariance, row-major (uT^2)
IRON_N = _s.field("IRON_N")  # samples that refined it (0: not started)
IRON_T = _s.field("IRON_T")  # time of the last (s)
IRON_NREJ = _s.field("IRON_NREJ")  # residuals beyond the gate, left out
IRON_MISS = _s.field("IRON_MISS")  # samples in a row that failed the field checks (auto)
IRON_ARC = _s.field("IRON_ARC", 3)  # the vehicle's heading unwrapped: last, min, max (rad)
IRON_FIT = _s.field("IRON_FIT", 9)  # the circle fit's sums (iron_online._circle)
IRON_FITTED = _s.field("IRON_FITTED")  # 1: the horizontal offset started from it
IRON_REJ_RUN = _s.field("IRON_REJ_RUN")  # residuals in a row beyond the gate
# Scratch space for the compiled step (so the inner loop never allocates); keep it last.
W_VB = _s.field("W_VB", 3)  # body velocity
W_Q = _s.field("W_Q", 4)  # attitude at the flow time
W_R = _s.field("W_R", 9)  # its rotation matrix, row-major
W_VW = _s.field("W_VW", 3)  # world velocity
W_PH = _s.field("W_PH", 7)  # an aid's P h (aiding.py)
SIZE = _s.size


def describe(st: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
    """The state vector's fields by name (copies), for debugging."""
    return {name: st[o : o + n].copy() for name, (o, n) in _s.fields.items()}
