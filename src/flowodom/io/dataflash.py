"""ArduPilot DataFlash (.bin) records: each message type's records as one numpy structured
array, laid out by the log's own FMT definitions.

A DataFlash log is a run of fixed-size records (0xA3 0x95, a type byte, the packed fields);
FMT records give each type's length, field formats and names, and may come anywhere before a
type's first record. One compiled walk finds every record's offset; each type's records are
then cut out at once and viewed through its dtype. Values are pymavlink's (DFReader): the
format characters that carry a multiplier (c C e E: hundredths, L: 1e-7 degrees) are divided
by it; FMTU's multipliers describe units only and leave the values alone, as in pymavlink.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from .dataflash_walk import FMT_TYPE, lengths, walk

# Format characters -> numpy dtypes (little-endian), as pymavlink's FORMAT_TO_STRUCT.
DTYPES: dict[str, str | tuple[str, tuple[int, ...]]] = {
    "a": ("<i2", (32,)), "b": "i1", "B": "u1", "g": "<f2", "h": "<i2", "H": "<u2",
    "i": "<i4", "I": "<u4", "f": "<f4", "n": "S4", "N": "S16", "Z": "S64", "c": "<i2",
    "C": "<u2", "e": "<i4", "E": "<u4", "L": "<i4", "d": "<f8", "M": "i1", "q": "<i8",
    "Q": "<u8",
}  # fmt: skip
# pymavlink divides by these (1 / its multiplier) for the exactly rounded value.
DIVISORS = {"c": 100.0, "C": 100.0, "e": 100.0, "E": 100.0, "L": 1.0 / 1.0e-7}


@dataclass(frozen=True)
class Format:
    """One FMT definition: type id, name, record length (bytes, with the 3-byte header),
    format characters and column names; `at`: the byte offset of its FMT record."""

    type: int
    name: str
    length: int
    format: str
    columns: tuple[str, ...]
    at: int
    since: int = -1  # redefined with another layout at this byte offset: records after it

    def dtype(self) -> np.dtype[np.void] | None:
        """The records' layout after the header, or None when the definition does not make
        one (an unknown format character, a column count or length that disagree)."""
        if len(self.columns) != len(self.format) or len(set(self.columns)) != len(self.columns):
            return None
        try:
            dt = np.dtype([(c, DTYPES[f]) for c, f in zip(self.columns, self.format, strict=True)])
        except (KeyError, ValueError, TypeError):
            return None
        return dt if dt.itemsize == self.length - 3 else None


class DataFlash:
    """A DataFlash log's records, by message type. `problem` is what stopped the walk before
    the end (None, 'truncated' or a description with the byte offset), `end` where."""

    def __init__(self, data: bytes | NDArray[np.uint8]) -> None:
        buf = np.frombuffer(data, dtype=np.uint8)
        n, end, code = walk(buf, lengths(), np.empty(0, dtype=np.int64), False)
        offsets = np.empty(n, dtype=np.int64)
        walk(buf, lengths(), offsets, True)
        self.data, self.end, self.count = buf, int(end), int(n)
        self.problem = _problem(buf, int(end), int(code))
        kinds = buf[offsets + 2]
        order = np.argsort(kinds, kind="stable")  # a radix sort: keeps each type's file order
        bounds = np.searchsorted(kinds[order], np.arange(257))
        self._offsets = {
            k: offsets[order[bounds[k] : bounds[k + 1]]]
            for k in range(256)
            if bounds[k + 1] > bounds[k]
        }
        self.formats = self._read_formats()
        self.names = {f.name: f.type for f in self.formats.values()}

    def _read_formats(self) -> dict[int, Format]:
        fmt_dtype = np.dtype(
            [
                ("type", "u1"),
                ("length", "u1"),
                ("name", "S4"),
                ("format", "S16"),
                ("columns", "S64"),
            ]
        )
        out: dict[int, Format] = {}
        at = self._offsets.get(FMT_TYPE, np.empty(0, dtype=np.int64))
        for pos, r in zip(at, self._cut(at, fmt_dtype), strict=True):
            f = Format(
                int(r["type"]),
                _text(r["name"]),
                int(r["length"]),
                _text(r["format"]),
                tuple(c for c in _text(r["columns"]).split(",") if c),
                int(pos),
            )
            old = out.get(f.type)
            if old is not None and (old.length, old.format) != (f.length, f.format):
                f = replace(f, since=f.at)
            elif old is not None:
                f = replace(f, at=old.at, since=old.since)
            out[f.type] = f
        return out

    def _cut(self, offsets: NDArray[np.int64], dtype: np.dtype[np.void]) -> NDArray[np.void]:
        width = dtype.itemsize
        if len(offsets) == 0 or width == 0:
            return np.zeros(len(offsets), dtype=dtype)
        rows = np.lib.stride_tricks.sliding_window_view(self.data, width)[offsets + 3]
        return rows.view(dtype)[:, 0]

    def count_of(self, name: str) -> int:
        """How many records of message type `name` the log holds."""
        k = self.names.get(name)
        return 0 if k is None else len(self._since(k))

    def records(self, name: str, source: str = "") -> NDArray[np.void] | None:
        """Message type `name`'s records as one structured array in file order, the fields
        named by its FMT, those with a multiplier scaled as pymavlink scales them (float64);
        None when the log has none. A definition without a layout is an InputError."""
        k = self.names.get(name)
        if k is None or k not in self._offsets:
            return None
        fmt = self.formats[k]
        dt = fmt.dtype()
        if dt is None:
            raise InputError(
                source,
                f"corrupt DataFlash: FMT of {name} at byte offset {fmt.at} (format "
                f"'{fmt.format}', {len(fmt.columns)} columns) does not make {fmt.length - 3} "
                "bytes of fields",
            )
        raw = self._cut(self._since(k), dt)
        scaled = [c for c, f in zip(fmt.columns, fmt.format, strict=True) if f in DIVISORS]
        if not scaled:
            return raw
        out = raw.astype([(c, "<f8" if c in scaled else raw.dtype[c]) for c in fmt.columns])
        for c, f in zip(fmt.columns, fmt.format, strict=True):
            if f in DIVISORS:
                out[c] = raw[c] / DIVISORS[f]
        return out

    def times(self, name: str) -> NDArray[np.float64]:
        """Message type `name`'s time stamps (s on the vehicle's clock): TimeUS, else TimeMS;
        zeros for a type with neither (or without a layout)."""
        k = self.names[name]
        fmt, offs = self.formats[k], self._since(k)
        dt = fmt.dtype()
        for col, scale in (("TimeUS", 1e-6), ("TimeMS", 1e-3)):
            if dt is not None and col in fmt.columns and fmt.format[fmt.columns.index(col)] in "QI":
                field, skip = dt.fields[col][:2]  # type: ignore[index]
                cut = self._cut(
                    offs,
                    np.dtype(
                        {
                            "names": [col],
                            "formats": [field],
                            "offsets": [skip],
                            "itemsize": dt.itemsize,
                        }
                    ),
                )
                return cut[col].astype(np.float64) * scale
        return np.zeros(len(offs))

    def _since(self, k: int) -> NDArray[np.int64]:
        """Type k's records under its last definition (a type redefined with another layout
        has its earlier records dropped)."""
        offs = self._offsets.get(k, np.empty(0, dtype=np.int64))
        return offs[offs > self.formats[k].since] if self.formats[k].since >= 0 else offs


def _text(b: bytes) -> str:
    return b.split(b"\0", 1)[0].decode("utf-8", "replace")


def _problem(buf: NDArray[np.uint8], end: int, code: int) -> str | None:
    if code == 0:
        return None
    if code == 1:
        return "truncated"
    if code == 2:
        return f"no message header 0xA3 0x95 at byte offset {end}"
    if code == 3:
        return f"message type {buf[end + 2]} at byte offset {end} has no FMT definition"
    return f"FMT at byte offset {end} gives type {buf[end + 3]} length {buf[end + 4]}"
