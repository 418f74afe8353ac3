"""Dead reckoning (paper section 2.1): the compiled event-driven estimator.

`step` is the whole estimator for one sample: IMU samples advance the attitude (eq. 5), flow
samples turn into a velocity along the body heading (eq. 3), are integrated by the trapezoid
rule (eq. 4) and propagate the covariance (eq. 6). `run_streams` merges a log's streams in time
order and loops over `step` in compiled code (`batch.run`); `stream.Odometer` calls `step` once
per sample, so streaming and batch give the same numbers. Each flow sample writes one output
row (`state.OUT_*`), the trajectory's columns.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .. import parameters as P
from .. import state as S
from .._kernel import kernel
from ..calibration import online, scale
from ..rotations import euler_jacobian, fast_atan2, rotation_matrix
from ..trajectory import Trajectory
from . import aiding, attitude, gaps, gyro_units, saturation, speed, stationary, tilt
from .covariance import fix_altitude, propagate, propagate_scale

Array = NDArray[np.float64]
Streams = tuple[Array, Array, Array, Array, Array, Array, Array]
# Payload tables: gyro and accelerometer apart (no copy into one table), flow, wheels, flag,
# reference position, magnetometer, orientation.
Payloads = tuple[Array, Array, Array, Array, Array, Array, Array, Array]


@kernel()
def write_row(st: Array, prm: Array, t: float, out: Array, k: int) -> None:
    """Output row k at time t from the state, the attitude st[S.W_Q:] and its rotation st[S.W_R:].

    Every value written element by element: no views or temporaries in the inner loop."""
    out[k, S.OUT_T] = t
    for i in range(3):
        out[k, S.OUT_POS + i] = st[S.POS + i]
    for i in range(4):
        out[k, S.OUT_Q + i] = st[S.W_Q + i]
    r = S.W_R
    # Roll and pitch are small on most ground: `fast_atan2` takes its series there.
    sp = max(-1.0, min(1.0, -st[r + 6]))
    out[k, S.OUT_RPY] = fast_atan2(st[r + 7], st[r + 8])
    out[k, S.OUT_RPY + 1] = fast_atan2(sp, math.sqrt(1.0 - sp * sp))
    out[k, S.OUT_RPY + 2] = math.atan2(st[r + 3], st[r])
    out[k, S.OUT_SPEED] = st[S.SPEED]
    # Report the attitude block in Euler angles: C = T P T^T with T = diag(I, J); J's rows
    # are (j00, j01, 0), (j10, j11, 0), (j20, j21, 1).
    j00, j01, j10, j11, j20, j21 = euler_jacobian(st[r], st[r + 3], st[r + 6])
    p = S.COV
    n = S.OUT_COV
    for a in range(3):
        for b in range(a, 3):
            out[k, n] = st[p + 6 * a + b]
            n += 1
        u0, u1, u2 = st[p + 6 * a + 3], st[p + 6 * a + 4], st[p + 6 * a + 5]
        out[k, n] = j00 * u0 + j01 * u1
        out[k, n + 1] = j10 * u0 + j11 * u1
        out[k, n + 2] = j20 * u0 + j21 * u1 + u2
        n += 3
    # J P.tt J^T through M = P.tt J^T (the upper triangle needs no M[2, 0] or M[2, 1]).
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
    out[k, S.OUT_HEIGHT] = st[S.HEIGHT]
    out[k, S.OUT_QUALITY] = st[S.QUALITY]
    out[k, S.OUT_STATIONARY] = st[S.STATIONARY]
    for i in range(3):
        out[k, S.OUT_BIAS + i] = st[S.BIAS + i]
    out[k, S.OUT_SCALE] = st[S.SCALE]
    out[k, S.OUT_SCALE_STD] = math.sqrt(st[S.SCALE_VAR])
    out[k, S.OUT_SCALE_SOURCE] = st[S.SCALE_SRC]
    out[k, S.OUT_FLOW_RATE] = st[S.RATE_LP]
    out[k, S.OUT_GAP] = gaps.row_flags(st, prm, t)


@kernel()
def grow_covariance(st: Array, prm: Array, t: float) -> None:
    """The covariance st[S.COV:] (and the scale error's) grown from st[S.T_COV] to t (s) over
    the last flow sample's velocity (eq. 6): a clamped attitude integrates no gyro noise; the
    scale error's terms use the scale the last sample had, as the velocity does; a flow or
    IMU gap adds what the silent sensor did not measure (`gaps`)."""
    held_still = st[S.STAT_HELD] > 0.0 and prm[P.CLAMP_RATE] > 0.0
    dt = t - st[S.T_COV]
    gyro_var = prm[P.GYRO_VAR]
    speed_var = prm[P.SPEED_VAR]
    if st[S.BIAS_LEARNED] == 0.0:
        gyro_var += prm[P.GYRO_UNLEARNED_VAR]
        flow_gyro = prm[P.ANGULAR] > 0.0 and prm[P.ANG_GYRO] > 0.0 and not held_still
        if flow_gyro and st[S.HAS_FLOW] > 0.0:
            # The image's rotation is taken out with the gyro (speed.angular_to_metric), so
            # the offset no stop has averaged is an image-rate error, which the range turns
            # into a velocity error along both body axes (not while a stop clamps the rate).
            # A configured offset comes with a speed density measured beside it (the
            # Crazyflie's reader sets both), which holds the gyro's share at its heights.
            speed_var += prm[P.GYRO_UNLEARNED_VAR] * st[S.HEIGHT] * st[S.HEIGHT]
    propagate(
        st,
        S.COV,
        S.VEL,
        S.AXES,
        prm[P.HOLONOMIC] > 0.0,
        dt,
        speed_var,
        0.0 if held_still else gyro_var,
    )
    phi, q_ss = scale.scale_error(st, prm, dt)
    propagate_scale(st, S.COV, S.SCALE_COV, S.VEL, dt, phi, q_ss)
    gaps.flow_growth(st, prm, dt)
    gaps.imu_growth(st, prm, t)
    tilt.bound_tilt_covariance(st, prm)


@kernel()
def _flow_step(st: Array, prm: Array, t: float, d: Array, out: Array, k: int) -> int:
    if d[S.FLOW_QUALITY] < prm[P.MIN_QUALITY]:
        online.on_flow_dropped(st, prm, d[S.FLOW_QUALITY])
        return 0
    tilt.refresh(st, prm)
    if prm[P.ANGULAR] > 0.0 and not speed.angular_to_metric(prm, st, t, d):
        return 0
    gaps.on_sample(S.EV_FLOW, t, st, prm)
    rate = speed.image_rate(st, t, d[S.FLOW_V], d[S.FLOW_V + 1], d[S.FLOW_H])
    s, s_var, s_src = scale.flow_scale(st, prm, d, rate)
    speed.body_velocity(prm, st, d[S.FLOW_V] / s, d[S.FLOW_V + 1] / s)
    spd = speed.signed_speed(prm, st)
    st[S.FLOW_RAW_SPEED] = abs(spd)
    if abs(spd) > prm[P.STAT_FLOW]:
        st[S.MOVED] = 1.0
    online.on_flow(st, prm, spd * s, d[S.FLOW_H], d[S.FLOW_QUALITY])
    spd = speed.measured_speed(st, prm, spd)
    speed.flow_attitude(st, t, d)
    rotation_matrix(st, S.W_Q, st, S.W_R)
    holonomic = prm[P.HOLONOMIC] > 0.0
    r, vw = S.W_R, S.W_VW  # row-major rotation and world velocity, in the scratch area of st
    for i in range(3):
        if holonomic:
            st[vw + i] = st[r + 3 * i] * st[S.W_VB] + st[r + 3 * i + 1] * st[S.W_VB + 1]
        else:
            st[vw + i] = spd * st[r + 3 * i]
    vertical = prm[P.VERTICAL]
    if vertical == speed.VERTICAL_HOLD:
        st[vw + 2] = 0.0
    elif prm[P.ANGULAR] > 0.0 and vertical == speed.VERTICAL_INTEGRATE:
        speed.along_axis_velocity(prm, st)
    hold = st[S.GAP_HOLD] > 0.0
    interval = prm[P.FLOW_INTERVAL] > 0.0
    # The previous sample's share of the interval since it ([flow] integration): the
    # trapezoid's half (eq. 4), or none for a sample that is the motion over the interval.
    prev = 0.0 if interval else 0.5
    online.on_motion(st, prm, t, st[vw] * s, st[vw + 1] * s, hold, prev)
    if hold:
        # A split: the position is held, so its error has no part along the old velocity.
        for i in range(3):
            st[S.VEL + i] = 0.0
        st[S.GAP_HOLD] = 0.0
    elif interval and st[S.HAS_FLOW] > 0.0:
        # The sample is the motion since the previous one: position and covariance move
        # over that interval by this sample's velocity and axes, not the previous one's
        # (the first sample has no interval: nothing moved, nothing grows along it).
        for i in range(3):
            st[S.VEL + i] = st[vw + i]
            st[S.AXES + i] = st[r + 3 * i]
            st[S.AXES + 3 + i] = st[r + 3 * i + 1]
    grow_covariance(st, prm, t)
    st[S.T_COV] = t
    st[S.STAT_HELD] = st[S.STATIONARY]
    if st[S.HAS_FLOW] > 0.0 and not hold:
        dt = t - st[S.T_FLOW]
        for i in range(3):
            st[S.POS + i] += dt * ((1.0 - prev) * st[vw + i] + prev * st[S.VEL + i])
    if vertical != speed.VERTICAL_INTEGRATE:
        z, z_var = speed.altitude(prm, st, d[S.FLOW_H])
        if not math.isnan(z):
            st[S.POS + 2] = z
        if not math.isnan(z_var):
            fix_altitude(st, S.COV, S.SCALE_COV, z_var)
    for i in range(3):
        st[S.VEL + i] = st[vw + i]
    for i in range(3):
        st[S.AXES + i] = st[r + 3 * i]
        st[S.AXES + 3 + i] = st[r + 3 * i + 1]
    st[S.SPEED] = spd
    st[S.T_FLOW] = t
    st[S.HAS_FLOW] = 1.0
    st[S.HEIGHT] = d[S.FLOW_H]
    st[S.QUALITY] = d[S.FLOW_QUALITY]
    if st[S.HAS_FLOW] == 0.0 or st[S.SCALE] == 0.0:
        # The calibration's error is there from the first sample: its stationary variance.
        st[S.SCALE_COV + 6] = s_var / (s * s) if s_var > 0.0 and s > 0.0 else 0.0
    else:
        scale.follow_range(st, s, s_var, s_src)
    st[S.SCALE] = s
    st[S.SCALE_VAR] = s_var
    st[S.SCALE_SRC] = s_src
    write_row(st, prm, t, out, k)
    st[S.GAP_FLAGS] = 0.0
    st[S.NOUT] += 1.0
    return 1


@kernel()
def step(kind: int, t: float, d: Array, st: Array, prm: Array, out: Array, k: int) -> int:
    """Process one sample; returns 1 when it wrote output row out[k] (flow samples), else 0.

    d holds the payload: imu gx gy gz ax ay az; flow vx vy height quality; wheels the speeds
    (NaN-padded); stationary the flag; reference x y z (ENU m, only the online calibration's);
    mag mx my mz (uT); orientation qw qx qy qz and its 1-sigmas (`state.EV_NAMES`).
    """
    if kind == S.EV_REFERENCE:
        # Not a sensor of the dead reckoning: no gap, and it does not start its clock.
        online.advance(st, prm, t)
        online.on_reference(st, prm, t, d)
        return 0
    # The attitude aids measure the attitude the IMU carries: no gap of their own.
    if kind == S.EV_MAG:
        aiding.on_mag(st, prm, t, d)
        return 0
    if kind == S.EV_ORIENTATION:
        aiding.on_orientation(st, prm, t, d)
        return 0
    if gaps.refuse(kind, t, d, st, prm):
        return 0
    if math.isnan(st[S.T_COV]):
        st[S.T_COV] = t
    online.advance(st, prm, t)
    if kind == S.EV_IMU:
        gaps.on_sample(kind, t, st, prm)
        st[S.GAP_IMU_VAR] = 0.0
        saturation.on_imu(st, prm, t, d)
        attitude.imu_to_body(prm, d)
        g, a = S.IMU_GYRO, S.IMU_ACCEL
        online.on_imu(st, prm, t, d[g], d[g + 1], d[g + 2])
        attitude.imu_update(st, prm, t, d[g], d[g + 1], d[g + 2], d[a], d[a + 1], d[a + 2])
        gyro_units.on_imu(st, t)
        return 0
    if kind == S.EV_FLOW:
        return _flow_step(st, prm, t, d, out, k)
    if kind == S.EV_WHEELS:
        s = 0.0
        n = 0
        for i in range(S.EVENT_WIDTH):
            if not math.isnan(d[i]):
                s += d[i]
                n += 1
        # Over the ground: the wheels turn faster than they travel by their base slip.
        st[S.WHEEL_SPEED] = s / max(n, 1) / (1.0 + prm[P.WHEEL_SLIP])
        st[S.T_WHEELS] = t
        stationary.on_wheels(st, prm, t, d)
        online.on_wheels(st, prm, d)
        return 0
    if kind == S.EV_STATIONARY:
        stationary.on_log_flag(st, prm, t, d[0])
    return 0


# Without the GIL: `flowodom run` parses the next chunks and formats the last rows' text in
# threads while this runs; holding it for a pass (2^18 samples, a quarter of a second)
# stalled their Python parts, so the one-hour run used one core of two.
@kernel(nogil=True)
def run_streams(
    times: Streams,
    data: Payloads,
    cursor: NDArray[np.int64],
    limit: int,
    t_stop: float,
    st: Array,
    prm: Array,
    out: Array,
    win: Array,
    rows: Array,
) -> int:
    """Batch: `step` over up to `limit` samples of the seven time-sorted streams (imu, flow,
    wheels, stationary, reference, mag, orientation) up to time `t_stop` (s, inclusive),
    merged in time order with ties in that order. `cursor` holds each stream's next index
    (advanced in place), then the number of the output row out[0] and of the window win[0]
    (a log run in chunks: `batch`); returns the number of samples consumed. Calibration
    window verdicts go to the rows of `win` (S.REC_SIZE wide). `rows` is
    (7, S.EVENT_WIDTH) scratch, NaN-filled by `payload_rows`."""
    # One payload row per stream: a stream always fills the same columns, so the rest stay
    # NaN without resetting; no per-sample views of the payload tables.
    r0, r1, r2, r3, r4, r5, r6 = rows[0], rows[1], rows[2], rows[3], rows[4], rows[5], rows[6]
    gyro, accel, flow, wheels, flag, ref, mag, ori = data
    n0, n1, n2, n3 = len(times[0]), len(times[1]), len(times[2]), len(times[3])
    n4, n5, n6 = len(times[4]), len(times[5]), len(times[6])
    nout, nwin0 = S.N_STREAMS, S.N_STREAMS + 1  # cursor's output-row and window entries
    done = 0
    while done < limit:
        i0, i1, i2, i3 = cursor[0], cursor[1], cursor[2], cursor[3]
        i4, i5, i6 = cursor[4], cursor[5], cursor[6]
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
        if i4 < n4 and times[4][i4] < t:
            t = times[4][i4]
            kind = 4
        if i5 < n5 and times[5][i5] < t:
            t = times[5][i5]
            kind = 5
        if i6 < n6 and times[6][i6] < t:
            t = times[6][i6]
            kind = 6
        if kind < 0 or t > t_stop:
            break
        i = cursor[kind]
        # A separate row array per stream, chosen by branch: indexing a 2-D table by kind
        # would make a view per sample, which costs more than the step's arithmetic.
        row = (
            r0
            if kind == 0
            else r1
            if kind == 1
            else r2
            if kind == 2
            else r3
            if kind == 3
            else r4
            if kind == 4
            else r5
            if kind == 5
            else r6
        )
        # The IMU row's constant width lets the compiler copy it in six moves; a loop of
        # unknown length becomes gather/scatter vector code that costs more than the copy.
        if kind == S.EV_IMU:
            for c in range(3):
                row[c] = gyro[i, c]
                row[3 + c] = accel[i, c]
        else:
            d = (
                flow
                if kind == S.EV_FLOW
                else wheels
                if kind == S.EV_WHEELS
                else flag
                if kind == S.EV_STATIONARY
                else ref
                if kind == S.EV_REFERENCE
                else mag
                if kind == S.EV_MAG
                else ori
            )
            for c in range(d.shape[1]):
                row[c] = d[i, c]
        nwin = int(st[S.ONLINE_NWIN]) - cursor[nwin0]
        step(kind, t, row, st, prm, out, int(st[S.NOUT]) - cursor[nout])
        if st[S.GAP_STOP] > 0.0:
            break  # a split refused: cursor[kind] is the sample that ends it
        if st[S.ONLINE_NWIN] - cursor[nwin0] > nwin and nwin < len(win):
            for c in range(S.REC_SIZE):
                win[nwin, c] = st[S.ONLINE_LAST + c]
        cursor[kind] = i + 1
        done += 1
    return done


def state_warnings(st: Array, prm: Array) -> tuple[str, ...]:
    """What the compiled step recorded in state `st` for the user: gaps, clipped IMU spans, a
    gyro that looks like deg/s, calibration fallbacks and what the online calibration could
    not learn (batch and streaming alike)."""
    return (
        gaps.warnings(st, prm)
        + saturation.warnings(st)
        + gyro_units.warnings(st)
        + scale.warnings(st, int(st[S.NOUT]))
        + online.warnings(st, prm)
        + aiding.warnings(st, prm)
    )


def payload_rows() -> Array:
    """The scratch payload rows `run_streams` takes (the kernel allocates nothing)."""
    return np.full((S.N_STREAMS, S.EVENT_WIDTH), np.nan)


def preload() -> None:
    """Load (or compile) the batch kernel now, e.g. in a thread while files are read: loading
    numba's cached machine code takes a third of a second."""
    t = np.empty(0)
    d = np.empty((0, 1))
    st = np.zeros(S.SIZE)
    run_streams(
        (t, t, t, t, t, t, t),
        (d, d, d, d, d, d, d, d),
        np.zeros(S.N_STREAMS + 2, dtype=np.int64),
        0,
        np.inf,
        st,
        np.zeros(P.SIZE),
        np.empty((0, S.OUT_WIDTH)),
        np.empty((0, S.REC_SIZE)),
        payload_rows(),
    )


def rows_to_trajectory(out: Array) -> Trajectory:
    """The trajectory of output rows (views into them: no copy of a long log's poses)."""
    return Trajectory(
        t=out[:, S.OUT_T],
        position=out[:, S.OUT_POS : S.OUT_POS + 3],
        quat_wxyz=out[:, S.OUT_Q : S.OUT_Q + 4],
        rpy=out[:, S.OUT_RPY : S.OUT_RPY + 3],
        speed=out[:, S.OUT_SPEED],
        cov_upper=out[:, S.OUT_COV : S.OUT_COV + 21],
        extra={name: out[:, S.OUT_EXTRA + i] for i, name in enumerate(S.EXTRA_COLUMNS)},
    )
