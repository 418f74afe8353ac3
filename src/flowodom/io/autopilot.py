"""An autopilot log's message types into a `Recording`: shared by the MAVLink tlog and the
ArduPilot DataFlash readers, which differ in how they decode messages, not in what a stream
takes from them.

Values arrive in the autopilot's FRD / NED axes and leave in FLU / ENU; flow stays in the
sensor's FRD axes with the mounting roll 180 deg in meta (docs/readers.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..log import FlowStream, ImuStream, OrientationStream, ReferenceStream, WheelStream
from .mavlink_messages import attitude_quats, flow_time, wheel_speeds
from .recording import (
    FRD_SENSOR_MOUNT_RPY_DEG,
    Channel,
    ReadOptions,
    Recording,
    Truncation,
    fill_height,
    frd_to_flu,
    geodetic_to_enu,
    increasing,
    multirotor_setup,
    origin,
    quat_ned_frd_to_enu_flu,
    rotations,
)

Array = NDArray[np.float64]
Rows = tuple[Array, Array, NDArray[np.int64]]


@dataclass
class Messages:
    """What an autopilot log holds per message type: every record's count and time span, and
    for the types a stream may take, the rows with a value: time (s), values (N, k) in the
    layout of `mavlink_messages.message_values`, each row's index among its type's records."""

    count: dict[str, int] = field(default_factory=dict)
    span: dict[str, tuple[float, float]] = field(default_factory=dict)
    rows: dict[str, Rows] = field(default_factory=dict)


@dataclass(frozen=True)
class Families:
    """The message types each stream accepts, in order of preference for the default choice."""

    imu: tuple[str, ...]
    flow: tuple[str, ...]
    height: tuple[str, ...]
    reference: tuple[str, ...]
    wheels: tuple[str, ...]
    orientation: tuple[str, ...]


def pick(
    key: str, have: dict[str, int], order: tuple[str, ...], opts: ReadOptions, src: str
) -> str | None:
    """The message type stream `key` takes: `[topics]`'s choice, else the first of `order`
    with rows; '-' and a missing default give None."""
    want = opts.topic(key)
    if want == "-":
        return None
    if want:
        if want not in order:
            raise InputError(src, f"topics.{key} = '{want}': expected one of {', '.join(order)}")
        if not have.get(want):
            raise InputError(
                src, f"topics.{key} = '{want}' is not in the log (has: {', '.join(sorted(have))})"
            )
        return want
    return next((n for n in order if have.get(n)), None)


def assemble(
    src: str,
    fmt: str,
    msgs: Messages,
    opts: ReadOptions,
    cut: Truncation | None,
    families: Families,
    multirotor: str | None = None,
) -> Recording:
    """The Recording of a log's messages. `multirotor`: what says the vehicle is one (a
    note), which gives the multirotor setup (`recording.multirotor_setup`)."""
    have = {n: len(r[0]) for n, r in msgs.rows.items()}
    chosen = {
        key: pick(key, have, getattr(families, key), opts, src)
        for key in ("imu", "flow", "height", "reference", "wheels", "orientation")
    }
    rec = Recording(src, fmt, [], truncation=cut)
    rec.expected = {"imu": " or ".join(families.imu), "flow": " or ".join(families.flow)}
    if cut is not None:
        rec.notes.append(cut.message())
    role = {v: k for k, v in chosen.items() if v}
    kind = "MAVLink" if fmt.startswith("MAV") else "DataFlash"
    for name in sorted(msgs.count):
        t0, t1 = msgs.span[name]
        rec.channels.append(
            Channel(name, kind, msgs.count[name], t0, t1, _describe(role.get(name), name))
        )
    notes = rec.notes

    def take(key: str) -> tuple[str, Array, Array, NDArray[np.int64]] | None:
        name = chosen[key]
        if name is None:
            return None
        t, v, idx = msgs.rows[name]
        keep = increasing(t, notes, name)
        return name, t[keep], v[keep], idx[keep]

    if got := take("imu"):
        name, t, v, idx = got
        rec.imu = ImuStream(
            t, frd_to_flu(v[:, :3]), frd_to_flu(v[:, 3:6]), origin(src, f"{name} message", idx)
        )
    if got := take("flow"):
        name, t, v, idx = got
        angular = bool(v[0, 4])
        t = flow_time(t, v[:, 4], v[:, 5])
        height = None
        if h := take("height"):
            height = fill_height(t, h[1], h[2][:, 0], notes, h[0])
        if height is None:
            height = fill_height(t, t, v[:, 2], notes, f"{name} distance")
        if height is None:
            raise InputError(src, f"{name}: no height (no range finder and no flow distance)")
        rec.flow = FlowStream(
            t,
            v[:, :2],
            height,
            v[:, 3],
            "angular" if angular else "metric",
            origin(src, f"{name} message", idx),
        )
        rec.meta["flow"] = {
            "kind": "angular" if angular else "metric",
            "mount_rpy_deg": list(FRD_SENSOR_MOUNT_RPY_DEG),
        }
    if got := take("reference"):
        name, t, v, idx = got
        pos, geo = geodetic_to_enu(v)
        rec.reference = ReferenceStream(t, pos, None, geo, origin(src, f"{name} message", idx))
    if (got := take("wheels")) and len(got[1]) > 1:
        name, t, v, idx = got
        speeds = [
            wheel_speeds(t[k - 1], tuple(v[k - 1]), t[k], tuple(v[k])) for k in range(1, len(t))
        ]
        rec.wheels = WheelStream(
            t[1:],
            np.array(speeds, dtype=np.float64),
            tuple(f"wheel{i}" for i in range(v.shape[1])),
            origin(src, f"{name} message", idx[1:]),
        )
    if got := take("orientation"):
        rec.orientation = _orientation(src, *got, notes)
    if multirotor is not None and rec.flow is not None:
        multirotor_setup(rec, multirotor)
    return rec


def _orientation(
    src: str, name: str, t: Array, v: Array, idx: NDArray[np.int64], notes: list[str]
) -> OrientationStream | None:
    """The autopilot's own attitude (its EKF, a magnetometer's heading), FRD/NED -> FLU/ENU:
    what `[initial] attitude = imu` starts from. Neither message carries a variance."""
    q = attitude_quats(v)
    unit = rotations(q, notes, name)
    if not unit.any():
        return None
    return OrientationStream(
        t[unit],
        quat_ned_frd_to_enu_flu(q[unit]),
        np.full((int(unit.sum()), 3), np.nan),
        origin(src, f"{name} message", idx[unit]),
    )


def _describe(role: str | None, name: str) -> str:
    if role is None:
        return "-"
    angular = name in ("OPTICAL_FLOW_RAD", "OF")
    desc: dict[str, str] = {
        "imu": "imu (FRD -> FLU)",
        "flow": f"flow, {'angular (rad/s)' if angular else 'metric (m/s)'}, FRD sensor axes",
        "height": "flow height (barometer above its zero m)"
        if name == "BARO"
        else "flow height (range m)",
        "reference": "reference (geodetic -> ENU about the first fix)",
        "wheels": "wheels (distance differences, m/s)",
        "orientation": "the autopilot's attitude (FRD/NED -> FLU/ENU): an aid of heading and "
        "tilt ([attitude] heading_source, roll_pitch_source) and a start (initial.attitude)",
    }
    return desc[role]
