"""ROS 1 bags, ROS 2 bags and MCAP (through rosbags): reader into a `Recording`, and the
trajectory writer (nav_msgs/Odometry with covariance, for Foxglove and rviz).

Message stamps come from the header (bag receive time only when a header stamp is zero).
ROS frames are already the project's (REP-103: body x forward, y left, z up; world ENU), so
only quaternion order changes at this boundary (ROS x, y, z, w -> qw, qx, qy, qz).
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..atomic import atomic_path, reported
from ..errors import FlowodomError, InputError, describe
from ..log import FlowStream, ImuStream, OrientationStream, ReferenceStream, WheelStream
from ..trajectory import Trajectory
from .recording import (
    Channel,
    ReadOptions,
    Recording,
    Truncation,
    check_truncation,
    fill_height,
    geodetic_to_enu,
    increasing,
    mount_meta,
    origin,
)
from .ros1_salvage import SalvagedBag, index_missing
from .ros_fields import STAMP, Field, columns, diagonal, quat, vec

Array = NDArray[np.float64]

IMU = "sensor_msgs/msg/Imu"
ODOM = "nav_msgs/msg/Odometry"
TWIST = "geometry_msgs/msg/TwistStamped"
TWIST_COV = "geometry_msgs/msg/TwistWithCovarianceStamped"
RANGE = "sensor_msgs/msg/Range"
NAVSAT = "sensor_msgs/msg/NavSatFix"
POSE = "geometry_msgs/msg/PoseStamped"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
TF = "tf2_msgs/msg/TFMessage"

# Which message types each stream accepts, in order of preference for the default choice.
ACCEPTS: dict[str, tuple[str, ...]] = {
    "imu": (IMU,),
    "flow": (TWIST, TWIST_COV, ODOM),
    "height": (RANGE,),
    "wheels": (ODOM, TWIST, TWIST_COV),
    "reference": (POSE, POSE_COV, ODOM, NAVSAT),
}
# An Odometry topic with one of these in its name is a wheel controller's (diff_drive_controller,
# ros_control's *_velocity_controller, ...): wheel odometry, the trusted speed.
_WHEELS = re.compile(r"wheel|controller|diff_drive|encoder|^/?odom$", re.IGNORECASE)
# An Odometry topic with one of these in its name is a ground truth, not a velocity source.
_TRUTH = re.compile(r"ground_?truth|\bgt\b|mocap|vicon|optitrack|truth", re.IGNORECASE)

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROS1_MAGIC = b"#ROSBAG V2.0\n"


def _vec(v: Any) -> tuple[float, float, float]:
    return (float(v.x), float(v.y), float(v.z))


def _frame(msg: Any, msgtype: str) -> str:
    """The frame a velocity is expressed in: Odometry twists are in child_frame_id."""
    return str(msg.child_frame_id if msgtype == ODOM else msg.header.frame_id)


@dataclass
class _Rows:
    """One topic's samples: stamps (s), value columns, message indices, and its frame."""

    t: Array
    values: Array
    index: NDArray[np.int64]
    frame: str = ""


def sniff(path: Path) -> str | None:
    """'ros1', 'mcap', 'ros2' (a rosbag2 directory or .db3) or None."""
    if path.is_dir():
        return "ros2" if (path / "metadata.yaml").exists() else None
    with path.open("rb") as f:
        head = f.read(13)
    if head.startswith(ROS1_MAGIC):
        return "ros1"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(b"SQLite format") and path.suffix == ".db3":
        return "ros2"
    return None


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
    kind = sniff(p) if p.exists() else None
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
    for key in ("imu", "reference", "wheels", "flow", "height"):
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
    streams: dict[str, _Rows] = {}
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
        frame = _frame(first, msgtype) if msgtype in (TWIST, TWIST_COV, ODOM, IMU) else ""
        streams[topic] = _Rows(t, _post(msgtype, cols[:, 2:]), np.arange(len(t)), frame)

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
    _build(rec, streams, chosen, topics, tf_edges, tf_source, opts)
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
    }[role]


def _chain(
    edges: dict[str, tuple[str, Rotation, Array]], base: str, frame: str
) -> tuple[Rotation, Array] | None:
    """(rotation, translation) of `frame` in `base` from static transforms, or None."""
    rot, pos = Rotation.identity(), np.zeros(3)
    f = frame
    for _ in range(len(edges) + 1):
        if f == base:
            return rot, pos
        if f not in edges:
            return None
        parent, r, p = edges[f]
        rot, pos = r * rot, r.apply(pos) + p
        f = parent
    return None


def _build(
    rec: Recording,
    rows: dict[str, _Rows],
    chosen: dict[str, str | None],
    topics: dict[str, str],
    tf_edges: dict[str, tuple[str, Rotation, Array]],
    tf_source: dict[str, str],
    opts: ReadOptions,
) -> None:
    src, notes = rec.source, rec.notes
    base = opts.topic("base_frame")

    def take(key: str) -> tuple[Array, Array, NDArray[np.int64], str, str] | None:
        topic = chosen[key]
        if topic is None or topic not in rows:
            return None
        r = rows[topic]
        keep = increasing(r.t, notes, topic)
        return r.t[keep], r.values[keep], r.index[keep], topic, r.frame

    if got := take("imu"):
        t, v, idx, topic, frame = got
        gyro, accel = v[:, :3], v[:, 3:6]
        mount = _chain(tf_edges, base, frame) if frame and frame != base else None
        rot = Rotation.identity()
        if mount is not None and mount[0].magnitude() > 1e-12:
            rot = mount[0]
            gyro, accel = rot.apply(gyro), rot.apply(accel)
            notes.append(f"{topic}: rotated from {frame} into {base} by {tf_source[frame]}")
        elif mount is None and frame and frame != base:
            notes.append(
                f"{topic}: no static transform from {frame} to {base}: its axes are taken as "
                "the body's (else [imu] mount_rpy_deg or [frames] static)"
            )
        rec.imu = ImuStream(t, gyro, accel, origin(src, f"{topic} message", idx))
        rec.orientation = _orientation(t, v[:, 6:10], v[:, 10:13], rot, src, topic, idx, notes)

    if got := take("flow"):
        t, v, idx, topic, frame = got
        height = None
        if h := take("height"):
            height = fill_height(t, h[0], h[1][:, 0], notes, h[3])
        elif topics[topic] == ODOM:  # its pose z
            height = fill_height(t, t, v[:, 3], notes, f"{topic} pose.z")
        if height is None:
            height = np.ones(len(t))
            notes.append(f"{topic}: no height source: height set to 1 m (metric flow ignores it)")
        rec.flow = FlowStream(
            t,
            v[:, :2],
            height,
            np.full(len(t), np.nan),
            "metric",
            origin(src, f"{topic} message", idx),
        )
        if frame and frame != base and (mount := _chain(tf_edges, base, frame)) is not None:
            rec.meta.update(mount_meta(*mount))
            notes.append(f"{topic}: flow mounting {frame} in {base} from {tf_source[frame]}")
        if topics[topic] in (ODOM, TWIST_COV):
            _speed_noise(rec, v[:, -1], t, topic)
        if topics[topic] == ODOM and _WHEELS.search(topic):
            # Wheel odometry as the speed: the trusted speed itself, nothing to calibrate.
            rec.meta.setdefault("speed", {})["scale"] = "none"
            rec.why["speed.scale"] = (
                f"{topic} is a wheel controller's odometry (by its name): its speed is the "
                "trusted one, with no flow scale to calibrate"
            )
            notes.append(f"{topic}: wheel odometry, the speed source ([speed] scale = none)")

    if got := take("wheels"):
        t, v, idx, topic, _ = got
        rec.wheels = WheelStream(
            t,
            v[:, :1],
            (topic.strip("/").replace("/", "_") or "odom",),
            origin(src, f"{topic} message", idx),
        )

    if got := take("reference"):
        t, v, idx, topic, _ = got
        o = origin(src, f"{topic} message", idx)
        if topics[topic] == NAVSAT:
            ok = np.isfinite(v[:, :3]).all(axis=1)
            if not ok.all():
                notes.append(f"{topic}: {int((~ok).sum())} fixes without a valid fix dropped")
            if ok.any():
                pos, geo = geodetic_to_enu(v[ok, :3])
                o = origin(src, f"{topic} message", idx[ok])
                rec.reference = ReferenceStream(t[ok], pos, None, geo, o)
                _reference_noise(rec, v[ok, 3:6], topic, "position_covariance")
        else:
            orient: Array | None = v[:, 3:7]
            if not np.all(np.abs(np.linalg.norm(v[:, 3:7], axis=1) - 1.0) < 1e-2):
                notes.append(f"{topic}: orientation not a unit quaternion: position only")
                orient = None
            rec.reference = ReferenceStream(t, v[:, :3], orient, None, o)
            if v.shape[1] > 7:
                _reference_noise(rec, v[:, 7:10], topic, "pose covariance")


def _reference_noise(rec: Recording, var: Array, topic: str, what: str) -> None:
    """`[reference] sigma_xy_m, sigma_z_m` from the messages' position variances (east, north,
    up; m^2), the median over the messages that report one: evaluation adds it to the
    bounds. A key the user sets wins (it is only a default in the log's meta)."""
    ok = (var > 0.0).all(axis=1) & np.isfinite(var).all(axis=1)
    if not ok.any():
        return
    xy = float(np.sqrt(np.median(0.5 * (var[ok, 0] + var[ok, 1]))))
    z = float(np.sqrt(np.median(var[ok, 2])))
    rec.meta.setdefault("reference", {}).update(sigma_xy_m=xy, sigma_z_m=z)
    why = f"the median of {topic}'s {what} over {int(ok.sum())} messages"
    rec.why.update({"reference.sigma_xy_m": why, "reference.sigma_z_m": why})


def _speed_noise(rec: Recording, var: Array, t: Array, topic: str) -> None:
    """`[noise] speed_density` from a twist's forward-speed variance (m^2/s^2) at its rate: a
    density d averaged over one interval dt has variance d^2 / dt."""
    ok = (var > 0.0) & np.isfinite(var)
    if not ok.any() or len(t) < 2:
        return
    dt = float(np.median(np.diff(t)))
    density = float(np.sqrt(np.median(var[ok]) * dt))
    rec.meta.setdefault("noise", {})["speed_density"] = density
    rec.why["noise.speed_density"] = (
        f"{topic}'s twist covariance (median speed variance over one {dt:.3g} s interval)"
    )


def _orientation(
    t: Array,
    q: Array,
    var: Array,
    mount: Rotation,
    src: str,
    topic: str,
    idx: NDArray[np.int64],
    notes: list[str],
) -> OrientationStream | None:
    """The IMU's own orientation (REP-145: the IMU frame in ENU), as the body's: None when
    the messages say they have none (covariance -1) or their quaternions are not unit ones."""
    ok = (var[:, 0] != -1.0) & (np.abs(np.linalg.norm(q, axis=1) - 1.0) < 1e-2)
    if not ok.any():
        return None
    if not ok.all():
        notes.append(f"{topic}: orientation in {int(ok.sum())} of {len(ok)} messages only")
    body = Rotation.from_quat(q[ok], scalar_first=True) * mount.inv()
    sigma = np.where(var[ok] > 0.0, np.sqrt(np.abs(var[ok])), np.nan)
    o = origin(src, f"{topic} message", idx[ok])
    return OrientationStream(t[ok], body.as_quat(scalar_first=True), sigma, o)


# ---- writing ----------------------------------------------------------------------------------


def write_trajectory_bag(
    traj: Trajectory,
    path: str | Path,
    fmt: str,
    *,
    topic: str = "/flowodom/odometry",
    frame_id: str = "odom",
    child_frame_id: str = "base_link",
    twist_var: tuple[float, float] = (0.0, 0.0),
) -> None:
    """Write the trajectory as nav_msgs/Odometry messages (one per pose), atomically.

    fmt: 'ros1' (a .bag file), 'mcap' (one .mcap file, ROS 2 profile) or 'ros2' (a rosbag2
    directory, sqlite3). Pose covariance is `traj.cov` (rows x, y, z, roll, pitch, yaw: the
    ROS layout); twist holds speed along body x and the yaw rate, with variances `twist_var`
    (speed m^2/s^2, yaw rate rad^2/s^2), zero when not given.
    """
    from rosbags.typesys import Stores, get_typestore

    if fmt not in ("ros1", "ros2", "mcap"):
        raise ValueError(f"unknown bag format {fmt!r}")
    store = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    msgs = list(_odometry_messages(traj, store, frame_id, child_frame_id, twist_var))
    target = Path(path)
    with reported(target):
        target.parent.mkdir(parents=True, exist_ok=True)
        tmpdir = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        if fmt == "ros1":
            from rosbags.rosbag1 import Writer as Writer1

            out = tmpdir / "out.bag"
            with Writer1(out) as w:
                conn = w.add_connection(topic, ODOM, typestore=store)
                for ns, m in msgs:
                    w.write(conn, ns, store.serialize_ros1(m, ODOM))
        else:
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Writer2

            plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
            out = tmpdir / "bag"
            with Writer2(out, version=9, storage_plugin=plugin) as w:
                conn = w.add_connection(topic, ODOM, typestore=store)
                for ns, m in msgs:
                    w.write(conn, ns, store.serialize_cdr(m, ODOM))
            if fmt == "mcap":
                out = out / "bag.mcap"
        if out.is_dir():
            if target.exists():
                # Only an earlier rosbag2 output is replaced; never some other directory.
                if not (target.is_dir() and (target / "metadata.yaml").exists()):
                    raise InputError(str(target), "exists and is not a rosbag2 directory")
                os.replace(target, tmpdir / "old")
            os.replace(out, target)
        else:
            with atomic_path(target) as tmp:
                os.replace(out, tmp)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)


def _odometry_messages(
    traj: Trajectory, store: Any, frame_id: str, child: str, twist_var: tuple[float, float]
) -> Iterable[tuple[int, Any]]:
    T = store.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Odometry, Pose, Point = T[ODOM], T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"]
    Quat, PoseCov = T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/PoseWithCovariance"]
    Twist, TwistCov = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/TwistWithCovariance"]
    Vec = T["geometry_msgs/msg/Vector3"]
    ros1 = "seq" in Header.__dataclass_fields__
    cov = np.ascontiguousarray(traj.cov.reshape(len(traj), 36))
    yaw = np.unwrap(traj.yaw)
    rate = (np.gradient(yaw, traj.t) if len(traj) > 1 else np.zeros(len(traj))).tolist()
    tcov = np.zeros(36)
    tcov[0], tcov[35] = twist_var
    # Plain Python numbers: the message classes are built once per pose, so numpy scalar
    # indexing would dominate the writer's time.
    ns_all = np.round(traj.t * 1e9).astype(np.int64).tolist()
    pos, quat, speed = traj.position.tolist(), traj.quat_wxyz.tolist(), traj.speed.tolist()
    for k, ns in enumerate(ns_all):
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        hdr = (
            Header(seq=k, stamp=stamp, frame_id=frame_id)
            if ros1
            else Header(stamp=stamp, frame_id=frame_id)
        )
        px, py, pz = pos[k]
        qw, qx, qy, qz = quat[k]
        yield (
            ns,
            Odometry(
                header=hdr,
                child_frame_id=child,
                pose=PoseCov(
                    pose=Pose(
                        position=Point(x=px, y=py, z=pz), orientation=Quat(x=qx, y=qy, z=qz, w=qw)
                    ),
                    covariance=cov[k],
                ),
                twist=TwistCov(
                    twist=Twist(
                        linear=Vec(x=speed[k], y=0.0, z=0.0),
                        angular=Vec(x=0.0, y=0.0, z=rate[k]),
                    ),
                    covariance=tcov,
                ),
            ),
        )
