"""What a container file holds (for `flowodom inspect`) and the streams read from it.

The ROS-bag, ULog and MAVLink readers share this: a `Recording` lists every topic or message
type as a `Channel` (count, rate, time span, what it maps to) and carries the streams mapped into
the project's units and frames. `Recording.to_log()` makes the validated `Log`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..checks import MAG, Origin, is_rotation
from ..config import SCHEMA, Config
from ..errors import InputError
from ..log import (
    FlowStream,
    ImuStream,
    Log,
    MagStream,
    OrientationStream,
    ReferenceStream,
    StationaryStream,
    WheelStream,
)

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

Array = NDArray[np.float64]

TOPIC_KEYS = tuple(SCHEMA["topics"][1])
# PX4, MAVLink and ArduPilot report flow quality from 0 to 255; a Log's runs from 0 to 1.
QUALITY_FULL_SCALE = 255.0


@dataclass(frozen=True)
class ReadOptions:
    """What a reader is told: topic selection (the `[topics]` config section) and whether a
    file cut off mid-record is an error (default) or read up to the damage."""

    topics: Mapping[str, str] = field(
        default_factory=lambda: {k: str(v.default) for k, v in SCHEMA["topics"][1].items()}
    )
    allow_truncated: bool = False
    # `[frames] static`: transforms "x y z yaw pitch roll parent child" (or with a quaternion
    # "x y z qx qy qz qw parent child"), static_transform_publisher's argument order.
    static: tuple[str, ...] = ()
    # `[flow] kind` where the configuration gives it ('' otherwise): it decides which columns
    # a log directory's flow table is read from, over meta.toml and the columns' names.
    flow_kind: str = ""
    # Where `static` was set (a file, `--set frames.static=...`), for its errors.
    static_source: str = "configuration"

    @classmethod
    def from_config(
        cls, cfg: Mapping[str, Mapping[str, Any]], allow_truncated: bool = False
    ) -> ReadOptions:
        topics = {k: str(cfg["topics"][k]) for k in TOPIC_KEYS}
        explicit = getattr(cfg, "explicit", {})
        kind = str(explicit.get("flow", {}).get("kind", ""))
        where = cfg.set_by("frames.static") if isinstance(cfg, Config) else None
        static = tuple(cfg["frames"]["static"])
        return cls(topics, allow_truncated, static, kind, where or "configuration")

    def static_edges(self) -> dict[str, tuple[str, Rotation, Array]]:
        """`static` as child -> (parent, rotation child-to-parent, translation m)."""
        from scipy.spatial.transform import Rotation

        out = {}
        for item in self.static:
            f = item.split()
            try:
                xyz = np.array([float(x) for x in f[:3]])
                if len(f) == 8:
                    rot = Rotation.from_euler("ZYX", [float(x) for x in f[3:6]])
                elif len(f) == 9:
                    rot = Rotation.from_quat([float(x) for x in f[3:7]])
                else:
                    raise ValueError
            except ValueError:
                raise InputError(
                    self.static_source,
                    f"frames.static {item!r}: expected 'x y z yaw pitch roll parent child' "
                    "(m, rad) or 'x y z qx qy qz qw parent child'",
                ) from None
            if not np.isfinite(xyz).all() or not np.isfinite(rot.as_quat()).all():
                message = f"frames.static {item!r}: values must be finite"
                raise InputError(self.static_source, message)
            out[f[-1]] = (f[-2], rot, xyz)
        return out

    def topic(self, key: str) -> str:
        """The configured topic for stream `key`: '' for the format's default, '-' for none."""
        return self.topics.get(key, "")


@dataclass
class Channel:
    """One topic or message type in a file: how many, when, and which stream it feeds."""

    name: str
    type: str
    count: int
    t0: float
    t1: float
    maps_to: str = "-"

    @property
    def rate(self) -> float:
        """Mean message rate (Hz): (count - 1) intervals over the span."""
        span = self.t1 - self.t0
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


@dataclass(frozen=True)
class Truncation:
    """A file cut off mid-record: how much of it was readable."""

    readable_bytes: int
    size_bytes: int
    detail: str

    def message(self) -> str:
        lost = self.size_bytes - self.readable_bytes
        return (
            f"truncated mid-record: {self.readable_bytes} of {self.size_bytes} bytes readable "
            f"({lost} bytes dropped; {self.detail})"
        )


def read_bytes(path: str | Path) -> tuple[str, bytes]:
    """A recording file's name (for errors) and its whole content."""
    src = str(path)
    try:
        return src, Path(path).read_bytes()
    except OSError as e:
        raise InputError(src, f"cannot read: {e.strerror}") from None


def check_truncation(source: str, cut: Truncation | None, opts: ReadOptions) -> None:
    """Raise for a truncated file unless the user allowed it."""
    if cut is not None and not opts.allow_truncated:
        raise InputError(source, cut.message() + "; pass --allow-truncated to keep what is before")


def scan_verdict(
    source: str,
    problem: str | None,
    end: int,
    size: int,
    count: int,
    unit: str,
    what: str,
    opts: ReadOptions,
) -> Truncation | None:
    """What a framing scan of `size` bytes found, `count` complete `unit`s up to byte `end`:
    None for a whole file; the Truncation of a file cut off mid-record (an error unless
    allowed); an InputError naming the record for a corrupt one (`what`: the format)."""
    if problem is None:
        return None
    if problem == "truncated":
        cut = Truncation(end, size, f"{count} complete {what} {unit}s kept")
        check_truncation(source, cut, opts)
        return cut
    raise InputError(source, f"corrupt {what}: {problem}", row=count, row_name=unit)


@dataclass
class Recording:
    """A file's channels and the streams mapped from them (any may be missing)."""

    source: str
    format: str
    channels: list[Channel]
    imu: ImuStream | None = None
    flow: FlowStream | None = None
    wheels: WheelStream | None = None
    stationary: StationaryStream | None = None
    reference: ReferenceStream | None = None
    orientation: OrientationStream | None = None
    mag: MagStream | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    # Why the reader set each meta key ("section.key" -> reason), for `flowodom inspect`.
    why: dict[str, str] = field(default_factory=dict)
    truncation: Truncation | None = None
    notes: list[str] = field(default_factory=list)
    expected: dict[str, str] = field(default_factory=dict)  # per stream: what would have fed it

    def validate(self) -> Recording:
        """Check every stream it holds (`Log.validate`'s checks). Returns self."""
        for s in (
            self.imu,
            self.flow,
            self.wheels,
            self.stationary,
            self.reference,
            self.orientation,
            self.mag,
        ):
            if s is not None:
                s.validate()
        return self

    def to_log(self) -> Log:
        """The validated Log; an InputError says which stream is missing and what was found."""
        for name, stream in (("imu", self.imu), ("flow", self.flow)):
            if stream is None:
                wanted = self.expected.get(name, "")
                raise InputError(
                    self.source,
                    f"no {name} stream in this {self.format}"
                    + (f" (expected {wanted})" if wanted else "")
                    + f"; it has {len(self.channels)} channels (`flowodom inspect` lists them)",
                )
        assert self.imu is not None and self.flow is not None
        log = Log(
            self.imu,
            self.flow,
            self.wheels,
            self.stationary,
            self.reference,
            self.meta,
            source=self.source,
            orientation=self.orientation,
            mag=self.mag,
        )
        return log.validate()


# ---- helpers shared by the readers ----------------------------------------------------------


def log_recording(log: Log) -> Recording:
    """A log directory's streams described as channels (what `inspect` shows of one)."""
    rec = Recording(
        log.source,
        "flowodom log directory",
        [],
        log.imu,
        log.flow,
        log.wheels,
        log.stationary,
        log.reference,
        log.orientation,
        log.mag,
        meta=dict(log.meta),
    )
    for name, s in (
        ("imu.csv", log.imu),
        ("flow.csv", log.flow),
        ("wheels.csv", log.wheels),
        ("stationary.csv", log.stationary),
        ("reference.csv", log.reference),
        ("orientation.csv", log.orientation),
        ("mag.csv", log.mag),
    ):
        if s is not None:
            maps = f"flow, {log.flow.kind}" if name == "flow.csv" else name.split(".")[0]
            rec.channels.append(Channel(name, "table", len(s.t), s.t[0], s.t[-1], maps))
    return rec


def increasing(t: Array, notes: list[str], what: str) -> NDArray[np.int64]:
    """Indices that put samples in time order without duplicated stamps (keeping the first).

    Recorders sometimes log a sample twice or out of order; the validated Log needs strictly
    increasing time, so such samples are dropped here and counted in `notes`.
    """
    order = np.argsort(t, kind="stable")
    keep = np.ones(len(order), dtype=bool)
    keep[1:] = np.diff(t[order]) > 0
    idx = order[keep]
    if dropped := len(t) - len(idx):
        notes.append(f"{what}: dropped {dropped} duplicated or out-of-order samples")
    return idx.astype(np.int64)


def rotations(q: Array, notes: list[str], what: str) -> NDArray[np.bool_]:
    """Which of (N, 4) attitude quaternions are rotations (`checks.is_rotation`); the others are
    to be dropped, and are counted in `notes`."""
    ok = is_rotation(q)
    if not ok.all():
        notes.append(f"{what}: {int((~ok).sum())} attitudes that are not unit quaternions dropped")
    return ok


# Clocks that read UNIX time say the log's date (for the magnetic field's model): anything from
# 2000 on; a vehicle's time since boot is far smaller.
FIRST_UNIX_S = 946_684_800.0  # 2000-01-01


def unix_date(unix_s: float) -> str:
    """The ISO date (UTC) of a UNIX time (s) when it is one (2000 to 2100), else ''."""
    import datetime as dt

    if not (FIRST_UNIX_S <= unix_s < 4_102_444_800.0):
        return ""
    return dt.datetime.fromtimestamp(unix_s, dt.UTC).date().isoformat()


def set_date(rec: Recording, unix_s: float, why: str) -> None:
    """`[site] date` in the recording's meta from a UNIX time (s) of the log, when it is one
    (`unix_date`); `why` says which clock it came from."""
    if day := unix_date(unix_s):
        rec.meta.setdefault("site", {})["date"] = day
        rec.why["site.date"] = why


def usable_mag(mag: MagStream | None, notes: list[str]) -> MagStream | None:
    """A magnetometer stream that passes its checks, else None with the reason in `notes`:
    the stream is optional, so a bad one (out of range, in the wrong unit) leaves the log
    readable without it."""
    if mag is None or not len(mag.t):
        return None
    beyond = np.any(np.abs(mag.b) > MAG.limit, axis=1)
    if beyond.any() and not beyond.all():
        # A corrupt reading costs itself, as the streaming Odometer (and so the live link)
        # refuses it alone; a stream all beyond is in a wrong unit, and fails below.
        o = mag.origin
        first = o.row(int(np.argmax(beyond)))
        notes.append(
            f"magnetometer: {int(beyond.sum())} sample(s) beyond {MAG.limit:g} uT left out "
            f"(the first at {o.row_name} {first})"
        )
        rows = o.rows if o.rows is not None else o.first + np.arange(len(mag.t), dtype=np.int64)
        mag = MagStream(mag.t[~beyond], mag.b[~beyond], replace(o, rows=rows[~beyond]))
    try:
        mag.validate()
    except InputError as e:
        notes.append(f"magnetometer left out: {e}")
        return None
    return mag


def origin(source: str, row_name: str, rows: NDArray[np.int64]) -> Origin:
    return Origin(source, row_name, 0, np.asarray(rows, dtype=np.int64))


def fill_height(t_flow: Array, t_h: Array, h: Array, notes: list[str], what: str) -> Array | None:
    """Height (m) at the flow times from the valid (finite, > 0) readings, held at the ends.

    Range finders report 0, inf or out-of-range values when they have no echo; those readings
    carry no height and are skipped.
    """
    ok = np.isfinite(h) & (h > 0)
    if not ok.any():
        return None
    if not ok.all():
        notes.append(f"{what}: {int((~ok).sum())} of {len(h)} readings invalid (<= 0 or inf)")
    return np.interp(t_flow, t_h[ok], h[ok])


# Frame conversions at the reader boundary. FRD (x forward, y right, z down) and FLU differ by a
# half turn about x; NED and ENU by swapping north/east and flipping down.
FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])
NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# A flow sensor whose axes are the autopilot's FRD body axes (z along the optical axis, down):
# sensor -> FLU body is a half turn about x.
FRD_SENSOR_MOUNT_RPY_DEG = (180.0, 0.0, 0.0)


def frd_to_flu(v: Array) -> Array:
    """(N, 3) vectors in a forward-right-down body frame -> forward-left-up."""
    return np.asarray(v, dtype=np.float64) @ FRD_TO_FLU.T


def ned_to_enu(v: Array) -> Array:
    """(N, 3) vectors in north-east-down -> east-north-up."""
    return np.asarray(v, dtype=np.float64) @ NED_TO_ENU.T


def quat_ned_frd_to_enu_flu(q: Array) -> Array:
    """(N, 4) qw-first quaternions rotating FRD body to NED world (PX4, ArduPilot) -> the
    project's FLU body to ENU world: R_enu_flu = C_enu_ned R_ned_frd C_frd_flu."""
    # Here, not at the top: scipy.spatial's import (~0.3 s) would slow every command that
    # reads a plain log directory.
    from scipy.spatial.transform import Rotation

    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    r = (
        Rotation.from_matrix(NED_TO_ENU)
        * Rotation.from_quat(q[:, [1, 2, 3, 0]])
        * Rotation.from_matrix(FRD_TO_FLU)
    )
    out = r.as_quat()[:, [3, 0, 1, 2]]
    # One hemisphere (qw >= 0) so interpolation and comparisons see a continuous signal.
    return np.where(out[:, :1] < 0, -out, out)


def geodetic_to_enu(lla: Array) -> tuple[Array, tuple[float, float, float]]:
    """(N, 3) lat deg, lon deg, alt m -> ENU m about the first fix, and that origin."""
    import pymap3d

    lat0, lon0, alt0 = (float(x) for x in lla[0])
    e, n, u = pymap3d.geodetic2enu(lla[:, 0], lla[:, 1], lla[:, 2], lat0, lon0, alt0)
    return np.column_stack([e, n, u]), (lat0, lon0, alt0)


# What any multirotor runs with, whatever its reader (the Crazyflie's adds its sensors' models).
MULTIROTOR_META: dict[str, dict[str, Any]] = {
    "motion": {"model": "holonomic", "vertical": "range"},
    "attitude": {"gravity_tilt": False},
}
MULTIROTOR_WHY = {
    "motion.model": "a multirotor slides sideways: the full 2-D flow, not a speed along x",
    "motion.vertical": "a flyer's altitude is its height sensor's, over the ground",
    "attitude.gravity_tilt": "a multirotor's accelerometer senses thrust, not gravity",
}
# An autopilot's flow sensor reports rad/s through its own optics; no response is known.
AUTOPILOT_FLOW_SCALE_WHY = (
    "the flow sensor's own rad/s, uncalibrated (flowodom calibrate reference fits a curve)"
)


def multirotor_setup(rec: Recording, evidence: str) -> None:
    """Give a Recording of a multirotor flight the multirotor setup (`MULTIROTOR_META`, the
    flow at its own scale), with the reasons and a note naming `evidence`."""
    for section, keys in MULTIROTOR_META.items():
        rec.meta.setdefault(section, {}).update(keys)
    rec.meta.setdefault("speed", {})["scale"] = "none"
    rec.why.update(MULTIROTOR_WHY)
    rec.why["speed.scale"] = AUTOPILOT_FLOW_SCALE_WHY
    rec.notes.append(
        f"a multirotor ({evidence}): motion.model = holonomic, motion.vertical = range, "
        "attitude.gravity_tilt = false, speed.scale = none (--set overrides any)"
    )


def mount_meta(rot: Rotation, lever: Array) -> dict[str, Any]:
    """A `[flow]` config fragment for a sensor at `lever` (m, body frame) rotated by `rot`
    (sensor frame to body frame)."""
    ypr = rot.as_euler("ZYX", degrees=True)
    return {
        "flow": {
            "mount_rpy_deg": [round(float(a), 9) for a in ypr[::-1]],
            "lever_arm_m": [round(float(x), 9) for x in lever],
        }
    }
