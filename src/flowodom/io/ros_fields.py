"""Numeric fields of many ROS messages at once.

Deserialising a bag message by message costs about 45 us each in rosbags, a minute for an hour
of 200 Hz IMU. The messages the readers use (Imu, Odometry, Twist..., Range, NavSatFix, Pose...)
have a fixed layout once their frame-id strings are fixed, so when every message on a topic has
the same length the fields sit at the same byte offsets in each. The offsets come from rosbags'
own serialiser: a template message is serialised with a field set to two byte patterns, and the
bytes that differ are that field. Rows are then cut out of all messages with numpy. The first and
last message are checked against a full deserialisation; any doubt falls back to one message at
a time.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
Field = tuple[str, str]  # attribute path, little-endian numpy dtype

# The message types the readers and the writer use.
IMU = "sensor_msgs/msg/Imu"
ODOM = "nav_msgs/msg/Odometry"
TWIST = "geometry_msgs/msg/TwistStamped"
TWIST_COV = "geometry_msgs/msg/TwistWithCovarianceStamped"
RANGE = "sensor_msgs/msg/Range"
NAVSAT = "sensor_msgs/msg/NavSatFix"
POSE = "geometry_msgs/msg/PoseStamped"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
TF = "tf2_msgs/msg/TFMessage"
MAGFIELD = "sensor_msgs/msg/MagneticField"

STAMP: tuple[Field, ...] = (("header.stamp.sec", "<u4"), ("header.stamp.nanosec", "<u4"))


def vec(path: str) -> tuple[Field, ...]:
    return tuple((f"{path}.{a}", "<f8") for a in "xyz")


def quat(path: str) -> tuple[Field, ...]:
    return tuple((f"{path}.{a}", "<f8") for a in "wxyz")


def diagonal(path: str, n: int, which: tuple[int, ...]) -> tuple[Field, ...]:
    """Elements `which` of the diagonal of the n x n row-major covariance array at path."""
    return tuple((f"{path}[{(n + 1) * i}]", "<f8") for i in which)


def get(msg: Any, path: str) -> Any:
    """The field at a dotted path; `name[i]` takes element i of an array field."""
    for name in path.split("."):
        name, _, index = name.partition("[")
        msg = getattr(msg, name)
        if index:
            msg = msg[int(index[:-1])]
    return msg


def _set(msg: Any, path: str, value: Any) -> None:
    head, _, last = path.rpartition(".")
    parent = get(msg, head) if head else msg
    name, _, index = last.partition("[")
    if index:
        getattr(parent, name)[int(index[:-1])] = value
    else:
        setattr(parent, name, value)


def _pattern(byte: int, dtype: str) -> Any:
    """A value whose every byte is `byte` (finite for floats of these patterns)."""
    dt = np.dtype(dtype)
    v = np.frombuffer(bytes([byte]) * dt.itemsize, dtype=dt)[0]
    return float(v) if dt.kind == "f" else int(v)


def offsets(
    template: Any, msgtype: str, fields: Sequence[Field], serialize: Callable[[Any, str], bytes]
) -> list[int] | None:
    """Byte offset of each field in the serialised message, or None if the layout is not
    fixed (a field moves other bytes, or is not where a plain value would be)."""
    out = []
    for path, dtype in fields:
        a, b = copy.deepcopy(template), copy.deepcopy(template)
        _set(a, path, _pattern(0x11, dtype))
        _set(b, path, _pattern(0x22, dtype))
        sa, sb = serialize(a, msgtype), serialize(b, msgtype)
        if len(sa) != len(sb):
            return None
        diff = np.flatnonzero(np.frombuffer(sa, np.uint8) != np.frombuffer(sb, np.uint8))
        size = np.dtype(dtype).itemsize
        if len(diff) != size or diff[-1] - diff[0] != size - 1:
            return None
        out.append(int(diff[0]))
    return out


def columns(
    raws: Sequence[bytes],
    msgtype: str,
    fields: Sequence[Field],
    deserialize: Callable[[bytes, str], Any],
    serialize: Callable[[Any, str], bytes],
    on_error: Callable[[int, Exception], Exception],
    cdr: bool,
) -> Array:
    """(N, len(fields)) float64 of the fields of every raw message (`cdr`: ROS 2 encoding,
    else ROS 1). `on_error(i, e)` makes the exception raised for a message i that does not
    deserialise."""

    def decode(i: int) -> Any:
        try:
            return deserialize(raws[i], msgtype)
        except Exception as e:  # rosbags raises several types for a damaged payload
            raise on_error(i, e) from None

    n = len(raws)
    first = decode(0)
    size = len(raws[0])
    # CDR payloads start with an encapsulation header, 0x00 0x01 for little-endian; ROS 1 is
    # always little-endian.
    little = not cdr or raws[0][:2] == b"\x00\x01"
    if little and n > 1 and all(len(r) == size for r in raws):
        offs = offsets(first, msgtype, fields, serialize)
        if offs is not None:
            buf = np.frombuffer(b"".join(raws), np.uint8).reshape(n, size)
            out = np.empty((n, len(fields)))
            for j, ((_, dtype), o) in enumerate(zip(fields, offs, strict=True)):
                width = np.dtype(dtype).itemsize
                out[:, j] = np.ascontiguousarray(buf[:, o : o + width]).view(dtype)[:, 0]
            last = decode(n - 1)
            if _row(first, fields) == out[0].tolist() and _row(last, fields) == out[-1].tolist():
                return out
    rows = [_row(first, fields)] + [_row(decode(i), fields) for i in range(1, n)]
    return np.asarray(rows, dtype=np.float64).reshape(n, len(fields))


def _row(msg: Any, fields: Sequence[Field]) -> list[float]:
    return [float(get(msg, path)) for path, _ in fields]
