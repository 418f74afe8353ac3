"""ROS 1 bags, ROS 2 bags and MCAP (through rosbags): the reader into a `Recording` (the
trajectory writer is `bag_writer`).

Message stamps come from the header (bag receive time only when a header stamp is zero).
ROS frames are already the project's (REP-103: body x forward, y left, z up; world ENU), so
only quaternion order changes at this boundary (ROS x, y, z, w -> qw, qx, qy, qz).
"""

from __future__ import annotations

import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..errors import FlowodomError, InputError, describe
from .bag_streams import Rows, build_streams
from .formats import MCAP_MAGIC, sniff_bag
from .recording import (
    Channel,
    ReadOptions,
    Recording,
    Truncation,
    check_truncation,
    set_date,
)
from .ros1_salvage import SalvagedBag, index_missing
from .ros_fields import (
    IMU,
    MAGFIELD,
    NAVSAT,
    ODOM,
    POSE,
    POSE_COV,
    RANGE,
    STAMP,
    TF,
    TWIST,
    TWIST_COV,
    Field,
    columns,
    diagonal,
    quat,
    vec,
)

Array = NDArray[np.float64]


# Which message types each stream accepts, in order of preference for the default choice.
ACCEPTS: dict[str, tuple[str, ...]] = {
    "imu": (IMU,),
    "flow": (TWIST, TWIST_COV, ODOM),
    "height": (RANGE,),
    "wheels": (ODOM, TWIST, TWIST_COV),
    "reference": (POSE, POSE_COV, ODOM, NAVSAT),
    "mag": (MAGFIELD,),
}
# An Odometry topic with one of these in its name is a ground truth, not a velocity source.
_TRUTH = re.compile(r"ground_?truth|\bgt\b|mocap|vicon|optitrack|truth", re.IGNORECASE)


def _vec(v: Any) -> tuple[float, float, float]:
    return (float(v.x), float(v.y), float(v.z))


def _frame(msg: Any, msgtype: str) -> str:
    """The frame a velocity is expressed in: Odometry twists are in child_frame_id."""
    return str(msg.child_frame_id if msgtype == ODOM else msg.header.frame_id)


# ---- truncated files --------------------------------------------------------------------------


def _mcap_records(data: bytes, pos: int) -> tuple[int, int]:
    """Walk MCAP records from `pos`: (end of the last complete one, how many)."""
    n = 0
    while pos + 9 <= len(data):
        op = data[pos]
        end = pos + 9 + int.from_bytes(data[pos + 1 : pos + 9], "little")
        if end > len(data) or op == 0x00:
            break
        pos, n = end, n + 1
        if op == 0x02:  # footer: the file is complete
            break
    return pos, n


def _mcap_salvage(data: bytes) -> tuple[bytes, Truncation]:
    """The complete records of a cut-off MCAP file, closed with DataEnd and a summary-less
    footer so the MCAP reader scans it as a whole file. A chunk cut part-way still gives its
    complete inner records when they are not compressed (they are valid top-level records)."""
    readable, n = _mcap_records(data, len(MCAP_MAGIC))
    body, used, detail = data[:readable], readable, f"{n} complete MCAP records kept"
    h = readable + 9
    if readable + 9 <= len(data) and data[readable] == 0x06 and h + 32 <= len(data):
        # Chunk: start u64, end u64, uncompressed size u64, crc u32, compression string, u64.
        clen = int.from_bytes(data[h + 28 : h + 32], "little")
        start = h + 32 + clen + 8
        if clen == 0 and start <= len(data):
            used, inner = _mcap_records(data, start)
            body += data[start:used]
            detail += f", {inner} from the cut-off chunk"
    tail = b"\x0f" + (4).to_bytes(8, "little") + bytes(4)  # DataEnd, no CRC
    tail += b"\x02" + (20).to_bytes(8, "little") + bytes(20) + MCAP_MAGIC  # Footer
    return body + tail, Truncation(used, len(data), detail)


def _mcap_truncation(path: Path, tmp: Path) -> tuple[Truncation | None, Path]:
    """(None, path) for a complete MCAP file, else what was salvaged and a repaired copy."""
    size = path.stat().st_size
    with path.open("rb") as f:
        f.seek(max(0, size - 8))
        if f.read(8) == MCAP_MAGIC and size > 16:
            return None, path
    fixed, cut = _mcap_salvage(path.read_bytes())
    out = tmp / (path.stem + ".mcap")
    out.write_bytes(fixed)
    return cut, out


# ---- reading ----------------------------------------------------------------------------------


def read_rosbag(path: str | Path, opts: ReadOptions | None = None) -> Recording:
    """Read a ROS 1 bag, ROS 2 bag (directory or .db3) or MCAP file into a Recording."""
    from rosbags.highlevel import AnyReaderError

    opts = opts or ReadOptions()
    p = Path(path)
    src = str(p)
    kind = sniff_bag(p) if p.exists() else None
    if kind is None:
        raise InputError(src, "not a ROS 1 bag, ROS 2 bag or MCAP file (unrecognised header)")
    with tempfile.TemporaryDirectory(prefix="flowodom-bag-") as tmpdir:
        try:
            rec, cut = _open_and_read(p, Path(tmpdir), kind, opts)
        except FlowodomError:
            raise
        except AnyReaderError as e:
            raise InputError(src, f"cannot read {kind} bag: {describe(e)}") from None
        except Exception as e:
            # rosbags, sqlite, the decompressors, and message classes built from the bag's own
            # (perhaps damaged) definitions raise assorted types: all of it is a corrupt bag.
            raise InputError(src, f"corrupt {kind} bag: {describe(e)}") from None
    return _with_truncation(rec, cut)


def _open_and_read(
    p: Path, tmp: Path, kind: str, opts: ReadOptions
) -> tuple[Recording, Truncation | None]:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    src = str(p)
    if kind == "ros1" and p.is_file() and index_missing(p):
        salvaged = SalvagedBag(p.read_bytes())
        check_truncation(src, salvaged.truncation, opts)
        rec = _read(salvaged, src, opts, kind)
        rec.notes.append("ROS 1 bag without an index (not closed): read record by record")
        return rec, salvaged.truncation
    cut, bag = None, p
    if kind == "mcap":
        cut, bag = _mcap_truncation(p, tmp)
        check_truncation(src, cut, opts)
    elif p.is_file() and p.suffix != (".bag" if kind == "ros1" else ".db3"):
        # rosbags picks the format by file name; give it the name the content says.
        bag = tmp / (p.stem + (".bag" if kind == "ros1" else ".db3"))
        os.symlink(p.resolve(), bag)
    with AnyReader([bag], default_typestore=get_typestore(Stores.LATEST)) as reader:
        return _read(reader, src, opts, kind), cut


def _with_truncation(rec: Recording, cut: Truncation | None) -> Recording:
    rec.truncation = cut
    if cut is not None:
        rec.notes.append(cut.message())
    return rec


def _choose(
    key: str, topics: dict[str, str], counts: dict[str, int], opts: ReadOptions, src: str
) -> str | None:
    """The topic for stream `key`: the configured one (checked) or the best default."""
    want = opts.topic(key)
    accepts = ACCEPTS[key]
    if want == "-":
        return None
    if want:
        if want not in topics:
            raise InputError(
                src,
                f"topics.{key} = '{want}' is not in the bag (topics: {', '.join(sorted(topics))})",
            )
        if topics[want] not in accepts:
            raise InputError(
                src,
                f"topic {want} has type {topics[want]}, expected {' or '.join(accepts)} "
                f"for topics.{key}",
            )
        return want
    if key == "wheels":
        return None  # an Odometry is only taken as wheel odometry when configured
    for msgtype in accepts:
        names = [n for n, ty in topics.items() if ty == msgtype]
        if msgtype == ODOM:
            truth = [n for n in names if _TRUTH.search(n)]
            names = truth if key == "reference" else [n for n in names if n not in truth]
        if names:
            return max(names, key=lambda n: counts[n])
    return None


def _fields(msgtype: str, role: str) -> tuple[Field, ...]:
    """The numeric fields a stream takes from a message type, header stamp first; covariances
    as their diagonal elements (`_post` says which)."""
    if msgtype == IMU:
        own = quat("orientation") + diagonal("orientation_covariance", 3, (0, 1, 2))
        return STAMP + vec("angular_velocity") + vec("linear_acceleration") + own
    if msgtype == RANGE:
        return STAMP + (("range", "<f4"), ("min_range", "<f4"), ("max_range", "<f4"))
    if msgtype == MAGFIELD:
        return STAMP + vec("magnetic_field")
    if msgtype == NAVSAT:
        geo = (("latitude", "<f8"), ("longitude", "<f8"), ("altitude", "<f8"))
        cov = diagonal("position_covariance", 3, (0, 1, 2))
        return STAMP + geo + (("status.status", "<i1"),) + cov
    if role == "reference":
        pose = "pose" if msgtype == POSE else "pose.pose"
        cov = () if msgtype == POSE else diagonal("pose.covariance", 6, (0, 1, 2))
        return STAMP + vec(f"{pose}.position") + quat(f"{pose}.orientation") + cov
    linear = vec("twist.linear" if msgtype == TWIST else "twist.twist.linear")
    cov = () if msgtype == TWIST else diagonal("twist.covariance", 6, (0,))
    # An Odometry velocity source carries its altitude in pose z (the AR.Drone's does).
    z = (("pose.pose.position.z", "<f8"),) if msgtype == ODOM else ()
    return STAMP + linear + z + cov


def _read(reader: Any, src: str, opts: ReadOptions, kind: str) -> Recording:
    topics: dict[str, str] = {}
    counts: dict[str, int] = {}
    for c in reader.connections:
        topics[c.topic] = c.msgtype
        counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
    chosen: dict[str, str | None] = {}
    for key in ("imu", "reference", "wheels", "flow", "height", "mag"):
        pick = _choose(key, topics, counts, opts, src)
        # One Odometry topic is either the velocity source or the reference, not both by default.
        if key == "flow" and pick is not None and pick in chosen.values() and not opts.topic(key):
            pick = None
        chosen[key] = pick
    role = {t: k for k, t in chosen.items() if t}
    tf_topic = opts.topic("tf_static")

    raws: dict[str, list[bytes]] = {t: [] for t in role}
    bag_times: dict[str, list[int]] = {t: [] for t in topics}
    tf_edges: dict[str, tuple[str, Rotation, Array]] = {}
    for conn, bag_ns, raw in _messages(reader, src, kind):
        topic = conn.topic
        bag_times[topic].append(bag_ns)
        if topic in raws:
            raws[topic].append(bytes(raw))
        elif topic == tf_topic and conn.msgtype == TF:
            msg = _decode(reader, raw, conn.msgtype, src, topic, len(bag_times[topic]) - 1)
            for tr in msg.transforms:
                q = tr.transform.rotation
                tf_edges[str(tr.child_frame_id)] = (
                    str(tr.header.frame_id),
                    Rotation.from_quat([q.x, q.y, q.z, q.w]),
                    np.array(_vec(tr.transform.translation)),
                )

    # The configuration's transforms win over the bag's (a launch file's, not recorded).
    from_config = opts.static_edges()
    tf_edges.update(from_config)
    tf_source = {
        child: "[frames] static" if child in from_config else tf_topic for child in tf_edges
    }
    streams: dict[str, Rows] = {}
    span = {t: (min(v) * 1e-9, max(v) * 1e-9) for t, v in bag_times.items() if v}
    store = reader.typestore
    serialize = store.serialize_ros1 if kind == "ros1" else store.serialize_cdr
    for topic, msgs in raws.items():
        if not msgs:
            continue
        msgtype = topics[topic]

        def error(i: int, e: Exception, topic: str = topic, msgtype: str = msgtype) -> Exception:
            return _decode_error(src, msgtype, topic, i, e)

        cols = columns(
            msgs,
            msgtype,
            _fields(msgtype, role[topic]),
            reader.deserialize,
            serialize,
            error,
            kind != "ros1",
        )
        stamp_ns = cols[:, 0].astype(np.int64) * 1_000_000_000 + cols[:, 1].astype(np.int64)
        t = np.where(stamp_ns != 0, stamp_ns, np.asarray(bag_times[topic])) * 1e-9
        span[topic] = (float(t.min()), float(t.max()))
        first = reader.deserialize(msgs[0], msgtype)
        framed = (TWIST, TWIST_COV, ODOM, IMU, MAGFIELD)
        frame = _frame(first, msgtype) if msgtype in framed else ""
        streams[topic] = Rows(t, _post(msgtype, cols[:, 2:]), np.arange(len(t)), frame)

    fmt = {"ros1": "ROS 1 bag", "ros2": "ROS 2 bag", "mcap": "MCAP"}[kind]
    rec = Recording(src, fmt, [])
    rec.expected = {k: " or ".join(ACCEPTS[k]) + " topic" for k in ("imu", "flow")}
    for topic in sorted(topics):
        t0, t1 = span.get(topic, (0.0, 0.0))
        maps = (
            "mounting (static transforms)"
            if topic == tf_topic
            else _describe(role.get(topic), topics[topic])
        )
        rec.channels.append(Channel(topic, topics[topic], len(bag_times[topic]), t0, t1, maps))
    build_streams(rec, streams, chosen, topics, tf_edges, tf_source, opts)
    if rec.imu is not None:
        set_date(rec, float(rec.imu.t[0]), "the IMU's header stamps (UNIX time)")
    return rec


def _messages(reader: Any, src: str, kind: str) -> Iterator[tuple[Any, int, bytes]]:
    """The reader's messages; damage found on the way is an InputError saying how many
    messages came before it."""
    it = iter(reader.messages())
    n = 0
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except Exception as e:  # rosbags raises assorted types on a damaged chunk or index
            raise InputError(src, f"corrupt {kind} bag after {n} messages: {describe(e)}") from None
        n += 1
        yield item


def _decode(reader: Any, raw: bytes, msgtype: str, src: str, topic: str, i: int) -> Any:
    try:
        return reader.deserialize(raw, msgtype)
    except Exception as e:  # rosbags raises several types for a damaged payload
        raise _decode_error(src, msgtype, topic, i, e) from None


def _decode_error(src: str, msgtype: str, topic: str, i: int, e: Exception) -> InputError:
    return InputError(
        src, f"cannot decode as {msgtype}: {describe(e)}", row=i, row_name=f"{topic} message"
    )


def _post(msgtype: str, v: Array) -> Array:
    """Invalid readings to NaN: a range outside its limits, a fix with status < 0 (its lat,
    lon, alt; then its position variances, east north up, kept)."""
    if msgtype == RANGE:
        ok = (v[:, 1] <= v[:, 0]) & (v[:, 0] <= v[:, 2])
        return np.where(ok, v[:, 0], np.nan)[:, None]
    if msgtype == NAVSAT:
        return np.column_stack([np.where(v[:, 3:4] >= 0, v[:, :3], np.nan), v[:, 4:7]])
    return v


def _describe(role: str | None, msgtype: str) -> str:
    if role is None:
        return "-"
    return {
        "imu": "imu (gyro rad/s, accel m/s^2)",
        "flow": "flow, metric (body-frame twist linear x, y m/s)",
        "height": "flow height (range m)",
        "wheels": "wheels (forward speed m/s)",
        "reference": "reference (ENU about the first fix)" if msgtype == NAVSAT else "reference",
        "mag": "magnetometer (T -> uT)",
    }[role]
