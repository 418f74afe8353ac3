"""The iron of a log's magnetometer (`calibrate mag`): its samples in the body frame, the tilt
of each (the log's own orientation stream, else the accelerometer's gravity), the site's field
from the model, and the fit of `iron` over one log or several of the same vehicle."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..calibration.iron import IronFit, fit_iron
from ..config import source_of
from ..errors import InputError
from ..estimator.aiding import mag_mount
from ..geomag import missing_site, site_field
from ..log import Log
from ..quat import rpy_from_quat, slerp_at

Array = NDArray[np.float64]

# The accelerometer's gravity is averaged over this window (s) around each sample: the
# vibration and the short accelerations of a ground vehicle average out, its tilt does not.
GRAVITY_WINDOW_S = 1.0


@dataclass(frozen=True)
class MagSamples:
    """A log's magnetometer in the body frame (`b` (N, 3) uT, raw: before any iron
    correction) with the tilt of each sample (`tilt` (N, 3, 3), body to level) and where
    that came from (`tilt_source`)."""

    source: str
    t: Array
    b: Array
    tilt: Array
    tilt_source: str


def samples(log: Log, cfg: Any) -> MagSamples:
    """The log's magnetometer samples with their tilts; InputError when it has none."""
    if log.mag is None:
        raise InputError(
            log.source, "has no magnetometer stream (mag.csv, or the one [topics] mag names)"
        )
    t = log.mag.t
    b = log.mag.b @ mag_mount(cfg).T
    o = log.orientation
    if o is not None and len(o.t) > 1:
        rpy = rpy_from_quat(slerp_at(o.t, o.quat, np.clip(t, o.t[0], o.t[-1])))
        where = "the orientation stream's roll and pitch"
    else:
        rpy = _gravity_tilt(log, cfg, t)
        where = f"the accelerometer's gravity (mean over {GRAVITY_WINDOW_S:g} s)"
    return MagSamples(log.source, t, b, _tilt_matrices(rpy[:, 0], rpy[:, 1]), where)


def _gravity_tilt(log: Log, cfg: Any, t: Array) -> Array:
    """Roll and pitch (rad) at times t from the body-frame specific force averaged over
    GRAVITY_WINDOW_S; yaw 0."""
    from ..estimator.attitude import body_accel

    imu = log.imu
    csum = np.vstack([np.zeros((1, 3)), np.cumsum(imu.accel, axis=0)])
    lo = np.searchsorted(imu.t, t - GRAVITY_WINDOW_S / 2)
    hi = np.maximum(np.searchsorted(imu.t, t + GRAVITY_WINDOW_S / 2), lo + 1)
    hi = np.minimum(hi, len(imu.t))
    lo = np.minimum(lo, hi - 1)
    mean = (csum[hi] - csum[lo]) / (hi - lo)[:, None]
    f = body_accel(cfg, np.zeros_like(mean), mean)
    roll = np.arctan2(f[:, 1], f[:, 2])
    pitch = np.arctan2(-f[:, 0], np.hypot(f[:, 1], f[:, 2]))
    return np.column_stack([roll, pitch, np.zeros_like(roll)])


def _tilt_matrices(roll: Array, pitch: Array) -> Array:
    """(N, 3, 3) body-to-level rotations Ry(pitch) Rx(roll) (ZYX Euler angles, yaw left out)."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    rows = [[cp, sp * sr, sp * cr], [np.zeros_like(roll), cr, -sr], [-sp, cp * sr, cp * cr]]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=1)


@dataclass(frozen=True)
class LogIron:
    """`calibrate mag`'s result: the fit, the samples it was made from, and the notes (the
    site's field, each log's tilt source) a person reads beside it."""

    fit: IronFit
    samples: tuple[MagSamples, ...]
    notes: tuple[str, ...]


def log_iron(logs: Sequence[Log], cfgs: Sequence[Any], method: str = "auto") -> LogIron:
    """The iron of the logs' magnetometer (one vehicle and mounting: their samples fitted
    together), the site's field from the first log's `[site]` (and its reference's height)."""
    got = [samples(log, cfg) for log, cfg in zip(logs, cfgs, strict=True)]
    ref = logs[0].reference
    alt = ref.geodetic_origin[2] if ref is not None and ref.geodetic_origin else 0.0
    site = site_field(cfgs[0]["site"], alt, source_of(cfgs[0], "site.date", "[site]"))
    notes = [f"{s.source}: {len(s.t)} samples, tilt from {s.tilt_source}" for s in got]
    model = site.field if site is not None else None
    if site is None or model is None:
        notes.append(missing_site(cfgs[0]["site"]) + "; the fit is scaled to the samples")
    else:
        notes.append(site.note)
    fit = fit_iron(
        np.concatenate([s.b for s in got]),
        model.strength_uT if model is not None else math.nan,
        model.inclination_rad if model is not None else math.nan,
        np.concatenate([s.tilt for s in got]),
        method,
        where=", ".join(s.source for s in got),
    )
    return LogIron(fit, tuple(got), tuple(notes))
