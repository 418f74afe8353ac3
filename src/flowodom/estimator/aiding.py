"""Attitude aids (issue 30): the magnetometer's heading and the vehicle's own orientation
(an autopilot's or AHRS's attitude) as measurements of the attitude error.

The attitude error e is world-frame small angles (R_true = Exp(e) R_est, `covariance`). A
measurement nu = h^T e + n (variance r), h over the attitude, updates the seven error states
(position, attitude, the scale error) as a Kalman filter does:

    s = h^T P h + r,   k = P h / s,   P -= k k^T s,   x += k nu,

so that yaw, and the position's cross-track growth that follows from it, stay honest: the
gyro attitude st[S.QG] turns by Exp(k[3:6] nu), from which the output attitude is made
(`tilt.refresh`). The position is a consider state (`[attitude] aid_position = consider`,
Schmidt's filter): its gain rows are 0, so it is not moved and its own block of P keeps its
variance, while its correlation with the attitude is updated as Kalman's is; with that gain this
is the Joseph form, so P stays positive semi-definite. The aids' errors are correlated over
minutes: a full update (`update`: the position moves by k[0:3] nu and its variance shrinks by
every sample) would be too sure of it. An innovation beyond `aid_gate_sigma` predicted sigmas
is rejected.

Magnetometer: the field b (uT, body) corrected for the iron, b_c = A (b - o), turned into the
world by the estimated attitude, m = R b_c. Its horizontal direction psi = atan2(m_n, m_e) is
pi/2 - D (D the declination, east positive) when the attitude is right; to first order

    nu = (pi/2 - D) - psi = e_z - tan(I) (e_x cos psi + e_y sin psi),

I the field's inclination above the horizontal: a tilt error about the horizontal field's
direction enters the heading magnified by tan(I) (2.3 at 66 deg), and h says so; beyond
`MAX_TAN_INCLINATION` (near the magnetic poles) the linearisation fails and the sample is
rejected. A sample whose field magnitude or inclination is off the site's (the geomagnetic
model's where the site is known, else learned from the samples accepted) is rejected;
rejected samples make spans, each a warning with its start and length. The headings' errors
are mostly the iron's and the motors' (correlated over minutes), so they never take the
heading's variance below `[attitude] mag_floor_deg`'s. When the start's
heading was a guess (no reference, no orientation: `initial.rpy_deg`), the first sample
that passes the field checks sets the heading outright, with the magnetometer's variance.

Orientation: q_m, body to ENU once converted (`[imu] orientation_frame`, `orientation_north`,
and the IMU's mounting: the stream is the IMU's, as the gyro's samples are);
the error rotation Exp(d) = R_m R_est^T gives an angle measurement per world axis, e_i = d_i,
of roll and pitch (x, y) and heading (z) as `[attitude]` selects.

Each attitude correction also turns the gyro bias: the correction over the time since the
last one is a rate the gyro did not have, fed back with the time constant
`AID_BIAS_TAU` (a complementary filter's integral term), or the time since the last one
where that is longer (a correction after a long rejected span is the turn of all of it); not
while a stop clamps the rate (the corrections are then the aid's noise, not the gyro's).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import geomag
from .. import parameters as P
from .. import state as S
from .._kernel import kernel
from ..config import source_of
from ..rotations import matrix_from_quat, quat_from_rpy, quat_mul_rotvec
from . import iron_online, tilt

Array = NDArray[np.float64]

# Why a magnetometer sample was rejected (MAG_SPAN, MAG_REC).
REJ_NORM, REJ_INCLINATION, REJ_INNOVATION, REJ_STEEP = 1, 2, 3, 4
REJ_NAMES = {
    REJ_NORM: "field magnitude off the site's",
    REJ_INCLINATION: "inclination off the site's",
    REJ_INNOVATION: "heading beyond its gate",
    REJ_STEEP: "field too steep for a heading",
}
# tan(84 deg): a steeper field's horizontal part is too small a fraction of it for a heading.
MAX_TAN_INCLINATION = 10.0
# The least 1-sigma an orientation stream may claim for an angle (rad, 0.1 deg): a reported
# 0 or 1e-9 would make the update's s vanish.
MIN_ORI_SIGMA = math.radians(0.1)
MAX_RECORDS = 8
LEARN_SAMPLES = 10  # the site's field is learned from this many samples before it gates
BIAS_TAU_S = 120.0  # the bias loop's time constant


def fill_params(
    prm: Array,
    cfg: Mapping[str, Mapping[str, Any]],
    heading: str,
    roll_pitch: str,
    iron: tuple[Array, Array] | None = None,
) -> None:
    """Write the aids' settings: `heading` and `roll_pitch` are the resolved sources
    (`sources`); `iron` the hard-iron offset (uT, body) and soft-iron matrix of a calibration."""
    a, site, imu = cfg["attitude"], cfg["site"], cfg["imu"]
    # `auto` reaches here only for an Odometer set up without a log (`start.resolve_sources`
    # decides it for a log): the magnetometer when samples come, else the orientation's.
    prm[P.AID_MAG] = 1.0 if heading in ("mag", "auto") else 0.0
    prm[P.AID_ORI_YAW] = {"orientation": 1.0, "auto": 2.0}.get(heading, 0.0)
    prm[P.AID_ORI_TILT] = 1.0 if roll_pitch == "orientation" else 0.0
    prm[P.AID_GATE2] = a["aid_gate_sigma"] ** 2
    aided = heading != "gyro"
    prm[P.AID_BIAS_TAU] = BIAS_TAU_S if aided and a["estimate_gyro_bias"] else 0.0
    prm[P.AID_CONSIDER] = 1.0 if a["aid_position"] == "consider" else 0.0
    offset, soft = iron if iron is not None else (np.zeros(3), np.eye(3))
    # The iron is fitted to the field turned into the body (`calibrate mag`): with the
    # mounting R folded in, A (R b - o) = (A R)(b - R^T o) of the sensor's own sample b.
    r = mag_mount(cfg)
    prm[P.MAG_OFFSET : P.MAG_OFFSET + 3] = r.T @ np.asarray(offset, dtype=np.float64)
    prm[P.MAG_SOFT : P.MAG_SOFT + 9] = (np.asarray(soft, dtype=np.float64) @ r).ravel()
    iron_online.fill_params(prm, cfg["mag"], iron is not None)
    prm[P.MAG_VAR] = math.radians(a["mag_sigma_deg"]) ** 2
    known = geomag.site_field(site, where=source_of(cfg, "site.date", "[site]"))
    # An undated declination's error is a constant: the floor under the heading's variance.
    undated = known.declination_sigma_rad if known is not None else 0.0
    prm[P.MAG_FLOOR] = math.radians(a["mag_floor_deg"]) ** 2 + undated**2
    prm[P.MAG_INTERVAL] = a["mag_interval_s"]
    decl = known.declination_rad if known is not None else 0.0
    prm[P.MAG_DECL] = decl
    prm[P.MAG_FIELD : P.MAG_FIELD + 2] = math.nan
    if known is not None and known.field is not None:
        # The model's inclination is positive down; the kernel's, up.
        prm[P.MAG_FIELD] = known.field.strength_uT
        prm[P.MAG_FIELD + 1] = -known.field.inclination_rad
    prm[P.MAG_TOL] = a["mag_field_tolerance"]
    prm[P.MAG_TOL + 1] = math.radians(a["mag_inclination_tolerance_deg"])
    prm[P.ORI_VAR] = math.radians(a["orientation_sigma_deg"]) ** 2
    prm[P.ORI_NED] = 1.0 if imu["orientation_frame"] == "ned" else 0.0
    magnetic = imu["orientation_north"] == "magnetic"
    prm[P.ORI_TURN] = -decl if magnetic else 0.0
    prm[P.ORI_TURN_VAR] = undated**2 if magnetic else 0.0
    q_bi = quat_from_rpy(*np.radians(imu["mount_rpy_deg"]))
    prm[P.ORI_MOUNT : P.ORI_MOUNT + 4] = q_bi * np.array([1.0, -1.0, -1.0, -1.0])


def mag_mount(cfg: Mapping[str, Mapping[str, Any]]) -> Array:
    """`[mag] mount_rpy_deg` as the rotation matrix from the magnetometer's frame to the
    body's."""
    return matrix_from_quat(quat_from_rpy(*np.radians(cfg["mag"]["mount_rpy_deg"])))


def site_note(cfg: Mapping[str, Mapping[str, Any]], heading: str) -> str:
    """What the magnetic field of a heading from the magnetometer, or from a magnetic
    orientation, was taken from ('' when no heading is magnetic)."""
    magnetic = heading == "mag" or (
        heading == "orientation" and cfg["imu"]["orientation_north"] == "magnetic"
    )
    if not magnetic:
        return ""
    known = geomag.site_field(cfg["site"], where=source_of(cfg, "site.date", "[site]"))
    if known is None:
        return geomag.missing_site(cfg["site"]) + " (0 used)"
    return known.note


def sources(
    cfg: Mapping[str, Mapping[str, Any]],
    has_mag: bool,
    has_orientation: bool,
    holder: str = "the log",
) -> tuple[str, str, str]:
    """The heading's and the roll and pitch's sources (`[attitude] heading_source`,
    `roll_pitch_source`) for a log (or `holder`: a live link) with or without a magnetometer
    and an orientation stream, and a note saying what `auto` chose and why ('' when nothing
    was left to it)."""
    a = cfg["attitude"]
    heading, roll_pitch = a["heading_source"], a["roll_pitch_source"]
    why = []
    if heading == "auto":
        if has_mag:
            heading, reason = "mag", f"{holder} has a magnetometer"
        elif has_orientation:
            heading, reason = "orientation", f"{holder} has an orientation stream, no magnetometer"
        else:
            heading, reason = "gyro", f"{holder} has neither a magnetometer nor an orientation"
        why.append(f"the heading from the {_NAMES[heading]} ({reason})")
    if roll_pitch == "auto":
        if has_orientation:
            roll_pitch, reason = "orientation", f"{holder} has one"
        else:
            roll_pitch = "gravity" if a["gravity_tilt"] else "gyro"
            reason = f"no orientation stream; attitude.gravity_tilt = {a['gravity_tilt']}"
        why.append(f"roll and pitch from the {_NAMES[roll_pitch]} ({reason})")
    note = "attitude: " + "; ".join(why) if why else ""
    return heading, roll_pitch, note


_NAMES = {
    "gyro": "gyro alone",
    "mag": "magnetometer",
    "orientation": "orientation stream",
    "gravity": "accelerometer's gravity",
}


@kernel()
def _p(i: int, j: int) -> int:
    """Where element (i, j) of the 7x7 error covariance lives in the state."""
    if i < 6 and j < 6:
        return S.COV + 6 * i + j
    if i < 6:
        return S.SCALE_COV + i
    if j < 6:
        return S.SCALE_COV + j
    return S.SCALE_COV + 6


@kernel()
def _project(st: Array, h0: float, h1: float, h2: float) -> float:
    """st[S.W_PH:] = P h for h over the attitude (h0, h1, h2); returns h^T P h."""
    for i in range(7):
        st[S.W_PH + i] = st[_p(i, 3)] * h0 + st[_p(i, 4)] * h1 + st[_p(i, 5)] * h2
    return h0 * st[S.W_PH + 3] + h1 * st[S.W_PH + 4] + h2 * st[S.W_PH + 5]


@kernel()
def _turn_world(st: Array, o: int, dx: float, dy: float, dz: float) -> tuple[float, float, float]:
    """The quaternion at st[o:] turned by the world-frame rotation vector d: Exp(d) q =
    q Exp(R^T d); returns R^T d, the turn in the body frame."""
    w, x, y, z = st[o], st[o + 1], st[o + 2], st[o + 3]
    bx = (1 - 2 * (y * y + z * z)) * dx + 2 * (x * y + w * z) * dy + 2 * (x * z - w * y) * dz
    by = 2 * (x * y - w * z) * dx + (1 - 2 * (x * x + z * z)) * dy + 2 * (y * z + w * x) * dz
    bz = 2 * (x * z + w * y) * dx + 2 * (y * z - w * x) * dy + (1 - 2 * (x * x + y * y)) * dz
    quat_mul_rotvec(st, o, bx, by, bz, st, o)
    return bx, by, bz


@kernel()
def _correct(st: Array, prm: Array, t: float, s: float, nu: float) -> None:
    """The Kalman update with st[S.W_PH:] = P h, s and the innovation nu (see the module doc);
    a heading correction also feeds the gyro bias."""
    consider = prm[P.AID_CONSIDER] > 0.0
    for i in range(7):
        for j in range(i, 7):
            if consider and j < 3:
                continue
            v = st[_p(i, j)] - st[S.W_PH + i] * st[S.W_PH + j] / s
            st[_p(i, j)] = v
            st[_p(j, i)] = v
    g = nu / s
    for i in range(3 if not consider else 0):
        st[S.POS + i] += st[S.W_PH + i] * g
    dx, dy, dz = st[S.W_PH + 3] * g, st[S.W_PH + 4] * g, st[S.W_PH + 5] * g
    bx, by, bz = _turn_world(st, S.QG, dx, dy, dz)
    tau = prm[P.AID_BIAS_TAU]
    if tau > 0.0 and not math.isnan(st[S.AID_T]) and st[S.STAT_HELD] == 0.0:
        # The turn is what the gyro's residual bias turned the attitude by since the last
        # correction: fed back, in the body frame, as an integral term of time constant tau
        # (never more than the turn's mean rate since then).
        gain = 1.0 / max(tau, t - st[S.AID_T])
        st[S.BIAS] -= bx * gain
        st[S.BIAS + 1] -= by * gain
        st[S.BIAS + 2] -= bz * gain
    st[S.AID_T] = t
    tilt.refresh(st, prm)


@kernel()
def _reject(st: Array, t: float, reason: int) -> None:
    if st[S.MAG_SPAN] == 0.0:
        st[S.MAG_SPAN] = reason
        st[S.MAG_SPAN + 1] = t
    st[S.MAG_SPAN + 2] = t


@kernel()
def _close_span(st: Array, t: float) -> None:
    """The open rejected span ends at t (s), the next sample used: record it."""
    reason, t0 = st[S.MAG_SPAN], st[S.MAG_SPAN + 1]
    if reason == 0.0:
        return
    n = int(st[S.MAG_NSPAN])
    length = t - t0
    if n < MAX_RECORDS:
        st[S.MAG_REC + 3 * n] = reason
        st[S.MAG_REC + 3 * n + 1] = t0
        st[S.MAG_REC + 3 * n + 2] = length
    if st[S.MAG_LONG] == 0.0 or length > st[S.MAG_LONG + 2]:
        st[S.MAG_LONG] = reason
        st[S.MAG_LONG + 1] = t0
        st[S.MAG_LONG + 2] = length
    st[S.MAG_NSPAN] = n + 1.0
    st[S.MAG_SPAN] = 0.0


@kernel()
def on_mag(st: Array, prm: Array, t: float, d: Array) -> None:
    """One magnetometer sample d (mx my mz, uT, the sensor's frame as the reader delivers
    it; the parameters turn it into the body): a heading measurement."""
    if prm[P.AID_MAG] == 0.0 or st[S.HAS_IMU] == 0.0:
        return
    if t - st[S.MAG_T] < prm[P.MAG_INTERVAL]:
        return
    o = P.MAG_OFFSET
    x0, x1, x2 = d[0] - prm[o], d[1] - prm[o + 1], d[2] - prm[o + 2]
    a = P.MAG_SOFT
    bx = prm[a] * x0 + prm[a + 1] * x1 + prm[a + 2] * x2
    by = prm[a + 3] * x0 + prm[a + 4] * x1 + prm[a + 5] * x2
    bz = prm[a + 6] * x0 + prm[a + 7] * x1 + prm[a + 8] * x2
    tilt.refresh(st, prm)
    iron_var = 0.0
    if iron_online.refine(st, prm, t, bx, by, bz):
        iron_var = iron_online.heading_var(st, bx, by, bz)
        bx, by, bz = bx - st[S.IRON], by - st[S.IRON + 1], bz - st[S.IRON + 2]
    w, x, y, z = st[S.Q], st[S.Q + 1], st[S.Q + 2], st[S.Q + 3]
    me = (1 - 2 * (y * y + z * z)) * bx + 2 * (x * y - w * z) * by + 2 * (x * z + w * y) * bz
    mn = 2 * (x * y + w * z) * bx + (1 - 2 * (x * x + z * z)) * by + 2 * (y * z - w * x) * bz
    mu = 2 * (x * z - w * y) * bx + 2 * (y * z + w * x) * by + (1 - 2 * (x * x + y * y)) * bz
    h = math.sqrt(me * me + mn * mn)
    if not h > 0.0:
        return
    norm = math.sqrt(h * h + mu * mu)
    incl = math.atan2(mu, h)
    st[S.MAG_T] = t
    learned = st[S.MAG_REF + 2]
    if math.isnan(prm[P.MAG_FIELD]):
        ref_norm, ref_incl = st[S.MAG_REF], st[S.MAG_REF + 1]
    else:
        ref_norm, ref_incl, learned = prm[P.MAG_FIELD], prm[P.MAG_FIELD + 1], float(LEARN_SAMPLES)
    if learned >= LEARN_SAMPLES:
        off_norm = abs(norm - ref_norm) > prm[P.MAG_TOL] * ref_norm
        off_incl = abs(incl - ref_incl) > prm[P.MAG_TOL + 1]
        iron_online.field_checked(st, not (off_norm or off_incl))
        if off_norm or off_incl:
            _reject(st, t, REJ_NORM if off_norm else REJ_INCLINATION)
            return
    tan_i = mu / h
    if abs(tan_i) > MAX_TAN_INCLINATION:
        _reject(st, t, REJ_STEEP)
        return
    psi = math.atan2(mn, me)
    nu = 0.5 * math.pi - prm[P.MAG_DECL] - psi
    nu = math.atan2(math.sin(nu), math.cos(nu))
    acquire = st[S.MAG_ACQUIRE] > 0.0
    # The iron's uncertainty turns every heading alike: noise, and a floor like the others.
    r = prm[P.MAG_VAR] + iron_var
    floor = prm[P.MAG_FLOOR] + iron_var
    hph = 0.0
    if not acquire:
        h0, h1 = -tan_i * math.cos(psi), -tan_i * math.sin(psi)
        hph = _project(st, h0, h1, 1.0)
        if nu * nu > prm[P.AID_GATE2] * (hph + r):
            _reject(st, t, REJ_INNOVATION)
            return
    _close_span(st, t)
    if math.isnan(prm[P.MAG_FIELD]):
        n = min(learned + 1.0, 100.0)
        st[S.MAG_REF] = norm if learned == 0.0 else st[S.MAG_REF] + (norm - st[S.MAG_REF]) / n
        st[S.MAG_REF + 1] = (
            incl if learned == 0.0 else st[S.MAG_REF + 1] + (incl - st[S.MAG_REF + 1]) / n
        )
        st[S.MAG_REF + 2] = learned + 1.0
    if acquire:
        _acquire(st, prm, t, nu, max(r, floor))
    else:
        # The heading's errors are mostly the iron's and the motors' (a field that changes
        # slowly with the attitude), not white: however many samples, the heading is known no
        # better than the floor f. Where an update would take the heading's variance below
        # it, the noise is raised so that it leaves exactly f; at the floor, none.
        f = floor
        s = hph + r
        p_yaw, ph_yaw = st[_p(5, 5)], st[S.W_PH + 5]
        if p_yaw - ph_yaw * ph_yaw / s < f:
            s = ph_yaw * ph_yaw / (p_yaw - f) if p_yaw > f else 0.0
        if s > 0.0:
            _correct(st, prm, t, s, nu)
    st[S.MAG_USED] += 1.0


@kernel()
def _acquire(st: Array, prm: Array, t: float, nu: float, var: float) -> None:
    """The start's guessed heading replaced by the magnetometer's: turned by nu (rad) about
    the world's up (exact for a heading: the tilt compensation does not depend on it), the
    heading's variance the magnetometer's `var` (rad^2; never below its floor), uncorrelated
    with the rest (nothing was behind the guess)."""
    _turn_world(st, S.QG, 0.0, 0.0, nu)
    for i in range(7):
        st[_p(i, 5)] = 0.0
        st[_p(5, i)] = 0.0
    st[_p(5, 5)] = var
    st[S.MAG_ACQUIRE] = 0.0
    st[S.AID_T] = t
    tilt.refresh(st, prm)


# `quat.mul` compiled: kernel code allocates nothing, so it multiplies scalars, not arrays.
@kernel()
def _qmul(
    aw: float,
    ax: float,
    ay: float,
    az: float,
    bw: float,
    bx: float,
    by: float,
    bz: float,
) -> tuple[float, float, float, float]:
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@kernel()
def _angle(
    st: Array, prm: Array, t: float, h0: float, h1: float, h2: float, nu: float, r: float
) -> tuple[float, float, float]:
    """One world-axis angle measurement (h a unit axis) with innovation nu and variance r;
    returns the correction it made to each attitude axis (0 when gated out)."""
    s = _project(st, h0, h1, h2) + r
    if nu * nu > prm[P.AID_GATE2] * s:
        st[S.ORI_NREJ] += 1.0
        return 0.0, 0.0, 0.0
    g = nu / s
    made = (st[S.W_PH + 3] * g, st[S.W_PH + 4] * g, st[S.W_PH + 5] * g)
    _correct(st, prm, t, s, nu)
    return made


@kernel()
def on_orientation(st: Array, prm: Array, t: float, d: Array) -> None:
    """One orientation sample d (qw qx qy qz body to world; roll, pitch, yaw 1-sigma in rad,
    0 where not reported): angle measurements of roll and pitch and of the heading."""
    # AID_ORI_YAW 2 (a streaming `auto`): the heading's while no magnetometer sample came.
    mode = prm[P.AID_ORI_YAW]
    yaw_on = mode == 1.0 or (mode == 2.0 and st[S.MAG_T] == -math.inf)
    tilt_on = prm[P.AID_ORI_TILT] > 0.0
    if not (yaw_on or tilt_on) or st[S.HAS_IMU] == 0.0:
        return
    qw, qx, qy, qz = d[0], d[1], d[2], d[3]
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    qw, qx, qy, qz = qw / n, qx / n, qy / n, qz / n
    if prm[P.ORI_NED] > 0.0:
        # ENU <- NED on the left (x and y swapped, z flipped), FRD <- FLU on the right.
        r = math.sqrt(0.5)
        qw, qx, qy, qz = _qmul(0.0, r, r, 0.0, qw, qx, qy, qz)
        qw, qx, qy, qz = _qmul(qw, qx, qy, qz, 0.0, 1.0, 0.0, 0.0)
    turn = prm[P.ORI_TURN]
    if turn != 0.0:
        qw, qx, qy, qz = _qmul(math.cos(0.5 * turn), 0.0, 0.0, math.sin(0.5 * turn), qw, qx, qy, qz)
    m = P.ORI_MOUNT
    qw, qx, qy, qz = _qmul(qw, qx, qy, qz, prm[m], prm[m + 1], prm[m + 2], prm[m + 3])
    tilt.refresh(st, prm)
    # The error rotation q_m conj(q_est) as a rotation vector (world frame).
    ew, ex, ey, ez = _qmul(qw, qx, qy, qz, st[S.Q], -st[S.Q + 1], -st[S.Q + 2], -st[S.Q + 3])
    if ew < 0.0:
        ew, ex, ey, ez = -ew, -ex, -ey, -ez
    v = math.sqrt(ex * ex + ey * ey + ez * ez)
    k = 2.0 * math.atan2(v, ew) / v if v > 1e-12 else 2.0
    tilt_var = prm[P.ORI_VAR]
    if d[4] > 0.0 and d[5] > 0.0:
        tilt_var = max(d[4], d[5], MIN_ORI_SIGMA) ** 2
    yaw_var = max(d[6], MIN_ORI_SIGMA) ** 2 if d[6] > 0.0 else prm[P.ORI_VAR]
    yaw_var += prm[P.ORI_TURN_VAR]
    # One axis after the other, each innovation less what the earlier updates corrected.
    cz = 0.0
    if tilt_on:
        _, cy, cz = _angle(st, prm, t, 1.0, 0.0, 0.0, k * ex, tilt_var)
        _, _, dz = _angle(st, prm, t, 0.0, 1.0, 0.0, k * ey - cy, tilt_var)
        cz += dz
    if yaw_on:
        _angle(st, prm, t, 0.0, 0.0, 1.0, k * ez - cz, yaw_var)
    st[S.ORI_USED] += 1.0


def warnings(st: Array, prm: Array) -> tuple[str, ...]:
    """The magnetometer's rejected spans (the first MAX_RECORDS, then how many more and the
    longest) and an orientation stream's rejected samples, one message each."""
    out = []
    aided = st[S.MAG_USED] > 0.0 or (prm[P.AID_ORI_YAW] > 0.0 and st[S.ORI_USED] > 0.0)
    # A configured offset says what the gyro's is; the default's is a guess, and says so.
    guessed = prm[P.GYRO_UNLEARNED_VAR] > 0.0
    if guessed and not aided and st[S.BIAS_LEARNED] == 0.0 and st[S.NOUT] > 0.0:
        out.append(
            "the vehicle never stood still for attitude.bias_min_s and nothing aids the "
            "heading (no magnetometer or orientation stream, attitude.heading_source): it is "
            "the gyro's alone and its bias was never averaged, so it may drift by the gyro's "
            "turn-on offset, 0.1-0.5 deg/s (6-30 deg a minute; the covariance assumes "
            "an offset of 2e-3 rad/s; noise.gyro_offset_sigma sets your gyro's)"
        )
    n = int(st[S.MAG_NSPAN])
    recs = [st[S.MAG_REC + 3 * k : S.MAG_REC + 3 * k + 3] for k in range(min(n, MAX_RECORDS))]
    longest = st[S.MAG_LONG : S.MAG_LONG + 3].copy()
    if st[S.MAG_SPAN] > 0.0:
        open_span = np.array(
            [st[S.MAG_SPAN], st[S.MAG_SPAN + 1], st[S.MAG_SPAN + 2] - st[S.MAG_SPAN + 1]]
        )
        if len(recs) < MAX_RECORDS:
            recs.append(open_span)
        if longest[0] == 0.0 or open_span[2] > longest[2]:
            longest = open_span
        n += 1
    for rec in recs:
        out.append(f"magnetometer: {_span(rec)}")
    if n > len(recs):
        out.append(
            f"magnetometer: {n - len(recs)} more rejected spans; the longest: {_span(longest)}"
        )
    out.extend(iron_online.warnings(st, prm))
    if st[S.ORI_NREJ] > 0.0:
        out.append(
            f"orientation: {int(st[S.ORI_NREJ])} angles beyond their gate "
            f"({math.sqrt(prm[P.AID_GATE2]):g} sigma) rejected, of {int(st[S.ORI_USED])} samples"
        )
    return tuple(out)


def _span(rec: Array) -> str:
    reason = REJ_NAMES.get(int(rec[0]), "rejected")
    return f"rejected from t = {rec[1]:.6g} s for {rec[2]:.3g} s ({reason})"
