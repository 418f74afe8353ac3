"""Where dead reckoning starts, and with what: the set-up the batch and streaming paths share.

The set-up's order (`setup`), the initial pose from `[initial]` (the configuration, the first
accelerometer samples, or the reference at the start) and the initial state, with the
parameter vector of `params`. Both
`batch.run` and `stream.Odometer` call these with the same start-up window (the first
`initial.accel_window_s` seconds of IMU samples), so they start from the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import quat as quat_lib
from .. import state as S
from ..calibration import online
from ..calibration.curves import Calibration, load_calibration
from ..calibration.scale import curve_note
from ..config import Config, named
from ..errors import InputError
from ..flowlag import timed
from ..log import Log
from ..quat import slerp_at
from ..rotations import matrix_from_quat, quat_from_rpy
from . import aiding, attitude, headbias
from .merge import log_origins, log_streams, merge_streams, whole_chunks
from .params import make_params, nominal_imu_rate
from .track import rotation_fit, track_heading

Array = NDArray[np.float64]
Settings = Mapping[str, Mapping[str, Any]]


@dataclass(frozen=True)
class InitialPose:
    """Where dead reckoning starts: position (ENU m), attitude qw qx qy qz, covariance 6x6;
    `heading_guessed` when nothing was behind its heading (`initial.rpy_deg`'s, by default):
    a magnetometer's first heading then replaces it (`aiding`)."""

    position: Array
    quat: Array
    cov: Array
    heading_guessed: bool = False


@dataclass(frozen=True)
class StartInputs:
    """What the start may be known from, besides the configuration: the start-up window's IMU
    samples (accelerometer m/s^2 and gyro rad/s, (N, 3) each, IMU frame), the reference's
    position (ENU m) and attitude (qw qx qy qz) at the start, the IMU's own orientation there
    (qw qx qy qz, and its roll, pitch, yaw 1-sigma in rad, NaN where unknown), and the heading
    of the reference's course (rad, ENU yaw) with its 1-sigma (rad), and what the online
    calibration learned before the start (a state vector, `learned_before`). Each may be
    missing. `source` names where they come from (a log's path, a link) in the errors."""

    accel: Array | None = None
    gyro: Array | None = None
    position: Array | None = None
    quat: Array | None = None
    imu_quat: Array | None = None
    imu_sigma: Array | None = None
    track: tuple[float, float] | None = None
    learned: Array | None = None
    source: str = "Odometer"


def initial_pose(cfg: Settings, start: StartInputs) -> InitialPose:
    """Resolve `[initial]` (see its keys) from the configuration and `start`."""
    ini = cfg["initial"]
    mode = ini["attitude"]
    roll, pitch, yaw = np.radians(ini["rpy_deg"])
    syaw = math.radians(ini["sigma_yaw_deg"])
    ref = cfg["reference"]
    from_ref_att = mode == "reference" or (mode == "auto" and start.quat is not None)
    if mode == "auto" and not from_ref_att and start.imu_quat is not None:
        mode = "imu"  # the log's own orientation before the accelerometer and rpy_deg
    if from_ref_att:
        if start.quat is None:
            raise InputError(
                start.source, f"{named(cfg, 'initial.attitude')} needs a reference with qw..qz"
            )
        quat = np.asarray(start.quat, dtype=np.float64)
        quat = quat / np.linalg.norm(quat)
        syaw = max(syaw, math.radians(ref["sigma_yaw_deg"]))
    elif mode == "config":
        quat = quat_from_rpy(roll, pitch, yaw)
    elif mode == "imu":
        if start.imu_quat is None:
            raise InputError(
                start.source,
                f"{named(cfg, 'initial.attitude')} needs the IMU's own orientation "
                "(sensor_msgs/Imu orientation, vehicle_attitude, ATTITUDE): there is none",
            )
        # The IMU frame's orientation; the body's is that times the mounting's inverse.
        q_bi = quat_from_rpy(*np.radians(cfg["imu"]["mount_rpy_deg"]))
        quat = quat_lib.mul(np.asarray(start.imu_quat, dtype=np.float64), quat_lib.conj(q_bi))[0]
        quat = quat / np.linalg.norm(quat)
        if start.imu_sigma is not None and math.isfinite(start.imu_sigma[2]):
            syaw = max(syaw, float(start.imu_sigma[2]))
    else:
        if start.accel is None or len(start.accel) == 0:
            message = f"{named(cfg, 'initial.attitude')} needs accelerometer samples for the tilt"
            raise InputError(start.source, message)
        accel = np.atleast_2d(start.accel)
        gyro = np.zeros_like(accel) if start.gyro is None else start.gyro
        # In the body frame, as the compiled step sees every sample (`attitude.imu_to_body`).
        roll, pitch = attitude.tilt_from_accel(attitude.body_accel(cfg, gyro, accel))
        if mode == "track":
            if start.track is None:
                raise InputError(
                    start.source,
                    f"{named(cfg, 'initial.attitude')} needs a reference that moves "
                    "initial.track_m along its course",
                )
            yaw, sigma = start.track
            syaw = max(syaw, sigma)
        quat = quat_from_rpy(roll, pitch, yaw)
    pmode = ini["position"]
    from_ref_pos = pmode == "reference" or (pmode == "auto" and start.position is not None)
    if from_ref_pos:
        if start.position is None:
            message = f"{named(cfg, 'initial.position')} needs a reference stream"
            raise InputError(start.source, message)
        position = np.asarray(start.position, dtype=np.float64)
    else:
        position = np.asarray(ini["xyz_m"], dtype=np.float64)
    # Starting on the reference inherits its noise: a fix's error stays in every later pose.
    sxy = sz = ini["sigma_xyz_m"]
    if from_ref_pos:
        sxy, sz = max(sxy, ref["sigma_xy_m"]), max(sz, ref["sigma_z_m"])
    cov = np.diag([sxy**2, sxy**2, sz**2, 0.0, 0.0, syaw**2])
    cov[3, 3] = cov[4, 4] = math.radians(ini["sigma_tilt_deg"]) ** 2
    guessed = not from_ref_att and mode in ("auto", "accel")
    return InitialPose(position, quat, cov, guessed)


def start_inputs(cfg: Settings, log: Log) -> StartInputs:
    """Everything `initial_pose` may start a log from (at its first sample)."""
    t0 = log.t_start
    window = start_window(cfg, log.imu.t)
    position, quat = reference_at(log, t0)
    o = log.orientation
    imu_quat, imu_sigma = (
        (None, None) if o is None else orientation_at(cfg, t0, o.t, o.quat, o.sigma)
    )
    track = None
    ref = log.reference
    if ref is not None and cfg["initial"]["attitude"] == "track":
        before = math.isfinite(cfg["initial"]["time_s"])
        metres = cfg["initial"]["track_m"]
        sigma_xy = cfg["reference"]["sigma_xy_m"]
        # Before an outage only the reference's course is left (the log is cut at its start).
        if before:
            track = track_heading(ref.t, ref.position, t0, metres, sigma_xy, before)
        else:
            track = track_fit(cfg, log, metres)
    accel, gyro = log.imu.accel[window], log.imu.gyro[window]
    return StartInputs(accel, gyro, position, quat, imu_quat, imu_sigma, track, source=log.source)


def orientation_at(
    cfg: Settings, t0: float, t: Array, quat: Array, sigma: Array
) -> tuple[Array | None, Array | None]:
    """The IMU's own orientation a start at `t0` (s) takes from an orientation stream (times
    s, qw qx qy qz, roll pitch yaw 1-sigma rad): its first sample from `t0` on (else its
    last), when the stream begins within the start-up window; else (None, None)."""
    if not len(t) or not t[0] <= t0 + cfg["initial"]["accel_window_s"]:
        return None, None
    k = int(np.clip(np.searchsorted(t, t0), 0, len(t) - 1))
    return quat[k], sigma[k]


def track_fit(cfg: Settings, log: Log, metres: float) -> tuple[float, float] | None:
    """The starting heading (rad, ENU yaw) that best aligns the dead-reckoned path over the
    reference's first `metres` with the reference's own (a least-squares rotation of the
    two paths' displacements, not the course of a straight line), and its 1-sigma (rad)
    from the fit's residuals (at least the reference's noise, `sigma_xy_m`) over the path's
    extent. The path is dead-reckoned from the accelerometer's tilt and initial.rpy_deg's
    yaw with the gyro alone and scale 1 (a scale does not turn it). None when the reference
    moves less."""
    ref = log.reference
    assert ref is not None
    t0 = log.t_start
    sel = ref.t >= t0
    rt, rp = ref.t[sel], ref.position[sel, :2]
    gone = np.linalg.norm(rp - rp[0], axis=1) if len(rp) else np.empty(0)
    reach = np.flatnonzero(gone >= metres)
    if len(rp) < 3 or not reach.size:
        return None
    t1 = float(rt[reach[0]])
    a = cfg["attitude"]
    pre = {
        **cfg,
        "initial": {
            **cfg["initial"],
            "attitude": "accel",
            "position": "config",
            "xyz_m": [0.0] * 3,
        },
        "speed": {**cfg["speed"], "scale": "none"},
        "reference": {**cfg["reference"], "use_attitude": False},
        "online": {**cfg["online"], "source": "wheels"},
        "attitude": {**a, "heading_source": "gyro"},
    }
    early = log.before(t1 + 1e-9)
    _, st, prm = start_vectors(pre, early, None)
    rows: list[Array] = []
    run_head(pre, early, st, prm, False, rows.append)
    if not rows:
        return None
    out = np.concatenate(rows)
    dt_, dp = out[:, S.OUT_T], out[:, S.OUT_POS : S.OUT_POS + 2]
    keep = (rt >= dt_[0]) & (rt <= t1)
    if keep.sum() < 3:
        return None
    dr = np.column_stack([np.interp(rt[keep], dt_, dp[:, i]) for i in range(2)])
    theta, sigma = rotation_fit(dr, rp[keep], cfg["reference"]["sigma_xy_m"])
    yaw0 = math.radians(cfg["initial"]["rpy_deg"][2])
    return math.atan2(math.sin(yaw0 + theta), math.cos(yaw0 + theta)), sigma


MOUNT_WARN_DEG = 30.0  # no vehicle starts tilted this far: the IMU's axes are not the body's


def start_warnings(cfg: Settings, start: StartInputs) -> tuple[str, ...]:
    """What the start-up window says is wrong with the configuration: gravity far from the
    body's up means the IMU's mounting ([imu] mount_rpy_deg) is missing or wrong."""
    out: tuple[str, ...] = ()
    ini = cfg["initial"]
    # A magnetometer's first heading replaces the guess (`aiding`): nothing to warn of.
    by_mag = cfg["attitude"]["heading_source"] == "mag"
    if ini["attitude"] == "auto" and start.quat is None and start.imu_quat is None and not by_mag:
        out = (
            "initial.attitude = auto: the log has no reference attitude and no orientation "
            f"stream, so the heading starts at initial.rpy_deg's yaw ({ini['rpy_deg'][2]:g} "
            f"deg, 1-sigma initial.sigma_yaw_deg = {ini['sigma_yaw_deg']:g}) with nothing "
            "behind it",
        )
    if start.accel is None or len(start.accel) == 0:
        return out
    gyro = np.zeros_like(start.accel) if start.gyro is None else start.gyro
    g = attitude.body_accel(cfg, gyro, start.accel).mean(axis=0)
    norm = float(np.linalg.norm(g))
    if not norm > 0.0:
        return out
    off = math.degrees(math.acos(float(np.clip(g[2] / norm, -1.0, 1.0))))
    if off <= MOUNT_WARN_DEG:
        return out
    axis = "xyz"[int(np.argmax(np.abs(g)))]
    sign = "+" if g["xyz".index(axis)] > 0 else "-"
    return out + (
        f"at the start the accelerometer reads gravity {off:.0f} deg from the body's up "
        f"(along its {sign}{axis}): the IMU's axes are not the body's; set [imu] "
        "mount_rpy_deg (`flowodom check-axes --imu LOG` finds it) or the bag's static "
        "transform ([frames] static)",
    )


def initial_state(pose: InitialPose, learned: Array | None = None) -> Array:
    """The state vector at the start (`state` layout), with what the online calibration
    `learned` before it (`learned_before`) when given."""
    st = np.zeros(S.SIZE)
    if learned is not None:
        online.carry(learned, st)
        headbias.carry(learned, st)
    st[S.ONLINE_T_DISP] = np.nan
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
    st[S.UNIT_T0] = np.nan
    st[S.T_BEGIN] = np.nan
    st[S.Z_VAR0] = pose.cov[2, 2]
    st[S.MAG_T] = -np.inf
    st[S.AID_T] = np.nan
    st[S.MAG_ACQUIRE] = 1.0 if pose.heading_guessed else 0.0
    st[S.MAG_REF : S.MAG_REF + 2] = np.nan
    return st


@dataclass(frozen=True)
class Setup:
    """A log's run set up (`setup`): `whole` its log with the flow shifted by `[flow]
    time_offset_s` and the lag found in the log (`flowlag.timed`; `timing`: the note saying
    so), `log` that from `initial.time_s` on, `config` with that offset and the attitude's
    sources resolved (`note`: what `auto` chose), the calibration the run uses, and what the
    online calibration learned before the start (`learned`, `windows`: `learned_before`) with
    the gyro's bias (`carried`: the note of `headbias.carried`)."""

    whole: Log
    log: Log
    config: Config
    timing: str
    note: str
    calibration: Calibration | None
    learned: Array | None
    windows: online.Windows
    carried: str = ""

    @property
    def notes(self) -> tuple[str, ...]:
        """The set-up's notes for the run's (those not empty)."""
        return tuple(n for n in (self.timing, self.note, self.carried) if n)


def setup(log: Log, cfg: Config, calibration: Calibration | None, *, own_wheels: bool) -> Setup:
    """The set-up both drivers share, in its one order (`batch.run`, `Odometer.for_log`);
    `own_wheels` as for `run_calibration`."""
    cfg, log, timing = timed(cfg, log)
    whole, log = log, log.after(cfg["initial"]["time_s"])
    calibration = run_calibration(log, cfg, calibration, own_wheels=own_wheels)
    cfg, note = resolve_sources(cfg, log, calibration)
    learned, windows = learned_before(cfg, whole, calibration)
    cfg, learned, carried = headbias.carried(cfg, whole, learned)
    return Setup(whole, log, cfg, timing, note, calibration, learned, windows, carried)


def _iron_note(cfg: Settings, calibration: Calibration | None) -> str:
    """What a magnetometer heading is corrected by, for the run's notes: the iron of the
    calibration (`[mag] calibration`'s file, else `[speed] calibration`'s, else the one handed
    in), or none ('' when the heading is not the magnetometer's)."""
    if cfg["attitude"]["heading_source"] != "mag":
        return ""
    fit = calibration.mag if calibration is not None else None
    online = {
        "on": "; its hard iron refined while running",
        "auto": "; its hard iron refined while running if the field checks fail",
        "off": "",
    }[cfg["mag"]["online_iron"]]
    if fit is None:
        return (
            "no iron calibration: the magnetometer's samples as measured (calibrate mag fits "
            f"one){online}"
        )
    where = cfg["mag"]["calibration"] or cfg["speed"]["calibration"] or "the calibration given"
    return f"the iron of {where} ({fit.method} fit, residual {fit.residual_uT:.2g} uT){online}"


def run_calibration(
    log: Log, cfg: Settings, calibration: Calibration | None, *, own_wheels: bool
) -> Calibration | None:
    """The streams a run of `log` needs refused missing (a reference the online calibration
    learns against; with `own_wheels`, the log being the run's only input as in the batch
    run, the wheels of a wheels speed source: an Odometer may be fed wheels its log lacks),
    and the calibration the run uses: `calibration`, else the configuration's file."""
    if own_wheels and cfg["speed"]["source"] == "wheels" and log.wheels is None:
        raise InputError(log.source, f"{named(cfg, 'speed.source')} needs a wheels stream")
    needs_reference(log, cfg)
    return calibration if calibration is not None else load_calibration(cfg)


def resolve_sources(cfg: Config, log: Log, calibration: Calibration | None) -> tuple[Config, str]:
    """The configuration with `[attitude] heading_source` and `roll_pitch_source` decided for
    this log (`auto`: what its streams allow, `aiding.sources`), and the note saying what
    `auto` chose, the site's field, the `calibration`'s iron a magnetometer heading is
    corrected by and the curve a file without the run's condition gives ('' when there is
    nothing to say)."""
    has_mag, has_orientation = log.mag is not None, log.orientation is not None
    return resolve_aids(cfg, has_mag, has_orientation, calibration, log.source)


def resolve_aids(
    cfg: Config,
    has_mag: bool,
    has_orientation: bool,
    calibration: Calibration | None,
    source: str,
    holder: str = "the log",
) -> tuple[Config, str]:
    """`resolve_sources` for streams known by whether they exist (a live link's, `holder`
    naming where they come from in the note and the errors)."""
    heading, roll_pitch, note = aiding.sources(cfg, has_mag, has_orientation, holder)
    if heading == "mag" and not has_mag or heading == "orientation" and not has_orientation:
        raise InputError(
            source, f"{named(cfg, 'attitude.heading_source')}: {holder} has no {heading} stream"
        )
    if roll_pitch == "orientation" and not has_orientation:
        raise InputError(
            source,
            f"{named(cfg, 'attitude.roll_pitch_source')}: {holder} has no orientation stream",
        )
    cfg = cfg.replace({"attitude": {"heading_source": heading, "roll_pitch_source": roll_pitch}})
    aids = (note, aiding.site_note(cfg, heading), _iron_note(cfg, calibration))
    return cfg, "; ".join(n for n in (curve_note(cfg, calibration), *aids) if n)


def needs_reference(log: Log, cfg: Settings) -> None:
    """InputError when the online calibration learns against a reference the log lacks."""
    if log.reference is None and online.uses_reference(cfg):
        raise InputError(
            log.source,
            f"{named(cfg, 'online.source')} needs a reference stream (motion capture, GPS) "
            "to learn the scale against: this log has none",
        )


def feeds_reference(cfg: Settings) -> bool:
    """Whether the run is fed the reference's positions: the online calibration learns
    against it, and not only before initial.time_s (`learned_before`: after it the reference
    is what the run is scored against, the GPS that went out)."""
    return online.uses_reference(cfg) and not math.isfinite(cfg["initial"]["time_s"])


def learned_before(
    cfg: Settings, log: Log, calibration: Calibration | None
) -> tuple[Array | None, online.Windows]:
    """With `initial.time_s` and `[online] source = reference`: what the online calibration
    learned over the log before the start (the GPS before its outage), run from the log's
    beginning through the same compiled step (its pose there is not kept), as a state vector
    for `initial_state`, and that stretch's window verdicts; else None and no windows. `log`
    is the whole log (not yet `Log.after` the start)."""
    t0 = cfg["initial"]["time_s"]
    if not math.isfinite(t0) or not online.uses_reference(cfg):
        return None, online.empty_windows()
    early = log.before(t0)
    needs_reference(early, cfg)
    # Any start will do: a window's point is made of distances, which no heading changes.
    ini = {"time_s": math.nan, "attitude": "auto", "position": "auto"}
    pre = {
        **cfg,
        "initial": {**cfg["initial"], **ini},
        "speed": {**cfg["speed"], "scale": "online"},
        "reference": {**cfg["reference"], "use_attitude": False},
    }
    _, st, prm = start_vectors(pre, early, calibration)
    return st, run_head(pre, early, st, prm, True, lambda rows: None)


def start_vectors(
    cfg: Settings, log: Log, calibration: Calibration | None, learned: Array | None = None
) -> tuple[StartInputs, Array, Array]:
    """The start inputs, initial state vector and parameter vector of a run of `log` (or of
    its head) under `cfg`, with what the online calibration `learned` before it
    (`learned_before`)."""
    window = start_window(cfg, log.imu.t)
    start = replace(start_inputs(cfg, log), learned=learned)
    st = initial_state(initial_pose(cfg, start), start.learned)
    first_out = min(int(window.sum()), len(log.imu.t) - 1)
    rate = nominal_imu_rate(cfg, log.imu.t[window], log.imu.origin, log.imu.t[first_out])
    return start, st, make_params(cfg, calibration, rate)


def run_head(
    cfg: Settings,
    log: Log,
    st: Array,
    prm: Array,
    feeds_reference: bool,
    on_rows: Callable[[Array], None],
) -> online.Windows:
    """Run the whole of `log` (a head of the real one) from `st` through the compiled step,
    `feeds_reference` with the reference's positions; the output rows go to `on_rows`, the
    online calibration's window verdicts are returned (`st` is left at the end)."""
    chunks = whole_chunks(*log_streams(log, feeds_reference))
    return merge_streams(chunks, log_origins(log), st, prm, on_rows)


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
