"""Which world frame and which north a log's orientation stream is in, from its data
(`flowodom check-axes --imu`): the `[imu] orientation_frame` and `orientation_north` to set.

An AHRS's or autopilot's attitude arrives as the log format's body FLU to ENU, or as an older
driver's body FRD to NED, and its heading from true north or from magnetic north (an AHRS
that does not apply the declination). Nothing in the numbers says which; the motion does:

- the frame: read as ENU, the stream's heading turns with the gyro's rate about the IMU's up
  (both counter-clockwise positive); an NED stream, whose heading is clockwise, turns against
  it. The two are compared as increments over `WINDOW_S` windows while the vehicle turns.
- the north: the stream's heading, in ENU once its frame is known and turned from the IMU to
  the body, against the reference's: its attitude where it has one, else its course over the
  ground while a ground vehicle drives (a multirotor's course is not its heading). The mean
  difference is 0 for true north, the site's declination (`geomag`) for magnetic north.

Evidence too weak to tell (too little turning, a correlation under `MIN_CORRELATION`, no
reference, a declination under `MIN_DECLINATION_DEG`, an offset near neither) decides nothing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import quat
from .config import source_of
from .geomag import site_field
from .io.recording import quat_ned_frd_to_enu_flu
from .log import Log
from .rotations import quat_from_rpy

Array = NDArray[np.float64]

WINDOW_S = 1.0  # heading increments compared over windows this long (s)
MIN_TURN_RAD = 0.02  # rms heading increment per window a frame's verdict needs (1.1 deg/s)
MIN_CORRELATION = 0.7  # |correlation| of the increments a frame's verdict needs
MIN_DECLINATION_DEG = 2.0  # a smaller declination cannot tell magnetic from true north
MIN_COURSE_SPEED = 0.5  # m/s: the course over ground is a ground vehicle's heading above it
MIN_SAMPLES = 20  # heading comparisons a north's verdict needs


@dataclass(frozen=True)
class OrientationAxes:
    """The verdicts (None: undecided) and their evidence: the correlation of the stream's
    heading increments with the gyro's over `windows` windows (with their rms increment,
    rad), and the stream's heading minus the reference's (deg, circular mean and spread over
    `compared` samples, against `against`) beside the site's declination (deg; nan unknown)."""

    frame: str | None
    correlation: float
    windows: int
    turn_rms_rad: float
    north: str | None
    offset_deg: float
    spread_deg: float
    compared: int
    against: str
    declination_deg: float


def _wrap(a: Array) -> Array:
    return np.angle(np.exp(1j * a))


def _frame(log: Log, up_imu: Array) -> tuple[str | None, float, int, float]:
    """The frame's verdict, the correlation, the windows and their rms increment (rad)."""
    assert log.orientation is not None
    imu, o = log.imu, log.orientation
    # The gyro's turn about the IMU's up, integrated, and the stream's heading, unwrapped.
    rate = imu.gyro @ up_imu
    angle = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(imu.t))])
    t0, t1 = max(imu.t[0], o.t[0]), min(imu.t[-1], o.t[-1])
    edges = np.arange(t0, t1, WINDOW_S)
    if len(edges) < 3:
        return None, math.nan, 0, 0.0
    gyro = np.diff(np.interp(edges, imu.t, angle))
    heading = np.diff(np.interp(edges, o.t, np.unwrap(quat.yaw(o.quat))))
    turn = float(np.sqrt(np.mean(gyro * gyro)))
    if turn < MIN_TURN_RAD or np.std(heading) == 0.0:
        return None, math.nan, len(gyro), turn
    corr = float(np.corrcoef(gyro, heading)[0, 1])
    frame = "enu" if corr >= MIN_CORRELATION else "ned" if corr <= -MIN_CORRELATION else None
    return frame, corr, len(gyro), turn


def _reference_heading(log: Log, cfg: Mapping[str, Any], t: Array) -> tuple[Array, str]:
    """The reference's heading (rad, ENU yaw) at times t, nan where it has none, and what it
    is: its attitude, else a ground vehicle's course over ground while it drives."""
    ref = log.reference
    if ref is None:
        return np.full(len(t), np.nan), "no reference"
    inside = (t >= ref.t[0]) & (t <= ref.t[-1])
    out = np.full(len(t), np.nan)
    if ref.quat is not None:
        out[inside] = quat.yaw(quat.slerp_at(ref.t, ref.quat, t[inside]))
        return out, "the reference's attitude"
    if cfg["motion"]["model"] == "holonomic" or len(ref.t) < 3:
        return out, "no reference attitude (and a holonomic vehicle's course is not its heading)"
    v = np.gradient(ref.position[:, :2], ref.t, axis=0)
    moving = np.hypot(v[:, 0], v[:, 1]) > MIN_COURSE_SPEED
    course = np.arctan2(v[:, 1], v[:, 0])
    near = np.clip(np.searchsorted(ref.t, t[inside]), 0, len(ref.t) - 1)
    out[inside] = np.where(moving[near], course[near], np.nan)
    return out, "the reference's course over ground"


def orientation_axes(log: Log, cfg: Mapping[str, Any], up_imu: Array) -> OrientationAxes | None:
    """The orientation stream's frame and north (None without an orientation stream): `up_imu`
    the IMU's up (unit, IMU frame); `cfg` for the IMU's mounting (its heading is the IMU's,
    turned to the body's as a run turns it), the site and the motion model."""
    o = log.orientation
    if o is None:
        return None
    frame, corr, windows, turn = _frame(log, up_imu)
    q = quat_ned_frd_to_enu_flu(o.quat) if frame == "ned" else o.quat
    # The stream's attitude is the IMU's: the body's is q_wi * conj(q_bi).
    q_bi = quat_from_rpy(*np.radians(cfg["imu"]["mount_rpy_deg"]))
    body = quat.mul(q, quat.conj(q_bi))
    ref_yaw, against = _reference_heading(log, cfg, o.t)
    diff = _wrap(quat.yaw(body) - ref_yaw)
    diff = diff[np.isfinite(diff)]
    known = site_field(cfg["site"], where=source_of(cfg, "site.date", "[site]"))
    decl = math.degrees(known.declination_rad) if known is not None else math.nan
    offset = spread = math.nan
    north = None
    if len(diff) >= MIN_SAMPLES and frame is not None:
        mean = np.mean(np.exp(1j * diff))
        offset = math.degrees(float(np.angle(mean)))
        spread = math.degrees(math.sqrt(max(0.0, -2.0 * math.log(max(abs(mean), 1e-12)))))
        if math.isfinite(decl) and abs(decl) >= MIN_DECLINATION_DEG:
            # The nearer of 0 and the declination, when within a third of their distance.
            to_true, to_mag = (
                abs(offset),
                abs(math.degrees(float(_wrap(np.radians(offset - decl))))),
            )
            if min(to_true, to_mag) < abs(decl) / 3.0:
                north = "true" if to_true < to_mag else "magnetic"
    return OrientationAxes(
        frame, corr, windows, turn, north, offset, spread, len(diff), against, decl
    )
