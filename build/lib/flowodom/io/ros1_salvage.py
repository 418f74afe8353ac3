"""Reading a ROS 1 bag whose index was never written: a recording cut off by a power loss, or
a `.bag.active` file. rosbags needs the index at the end of the file, so this walks the
records from the start instead (ROS bag format 2.0: records of header fields and data; chunks
of connection and message records, optionally bz2 or lz4 compressed) and keeps every complete
message before the damage. It offers the few reader methods `rosbag._read` uses.
"""

from __future__ import annotations

import bz2
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .recording import Truncation

MAGIC = b"#ROSBAG V2.0\n"
OP_MSG, OP_HEADER, OP_CHUNK, OP_CONN = 0x02, 0x03, 0x05, 0x07

Record = tuple[int, dict[str, bytes], bytes]  # byte offset, header fields, data


def _u32(b: bytes, pos: int) -> int:
    return int.from_bytes(b[pos : pos + 4], "little")


def _fields(buf: bytes) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    pos = 0
    while pos + 4 <= len(buf):
        n = _u32(buf, pos)
        name, _, value = buf[pos + 4 : pos + 4 + n].partition(b"=")
        out[name.decode("latin-1")] = value
        pos += 4 + n
    return out


def _records(data: bytes, pos: int, where: str = "") -> tuple[list[Record], int]:
    """The complete records from `pos` on, and where the last one ends. A record without an
    `op` field is corrupt: ValueError naming its byte offset (`where`: inside which chunk)."""
    out: list[Record] = []
    while pos + 4 <= len(data):
        h_end = pos + 4 + _u32(data, pos)
        if h_end + 4 > len(data):
            break
        end = h_end + 4 + _u32(data, h_end)
        if end > len(data):
            break
        h = _fields(data[pos + 4 : h_end])
        if len(h.get("op", b"")) != 1:
            raise ValueError(f"record at byte offset {pos}{where} has no op field")
        out.append((pos, h, data[h_end + 4 : end]))
        pos = end
    return out, pos


def index_missing(path: Path) -> bool:
    """True when the bag header's index position is unset or past the end of the file."""
    with path.open("rb") as f:
        head = f.read(1 << 16)
    start = len(MAGIC)
    end = start + 4 + _u32(head, start)
    if end > len(head):
        return True
    h = _fields(head[start + 4 : end])
    if h.get("op") != bytes([OP_HEADER]):
        return True
    index_pos = int.from_bytes(h.get("index_pos", b""), "little")
    return index_pos == 0 or index_pos >= path.stat().st_size


@dataclass
class Conn:
    """The parts of a rosbags Connection that the reader uses."""

    id: int
    topic: str
    msgtype: str
    msgdef: str
    msgcount: int = 0


class SalvagedBag:
    """Connections and messages recovered from an unindexed ROS 1 bag."""

    def __init__(self, data: bytes) -> None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
        from rosbags.typesys.msg import normalize_msgtype

        self.conns: dict[int, Conn] = {}
        self.msgs: list[tuple[int, int, bytes]] = []
        recs, end = _records(data, len(MAGIC))
        if not recs or recs[0][1]["op"][0] != OP_HEADER:
            raise ValueError(f"no bag header record at byte offset {len(MAGIC)}")
        chunks = 0
        for rec in recs:
            pos, h, body = rec
            if h["op"][0] == OP_CHUNK:
                inner, _ = _records(_decompress(h, body), 0, f" in the chunk at {pos}")
                self._take(inner, normalize_msgtype)
                chunks += 1
            else:
                self._take([rec], normalize_msgtype)
        used, partial = end, 0
        if end < len(data):
            # A chunk cut part-way: its complete inner records count when not compressed.
            h_end = end + 4 + _u32(data, end)
            if h_end + 4 <= len(data):
                h = _fields(data[end + 4 : h_end])
                if h.get("op") == bytes([OP_CHUNK]) and h.get("compression") == b"none":
                    inner, stop = _records(data[h_end + 4 :], 0, f" in the chunk at {end}")
                    partial = self._take(inner, normalize_msgtype)
                    used = h_end + 4 + stop
        self.truncation = (
            Truncation(
                used,
                len(data),
                f"{len(self.msgs)} messages kept from {chunks} complete chunks"
                + (f" and {partial} from the cut-off one" if partial else ""),
            )
            if used < len(data)
            else None
        )
        self.typestore = get_typestore(Stores.EMPTY)
        types: dict[str, Any] = {}
        for c in self.conns.values():
            types.update(get_types_from_msg(c.msgdef, c.msgtype))
        self.typestore.register(types)
        for cid, _, _ in self.msgs:
            self.conns[cid].msgcount += 1
        self.connections = [c for c in self.conns.values() if c.msgcount]

    def _take(self, recs: list[Record], normalize: Any) -> int:
        n = 0
        for _, h, body in recs:
            op = h["op"][0]
            if op == OP_CONN:
                cid = _u32(h["conn"], 0)
                d = _fields(body)
                self.conns[cid] = Conn(
                    cid,
                    h["topic"].decode(),
                    normalize(d["type"].decode()),
                    d.get("message_definition", b"").decode(),
                )
            elif op == OP_MSG:
                t = h["time"]
                ns = _u32(t, 0) * 1_000_000_000 + _u32(t, 4)
                self.msgs.append((_u32(h["conn"], 0), ns, body))
                n += 1
        return n

    def messages(self) -> Iterator[tuple[Conn, int, bytes]]:
        """(connection, bag time ns, raw message) in file order."""
        for cid, ns, raw in self.msgs:
            yield self.conns[cid], ns, raw

    def deserialize(self, raw: bytes, msgtype: str) -> Any:
        return self.typestore.deserialize_ros1(raw, msgtype)


def _decompress(h: dict[str, bytes], body: bytes) -> bytes:
    comp = h.get("compression", b"none")
    if comp == b"bz2":
        return bz2.decompress(body)
    if comp == b"lz4":
        from lz4.frame import decompress  # rosbags' own dependency for lz4 bags

        return bytes(decompress(body))
    return body
