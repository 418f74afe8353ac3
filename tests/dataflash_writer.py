"""A minimal ArduPilot DataFlash (.bin) encoder for test fixtures: FMT messages, then data
messages with the 0xA3 0x95 head. pymavlink reads these logs but has no writer.

`copter_bin` writes an ArduCopter log from a flowodom log directory of a quadrotor flight
(the px4flow-quad flights): the formats, multipliers and units ArduCopter 4 logs them in."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

# GPS time: weeks since 1980-01-06 (UNIX 315964800), leap seconds aside.
GPS_EPOCH_UNIX_S = 315_964_800.0
WEEK_S = 7 * 86_400.0

# DataFlash format characters -> struct codes.
_CODES = {
    "Q": "Q", "q": "q", "B": "B", "b": "b", "M": "B", "f": "f", "d": "d", "h": "h", "H": "H",
    "i": "i", "I": "I", "L": "i", "c": "h", "C": "H", "e": "i", "E": "I", "n": "4s",
    "N": "16s", "Z": "64s",
}  # fmt: skip
HEAD = b"\xa3\x95"
FMT_TYPE = 0x80


class DataFlashWriter:
    """`fmt(type_id, name, format, columns)`, then `msg(name, *values)`, then `bytes()`."""

    def __init__(self) -> None:
        self.out = bytearray()
        self.types: dict[str, tuple[int, str]] = {}
        # FMT describes itself first, as ArduPilot does.
        self._fmt(FMT_TYPE, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns", 89)

    def _fmt(self, type_id: int, name: str, fmt: str, columns: str, length: int) -> None:
        self.out += HEAD + bytes([FMT_TYPE])
        self.out += struct.pack(
            "<BB4s16s64s", type_id, length, name.encode(), fmt.encode(), columns.encode()
        )

    def fmt(self, type_id: int, name: str, fmt: str, columns: str) -> None:
        length = 3 + struct.calcsize("<" + "".join(_CODES[c] for c in fmt))
        self.types[name] = (type_id, fmt)
        self._fmt(type_id, name, fmt, columns, length)

    def msg(self, name: str, *values: float | bytes) -> None:
        type_id, fmt = self.types[name]
        self.out += HEAD + bytes([type_id])
        self.out += struct.pack("<" + "".join(_CODES[c] for c in fmt), *values)

    def bytes(self) -> bytes:
        return bytes(self.out)


# ArduCopter 4's formats of the messages a copter log of a flow flight holds.
_GPS_COLUMNS = "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U"
COPTER_FORMATS = (
    (129, "PARM", "QNf", "TimeUS,Name,Value"),
    (130, "MSG", "QZ", "TimeUS,Message"),
    (131, "UNIT", "QbZ", "TimeUS,Id,Label"),
    (132, "MULT", "Qbd", "TimeUS,Id,Mult"),
    (133, "FMTU", "QBNN", "TimeUS,FmtType,UnitIds,MultIds"),
    (134, "IMU", "QBffffffIIfBBHH", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz"),
    (135, "OF", "QBffffB", "TimeUS,Qual,flowX,flowY,bodyX,bodyY,Id"),
    (136, "BARO", "QBffcfIffBf", "TimeUS,I,Alt,Press,Temp,CRt,SMS,Offset,GndTemp,H,CPress"),
    (141, "RFND", "QBCBB", "TimeUS,Instance,Dist,Stat,Orient"),
    (137, "GPS", "QBBIHBcLLeffffB", _GPS_COLUMNS),
    (138, "ATT", "QccccCCCCB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF"),
    (139, "MAG", "QBhhhhhhhhhBI", "TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S"),
    (140, "RCOU", "QHHHHHHHHHHHHHH", "TimeUS,C1,C2,C3,C4,C5,C6,C7,C8,C9,C10,C11,C12,C13,C14"),
)  # fmt: skip


def _csv(path: Path) -> dict[str, np.ndarray]:
    a = np.genfromtxt(path, delimiter=",", names=True)
    return {n: np.asarray(a[n], dtype=np.float64) for n in a.dtype.names or ()}


def copter_bin(
    log_dir: Path,
    height: str = "BARO",
    start_unix_s: float | None = None,
    flow_delay_ms: float = 10.0,
    params: dict[str, float] | None = None,
) -> bytes:
    """The DataFlash log ArduCopter would have written of a log directory's flight (imu.csv,
    flow.csv, reference.csv, and mag.csv / orientation.csv where present): FLU/ENU back to
    FRD/NED, SI back to ArduPilot's units (centidegrees, milligauss, cm, 1e-7 degrees). OF is
    stamped at its log time, as flow.csv is; the height of flow.csv (a barometer's here) is
    BARO's altitude, or with `height="RFND"` a downward range finder's distance; PARM and MSG
    say it is a quadrotor, RCOU holds four motors' outputs. With `start_unix_s` (the UNIX time
    of the first IMU sample) GPS carries its week and time of week, as a receiver's fix does;
    without it they are 0 (no time). The EKF is EK3 (AHRS_EKF_TYPE 3) with EK3_FLOW_DELAY
    `flow_delay_ms`, by default the firmware's 10 ms (a real log holds every parameter; these
    are the ones the reader takes); `params` adds or replaces PARM values."""
    imu, flow, ref = (_csv(log_dir / f"{n}.csv") for n in ("imu", "flow", "reference"))
    frd = np.array([1.0, -1.0, -1.0])
    events: list[tuple[int, int, str, tuple[float | bytes, ...]]] = []

    def add(t: float, name: str, *values: float | bytes) -> None:
        events.append((int(round(t * 1e6)), len(events), name, values))

    t0 = float(imu["t"][0])
    add(t0, "MSG", b"ArduCopter V4.0.7 (0bb18a15)")
    add(t0, "MSG", b"Frame: QUAD/X")
    parm = {
        "FRAME_CLASS": 1.0, "FRAME_TYPE": 1.0, "FLOW_TYPE": 1.0, "AHRS_EKF_TYPE": 3.0,
        "EK3_FLOW_DELAY": flow_delay_ms,
    }  # fmt: skip
    for name, value in {**parm, **(params or {})}.items():
        add(t0, "PARM", name.encode(), value)
    for uid, label in ((ord("s"), b"s"), (ord("d"), b"deg"), (ord("m"), b"m")):
        add(t0, "UNIT", uid, label)
    for mid, mult in ((ord("F"), 1e-6), (ord("B"), 1e-2), (ord("-"), 0.0)):
        add(t0, "MULT", mid, mult)
    add(t0, "FMTU", 138, b"sdddddd--", b"FBBBBBB--")
    gyro = np.column_stack([imu["gx"], imu["gy"], imu["gz"]]) * frd
    acc = np.column_stack([imu["ax"], imu["ay"], imu["az"]]) * frd
    for k, t in enumerate(imu["t"]):
        add(t, "IMU", 0, *gyro[k], *acc[k], 0, 0, 25.0, 1, 1, 400, 400)
    body = np.column_stack([np.interp(flow["t"], imu["t"], gyro[:, i]) for i in range(2)])
    for k, t in enumerate(flow["t"]):
        q = int(round(flow["quality"][k] * 255))
        add(t, "OF", q, flow["wx"][k], flow["wy"][k], *body[k], 0)
        if height == "RFND":
            add(t, "RFND", 0, int(round(flow["height"][k] * 100)), 4, 25)
        else:
            add(t, "BARO", 0, flow["height"][k], 101325.0, 2000, 0.0, 0, 0.0, 25.0, 1, 101325.0)
        add(t, "RCOU", *(1500 if i < 4 else 0 for i in range(14)))
    for k, t in enumerate(ref["t"]):
        week, week_ms = 0, 0
        if start_unix_s is not None:
            gps_s = start_unix_s + (t - t0) - GPS_EPOCH_UNIX_S
            week, week_ms = int(gps_s // WEEK_S), int(round((gps_s % WEEK_S) * 1e3))
        add(
            t, "GPS", 0, 3, week_ms, week, 10, 90, int(round(ref["lat"][k] * 1e7)),
            int(round(ref["lon"][k] * 1e7)), int(round(ref["alt"][k] * 100)),
            ref["gps_speed"][k], ref["gps_course_deg"][k], 0.0, 0.0, 0,
        )  # fmt: skip
    if (log_dir / "orientation.csv").exists():
        o = _csv(log_dir / "orientation.csv")
        q = np.column_stack([o["qx"], o["qy"], o["qz"], o["qw"]])
        # FLU in ENU -> FRD in NED: R_ned_frd = C_ned_enu R_enu_flu C_flu_frd.
        enu_ned = Rotation.from_matrix([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
        r = enu_ned * Rotation.from_quat(q) * Rotation.from_matrix(np.diag(frd))
        yaw, pitch, roll = r.as_euler("ZYX", degrees=True).T
        for k, t in enumerate(o["t"]):
            cd = (int(round(roll[k] * 100)), int(round(pitch[k] * 100)))
            yaw_cd = int(round((yaw[k] % 360.0) * 100)) % 36000
            add(t, "ATT", 0, cd[0], 0, cd[1], 0, yaw_cd, 0, 0, 3)
    if (log_dir / "mag.csv").exists():
        m = _csv(log_dir / "mag.csv")
        mg = np.column_stack([m["mx"], m["my"], m["mz"]]) * frd * 10.0  # uT -> milligauss
        for k, t in enumerate(m["t"]):
            add(t, "MAG", 0, *(int(round(x)) for x in mg[k]), 0, 0, 0, 0, 0, 0, 1, 0)
    w = DataFlashWriter()
    for type_id, name, fmt, columns in COPTER_FORMATS:
        w.fmt(type_id, name, fmt, columns)
    for time_us, _, name, values in sorted(events, key=lambda e: (e[0], e[1])):
        w.msg(name, time_us, *values)
    return w.bytes()
