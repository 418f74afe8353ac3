"""PX4 ULog (through pyulog) into a `Recording`.

PX4 body axes are FRD and its world is NED; the IMU and the reference are converted here to the
project's FLU body and ENU world. Optical flow is PX4's integrated flow angle (rad, already
rotated into the body axes by SENS_FLOW_ROT) over its integration interval: it becomes an angular
rate (rad/s) at the middle of the interval (`FlowStream(kind="angular")`), kept in the sensor's
own axes (FRD: z along the optical axis, down) with the mounting roll 180 deg in meta, the
convention of docs/readers.md.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError, describe
from ..log import FlowStream, ImuStream, MagStream, OrientationStream, ReferenceStream
from .recording import (
    FRD_SENSOR_MOUNT_RPY_DEG,
    QUALITY_FULL_SCALE,
    Channel,
    ReadOptions,
    Recording,
    fill_height,
    frd_to_flu,
    geodetic_to_enu,
    increasing,
    multirotor_setup,
    ned_to_enu,
    origin,
    quat_ned_frd_to_enu_flu,
    read_bytes,
    rotations,
    scan_verdict,
    set_date,
    usable_mag,
)

Array = NDArray[np.float64]

MAGIC = b"ULog\x01\x12\x35"
HEADER_SIZE = 16
# Message types of the ULog definitions and data sections (ULog file format spec).
_TYPES = frozenset(b"BFIMPQARDLCSO")

FLOW_TOPICS = ("sensor_optical_flow", "vehicle_optical_flow", "optical_flow")
GPS_TOPICS = ("sensor_gps", "vehicle_gps_position")
# vehicle_magnetometer: body FRD, PX4's own calibration applied; sensor_mag: as the driver
# measured it (rotated into the board's FRD axes). Both in gauss.
MAG_TOPICS = ("vehicle_magnetometer", "sensor_mag")
UT_PER_GAUSS = 100.0
DOWNWARD = 25  # distance_sensor.orientation ROTATION_DOWNWARD_FACING
DEVTYPE_PMW3901 = 0x6C  # PX4 drv_sensor.h DRV_FLOW_DEVTYPE_PMW3901
PMW3901_MIN_HEIGHT_M = 0.08  # it does not focus closer (Bitcraze Flow deck notes)


def scan(data: bytes) -> tuple[int, int, str | None]:
    """Walk the message headers: (end of the last complete message, message count, problem).

    `problem` is None for an intact file, 'truncated' when the last message runs past the end
    of the file, or a description of a corrupt header (an unknown message type).
    """
    pos, n = HEADER_SIZE, 0
    while pos < len(data):
        if pos + 3 > len(data):
            return pos, n, "truncated"
        size = int.from_bytes(data[pos : pos + 2], "little")
        kind = data[pos + 2]
        if kind not in _TYPES:
            return pos, n, f"unknown message type 0x{kind:02x} at byte offset {pos}"
        if pos + 3 + size > len(data):
            return pos, n, "truncated"
        pos, n = pos + 3 + size, n + 1
    return pos, n, None


def read_ulog(path: str | Path, opts: ReadOptions | None = None) -> Recording:
    """Read a PX4 ULog file into a Recording (streams in FLU / ENU, SI units)."""
    from pyulog import ULog

    opts = opts or ReadOptions()
    src, data = read_bytes(path)
    if not data.startswith(MAGIC) or len(data) < HEADER_SIZE:
        raise InputError(src, "not a ULog file (expected the 'ULog' header at byte 0)")
    end, count, problem = scan(data)
    cut = scan_verdict(src, problem, end, len(data), count, "message", "ULog", opts)
    try:
        # pyulog reports recoverable oddities on stdout; the command's output is ours.
        with contextlib.redirect_stdout(io.StringIO()):
            ulog = ULog(io.BytesIO(data[:end]))
    except Exception as e:  # pyulog raises assorted errors on a damaged header
        raise InputError(src, f"corrupt ULog: {describe(e)}") from None

    rec = Recording(src, "PX4 ULog", [], truncation=cut)
    rec.expected = {"imu": "sensor_combined", "flow": " or ".join(FLOW_TOPICS)}
    if cut is not None:
        rec.notes.append(cut.message())
    sets = {(d.name, d.multi_id): d for d in ulog.data_list}
    chosen = _choose(sets, opts, src)
    for (name, multi), d in sorted(sets.items()):
        label = name if multi == 0 else f"{name}.{multi}"
        if "timestamp" not in d.data:  # every uORB message starts with it
            raise InputError(src, f"corrupt ULog: {label} has no timestamp field")
        t = d.data["timestamp"] * 1e-6
        role = next((k for k, v in chosen.items() if v == label), None)
        t0, t1 = (float(t[0]), float(t[-1])) if len(t) else (0.0, 0.0)
        rec.channels.append(Channel(label, "uORB", len(t), t0, t1, _describe(role, name)))

    def get(key: str) -> tuple[str, dict[str, np.ndarray]] | None:
        label = chosen.get(key)
        if not label:
            return None
        name, _, multi = label.partition(".")
        return label, sets[(name, int(multi or 0))].data

    reading = "a message"  # the topic being read, for a field a damaged definition dropped
    try:
        if got := get("imu"):
            reading = got[0]
            rec.imu = _imu(src, *got, rec.notes)
        if got := get("flow"):
            reading = f"{got[0]} (or its height's topic)"
            rec.flow = _flow(src, *got, get("height"), rec.notes)
            rec.meta.update(_flow_meta(src, ulog.initial_parameters, got[1]))
        attitude = None
        if ("vehicle_attitude", 0) in sets:
            reading = "vehicle_attitude"
            attitude = _attitudes("vehicle_attitude", sets[("vehicle_attitude", 0)].data, rec.notes)
            if len(attitude[1]):
                # The autopilot's own attitude (its EKF, a magnetometer's heading): what
                # `[initial] attitude = imu` starts from; PX4 logs no variance beside it.
                t_att, q_att, rows = attitude[1:]
                sigma = np.full((len(t_att), 3), np.nan)
                o = origin(src, "vehicle_attitude message", rows)
                rec.orientation = OrientationStream(t_att, q_att, sigma, o)
        if got := get("mag"):
            reading = got[0]
            rec.mag = _mag(src, *got, rec.notes)
        reading = "a message"
        _date(rec, sets)
        reading = str(chosen.get("reference") or "a message")
        chosen_attitude = attitude if get("attitude") else None
        rec.reference = _reference(src, get("reference"), chosen_attitude, rec.notes)
    except KeyError as e:  # a damaged format definition renamed or dropped a field
        raise InputError(src, f"corrupt ULog: {reading} lacks the field {e}") from None
    if rec.flow is not None and (why := _multirotor(sets)) is not None:
        multirotor_setup(rec, why)
    return rec


def _multirotor(sets: dict[tuple[str, int], Any]) -> str | None:
    """What says the vehicle is a rotorcraft: vehicle_status's vehicle_type (1: rotary wing),
    or an older log's is_rotary_wing, in its first message."""
    status = sets.get(("vehicle_status", 0))
    if status is None:
        return None
    d = status.data
    if "vehicle_type" in d and len(d["vehicle_type"]) and int(d["vehicle_type"][0]) == 1:
        return "vehicle_status vehicle_type 1 (rotary wing)"
    if "is_rotary_wing" in d and len(d["is_rotary_wing"]) and bool(d["is_rotary_wing"][0]):
        return "vehicle_status is_rotary_wing"
    return None


def _choose(sets: dict[tuple[str, int], Any], opts: ReadOptions, src: str) -> dict[str, str]:
    names = {n for n, _ in sets}
    labels = {n if m == 0 else f"{n}.{m}" for n, m in sets}
    defaults = {
        "imu": ("sensor_combined",),
        "flow": FLOW_TOPICS,
        "height": ("distance_sensor",),
        "reference": ("vehicle_local_position", *GPS_TOPICS),
        "mag": MAG_TOPICS,
    }
    expected = defaults
    out: dict[str, str] = {}
    for key, order in defaults.items():
        want = opts.topic(key)
        if want == "-":
            continue
        if want:
            if want not in labels:
                raise InputError(
                    src,
                    f"topics.{key} = '{want}' is not in the log (has: {', '.join(sorted(labels))})",
                )
            if want.partition(".")[0] not in expected[key]:
                raise InputError(
                    src, f"topics.{key} = '{want}': expected one of {', '.join(expected[key])}"
                )
            out[key] = want
            continue
        if pick := next((n for n in order if n in names), None):
            out[key] = pick
    if out.get("reference") == "vehicle_local_position" and not opts.topic("reference"):
        lp = sets[("vehicle_local_position", 0)].data
        if "xy_valid" in lp and not lp["xy_valid"].any():
            # PX4 without a position fix still logs local position with x = y = 0.
            out["reference"] = next((n for n in GPS_TOPICS if n in names), "vehicle_local_position")
    if "vehicle_attitude" in names and opts.topic("reference") != "-":
        out["attitude"] = "vehicle_attitude"
    return out


def _describe(role: str | None, name: str) -> str:
    return {
        None: "-",
        "imu": "imu (FRD -> FLU)",
        "flow": "flow, angular (integrated angle / interval -> rad/s, FRD sensor axes)",
        "height": "flow height (range m)",
        "reference": "reference position (NED -> ENU)"
        if name == "vehicle_local_position"
        else "reference position (geodetic -> ENU about the first fix)",
        "attitude": "reference attitude (NED/FRD -> ENU/FLU)",
        "mag": "magnetometer (gauss -> uT, FRD -> FLU)"
        + (", PX4's calibration applied" if name == "vehicle_magnetometer" else ""),
    }[role]


def _cols(d: dict[str, np.ndarray], *names: str) -> Array:
    return np.column_stack([d[n].astype(np.float64) for n in names])


def _imu(src: str, label: str, d: dict[str, np.ndarray], notes: list[str]) -> ImuStream:
    try:
        gyro = _cols(d, "gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]")
        accel = _cols(d, "accelerometer_m_s2[0]", "accelerometer_m_s2[1]", "accelerometer_m_s2[2]")
    except KeyError as e:
        raise InputError(src, f"{label} lacks field {e} (expected sensor_combined)") from None
    t = d["timestamp"] * 1e-6
    keep = increasing(t, notes, label)
    return ImuStream(
        t[keep],
        frd_to_flu(gyro[keep]),
        frd_to_flu(accel[keep]),
        origin(src, f"{label} message", keep),
    )


def _date(rec: Recording, sets: dict[tuple[str, int], Any]) -> None:
    """The log's date from the GPS's UTC time (`time_utc_usec`), where it has one."""
    for name in GPS_TOPICS:
        d = sets.get((name, 0))
        utc = d.data.get("time_utc_usec") if d is not None else None
        if utc is not None and (utc > 0).any():
            set_date(rec, float(utc[utc > 0][0]) * 1e-6, f"{name} time_utc_usec")
            return


def _mag(src: str, label: str, d: dict[str, np.ndarray], notes: list[str]) -> MagStream | None:
    """vehicle_magnetometer (magnetometer_ga) or sensor_mag (x, y, z): gauss FRD -> uT FLU,
    at the sample's own time where the message has one; non-finite samples dropped."""
    names = (
        ("magnetometer_ga[0]", "magnetometer_ga[1]", "magnetometer_ga[2]")
        if "magnetometer_ga[0]" in d
        else ("x", "y", "z")
    )
    try:
        v = _cols(d, *names) * UT_PER_GAUSS
    except KeyError as e:
        raise InputError(
            src, f"{label} lacks field {e} (expected {' or '.join(MAG_TOPICS)})"
        ) from None
    stamp = _field(d, "timestamp_sample", "timestamp")
    assert stamp is not None
    t = stamp * 1e-6
    ok = np.flatnonzero(np.isfinite(v).all(axis=1))
    if len(ok) < len(t):
        notes.append(f"{label}: {len(t) - len(ok)} samples without a finite value dropped")
    if not len(ok):
        return None
    keep = ok[increasing(t[ok], notes, label)]
    if label.startswith("vehicle_magnetometer"):
        notes.append(f"{label}: PX4's own iron calibration is applied to it")
    o = origin(src, f"{label} message", keep)
    return usable_mag(MagStream(t[keep], frd_to_flu(v[keep]), o), notes)


def _field(d: dict[str, np.ndarray], *names: str) -> np.ndarray | None:
    return next((d[n] for n in names if n in d), None)


def _flow(
    src: str,
    label: str,
    d: dict[str, np.ndarray],
    height_src: tuple[str, dict[str, np.ndarray]] | None,
    notes: list[str],
) -> FlowStream:
    fx = _field(d, "pixel_flow[0]", "pixel_flow_x_integral")
    fy = _field(d, "pixel_flow[1]", "pixel_flow_y_integral")
    dt_us = _field(d, "integration_timespan_us", "integration_timespan")
    if fx is None or fy is None or dt_us is None:
        raise InputError(
            src, f"{label} lacks pixel_flow / integration_timespan (expected a PX4 flow message)"
        )
    dt = dt_us.astype(np.float64) * 1e-6
    end = _field(d, "timestamp_sample", "timestamp")
    assert end is not None
    ok = dt > 0
    if not ok.all():
        notes.append(f"{label}: {int((~ok).sum())} samples with no integration interval dropped")
    idx = np.flatnonzero(ok)
    # The mean rate over the interval belongs to its middle.
    t = end[idx] * 1e-6 - 0.5 * dt[idx]
    keep = increasing(t, notes, label)
    idx, t = idx[keep], t[keep]
    v = np.column_stack([fx[idx], fy[idx]]) / dt[idx, None]
    quality = (
        d["quality"][idx].astype(np.float64) / QUALITY_FULL_SCALE
        if "quality" in d
        else np.full(len(t), np.nan)
    )
    height = None
    if height_src is not None:
        hl, hd = height_src
        h = hd["current_distance"].astype(np.float64)
        if "orientation" in hd:
            h = np.where(hd["orientation"] == DOWNWARD, h, np.nan)
        if "min_distance" in hd:
            h = np.where((h >= hd["min_distance"]) & (h <= hd["max_distance"]), h, np.nan)
        height = fill_height(t, hd["timestamp"] * 1e-6, h, notes, hl)
    own = _field(d, "distance_m", "ground_distance_m")
    if height is None and own is not None:
        height = fill_height(t, t, own[idx].astype(np.float64), notes, f"{label} distance")
    if height is None:
        raise InputError(
            src,
            f"{label}: no height (no distance_sensor and no valid distance in the flow message)",
        )
    return FlowStream(t, v, height, quality, "angular", origin(src, f"{label} message", idx))


def _flow_meta(src: str, params: dict[str, Any], flow: dict[str, np.ndarray]) -> dict[str, Any]:
    """The PX4 vehicle's flow sensor: angular flow in FRD sensor axes aligned with the body
    (PX4 applies SENS_FLOW_ROT), so sensor -> FLU body is roll 180 deg; the lever arm is
    EKF2_OF_POS_X/Y/Z (FRD m -> FLU). A PMW3901 (device type in the device id) adds its
    minimum focus distance."""
    pos = []
    for a in "XYZ":
        key = f"EKF2_OF_POS_{a}"
        value = params.get(key, 0.0)
        if not isinstance(value, int | float) or not np.isfinite(value):
            raise InputError(src, f"corrupt ULog: parameter {key} is not a finite number")
        pos.append(float(value))
    lever = frd_to_flu(np.array([pos]))[0]
    meta: dict[str, Any] = {
        "kind": "angular",
        "mount_rpy_deg": list(FRD_SENSOR_MOUNT_RPY_DEG),
        "lever_arm_m": [round(float(x), 6) + 0.0 for x in lever],  # float32 digits; no -0.0
        "height_source": "range",
    }
    dev = flow.get("device_id")
    if dev is not None and len(dev) and dev.dtype.kind in "iu" and is_pmw3901(int(dev[0])):
        meta["min_height_m"] = PMW3901_MIN_HEIGHT_M
    return {"flow": meta}


def is_pmw3901(device_id: int) -> bool:
    """PX4 device ids pack bus type, bus, address and device type; the type is the top byte."""
    return (device_id >> 16) & 0xFF == DEVTYPE_PMW3901


def _reference(
    src: str,
    pos_src: tuple[str, dict[str, np.ndarray]] | None,
    att_src: tuple[str, Array, Array, NDArray[np.int64]] | None,
    notes: list[str],
) -> ReferenceStream | None:
    if pos_src is None:
        if att_src is not None:
            notes.append("vehicle_attitude without a position source: no reference stream")
        return None
    label, d = pos_src
    t = d["timestamp"] * 1e-6
    geo = None
    if label.startswith("vehicle_local_position"):
        pos = ned_to_enu(_cols(d, "x", "y", "z"))
        ok = np.isfinite(pos).all(axis=1)
    else:
        if "latitude_deg" in d:
            lla = _cols(d, "latitude_deg", "longitude_deg", "altitude_msl_m")
        else:
            lla = _cols(d, "lat", "lon", "alt") * np.array([1e-7, 1e-7, 1e-3])
        ok = d["fix_type"] >= 3 if "fix_type" in d else np.ones(len(t), dtype=bool)
        if not ok.any():
            notes.append(f"{label}: no 3-D fix: no reference stream")
            return None
        pos = np.full_like(lla, np.nan)
        pos[ok], geo = geodetic_to_enu(lla[ok])
    if not ok.all():
        notes.append(f"{label}: {int((~ok).sum())} samples without a valid position dropped")
    idx = np.flatnonzero(ok)
    if not idx.size:
        notes.append(f"{label}: no valid position: no reference stream")
        return None
    keep = idx[increasing(t[idx], notes, label)]
    t = t[keep]
    pos = pos[keep]
    o = origin(src, f"{label} message", keep)
    if att_src is None:
        return ReferenceStream(t, pos, None, geo, o)
    # The attitude (200 Hz on PX4) is the richer signal: keep its times inside the position
    # span and interpolate the position (5-10 Hz GPS) linearly onto them.
    al, at, q_enu, order = att_src
    inside = (at >= t[0]) & (at <= t[-1])
    if len(t) < 2 or not inside.any():
        notes.append(f"{al}: no overlap with {label}: reference without attitude")
        return ReferenceStream(t, pos, None, geo, o)
    ta = at[inside]
    pa = np.column_stack([np.interp(ta, t, pos[:, i]) for i in range(3)])
    notes.append(f"reference: {label} position interpolated to {al} times")
    return ReferenceStream(ta, pa, q_enu[inside], geo, origin(src, f"{al} message", order[inside]))


def _attitudes(
    label: str, d: dict[str, np.ndarray], notes: list[str]
) -> tuple[str, Array, Array, NDArray[np.int64]]:
    """vehicle_attitude's unit quaternions in time order, FRD/NED -> FLU/ENU: (label, t s,
    qw qx qy qz, their message indices)."""
    q_ned = _cols(d, "q[0]", "q[1]", "q[2]", "q[3]")
    valid = np.flatnonzero(rotations(q_ned, notes, label))
    order = valid[increasing(d["timestamp"][valid] * 1e-6, notes, label)]
    return label, d["timestamp"][order] * 1e-6, quat_ned_frd_to_enu_flu(q_ned[order]), order
