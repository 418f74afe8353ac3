"""A small writer of Crazyflie uSD event logs (version 2) for reader tests."""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence
from pathlib import Path

EventDef = tuple[int, str, Sequence[tuple[str, str]]]  # id, name, (variable, struct char)


def usd_bytes(
    types: Sequence[EventDef], records: Sequence[tuple[int, int, Sequence[float]]]
) -> bytes:
    """The file: header, records (event id, time stamp in us, values), CRC32 trailer."""
    out = bytearray(struct.pack("<BHH", 0xBC, 2, len(types)))
    fmts = {}
    for eid, name, fields in types:
        out += struct.pack("<H", eid) + name.encode() + b"\0"
        out += struct.pack("<H", len(fields))
        for var, c in fields:
            out += f"{var}({c})".encode() + b"\0"
        fmts[eid] = "<" + "".join(c for _, c in fields)
    for eid, t_us, values in records:
        out += struct.pack("<HQ", eid, t_us) + struct.pack(fmts[eid], *values)
    out += struct.pack("<I", zlib.crc32(bytes(out)))
    return bytes(out)


FLOWDECK_TYPES: list[EventDef] = [
    (1, "estAcceleration", [("acc.x", "f"), ("acc.y", "f"), ("acc.z", "f")]),
    (4, "estFlow", [("motion.deltaX", "h"), ("motion.deltaY", "h")]),
    (5, "estGyroscope", [("gyro.x", "f"), ("gyro.y", "f"), ("gyro.z", "f")]),
    (6, "estPose", [(f"locSrv.{k}", "f") for k in ("x", "y", "z", "qx", "qy", "qz", "qw")]),
    (10, "estTOF", [("range.zrange", "H")]),
    (2, "estBarometer", [("baro.asl", "f")]),
]


def write_usd(path: Path, records: Sequence[tuple[int, int, Sequence[float]]]) -> Path:
    path.write_bytes(usd_bytes(FLOWDECK_TYPES, records))
    return path
