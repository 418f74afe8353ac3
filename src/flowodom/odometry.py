"""Dead reckoning (paper section 2.1): the event-driven estimator, streaming and batch.

`step` is the whole estimator for one sample: IMU samples advance the attitude (eq. 5), flow
samples turn into a velocity along the body heading (eq. 3), are integrated by the trapezoid
rule (eq. 4) and propagate the covariance (eq. 6). `Odometer` feeds it one sample at a time;
`run` merges a Log's streams in time order and loops over the same `step` in compiled code, so
streaming and batch give the same numbers.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import attitude, stationary
from . import calibration as cal
from ._kernel import kernel
from .attitude import (
    euler_jacobian,
    matrix_from_quat,
    quat_from_rpy,
    rotation_matrix,
    tilt_from_accel,
)
from .config import build_config
from .covariance import propagate
from .errors import ConfigError, InputError
from .log import Log
from .speed import (
    along_axis_velocity,
    angular_to_metric,
    body_velocity,
    flow_attitude,
    forward_axis,
    signed_speed,
)
from .state import (
    CAL_RECORD,
    EV_FLOW,
    EV_IMU,
    EV_STATIONARY,
    EV_WHEELS,
    EVENT_WIDTH,
    FLOW_REF_Q,
    P_ANG_GYRO,
    P_ANG_SCALE,
    P_ANGULAR,
    P_CLAMP_RATE,
    P_FIXED_HEIGHT,
    P_FWD,
    P_GYRO_VAR,
    P_HOLONOMIC,
    P_LEVER,
    P_MIN_HEIGHT,
    P_MIN_QUALITY,
    P_R_BS,
    P_SIZE,
    P_SPEED_VAR,
    P_STAT_FLOW,
    P_WHEEL_SLIP,
    S_ANG_H,
    S_AXES,
    S_BIAS,
    S_CAL_LAST,
    S_CAL_NWIN,
    S_COND_T0,
    S_COV,
    S_FLOW_RAW_SPEED,
    S_HAS_FLOW,
    S_HEIGHT,
    S_MOVED,
    S_NOUT,
    S_POS,
    S_Q,
    S_QG,
    S_QUALITY,
    S_SCALE,
    S_SCALE_SRC,
    S_SCALE_VAR,
    S_SIZE,
    S_SPEED,
    S_STAT_HELD,
    S_STAT_T0,
    S_STATIONARY,
    S_T_COV,
    S_T_FLOW,
    S_T_WHEELS,
    S_VEL,
    S_WHEEL_SPEED,
    W_Q,
    W_R,
    W_VB,
    W_VW,
)
from .trajectory import FULL_FROM_PAIRS, Trajectory

Array = NDArray[np.float64]
Config = Mapping[str, Mapping[str, Any]]
Streams = tuple[Array, Array, Array, Array]
# Payload tables: gyro and accelerometer apart (no copy into one table), flow, wheels, flag.
Payloads = tuple[Array, Array, Array, Array, Array]

# Output row: t, x y z, qw qx qy qz, roll pitch yaw, speed, 21 covariance entries, extras.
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
)
O_T, O_POS, O_Q, O_RPY, O_SPEED, O_COV = 0, 1, 4, 8, 11, 12
O_EXTRA = O_COV + 21
OUT_WIDTH = O_EXTRA + len(EXTRA_COLUMNS)

# Each extra's output column, by name (module constants are compile-time constants for numba).
O_HEIGHT, O_QUALITY, O_STATIONARY, O_BIAS, O_SCALE, O_SCALE_STD, O_SCALE_SOURCE = (
    O_EXTRA + EXTRA_COLUMNS.index(c)
    for c in ("height", "quality", "stationary", "bias_gx", "scale", "scale_std", "scale_source")
)


@kernel(inline=True)
def _write_row(st: Array, t: float, out: Array, k: int) -> None:
    """Output row k at time t from the state, the attitude st[W_Q:] and its rotation st[W_R:].

    Every value written element by element: no views or temporaries in the inner loop."""
    out[k, O_T] = t
    for i in range(3):
        out[k, O_POS + i] = st[S_POS + i]
    for i in range(4):
        out[k, O_Q + i] = st[W_Q + i]
    r = W_R
    # Roll and pitch are small on most ground: `attitude.angle` takes its series there.
    sp = max(-1.0, min(1.0, -st[r + 6]))
    out[k, O_RPY] = attitude.angle(st[r + 7], st[r + 8])
    out[k, O_RPY + 1] = attitude.angle(sp, math.sqrt(1.0 - sp * sp))
    out[k, O_RPY + 2] = math.atan2(st[r + 3], st[r])
    out[k, O_SPEED] = st[S_SPEED]
    # Report the attitude block in Euler angles: C = T P T^T with T = diag(I, J); J's rows
    # are (j00, j01, 0), (j10, j11, 0), (j20, j21, 1).
    j00, j01, j10, j11, j20, j21 = euler_jacobian(st[r], st[r + 3], st[r + 6])
    p = S_COV
    n = O_COV
    for a in range(3):
        for b in range(a, 3):
            out[k, n] = st[p + 6 * a + b]
            n += 1
        u0, u1, u2 = st[p + 6 * a + 3], st[p + 6 * a + 4], st[p + 6 * a + 5]
        out[k, n] = j00 * u0 + j01 * u1
        out[k, n + 1] = j10 * u0 + j11 * u1
        out[k, n + 2] = j20 * u0 + j21 * u1 + u2
        n += 3
    # J P_tt J^T through M = P_tt J^T (the upper triangle needs no M[2, 0] or M[2, 1]).
    t00, t01, t02 = st[p + 21], st[p + 22], st[p + 23]
    t11, t12, t22 = st[p + 28], st[p + 29], st[p + 35]
    m00 = t00 * j00 + t01 * j01
    m10 = t01 * j00 + t11 * j01
    m01 = t00 * j10 + t01 * j11
    m11 = t01 * j10 + t11 * j11
    m02 = t00 * j20 + t01 * j21 + t02
    m12 = t01 * j20 + t11 * j21 + t12
    m22 = t02 * j20 + t12 * j21 + t22
    out[k, n] = j00 * m00 + j01 * m10
    out[k, n + 1] = j00 * m01 + j01 * m11
    out[k, n + 2] = j00 * m02 + j01 * m12
    out[k, n + 3] = j10 * m01 + j11 * m11
    out[k, n + 4] = j10 * m02 + j11 * m12
    out[k, n + 5] = j20 * m02 + j21 * m12 + m22
    out[k, O_HEIGHT] = st[S_HEIGHT]
    out[k, O_QUALITY] = st[S_QUALITY]
    out[k, O_STATIONARY] = st[S_STATIONARY]
    for i in range(3):
        out[k, O_BIAS + i] = st[S_BIAS + i]
    out[k, O_SCALE] = st[S_SCALE]
    out[k, O_SCALE_STD] = math.sqrt(st[S_SCALE_VAR])
    out[k, O_SCALE_SOURCE] = st[S_SCALE_SRC]


@kernel()
def _flow_step(st: Array, prm: Array, t: float, d: Array, out: Array, k: int) -> int:
    if d[3] < prm[P_MIN_QUALITY]:
        cal.on_flow_dropped(st, prm, d[3])
        return 0
    attitude.refresh(st, prm)
    if prm[P_ANGULAR] > 0.0 and not angular_to_metric(prm, st, t, d):
        return 0
    scale, scale_var, scale_src = cal.flow_scale(st, prm, d)
    body_velocity(prm, st, d[0] / scale, d[1] / scale)
    spd = signed_speed(prm, st)
    st[S_FLOW_RAW_SPEED] = abs(spd)
    if abs(spd) > prm[P_STAT_FLOW]:
        st[S_MOVED] = 1.0
    cal.on_flow(st, prm, spd * scale, d[2], d[3])
    spd = cal.measured_speed(st, prm, spd)
    flow_attitude(st, t, d)
    rotation_matrix(st, W_Q, st, W_R)
    holonomic = prm[P_HOLONOMIC] > 0.0
    r, vw = W_R, W_VW  # row-major rotation and world velocity, in the scratch area of st
    for i in range(3):
        if holonomic:
            st[vw + i] = st[r + 3 * i] * st[W_VB] + st[r + 3 * i + 1] * st[W_VB + 1]
        else:
            st[vw + i] = spd * st[r + 3 * i]
    if prm[P_ANGULAR] > 0.0:
        along_axis_velocity(prm, st)
    # Covariance over the interval since the last flow sample, with that sample's velocity;
    # a clamped attitude integrates no gyro noise.
    held_still = st[S_STAT_HELD] > 0.0 and prm[P_CLAMP_RATE] > 0.0
    propagate(
        st,
        S_COV,
        S_VEL,
        S_AXES,
        holonomic,
        t - st[S_T_COV],
        prm[P_SPEED_VAR] + cal.scale_noise(st, prm),
        0.0 if held_still else prm[P_GYRO_VAR],
    )
    attitude.bound_tilt_covariance(st, prm)
    st[S_T_COV] = t
    st[S_STAT_HELD] = st[S_STATIONARY]
    if st[S_HAS_FLOW] > 0.0:
        h = 0.5 * (t - st[S_T_FLOW])
        for i in range(3):
            st[S_POS + i] += h * (st[vw + i] + st[S_VEL + i])
    for i in range(3):
        st[S_VEL + i] = st[vw + i]
    for i in range(3):
        st[S_AXES + i] = st[r + 3 * i]
        st[S_AXES + 3 + i] = st[r + 3 * i + 1]
    st[S_SPEED] = spd
    st[S_T_FLOW] = t
    st[S_HAS_FLOW] = 1.0
    st[S_HEIGHT] = d[2]
    st[S_QUALITY] = d[3]
    st[S_SCALE] = scale
    st[S_SCALE_VAR] = scale_var
    st[S_SCALE_SRC] = scale_src
    _write_row(st, t, out, k)
    st[S_NOUT] += 1.0
    return 1


@kernel(inline=True)
def step(kind: int, t: float, d: Array, st: Array, prm: Array, out: Array, k: int) -> int:
    """Process one sample; returns 1 when it wrote output row out[k] (flow samples), else 0.

    d holds the payload: imu gx gy gz ax ay az; flow vx vy height quality; wheels the speeds
    (NaN-padded); stationary the flag.
    """
    if math.isnan(st[S_T_COV]):
        st[S_T_COV] = t
    cal.advance(st, prm, t)
    if kind == EV_IMU:
        cal.on_imu(st, prm, t, d[2])
        attitude.imu_update(st, prm, t, d[0], d[1], d[2], d[3], d[4], d[5])
        return 0
    if kind == EV_FLOW:
        return _flow_step(st, prm, t, d, out, k)
    if kind == EV_WHEELS:
        s = 0.0
        n = 0
        for i in range(EVENT_WIDTH):
            if not math.isnan(d[i]):
                s += d[i]
                n += 1
        # Over the ground: the wheels turn faster than they travel by their base slip.
        st[S_WHEEL_SPEED] = s / max(n, 1) / (1.0 + prm[P_WHEEL_SLIP])
        st[S_T_WHEELS] = t
        stationary.on_wheels(st, prm, t, d)
        cal.on_wheels(st, prm, d)
        return 0
    if kind == EV_STATIONARY:
        stationary.on_log_flag(st, prm, t, d[0])
    return 0


@kernel()
def run_streams(
    times: Streams,
    data: Payloads,
    cursor: NDArray[np.int64],
    limit: int,
    st: Array,
    prm: Array,
    out: Array,
    win: Array,
    rows: Array,
) -> int:
    """Batch: `step` over up to `limit` samples of the four time-sorted streams (imu, flow,
    wheels, stationary), merged in time order with ties in that order. `cursor` holds each
    stream's next index and is advanced in place; returns the number of samples consumed.
    Calibration window verdicts go to the rows of `win` (CAL_RECORD wide). `rows` is
    (4, EVENT_WIDTH) scratch, NaN-filled by `payload_rows`."""
    # One payload row per stream: a stream always fills the same columns, so the rest stay
    # NaN without resetting; no per-sample views of the payload tables.
    r0, r1, r2, r3 = rows[0], rows[1], rows[2], rows[3]
    gyro, accel, flow, wheels, flag = data
    n0, n1, n2, n3 = len(times[0]), len(times[1]), len(times[2]), len(times[3])
    done = 0
    while done < limit:
        i0, i1, i2, i3 = cursor[0], cursor[1], cursor[2], cursor[3]
        kind = -1
        t = np.inf
        if i0 < n0:
            t = times[0][i0]
            kind = 0
        if i1 < n1 and times[1][i1] < t:
            t = times[1][i1]
            kind = 1
        if i2 < n2 and times[2][i2] < t:
            t = times[2][i2]
            kind = 2
        if i3 < n3 and times[3][i3] < t:
            t = times[3][i3]
            kind = 3
        if kind < 0:
            break
        i = cursor[kind]
        # A separate row array per stream, chosen by branch: indexing a 2-D table by kind
        # would make a view per sample, which costs more than the step's arithmetic.
        row = r0 if kind == 0 else r1 if kind == 1 else r2 if kind == 2 else r3
        # The IMU row's constant width lets the compiler copy it in six moves; a loop of
        # unknown length becomes gather/scatter vector code that costs more than the copy.
        if kind == EV_IMU:
            for c in range(3):
                row[c] = gyro[i, c]
                row[3 + c] = accel[i, c]
        else:
            d = flow if kind == EV_FLOW else wheels if kind == EV_WHEELS else flag
            for c in range(d.shape[1]):
                row[c] = d[i, c]
        nwin = int(st[S_CAL_NWIN])
        step(kind, t, row, st, prm, out, int(st[S_NOUT]))
        if st[S_CAL_NWIN] > nwin and nwin < len(win):
            for c in range(CAL_RECORD):
                win[nwin, c] = st[S_CAL_LAST + c]
        cursor[kind] = i + 1
        done += 1
    return done


def payload_rows() -> Array:
    """The scratch payload rows `run_streams` takes (the kernel allocates nothing)."""
    return np.full((4, EVENT_WIDTH), np.nan)


def preload() -> None:
    """Load (or compile) the batch kernel now, e.g. in a thread while files are read: loading
    numba's cached machine code takes a third of a second."""
    t = np.empty(0)
    d = np.empty((0, 1))
    st = np.zeros(S_SIZE)
    run_streams(
        (t, t, t, t),
        (d, d, d, d, d),
        np.zeros(4, dtype=np.int64),
        0,
        st,
        np.zeros(P_SIZE),
        np.empty((0, OUT_WIDTH)),
        np.empty((0, CAL_RECORD)),
        payload_rows(),
    )


# ---- set-up shared by the streaming and the batch paths ------------------------------------


def nominal_imu_rate(cfg: Config, imu_t: Array) -> float:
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
    cfg: Config, calibration: cal.Calibration | None = None, imu_rate_hz: float = 0.0
) -> Array:
    """The parameter vector of `step` from a configuration (and a calibration file's curves);
    imu_rate_hz is the nominal IMU rate (see `nominal_imu_rate`)."""
    prm = np.zeros(P_SIZE)
    prm[P_HOLONOMIC] = 1.0 if cfg["motion"]["model"] == "holonomic" else 0.0
    roll, pitch, yaw = np.radians(cfg["flow"]["mount_rpy_deg"])
    r_bs = matrix_from_quat(quat_from_rpy(roll, pitch, yaw))
    prm[P_R_BS : P_R_BS + 9] = r_bs.ravel()
    prm[P_LEVER : P_LEVER + 3] = cfg["flow"]["lever_arm_m"]
    prm[P_FWD : P_FWD + 3] = forward_axis(r_bs)
    prm[P_MIN_QUALITY] = cfg["flow"]["min_quality"]
    prm[P_SPEED_VAR] = cfg["noise"]["speed_density"] ** 2
    prm[P_GYRO_VAR] = cfg["noise"]["gyro_density"] ** 2
    fl = cfg["flow"]
    prm[P_ANGULAR] = 1.0 if fl["kind"] == "angular" else 0.0
    prm[P_ANG_SCALE] = fl["angular_scale"]
    prm[P_ANG_GYRO] = 1.0 if fl["gyro_compensation"] else 0.0
    if fl["height_source"] == "fixed":
        if not fl["fixed_height_m"] > 0.0:
            raise ConfigError("flow.height_source = 'fixed' needs flow.fixed_height_m > 0")
        prm[P_FIXED_HEIGHT] = fl["fixed_height_m"]
    prm[P_MIN_HEIGHT] = fl["min_height_m"]
    cal.set_params(prm, cfg, calibration)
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
    cfg: Config,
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
        roll, pitch = tilt_from_accel(accel)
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
    st = np.zeros(S_SIZE)
    st[S_Q : S_Q + 4] = pose.quat
    st[S_QG : S_QG + 4] = pose.quat
    st[S_STAT_T0] = np.nan
    st[S_COND_T0] = np.nan
    st[S_POS : S_POS + 3] = pose.position
    st[S_COV : S_COV + 36] = pose.cov.ravel()
    # Until the first flow sample, speed noise acts along the initial heading.
    r = matrix_from_quat(pose.quat)
    st[S_AXES : S_AXES + 3] = r[:, 0]
    st[S_AXES + 3 : S_AXES + 6] = r[:, 1]
    st[S_T_COV] = np.nan
    st[S_HEIGHT] = np.nan
    st[S_QUALITY] = np.nan
    st[S_ANG_H] = np.nan
    return st


def _rows_to_trajectory(out: Array) -> Trajectory:
    # Views into the output table: no copy of a long log's poses.
    return Trajectory(
        t=out[:, O_T],
        position=out[:, O_POS : O_POS + 3],
        quat=out[:, O_Q : O_Q + 4],
        rpy=out[:, O_RPY : O_RPY + 3],
        speed=out[:, O_SPEED],
        cov_upper=out[:, O_COV : O_COV + 21],
        extra={name: out[:, O_EXTRA + i] for i, name in enumerate(EXTRA_COLUMNS)},
    )


@dataclass(frozen=True)
class Pose:
    """The estimate after the latest flow sample."""

    t: float
    position: Array  # ENU m
    quat: Array  # qw qx qy qz
    rpy: Array  # rad
    speed: float  # m/s
    cov: Array  # 6x6 over x, y, z, roll, pitch, yaw


class Odometer:
    """Streaming dead reckoning: feed samples in time order, read `pose` at any time.

    `attitude0` (qw qx qy qz) and `position0` (ENU m) fix the start; otherwise `[initial]`
    decides, and a tilt from the accelerometer makes the odometer hold the first
    `accel_window_s` seconds of samples until it knows it. At equal time stamps feed the IMU
    sample first (the batch order).
    """

    def __init__(
        self,
        config: Config | None = None,
        *,
        attitude0: Sequence[float] | None = None,
        position0: Sequence[float] | None = None,
        calibration: cal.Calibration | None = None,
    ) -> None:
        self.config = config if config is not None else build_config()
        if self.config["speed"]["scale"] == "batch":
            raise InputError("Odometer", "[speed] scale = 'batch' is post hoc: use run()")
        if calibration is None:
            calibration = cal.load_calibration(self.config)
        self._calibration = calibration
        self._prm = np.empty(0)
        self._windows: list[Array] = []
        self._out = np.empty((1024, OUT_WIDTH))
        self._row = np.full(EVENT_WIDTH, np.nan)
        self._t_last = -math.inf
        self._st: Array | None = None
        self._pending: list[tuple[int, float, Array]] = []
        self._t_first_imu = math.nan
        self._attitude0 = None if attitude0 is None else np.asarray(attitude0, dtype=np.float64)
        self._position0 = None if position0 is None else np.asarray(position0, dtype=np.float64)
        ini = self.config["initial"]
        needs_accel = self._attitude0 is None and ini["attitude"] in ("auto", "accel")
        att = self.config["attitude"]
        needs_rate = att["gravity_tilt"] and att["imu_rate_hz"] <= 0.0
        if self._attitude0 is None and ini["attitude"] == "reference":
            raise InputError("Odometer", "[initial] attitude = 'reference' needs attitude0")
        if not (needs_accel or needs_rate):
            self._start(np.empty(0), None)

    def _start(self, imu_t: Array, accel: Array | None) -> None:
        """Set up from the start-up window's IMU samples, exactly as `run` does."""
        pose = initial_pose(
            self.config, accel, reference_position=self._position0, reference_quat=self._attitude0
        )
        rate = nominal_imu_rate(self.config, imu_t)
        self._prm = make_params(self.config, self._calibration, rate)
        self._st = initial_state(pose)

    def _feed(self, kind: int, t: float, values: Sequence[float]) -> bool:
        if not t >= self._t_last:
            raise InputError(
                "Odometer", f"time {t!r} s is before the previous sample {self._t_last!r} s"
            )
        for v in values:
            if not math.isfinite(v):
                raise InputError("Odometer", f"non-finite value {v!r} at t = {t!r} s")
        self._t_last = t
        row = self._row
        row[:] = np.nan
        row[: len(values)] = values
        if self._st is None:
            self._pending.append((kind, t, row.copy()))
            if kind == EV_IMU and math.isnan(self._t_first_imu):
                self._t_first_imu = t
            window = self.config["initial"]["accel_window_s"]
            if not t >= self._t_first_imu + window:  # also while no IMU sample came (nan)
                return False
            t_end = self._t_first_imu + window
            first = [e for e in self._pending if e[0] == EV_IMU and e[1] <= t_end]
            self._start(np.array([e[1] for e in first]), np.array([e[2][3:6] for e in first]))
            pending, self._pending = self._pending, []
            wrote = False
            for kind_p, t_p, row_p in pending:
                wrote = self._step(kind_p, t_p, row_p) or wrote
            return wrote
        return self._step(kind, t, row)

    def _step(self, kind: int, t: float, row: Array) -> bool:
        assert self._st is not None
        k = int(self._st[S_NOUT])
        if k == len(self._out):
            self._out = np.concatenate([self._out, np.empty_like(self._out)])
        nwin = self._st[S_CAL_NWIN]
        wrote = bool(step(kind, t, row, self._st, self._prm, self._out, k))
        if self._st[S_CAL_NWIN] > nwin:
            self._windows.append(self._st[S_CAL_LAST : S_CAL_LAST + CAL_RECORD].copy())
        return wrote

    def add_imu(self, t: float, gyro: Sequence[float], accel: Sequence[float]) -> None:
        """IMU sample: gyro rad/s, accel m/s^2 (specific force), body frame."""
        self._feed(EV_IMU, t, (gyro[0], gyro[1], gyro[2], accel[0], accel[1], accel[2]))

    def add_flow(
        self, t: float, vx: float, vy: float, height: float, quality: float = math.nan
    ) -> Pose | None:
        """Flow sample (sensor frame m/s; with [flow] kind = angular, rad/s about the sensor axes,
        docs/angular-flow.md), height m; returns the new pose, None if held/dropped."""
        if not height > 0.0:
            raise InputError("Odometer", f"height {height!r} m must be > 0 at t = {t!r} s")
        values = (vx, vy, height) if math.isnan(quality) else (vx, vy, height, quality)
        return self.pose if self._feed(EV_FLOW, t, values) else None

    def add_wheels(self, t: float, speeds: Sequence[float]) -> None:
        """Wheel surface speeds (m/s, forward positive), up to 8 wheels."""
        if not 1 <= len(speeds) <= EVENT_WIDTH:
            raise InputError("Odometer", f"1 to {EVENT_WIDTH} wheel speeds expected")
        self._feed(EV_WHEELS, t, tuple(speeds))

    def add_stationary(self, t: float, stationary: bool) -> None:
        """The vehicle's own knowledge that it is parked (from t on)."""
        self._feed(EV_STATIONARY, t, (1.0 if stationary else 0.0,))

    @property
    def pose(self) -> Pose | None:
        """The estimate after the latest flow sample (None before the first)."""
        if self._st is None or self._st[S_NOUT] == 0:
            return None
        row = self._out[int(self._st[S_NOUT]) - 1].copy()
        return Pose(
            float(row[O_T]),
            row[O_POS : O_POS + 3],
            row[O_Q : O_Q + 4],
            row[O_RPY : O_RPY + 3],
            float(row[O_SPEED]),
            row[O_COV : O_COV + 21][FULL_FROM_PAIRS].reshape(6, 6),
        )

    @property
    def windows(self) -> cal.Windows:
        """Every closed calibration window's verdict so far."""
        if not self._windows:
            return cal.empty_windows()
        return cal.Windows(np.array(self._windows))

    @property
    def warnings(self) -> tuple[str, ...]:
        """Calibration fallbacks so far, as messages (empty when none)."""
        n = 0 if self._st is None else int(self._st[S_NOUT])
        return () if self._st is None else cal.warnings(self._st, n)

    def trajectory(self) -> Trajectory:
        """Every pose so far."""
        n = 0 if self._st is None else int(self._st[S_NOUT])
        return _rows_to_trajectory(self._out[:n].copy())


# ---- batch -------------------------------------------------------------------------------


def log_streams(log: Log) -> tuple[Streams, Payloads]:
    """A Log's streams as the (times, payloads) tuples `run_streams` merges (kind order)."""
    f = log.flow
    empty_t, empty_d = np.empty(0), np.empty((0, 1))
    w_t, w_d = (log.wheels.t, log.wheels.speed) if log.wheels is not None else (empty_t, empty_d)
    s = log.stationary
    s_t, s_d = (
        (s.t, s.stationary.astype(np.float64)[:, None]) if s is not None else (empty_t, empty_d)
    )

    # One array type for all (numba compiles a homogeneous tuple): contiguous, writeable;
    # no copy of a table that already is.
    def c(x: Array) -> Array:
        return np.require(x, dtype=np.float64, requirements=["C", "W"])

    flow = np.column_stack([f.v, f.height, f.quality])
    times = (c(log.imu.t), c(f.t), c(w_t), c(s_t))
    return times, (c(log.imu.gyro), c(log.imu.accel), c(flow), c(w_d), c(s_d))


def _reference_at(log: Log, t: float) -> tuple[Array | None, Array | None]:
    ref = log.reference
    if ref is None:
        return None, None
    from scipy.spatial.transform import Rotation, Slerp  # only with a reference: ~0.4 s import

    pos = np.array([np.interp(t, ref.t, ref.position[:, i]) for i in range(3)])
    quat = None
    if ref.quat is not None:
        tc = float(np.clip(t, ref.t[0], ref.t[-1]))
        if len(ref.t) == 1:
            quat = ref.quat[0].copy()
        else:
            rot = Slerp(ref.t, Rotation.from_quat(ref.quat[:, [1, 2, 3, 0]]))(tc).as_quat()
            quat = np.array([rot[3], rot[0], rot[1], rot[2]])
    return pos, quat


def _with_reference_attitude(log: Log, flow: Array) -> Array:
    """The flow payload with the reference attitude slerped to each flow time in columns
    FLOW_REF_Q.. (`[reference] use_attitude`: the paper's INS-attitude runs)."""
    ref = log.reference
    if ref is None or ref.quat is None:
        raise InputError(log.source, "[reference] use_attitude needs a reference with qw..qz")
    from scipy.spatial.transform import Rotation, Slerp

    if len(ref.t) > 1:
        tc = np.clip(log.flow.t, ref.t[0], ref.t[-1])
        rot = Slerp(ref.t, Rotation.from_quat(ref.quat[:, [1, 2, 3, 0]]))(tc)
        q = rot.as_quat()[:, [3, 0, 1, 2]]
    else:
        q = np.repeat(ref.quat[:1] / np.linalg.norm(ref.quat[0]), len(flow), axis=0)
    pad = np.full((len(flow), FLOW_REF_Q - flow.shape[1]), np.nan)
    return np.ascontiguousarray(np.column_stack([flow, pad, q]))


@dataclass(frozen=True)
class RunResult:
    """A batch run: the trajectory, every calibration window's verdict, warnings to show the
    user once (calibration fallbacks), and the batch calibration when `scale = "batch"`."""

    trajectory: Trajectory
    windows: cal.Windows
    warnings: tuple[str, ...]
    calibration: cal.Calibration | None = None


def resolve_site(cfg: Config, log: Log) -> Config:
    """Take an unknown `[site] latitude_deg` from the log's geodetic reference, if any."""
    ref = log.reference
    if math.isnan(cfg["site"]["latitude_deg"]) and ref is not None and ref.geodetic_origin:
        return {**cfg, "site": {**cfg["site"], "latitude_deg": ref.geodetic_origin[0]}}
    return cfg


def run(log: Log, config: Config | None = None, progress: bool | None = None) -> Trajectory:
    """Batch dead reckoning over a validated Log; the same numbers as feeding an `Odometer`."""
    return run_detailed(log, config, progress).trajectory


def run_detailed(
    log: Log,
    config: Config | None = None,
    progress: bool | None = None,
    calibration: cal.Calibration | None = None,
) -> RunResult:
    """`run` with its calibration windows and warnings. `calibration` overrides the file named
    by `[speed] calibration`. With `scale = "batch"` the log runs twice: online to collect the
    windows, then with the scale fitted from all of them at once."""
    cfg = resolve_site(config if config is not None else build_config(log.meta), log)
    if calibration is None:
        calibration = cal.load_calibration(cfg)
    if cfg["speed"]["source"] == "wheels" and log.wheels is None:
        raise InputError(log.source, "[speed] source = 'wheels' needs a wheels stream")
    if cfg["speed"]["scale"] != "batch":
        return _replay(log, cfg, calibration, progress)
    online = {**cfg, "speed": {**cfg["speed"], "scale": "online"}}
    first = _replay(log, online, calibration, progress)
    if not first.windows.accepted.any():
        # Nothing to fit: the online run already used the fallback everywhere.
        note = "speed scale: no calibration window accepted, so no batch fit"
        return replace(first, warnings=(note, *first.warnings))
    fit = cal.fit_batch(first.windows, cfg["speed"]["condition"], cfg["autocal"]["bandwidth_m"])
    # The heights the estimator used (an angular sensor's may differ from the log's column).
    seen = first.trajectory
    heights = np.interp(log.flow.t, seen.t, seen.extra["height"])
    result = _replay(log, cfg, calibration, progress, batch=(fit, heights))
    return RunResult(result.trajectory, result.windows, result.warnings, fit)


def _replay(
    log: Log,
    cfg: Config,
    calibration: cal.Calibration | None,
    progress: bool | None,
    batch: tuple[cal.Calibration, Array] | None = None,
) -> RunResult:
    if cfg["flow"]["kind"] != log.flow.kind:
        raise ConfigError(
            f"{log.source}: the log's flow is {log.flow.kind} but flow.kind = "
            f"{cfg['flow']['kind']!r} (set it to {log.flow.kind!r})"
        )
    times, data = log_streams(log)
    t0 = log.t_start
    window = cfg["initial"]["accel_window_s"]
    first_imu = float(log.imu.t[0])
    in_window = log.imu.t <= first_imu + window
    ref_pos, ref_quat = _reference_at(log, t0)
    pose = initial_pose(cfg, log.imu.accel[in_window], ref_pos, ref_quat)
    st = initial_state(pose)
    prm = make_params(cfg, calibration, nominal_imu_rate(cfg, log.imu.t[in_window]))
    if batch is not None:
        scales = cal.batch_scales(batch[0], log.flow.t, batch[1], prm, cfg["speed"]["condition"])
        flow = np.ascontiguousarray(np.column_stack([data[2][:, :4], *scales]))
        data = (data[0], data[1], flow, data[3], data[4])
    if cfg["reference"]["use_attitude"]:
        data = (data[0], data[1], _with_reference_attitude(log, data[2]), data[3], data[4])
    out = np.empty((len(log.flow.t), OUT_WIDTH))
    win = np.empty((int((log.t_end - log.t_start) / cfg["autocal"]["window_s"]) + 2, CAL_RECORD))
    cursor = np.zeros(4, dtype=np.int64)
    rows = payload_rows()
    total = sum(len(t) for t in times)
    show = sys.stderr.isatty() and sys.stdout.isatty() if progress is None else progress
    chunk = 1 << 18
    if show and total > 4 * chunk:
        from tqdm import tqdm

        with tqdm(total=total, unit="sample", unit_scale=True, leave=False) as bar:
            while n := run_streams(times, data, cursor, chunk, st, prm, out, win, rows):
                bar.update(n)
    else:
        run_streams(times, data, cursor, total, st, prm, out, win, rows)
    n = int(st[S_NOUT])
    windows = cal.Windows(win[: min(int(st[S_CAL_NWIN]), len(win))])
    return RunResult(_rows_to_trajectory(out[:n]), windows, cal.warnings(st, n))
