"""MAVLink telemetry logs (.tlog) through pymavlink.

The autopilots use FRD body axes and NED; streams leave here in FLU / ENU and SI units
(`autopilot.assemble`). Flow (OPTICAL_FLOW_RAD: angular, rad/s; OPTICAL_FLOW: metric) stays in
the sensor's FRD axes (z along the optical axis, down), with the mounting roll 180 deg in meta
(docs/readers.md). Times: the vehicle's own clock (time since boot) in seconds.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError, describe
from ..log import MagStream
from .autopilot import Families, Messages, assemble, pick
from .mavlink_messages import (
    TLOG_ATTITUDE,
    TLOG_FLOW,
    TLOG_GPS,
    TLOG_HEIGHT,
    TLOG_IMU,
    TLOG_MAG,
    TLOG_WHEELS,
    mag_values,
    message_time,
    message_values,
    multirotor_heartbeat,
)
from .recording import (
    ReadOptions,
    Recording,
    frd_to_flu,
    increasing,
    origin,
    read_bytes,
    scan_verdict,
    set_date,
    usable_mag,
)

Array = NDArray[np.float64]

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

    def messages(self) -> Messages:
        out = Messages(dict(self.count), {n: (min(t), max(t)) for n, t in self.times.items()})
        for name in self.rows:
            out.rows[name] = self.arrays(name)
        return out


TLOG = Families(TLOG_IMU, TLOG_FLOW, TLOG_HEIGHT, TLOG_GPS, TLOG_WHEELS, TLOG_ATTITUDE)


def read_tlog(path: str | Path, opts: ReadOptions | None = None) -> Recording:
    """Read a MAVLink .tlog into a Recording."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    opts = opts or ReadOptions()
    src, data = read_bytes(path)
    starts, end, problem = scan_tlog(data)
    cut = scan_verdict(src, problem, end, len(data), len(starts), "record", "tlog", opts)
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = False
    col, mags = _Collect(), _Collect()
    wanted = {*TLOG_IMU, *TLOG_FLOW, *TLOG_HEIGHT, *TLOG_GPS, *TLOG_WHEELS, *TLOG_ATTITUDE}
    multirotor: str | None = None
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
        if name == "HEARTBEAT" and multirotor is None:
            multirotor = multirotor_heartbeat(msg)
    notes: list[str] = []
    if imu := next((n for n in TLOG_IMU if col.rows.get(n)), None):
        col.one_clock(imu, notes)
    rec = assemble(src, "MAVLink tlog", col.messages(), opts, cut, TLOG, multirotor)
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
    name = pick("mag", have, TLOG_MAG, opts, rec.source)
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
