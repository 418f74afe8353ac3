"""MAVLink telemetry logs (.tlog) and ArduPilot DataFlash logs (.bin) through pymavlink.

Both autopilots use FRD body axes and NED; streams leave here in FLU / ENU and SI units.
Flow (OPTICAL_FLOW_RAD and DataFlash OF: angular, rad/s; OPTICAL_FLOW: metric) stays in the
sensor's FRD axes (z along the optical axis, down), with the mounting roll 180 deg in meta
(docs/readers.md). Times: the vehicle's own clock (time since boot) in seconds.
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError, describe
from ..log import FlowStream, ImuStream, MagStream, OrientationStream, ReferenceStream, WheelStream
from .mavlink_messages import (
    DOWNWARD,
    TLOG_ATTITUDE,
    TLOG_FLOW,
    TLOG_GPS,
    TLOG_HEIGHT,
    TLOG_IMU,
    TLOG_MAG,
    TLOG_WHEELS,
    attitude_quats,
    flow_time,
    mag_values,
    message_time,
    message_values,
    wheel_speeds,
)
from .recording import (
    FRD_SENSOR_MOUNT_RPY_DEG,
    QUALITY_FULL_SCALE,
    Channel,
    ReadOptions,
    Recording,
    Truncation,
    fill_height,
    frd_to_flu,
    geodetic_to_enu,
    increasing,
    origin,
    quat_ned_frd_to_enu_flu,
    read_bytes,
    rotations,
    scan_verdict,
    set_date,
    usable_mag,
)

Array = NDArray[np.float64]

DF_HEAD = b"\xa3\x95"
DF_FMT = 0x80
# The message types each stream accepts, in order of preference for the default choice.
DF_IMU = ("IMU", "IMU2")
DF_FLOW = ("OF",)
DF_HEIGHT = ("RFND",)
DF_GPS = ("GPS",)
DF_WHEELS: tuple[str, ...] = ()
DF_ATTITUDE = ("ATT",)


# ---- framing scans: where each record starts, and where the file stops being readable --------


def scan_tlog(data: bytes) -> tuple[list[int], int, str | None]:
    """Offsets of complete tlog records (8-byte big-endian time + MAVLink frame), the end of
    the last one, and None, 'truncated' or a description of corrupt framing."""
    starts: list[int] = []
    pos = 0
    while pos < len(data):
        if pos + 10 > len(data):
            return starts, pos, "truncated"
        magic, n = data[pos + 8], data[pos + 9]
        if magic == 0xFE:
            size = 8 + n
        elif magic == 0xFD:
            size = 12 + n + (13 if pos + 10 < len(data) and data[pos + 10] & 1 else 0)
        else:
            return starts, pos, f"no MAVLink frame start (0xFE/0xFD) at byte offset {pos + 8}"
        if pos + 8 + size > len(data):
            return starts, pos, "truncated"
        starts.append(pos)
        pos += 8 + size
    return starts, pos, None


def scan_dataflash(data: bytes) -> tuple[int, int, str | None]:
    """(end of the last complete message, message count, problem) of a DataFlash log."""
    lengths = {DF_FMT: 89}
    pos, n = 0, 0
    while pos < len(data):
        if pos + 3 > len(data):
            return pos, n, "truncated"
        if data[pos : pos + 2] != DF_HEAD:
            return pos, n, f"no message header 0xA3 0x95 at byte offset {pos}"
        kind = data[pos + 2]
        if kind not in lengths:
            return pos, n, f"message type {kind} at byte offset {pos} has no FMT definition"
        size = lengths[kind]
        if pos + size > len(data):
            return pos, n, "truncated"
        if kind == DF_FMT:
            defined, length = data[pos + 3], data[pos + 4]
            if length < 3:  # shorter than the message header: the scan would stand still
                return pos, n, f"FMT at byte offset {pos} gives type {defined} length {length}"
            lengths[defined] = length
        pos, n = pos + size, n + 1
    return pos, n, None


# ---- reading ----------------------------------------------------------------------------------


class _Collect:
    """Rows per message type: time, values, message index."""

    def __init__(self) -> None:
        self.rows: dict[str, list[tuple[float, ...]]] = defaultdict(list)
        self.index: dict[str, list[int]] = defaultdict(list)
        self.count: dict[str, int] = defaultdict(int)
        self.times: dict[str, list[float]] = defaultdict(list)
        self.recv: dict[str, list[float]] = defaultdict(list)  # tlog receive time per row

    def add(
        self,
        name: str,
        t: float,
        values: tuple[float, ...] | None,
        recv: float = 0.0,
        index: int | None = None,
    ) -> None:
        """One message's row; `index`: its index among its type's messages when this
        collection keeps only some of them (default: the next)."""
        i = self.count[name] if index is None else index
        self.count[name] = i + 1
        self.times[name].append(t)
        if values is not None:
            self.rows[name].append((t, *values))
            self.index[name].append(i)
            self.recv[name].append(recv)

    def one_clock(self, reference: str, notes: list[str]) -> None:
        """Put every message type on `reference`'s clock. MAVLink `time_usec` is time since
        boot or UNIX time, per message and autopilot (GPS_RAW_INT is often UNIX time); a type
        whose clock sits more than a minute off is re-timed through the ground station's
        receive time, shifted by the reference type's median receive delay."""
        ref = self.rows.get(reference)
        if not ref:
            return
        delay = float(np.median(np.subtract(self.recv[reference], [r[0] for r in ref])))
        for name, rows in self.rows.items():
            own = float(np.median(np.subtract(self.recv[name], [r[0] for r in rows])))
            if abs(own - delay) > 60.0:
                self.rows[name] = [
                    (rv - delay, *r[1:]) for rv, r in zip(self.recv[name], rows, strict=True)
                ]
                self.times[name] = [t + own - delay for t in self.times[name]]
                notes.append(f"{name}: own clock {own - delay:+.0f} s off {reference}: re-timed")

    def arrays(self, name: str) -> tuple[Array, Array, NDArray[np.int64]]:
        a = np.asarray(self.rows[name], dtype=np.float64)
        return a[:, 0], a[:, 1:], np.asarray(self.index[name], dtype=np.int64)


def read_mavlink(path: str | Path, opts: ReadOptions | None = None) -> Recording:
    """Read a MAVLink .tlog or an ArduPilot DataFlash .bin log into a Recording."""
    opts = opts or ReadOptions()
    src, data = read_bytes(path)
    if data.startswith(DF_HEAD):
        return _read_dataflash(src, data, opts)
    return _read_tlog(src, data, opts)


def _pick(
    key: str, have: dict[str, int], order: tuple[str, ...], opts: ReadOptions, src: str
) -> str | None:
    want = opts.topic(key)
    if want == "-":
        return None
    if want:
        if want not in order:
            raise InputError(src, f"topics.{key} = '{want}': expected one of {', '.join(order)}")
        if not have.get(want):
            raise InputError(
                src, f"topics.{key} = '{want}' is not in the log (has: {', '.join(sorted(have))})"
            )
        return want
    return next((n for n in order if have.get(n)), None)


def _read_tlog(src: str, data: bytes, opts: ReadOptions) -> Recording:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    starts, end, problem = scan_tlog(data)
    cut = scan_verdict(src, problem, end, len(data), len(starts), "record", "tlog", opts)
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = False
    col, mags = _Collect(), _Collect()
    wanted = {*TLOG_IMU, *TLOG_FLOW, *TLOG_HEIGHT, *TLOG_GPS, *TLOG_WHEELS, *TLOG_ATTITUDE}
    for k, pos in enumerate(starts):
        stop = starts[k + 1] if k + 1 < len(starts) else end
        try:
            msg = mav.decode(bytearray(data[pos + 8 : stop]))
        except Exception as e:  # pymavlink raises MAVError and struct errors on a bad frame
            raise InputError(
                src,
                f"bad MAVLink frame at byte offset {pos + 8}: {describe(e)}",
                row=k,
                row_name="record",
            ) from None
        name = msg.get_type()
        recv = int.from_bytes(data[pos : pos + 8], "big") * 1e-6
        t = message_time(msg, recv)
        col.add(name, t, message_values(msg) if name in wanted else None, recv)
        if name in TLOG_MAG and (mag := mag_values(msg)) is not None:
            mags.add(name, t, mag, recv, col.count[name] - 1)
    notes: list[str] = []
    if imu := next((n for n in TLOG_IMU if col.rows.get(n)), None):
        col.one_clock(imu, notes)
    rec = _assemble(
        src,
        "MAVLink tlog",
        col,
        opts,
        cut,
        (TLOG_IMU, TLOG_FLOW, TLOG_HEIGHT, TLOG_GPS, TLOG_WHEELS, TLOG_ATTITUDE),
    )
    rec.notes.extend(notes)
    _mag(rec, mags, opts)
    if starts:
        first = int.from_bytes(data[starts[0] : starts[0] + 8], "big") * 1e-6
        set_date(rec, first, "the tlog's first receive time (the ground station's UNIX clock)")
    return rec


def _mag(rec: Recording, mags: _Collect, opts: ReadOptions) -> None:
    """The magnetometer of the IMU messages that carry one (`topics.mag`, else the first of
    TLOG_MAG), FRD -> FLU in uT; its channel says so beside what else it feeds."""
    have = {n: len(mags.rows[n]) for n in mags.count}
    name = _pick("mag", have, TLOG_MAG, opts, rec.source)
    if name is None:
        return
    t, v, idx = mags.arrays(name)
    finite = np.flatnonzero(np.isfinite(v).all(axis=1))
    if len(finite) < len(t):
        rec.notes.append(f"{name}: {len(t) - len(finite)} magnetometer samples not finite: dropped")
    keep = finite[increasing(t[finite], rec.notes, f"{name} magnetometer")]
    o = origin(rec.source, f"{name} message", idx[keep])
    rec.mag = usable_mag(MagStream(t[keep], frd_to_flu(v[keep]), o), rec.notes)
    unit = "gauss" if name == "HIGHRES_IMU" else "milligauss"
    for c in rec.channels:
        if c.name == name:
            own = f"magnetometer ({unit} -> uT, FRD -> FLU)"
            c.maps_to = own if c.maps_to == "-" else f"{c.maps_to}; {own}"


def _read_dataflash(src: str, data: bytes, opts: ReadOptions) -> Recording:
    from pymavlink import DFReader

    end, count, problem = scan_dataflash(data)
    cut = scan_verdict(src, problem, end, len(data), count, "message", "DataFlash", opts)
    col = _Collect()
    wanted = {*DF_IMU, *DF_FLOW, *DF_HEIGHT, *DF_GPS, *DF_ATTITUDE}
    fd, tmp = tempfile.mkstemp(suffix=".bin")
    n = 0
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data[:end])
        with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
            reader = DFReader.DFReader_binary(tmp, zero_time_base=False)
            while (m := reader.recv_msg()) is not None:
                n += 1
                name = m.get_type()
                if name in ("FMT", "FMTU", "MULT", "UNIT", "PARM", "MSG"):
                    continue
                t = float(getattr(m, "TimeUS", 0)) * 1e-6
                col.add(name, t, _df_values(m) if name in wanted else None)
    except Exception as e:  # pymavlink raises assorted types on a damaged format or message
        raise InputError(
            src, f"corrupt DataFlash log: {describe(e)}", row=n, row_name="message"
        ) from None
    finally:
        os.unlink(tmp)
    return _assemble(
        src,
        "ArduPilot DataFlash",
        col,
        opts,
        cut,
        (DF_IMU, DF_FLOW, DF_HEIGHT, DF_GPS, DF_WHEELS, DF_ATTITUDE),
    )


def _df_values(m: Any) -> tuple[float, ...] | None:
    name = m.get_type()
    # ArduPilot logs every IMU, GPS and range finder under one message name with an instance
    # field (I / Instance); the first instance is the primary sensor.
    if getattr(m, "I", 0) != 0 or getattr(m, "Instance", 0) != 0:
        return None
    if name in DF_IMU:
        return (m.GyrX, m.GyrY, m.GyrZ, m.AccX, m.AccY, m.AccZ)
    if name == "OF":  # flow rate, rad/s; the sensor's range is logged separately (RFND)
        return (m.flowX, m.flowY, np.nan, m.Qual / QUALITY_FULL_SCALE, 1.0, 0.0)
    if name == "RFND":
        orient = getattr(m, "Orient", DOWNWARD)
        dist = float(m.Dist) if hasattr(m, "Dist") else float(m.Dist1) * 1e-2
        return (dist if orient == DOWNWARD and dist > 0 else np.nan,)
    if name == "GPS":
        if m.Status < 3:
            return None
        return (m.Lat, m.Lng, m.Alt)
    if name == "ATT":  # degrees
        return (np.radians(m.Roll), np.radians(m.Pitch), np.radians(m.Yaw))
    return None


def _assemble(
    src: str,
    fmt: str,
    col: _Collect,
    opts: ReadOptions,
    cut: Truncation | None,
    families: tuple[tuple[str, ...], ...],
) -> Recording:
    imu_n, flow_n, height_n, gps_n, wheels_n, attitude_n = families
    have = {n: len(col.rows[n]) for n in col.count}
    chosen = {
        "imu": _pick("imu", have, imu_n, opts, src),
        "flow": _pick("flow", have, flow_n, opts, src),
        "height": _pick("height", have, height_n, opts, src),
        "reference": _pick("reference", have, gps_n, opts, src),
        "wheels": _pick("wheels", have, wheels_n, opts, src),
        "orientation": _pick("orientation", have, attitude_n, opts, src),
    }
    rec = Recording(src, fmt, [], truncation=cut)
    rec.expected = {"imu": " or ".join(imu_n), "flow": " or ".join(flow_n)}
    if cut is not None:
        rec.notes.append(cut.message())
    role = {v: k for k, v in chosen.items() if v}
    for name in sorted(col.count):
        ts = col.times[name]
        rec.channels.append(
            Channel(
                name,
                "MAVLink" if fmt.startswith("MAV") else "DataFlash",
                col.count[name],
                min(ts),
                max(ts),
                _describe(role.get(name), name),
            )
        )
    notes = rec.notes

    def take(key: str) -> tuple[str, Array, Array, NDArray[np.int64]] | None:
        name = chosen[key]
        if name is None:
            return None
        t, v, idx = col.arrays(name)
        keep = increasing(t, notes, name)
        return name, t[keep], v[keep], idx[keep]

    if got := take("imu"):
        name, t, v, idx = got
        rec.imu = ImuStream(
            t, frd_to_flu(v[:, :3]), frd_to_flu(v[:, 3:6]), origin(src, f"{name} message", idx)
        )
    if got := take("flow"):
        name, t, v, idx = got
        angular = bool(v[0, 4])
        t = flow_time(t, v[:, 4], v[:, 5])
        flow = v[:, :2]
        height = None
        if h := take("height"):
            height = fill_height(t, h[1], h[2][:, 0], notes, h[0])
        if height is None:
            height = fill_height(t, t, v[:, 2], notes, f"{name} distance")
        if height is None:
            raise InputError(src, f"{name}: no height (no range finder and no flow distance)")
        rec.flow = FlowStream(
            t,
            flow,
            height,
            v[:, 3],
            "angular" if angular else "metric",
            origin(src, f"{name} message", idx),
        )
        rec.meta["flow"] = {
            "kind": "angular" if angular else "metric",
            "mount_rpy_deg": list(FRD_SENSOR_MOUNT_RPY_DEG),
        }
    if got := take("reference"):
        name, t, v, idx = got
        pos, geo = geodetic_to_enu(v)
        rec.reference = ReferenceStream(t, pos, None, geo, origin(src, f"{name} message", idx))
    if (got := take("wheels")) and len(got[1]) > 1:
        name, t, v, idx = got
        speeds = [
            wheel_speeds(t[k - 1], tuple(v[k - 1]), t[k], tuple(v[k])) for k in range(1, len(t))
        ]
        rec.wheels = WheelStream(
            t[1:],
            np.array(speeds, dtype=np.float64),
            tuple(f"wheel{i}" for i in range(v.shape[1])),
            origin(src, f"{name} message", idx[1:]),
        )
    if got := take("orientation"):
        rec.orientation = _orientation(src, *got, notes)
    return rec


def _orientation(
    src: str, name: str, t: Array, v: Array, idx: NDArray[np.int64], notes: list[str]
) -> OrientationStream | None:
    """The autopilot's own attitude (its EKF, a magnetometer's heading), FRD/NED -> FLU/ENU:
    what `[initial] attitude = imu` starts from. Neither message carries a variance."""
    q = attitude_quats(v)
    unit = rotations(q, notes, name)
    if not unit.any():
        return None
    return OrientationStream(
        t[unit],
        quat_ned_frd_to_enu_flu(q[unit]),
        np.full((int(unit.sum()), 3), np.nan),
        origin(src, f"{name} message", idx[unit]),
    )


def _describe(role: str | None, name: str) -> str:
    if role is None:
        return "-"
    angular = name in ("OPTICAL_FLOW_RAD", "OF")
    desc: dict[str, str] = {
        "imu": "imu (FRD -> FLU)",
        "flow": f"flow, {'angular (rad/s)' if angular else 'metric (m/s)'}, FRD sensor axes",
        "height": "flow height (range m)",
        "reference": "reference (geodetic -> ENU about the first fix)",
        "wheels": "wheels (distance differences, m/s)",
        "orientation": "the autopilot's attitude (FRD/NED -> FLU/ENU), for initial.attitude = imu",
    }
    return desc[role]
