"""A minimal PX4 ULog encoder for test fixtures (the ULog file format spec: header, flag bits,
formats, parameters, subscriptions, data messages). pyulog itself has no writer."""

from __future__ import annotations

import struct
from collections.abc import Sequence

_CODES = {
    "uint64_t": "Q",
    "int64_t": "q",
    "uint32_t": "I",
    "int32_t": "i",
    "uint16_t": "H",
    "int16_t": "h",
    "uint8_t": "B",
    "int8_t": "b",
    "float": "f",
    "double": "d",
    "bool": "?",
}


# The PX4 message layouts the reader tests write (field type, name).
SENSOR_COMBINED = [
    ("uint64_t", "timestamp"),
    ("float[3]", "gyro_rad"),
    ("uint32_t", "gyro_integral_dt"),
    ("int32_t", "accelerometer_timestamp_relative"),
    ("float[3]", "accelerometer_m_s2"),
]
SENSOR_OPTICAL_FLOW = [
    ("uint64_t", "timestamp"),
    ("uint64_t", "timestamp_sample"),
    ("uint32_t", "device_id"),
    ("float[2]", "pixel_flow"),
    ("float", "distance_m"),
    ("uint32_t", "integration_timespan_us"),
    ("uint8_t", "quality"),
]


def _msg(kind: bytes, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), kind[0]) + payload


class ULogWriter:
    """Build a ULog in memory: `fmt`, `param`, `add`, `data`, then `bytes()`."""

    def __init__(self, start_us: int = 0) -> None:
        self.out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", start_us))
        self.out += _msg(b"B", bytes(16) + bytes(24))  # no compat/incompat flags, no appendix
        self.fields: dict[str, list[tuple[str, int, str]]] = {}
        self.ids: dict[int, str] = {}

    def fmt(self, name: str, fields: Sequence[tuple[str, str]]) -> None:
        """Declare a message: fields as (type, name), type like 'float' or 'float[3]'."""
        parsed = []
        for ty, fname in fields:
            base, _, n = ty.partition("[")
            parsed.append((base, int(n.rstrip("]")) if n else 1, fname))
        self.fields[name] = parsed
        text = f"{name}:" + "".join(f"{ty} {fname};" for ty, fname in fields)
        self.out += _msg(b"F", text.encode())

    def param(self, key: str, value: float) -> None:
        k = f"float {key}".encode()
        self.out += _msg(b"P", bytes([len(k)]) + k + struct.pack("<f", value))

    def info(self, key: str, value: str) -> None:
        v = value.encode()
        k = f"char[{len(v)}] {key}".encode()
        self.out += _msg(b"I", bytes([len(k)]) + k + v)

    def add(self, name: str, multi_id: int = 0) -> int:
        msg_id = len(self.ids)
        self.ids[msg_id] = name
        self.out += _msg(b"A", struct.pack("<BH", multi_id, msg_id) + name.encode())
        return msg_id

    def data(self, msg_id: int, values: dict[str, float | Sequence[float]]) -> None:
        payload = bytearray(struct.pack("<H", msg_id))
        for base, n, fname in self.fields[self.ids[msg_id]]:
            v = values.get(fname, [0] * n if n > 1 else 0)
            seq = list(v) if n > 1 else [v]  # type: ignore[arg-type]
            payload += struct.pack("<" + _CODES[base] * n, *seq)
        self.out += _msg(b"D", bytes(payload))

    def bytes(self) -> bytes:
        return bytes(self.out)
