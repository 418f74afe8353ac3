"""ArduPilot DataFlash logs (.bin) into a `Recording`, from each message type's records at
once (`dataflash.DataFlash`).

ArduPilot logs FRD / NED; `autopilot.assemble` turns the values into FLU / ENU. Every IMU, GPS,
barometer and range finder is logged under one message name with an instance field (`I` or
`Instance`): the first instance is the primary sensor. Times: `TimeUS` (or an old log's
`TimeMS`) on the vehicle's clock, in seconds.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..log import MagStream
from .autopilot import Families, Messages, Rows, assemble
from .dataflash import DataFlash
from .mavlink_messages import DOWNWARD
from .recording import (
    QUALITY_FULL_SCALE,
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

DATAFLASH = Families(
    imu=("IMU", "IMU2"),
    flow=("OF",),
    # A range finder facing down; else the barometer's altitude above its zero at arming
    # (over flat ground).
    height=("RFND", "BARO"),
    reference=("GPS",),
    wheels=(),
    orientation=("ATT",),
)
# Types that are the log's own bookkeeping, not a sensor's channel.
_BOOKKEEPING = frozenset({"FMT", "FMTU", "MULT", "UNIT", "PARM", "MSG"})
# The firmware's banner (the first MSG of a log) or its frame line names a rotorcraft.
_COPTER_MSG = re.compile(r"^(ArduCopter|APM:Copter|ArduHeli)\b|^Frame: *(\w+)")
MILLIGAUSS_TO_UT = 0.1
# The barometer's altitude over an assumed flat ground: a few decimetres of drift and noise.
BARO_SIGMA_M = 0.5


def read_dataflash(path: str | Path, opts: ReadOptions | None = None) -> Recording:
    """Read an ArduPilot DataFlash .bin log into a Recording."""
    opts = opts or ReadOptions()
    src, data = read_bytes(path)
    df = DataFlash(data)
    cut = scan_verdict(src, df.problem, df.end, len(data), df.count, "message", "DataFlash", opts)
    msgs = Messages()
    for name in sorted(df.names):
        if name in _BOOKKEEPING or not (n := df.count_of(name)):
            continue
        t = df.times(name)
        msgs.count[name], msgs.span[name] = n, (float(t.min()), float(t.max()))
    for fam in (DATAFLASH.imu, DATAFLASH.flow, DATAFLASH.height, DATAFLASH.reference):
        for name in fam:
            if (rows := _rows(df, name, src)) is not None:
                msgs.rows[name] = rows
    if (rows := _rows(df, "ATT", src)) is not None:
        msgs.rows["ATT"] = rows
    rec = assemble(src, "ArduPilot DataFlash", msgs, opts, cut, DATAFLASH, _multirotor(df, src))
    rec.mag = _mag(df, src, opts, rec)
    _date(df, src, rec)
    _flow_delay(df, src, rec)
    if rec.flow is not None and _height_from(rec) == "BARO":
        rec.meta["flow"]["range_sigma_m"] = BARO_SIGMA_M
        rec.why["flow.range_sigma_m"] = "the height is the barometer's, over assumed flat ground"
        rec.notes.append("flow height: BARO altitude above its zero (no downward RFND)")
    return rec


# GPS time's epoch (1980-01-06) in UNIX time; its leap seconds (18 since 2017) move the date
# only in the last seconds of a UTC day, which the magnetic field's model does not feel.
GPS_EPOCH_UNIX_S = 315_964_800.0
WEEK_S = 604_800.0


def _date(df: DataFlash, src: str, rec: Recording) -> None:
    """`[site] date` from the first GPS record with a fix and a week number (GWk, GMS): the
    magnetic declination's model needs it, and a DataFlash log has no other calendar."""
    r = df.records("GPS", src)
    if r is None or not {"GWk", "GMS", "Status"} <= set(r.dtype.names or ()):
        return
    fixed = np.flatnonzero((np.asarray(r["Status"]) >= 3) & (np.asarray(r["GWk"]) > 0))
    if len(fixed):
        k = fixed[0]
        unix = GPS_EPOCH_UNIX_S + float(r["GWk"][k]) * WEEK_S + float(r["GMS"][k]) * 1e-3
        set_date(rec, unix, "the GPS record's week and time of week (GWk, GMS)")


def _params(df: DataFlash, src: str) -> dict[str, float]:
    """PARM's values by name, each its first record's: the value the vehicle booted with
    (the EKF's parameters take effect at boot; a later change is logged but not in use)."""
    parm = df.records("PARM", src)
    out: dict[str, float] = {}
    if parm is None or not {"Name", "Value"} <= set(parm.dtype.names or ()):
        return out
    for name, value in zip(parm["Name"], parm["Value"], strict=True):
        out.setdefault(_text(name), float(value))
    return out


def _flow_delay(df: DataFlash, src: str, rec: Recording) -> None:
    """`[flow] time_offset_s` from the running EKF's EKn_FLOW_DELAY (ms): by ArduPilot's
    definition how far the flow lags the IMU from the end of its averaging period, which is
    where the offset applies (OF is already moved to the middle of its interval). The EKF in
    use is AHRS_EKF_TYPE's (2 or 3), else EK3's or EK2's, whichever the log has."""
    if rec.flow is None:
        return
    p = _params(df, src)
    kind = p.get("AHRS_EKF_TYPE")
    order = [f"EK{int(kind)}_FLOW_DELAY"] if kind in (2.0, 3.0) else []
    name = next((n for n in [*order, "EK3_FLOW_DELAY", "EK2_FLOW_DELAY"] if n in p), None)
    if name is None or not 0.0 <= p[name] <= 10_000.0:  # ms; [flow] time_offset_s <= 10 s
        return
    rec.meta["flow"]["time_offset_s"] = round(p[name] * 1e-3, 6)
    rec.why["flow.time_offset_s"] = f"the EKF's flow delay, PARM {name} = {p[name]:g} ms"


def _text(b: bytes) -> str:
    return b.split(b"\0", 1)[0].decode("utf-8", "replace")


def _mag(df: DataFlash, src: str, opts: ReadOptions, rec: Recording) -> MagStream | None:
    """The primary compass (MAG instance 0): milligauss -> uT, FRD -> FLU; '-' in
    `topics.mag` leaves it out. Its channel says so."""
    r = df.records("MAG", src) if opts.topic("mag") != "-" else None
    if r is None or not {"MagX", "MagY", "MagZ"} <= set(r.dtype.names or ()):
        return None
    idx = np.flatnonzero(r["I"] == 0 if "I" in (r.dtype.names or ()) else np.ones(len(r), bool))
    b = np.column_stack([np.asarray(r[c], dtype=np.float64) for c in ("MagX", "MagY", "MagZ")])
    t = df.times("MAG")[idx]
    keep = increasing(t, rec.notes, "MAG")
    rows = idx[keep]
    mag = MagStream(
        t[keep], frd_to_flu(b[rows] * MILLIGAUSS_TO_UT), origin(src, "MAG message", rows)
    )
    for c in rec.channels:
        if c.name == "MAG":
            c.maps_to = "magnetometer (milligauss -> uT, FRD -> FLU)"
    return usable_mag(mag, rec.notes)


def _height_from(rec: Recording) -> str | None:
    return next((c.name for c in rec.channels if c.maps_to.startswith("flow height")), None)


def _rows(df: DataFlash, name: str, src: str) -> Rows | None:
    """(time s, values in `mavlink_messages.message_values`' layout, index among the type's
    records) of the records of `name` that carry a value; None without any."""
    r = df.records(name, src)
    if r is None:
        return None
    t = df.times(name)
    cols = r.dtype.names or ()
    keep = np.ones(len(r), dtype=bool)
    for inst in ("I", "Instance"):
        if inst in cols:
            keep &= r[inst] == 0
    n = len(r)

    def col(field: str) -> Array:
        return np.asarray(r[field], dtype=np.float64)

    if name in DATAFLASH.imu:
        v = np.column_stack([col(c) for c in ("GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ")])
    elif name == "OF":  # flow rate, rad/s, over the interval since the sensor's last sample
        v = np.column_stack(
            [
                col("flowX"),
                col("flowY"),
                np.full(n, np.nan),
                col("Qual") / QUALITY_FULL_SCALE,
                np.ones(n),
                _intervals(t),
            ]
        )
    elif name == "RFND":
        # Dist is metres. An older firmware's Dist1 is centimetres: as 'C' (uint16 * 100) the
        # decoding has made it metres already (a float column); as a plain integer it has not.
        raw = "Dist" if "Dist" in cols else "Dist1"
        dist = col(raw) * (1e-2 if raw == "Dist1" and r.dtype[raw].kind in "iu" else 1.0)
        orient_col = "Orient" if "Orient" in cols else "Orient1"
        orient = col(orient_col) if orient_col in cols else np.full(n, DOWNWARD)
        v = np.where((orient == DOWNWARD) & (dist > 0), dist, np.nan)[:, None]
    elif name == "BARO":
        v = col("Alt")[:, None]
    elif name == "GPS":
        keep &= col("Status") >= 3
        v = np.column_stack([col("Lat"), col("Lng"), col("Alt")])
    elif name == "ATT":  # degrees
        v = np.radians(np.column_stack([col("Roll"), col("Pitch"), col("Yaw")]))
    else:
        return None
    idx = np.flatnonzero(keep).astype(np.int64)
    if len(idx) == 0:
        return None
    return t[idx], v[idx], idx


def _intervals(t: Array) -> Array:
    """Each flow sample's interval (s): the time since the previous one, at most 1.5 times the
    median spacing (after a gap the sensor's interval is still one period); the first gets
    the median. OF is logged at the end of its interval: its time goes to the middle."""
    if len(t) < 2:
        return np.zeros(len(t))
    d = np.diff(t)
    med = float(np.median(d[d > 0])) if (d > 0).any() else 0.0
    return np.minimum(np.concatenate([[med], d]), 1.5 * med).clip(min=0.0)


def _multirotor(df: DataFlash, src: str) -> str | None:
    """What in the log says the vehicle is a rotorcraft: its firmware banner or frame line
    (MSG), else ArduCopter's frame parameters (PARM FRAME_CLASS with MOT_SPIN_ARM, which
    Rover and Plane do not have); None when nothing does."""
    msg = df.records("MSG", src)
    if msg is not None and "Message" in (msg.dtype.names or ()):
        for text in msg["Message"]:
            s = _text(text)
            if _COPTER_MSG.match(s):
                return f"MSG '{s}'"
    parm = df.records("PARM", src)
    if parm is not None and "Name" in (parm.dtype.names or ()):
        names = {n.split(b"\0", 1)[0] for n in parm["Name"]}
        if {b"FRAME_CLASS", b"MOT_SPIN_ARM"} <= names:
            return "PARM FRAME_CLASS and MOT_SPIN_ARM (ArduCopter's)"
    return None
