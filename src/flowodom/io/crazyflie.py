"""Crazyflie uSD-card deck event logs (binary event format, version 2) into a `Recording`.

Layout (docs/angular-flow.md): byte 0 is the magic 0xBC, then uint16 version and uint16 number
of event types; each type is a uint16 id, a NUL-terminated name, a uint16 variable count and that
many NUL-terminated `name(t)` strings (`t` a Python `struct` type character). Records follow to
the end: uint16 event id, uint64 time stamp in microseconds, the packed little-endian payload.
The last 4 bytes are the zlib CRC32 of everything before them.

Mapping (units converted here, nothing estimated):
- estGyroscope (deg/s) + estAcceleration (g, interpolated to the gyro times: the deck logs them
  as separate events a few microseconds apart) -> imu, body x forward, y left, z up.
- estFlow motion.deltaX/deltaY, PMW3901 counts accumulated since the previous estFlow record ->
  angular flow in rad/s about the sensor's own axes: counts / interval / counts_per_rad, at the
  end of the interval (the record's time). The first record, whose interval is unknown, is
  dropped.
- estTOF range.zrange (mm along the sensor axis; 0 means no reading) -> flow `height` in m,
  interpolated to the flow times.
- estPose (motion capture x, y, z, qx, qy, qz, qw) -> reference, quaternion reordered qw first.
  Checked on the real logs: world z up, right-handed; body x forward, y left, z up (the gyro
  and the motion-capture attitude rates agree axis by axis), so no rotation is applied.
"""

from __future__ import annotations

import copy
import math
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..checks import Origin
from ..errors import InputError
from ..log import FlowStream, ImuStream, ReferenceStream
from .recording import (
    MULTIROTOR_META,
    MULTIROTOR_WHY,
    Channel,
    ReadOptions,
    Recording,
    Truncation,
    check_truncation,
    fill_height,
    read_bytes,
)

MAGIC = 0xBC
# struct type characters (standard sizes, little-endian) -> numpy dtypes of the same layout
_DTYPES = {
    "b": "i1", "B": "u1", "?": "?", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4",
    "l": "<i4", "L": "<u4", "q": "<i8", "Q": "<u8", "e": "<f2", "f": "<f4", "d": "<f8",
}  # fmt: skip
_RECORD_HEAD = 10  # uint16 id + uint64 time stamp (version 2)
G0 = 9.80665

# PMW3901: 35 x 35 pixels over a 42 deg field of view -> 35 / radians(42) = 47.75 pixels per
# radian, and the motion registers count in tenths of a pixel (Bitcraze's FLOW_RESOLUTION = 0.1,
# "measurements in 10x the motion pixels"), so 477.5 counts per radian. Bitcraze's estimator
# (mm_flow.c) uses Npix / thetapix / FLOW_RESOLUTION = 35 / (2 sin 21 deg) / 0.1 = 488.3: the
# chord of the field of view instead of its arc, 2.3 % more counts per radian.
PMW3901_COUNTS_PER_RAD = 35.0 / math.radians(42.0) / 0.1

# The Flow deck's PMW3901 against the Crazyflie body, found by `flowodom check-axes` on the real
# logs: deltaX grows with a rotation about body -x and deltaY with one about body +y (the counts
# are rates about the sensor axes, PX4's convention), and the optical axis points down: sensor
# x = body -x, y = body +y, z = body -z, a half turn about body y = roll 180, yaw 180 deg.
FLOWDECK_MOUNT_RPY_DEG = [180.0, 0.0, 180.0]
# A calibration shipped with flowodom (calibration/builtin/crazyflie-flowdeck.toml).
BUILTIN_CALIBRATION = "flowodom:crazyflie-flowdeck"


def crazyflie_meta() -> dict[str, Any]:
    """The Flow deck's sensor model and mounting, and the platform's motion, as a config
    fragment (meta.toml): `flowodom run` needs no further settings on a Crazyflie log. Each
    key and why: `META_WHY`."""
    return {
        **copy.deepcopy(MULTIROTOR_META),
        "flow": {
            "kind": "angular",
            # Each estFlow record holds the counts since the previous one; a fifth of the
            # records are missing (the deck enqueues a read only with its motion bit set), so
            # the intervals are uneven and the trapezoid would smear a record over the next.
            "integration": "interval",
            "mount_rpy_deg": list(FLOWDECK_MOUNT_RPY_DEG),
            "height_source": "range",
            # The PMW3901 does not focus closer than about 80 mm (sitting on the floor).
            "min_height_m": 0.08,
            # The VL53L1x time of flight: +-20 mm typical ranging error indoors.
            "range_sigma_m": 0.02,
        },
        # Measured on the 14 shared flights against motion capture (benchmarks/real.py, each
        # flight calibrated on the other 13): the heading drifts 0.01 to 0.30 deg/s, the
        # BMI088's turn-on offset, which no stop before take-off lets the estimator average
        # away. These give a median mean NEES of 3.2 (chi-square dof 3: 3), east, north and up
        # inside 3 sigma 100 % of the time on the median flight (94 % on the worst), and a
        # median 3 sigma of 4.9-5.0 median errors east and north (a Gaussian's: 4.4).
        "noise": {"speed_density": 0.02, "gyro_offset_sigma": 2.0e-3},
        # The PMW3901 under-reads more the faster the image moves (11-19 % short at 0.6-1.5
        # m/s and 1.5 m): its response measured on the shared flights against motion capture;
        # 0.6 % median distance error on each flight calibrated without it (benchmarks/real.py).
        "speed": {"scale": "manual", "calibration": BUILTIN_CALIBRATION},
    }


META_WHY = {
    **MULTIROTOR_WHY,
    "motion.vertical": "a flyer's altitude is the time-of-flight range over the floor",
    "flow.kind": "the PMW3901 reports image motion (counts -> rad/s)",
    "flow.mount_rpy_deg": "the Flow deck's sensor axes (found by check-axes on real flights)",
    "flow.integration": "each estFlow record holds the motion counts since the previous one",
    "flow.height_source": "the VL53L1x time-of-flight range along the optical axis",
    "flow.min_height_m": "the PMW3901 cannot focus closer than about 8 cm",
    "flow.range_sigma_m": "the VL53L1x's typical ranging error",
    "noise.speed_density": "measured on real Flow deck flights against motion capture",
    "noise.gyro_offset_sigma": "the heading drift rate of real flights against motion capture",
    "speed.scale": "the Flow deck's measured response (speed.calibration) scales the flow",
    "speed.calibration": "the PMW3901's under-reading at fast image motion, measured against "
    "motion capture on 14 flights (replace it with your own: flowodom calibrate reference)",
}


@dataclass(frozen=True)
class EventType:
    """One declared event: its id, name, variable names and the struct of its payload."""

    id: int
    name: str
    fields: tuple[str, ...]
    payload: struct.Struct


@dataclass(frozen=True)
class Events:
    """The records of one event type: time stamps (s), one array per variable, and each record's
    index in the file (for error messages)."""

    t: NDArray[np.float64]
    values: dict[str, NDArray[Any]]
    record: NDArray[np.int64]


@dataclass(frozen=True)
class EventLog:
    """A parsed uSD event log; `truncation` says how much was readable when a damaged tail was
    skipped (`allow_truncated`)."""

    source: str
    version: int
    types: dict[int, EventType]
    events: dict[str, Events]
    n_records: int
    truncation: Truncation | None


def _cstring(b: bytes, off: int, src: str, what: str) -> tuple[str, int]:
    end = b.find(b"\0", off)
    if end < 0:
        raise InputError(src, f"{what} is not NUL-terminated", row=off, row_name="byte offset")
    try:
        return b[off:end].decode("ascii"), end + 1
    except UnicodeDecodeError:
        raise InputError(src, f"{what} is not ASCII", row=off, row_name="byte offset") from None


def _u16(b: bytes, off: int, src: str, what: str) -> int:
    if off + 2 > len(b):
        raise InputError(
            src, f"file ends inside the header ({what})", row=off, row_name="byte offset"
        )
    return int(struct.unpack_from("<H", b, off)[0])


def _header(b: bytes, src: str) -> tuple[int, dict[int, EventType], int]:
    if not b:
        raise InputError(src, "empty file (not a Crazyflie uSD log)")
    if b[0] != MAGIC:
        raise InputError(
            src,
            f"first byte 0x{b[0]:02X} is not the Crazyflie uSD log magic 0x{MAGIC:02X}",
            row=0,
            row_name="byte offset",
        )
    version = _u16(b, 1, src, "version")
    if version != 2:
        raise InputError(
            src,
            f"uSD log version {version} is not supported (expected 2)",
            row=1,
            row_name="byte offset",
        )
    n = _u16(b, 3, src, "event type count")
    off = 5
    types: dict[int, EventType] = {}
    for _ in range(n):
        at = off
        eid = _u16(b, off, src, "event id")
        name, off = _cstring(b, off + 2, src, "event name")
        nvar = _u16(b, off, src, f"variable count of {name}")
        off += 2
        fields, chars = [], []
        for _ in range(nvar):
            var_at = off
            var, off = _cstring(b, off, src, f"variable of {name}")
            if len(var) < 4 or var[-3] != "(" or var[-1] != ")" or var[-2] not in _DTYPES:
                raise InputError(
                    src,
                    f"variable {var!r} of event {name} is not 'name(t)' with a struct type t",
                    row=var_at,
                    row_name="byte offset",
                )
            if var[:-3] in fields:
                raise InputError(
                    src,
                    f"variable {var[:-3]} of event {name} declared twice",
                    row=var_at,
                    row_name="byte offset",
                )
            fields.append(var[:-3])
            chars.append(var[-2])
        if eid in types:
            raise InputError(src, f"event id {eid} declared twice", row=at, row_name="byte offset")
        types[eid] = EventType(eid, name, tuple(fields), struct.Struct("<" + "".join(chars)))
    return version, types, off


def read_usd_events(path: str | Path, allow_truncated: bool = False) -> EventLog:
    """Parse a Crazyflie uSD event log; raise InputError naming the file and byte offset or
    record. A file cut off mid-record (or damaged from some record on) is an error that says how
    much was readable, unless `allow_truncated`, which keeps every record before the damage."""
    src, b = read_bytes(path)
    version, types, start = _header(b, src)
    sizes = {eid: _RECORD_HEAD + et.payload.size for eid, et in types.items()}
    offsets: list[int] = []
    ids: list[int] = []
    off, n = start, len(b)
    stop = ""
    while True:
        if off + 2 > n:
            stop = "short"
            break
        eid = b[off] | (b[off + 1] << 8)
        size = sizes.get(eid)
        if size is None:
            stop = f"unknown event id {eid}"
            break
        if off + size > n:
            stop = "short"
            break
        offsets.append(off)
        ids.append(eid)
        off += size
    # A complete file stops exactly at its 4-byte CRC trailer, which must match.
    cut = None
    if not (off == n - 4 and zlib.crc32(b[:off]) == struct.unpack_from("<I", b, off)[0]):
        if off == n - 4 and (stop != "short" or not offsets):
            # Every record parsed but the checksum differs: damage that cannot be located.
            raise InputError(
                src,
                f"CRC32 mismatch over {off} bytes ({len(offsets)} records): the file is corrupt",
            )
        if stop == "short":
            detail = (
                f"record {len(offsets)} at byte offset {off} is cut off, no CRC trailer"
                if off < n
                else f"no CRC trailer after record {len(offsets) - 1}"
            )
        else:
            detail = f"{stop} at byte offset {off} (record {len(offsets)})"
        cut = Truncation(off, n, f"{len(offsets)} complete records; {detail}")
        check_truncation(src, cut, ReadOptions(allow_truncated=allow_truncated))
    id_arr = np.asarray(ids, dtype=np.int64)
    off_arr = np.asarray(offsets, dtype=np.int64)
    raw = np.frombuffer(b, dtype=np.uint8)
    events: dict[str, Events] = {}
    for eid, et in types.items():
        rec = np.flatnonzero(id_arr == eid)
        if rec.size == 0:
            continue
        block = raw[off_arr[rec][:, None] + np.arange(sizes[eid])]
        ts = block[:, 2:_RECORD_HEAD].copy().view("<u8")[:, 0]
        payload = np.ascontiguousarray(block[:, _RECORD_HEAD:])
        dtype = np.dtype(
            [(f, _DTYPES[c]) for f, c in zip(et.fields, et.payload.format[1:], strict=True)]
        )
        rows = payload.view(dtype)[:, 0] if dtype.itemsize else None
        values = {f: rows[f].copy() for f in et.fields} if rows is not None else {}
        events[et.name] = Events(ts.astype(np.float64) * 1e-6, values, rec)
    return EventLog(src, version, types, events, len(offsets), cut)


def _need(log: EventLog, name: str) -> Events:
    ev = log.events.get(name)
    if ev is None:
        declared = ", ".join(et.name for et in log.types.values()) or "none"
        raise InputError(log.source, f"no {name} records (event types declared: {declared})")
    return ev


def _column(log: EventLog, ev: Events, name: str, field: str) -> NDArray[np.float64]:
    if field not in ev.values:
        raise InputError(
            log.source, f"event {name} has no variable {field} (has {', '.join(ev.values)})"
        )
    return ev.values[field].astype(np.float64)


def read_crazyflie(
    path: str | Path,
    options: ReadOptions | None = None,
    counts_per_rad: float = PMW3901_COUNTS_PER_RAD,
) -> Recording:
    """Read a Crazyflie uSD log (Flow deck, IMU, motion capture) into a Recording.

    `counts_per_rad` converts PMW3901 motion counts to radians (module docstring)."""
    opts = options or ReadOptions()
    ev = read_usd_events(path, opts.allow_truncated)
    src = ev.source
    notes = [ev.truncation.message()] if ev.truncation else []

    def origin(name: str, e: Events, rows: NDArray[np.int64] | None = None) -> Origin:
        # Named by the event type, so that errors and the report's provenance say which.
        return Origin(src, f"{name} record", 0, e.record if rows is None else rows)

    gyro_ev = _need(ev, "estGyroscope")
    acc_ev = _need(ev, "estAcceleration")
    gyro = np.column_stack([_column(ev, gyro_ev, "estGyroscope", f"gyro.{a}") for a in "xyz"])
    acc_g = np.column_stack([_column(ev, acc_ev, "estAcceleration", f"acc.{a}") for a in "xyz"])
    bad = np.flatnonzero(np.diff(acc_ev.t) <= 0)
    if bad.size:
        raise origin("estAcceleration", acc_ev).error(
            "time stamps must strictly increase", int(bad[0]) + 1, "t"
        )
    tg = gyro_ev.t
    accel = G0 * np.column_stack([np.interp(tg, acc_ev.t, acc_g[:, i]) for i in range(3)])
    imu = ImuStream(tg, np.radians(gyro), accel, origin("estGyroscope", gyro_ev))

    flow_ev = _need(ev, "estFlow")
    tof_ev = _need(ev, "estTOF")
    counts = np.column_stack([_column(ev, flow_ev, "estFlow", f"motion.delta{a}") for a in "XY"])
    tf = flow_ev.t
    dt = np.diff(tf)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise origin("estFlow", flow_ev).error(f"time {float(tf[i])!r} s does not increase", i, "t")
    rate = counts[1:] / dt[:, None] / counts_per_rad
    rng = _column(ev, tof_ev, "estTOF", "range.zrange") * 1e-3  # 0: no reading
    height = fill_height(tf[1:], tof_ev.t, rng, notes, "estTOF")
    if height is None:
        raise InputError(src, "estTOF has no valid range reading (all 0)", field="range.zrange")
    flow = FlowStream(
        tf[1:],
        rate,
        height,
        np.full(len(rate), np.nan),
        kind="angular",
        origin=origin("estFlow", flow_ev, flow_ev.record[1:]),
    )

    reference = None
    if (pose := ev.events.get("estPose")) is not None:
        c = {
            f: _column(ev, pose, "estPose", f"locSrv.{f}")
            for f in ("x", "y", "z", "qw", "qx", "qy", "qz")
        }
        reference = ReferenceStream(
            pose.t,
            np.column_stack([c["x"], c["y"], c["z"]]),
            np.column_stack([c["qw"], c["qx"], c["qy"], c["qz"]]),
            None,
            origin("estPose", pose),
        )
    maps = {
        "estGyroscope": "imu gyro (deg/s -> rad/s)",
        "estAcceleration": "imu accel (g -> m/s^2)",
        "estFlow": "flow, angular (PMW3901 counts -> rad/s)",
        "estTOF": "flow height (mm -> m, along the sensor axis)",
        "estPose": "reference (motion capture, qw first)",
    }
    channels = [
        Channel(name, "uSD event", len(e.t), float(e.t[0]), float(e.t[-1]), maps.get(name, "-"))
        for name, e in ev.events.items()
    ]
    return Recording(
        src,
        "crazyflie",
        channels,
        imu=imu,
        flow=flow,
        reference=reference,
        meta=crazyflie_meta(),
        why=dict(META_WHY),
        truncation=ev.truncation,
        notes=notes,
    )
