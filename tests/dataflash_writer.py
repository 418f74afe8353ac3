"""A minimal ArduPilot DataFlash (.bin) encoder for test fixtures: FMT messages, then data
messages with the 0xA3 0x95 head. pymavlink reads these logs but has no writer."""

from __future__ import annotations

import struct

# DataFlash format characters -> struct codes (the subset the fixtures use).
_CODES = {"Q": "Q", "B": "B", "f": "f", "h": "h", "H": "H", "i": "i", "I": "I", "L": "i"}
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

    def msg(self, name: str, *values: float) -> None:
        type_id, fmt = self.types[name]
        self.out += HEAD + bytes([type_id])
        self.out += struct.pack("<" + "".join(_CODES[c] for c in fmt), *values)

    def bytes(self) -> bytes:
        return bytes(self.out)
