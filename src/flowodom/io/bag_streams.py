"""A bag's chosen topics as a `Recording`'s streams: each sensor rotated into the body by the
static transforms (`[frames] static` over the bag's /tf_static), and the noise the messages
report of themselves (covariances) as configuration defaults in the log's meta.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..checks import is_rotation
from ..log import (
    FlowStream,
    ImuStream,
    MagStream,
    OrientationStream,
    ReferenceStream,
    WheelStream,
)
from .recording import (
    ReadOptions,
    Recording,
    fill_height,
    geodetic_to_enu,
    increasing,
    mount_meta,
    origin,
    usable_mag,
)
from .ros_fields import NAVSAT, ODOM, TWIST_COV

Array = NDArray[np.float64]

UT_PER_TESLA = 1e6  # sensor_msgs/MagneticField is in tesla
# An Odometry topic with one of these in its name is a wheel controller's (diff_drive_controller,
# ros_control's *_velocity_controller, ...): wheel odometry, the trusted speed.
WHEEL_TOPIC = re.compile(r"wheel|controller|diff_drive|encoder|^/?odom$", re.IGNORECASE)
# A wheel controller's odometry as the speed: its scale is off by its wheels' radius and slip.
WHEEL_SCALE_SIGMA = 0.02


@dataclass
class Rows:
    """One topic's samples: stamps (s), value columns, message indices, and its frame."""

    t: Array
    values: Array
    index: NDArray[np.int64]
    frame: str = ""


def chain(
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


def build_streams(
    rec: Recording,
    rows: dict[str, Rows],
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

    def into_body(topic: str, frame: str, key: str) -> Rotation:
        """The rotation of a sensor's frame into the body from the static transforms (the
        identity, said in the notes, when there is none)."""
        mount = chain(tf_edges, base, frame) if frame and frame != base else None
        if mount is not None and mount[0].magnitude() > 1e-12:
            notes.append(f"{topic}: rotated from {frame} into {base} by {tf_source[frame]}")
            return mount[0]
        if mount is None and frame and frame != base:
            notes.append(
                f"{topic}: no static transform from {frame} to {base}: its axes are taken as "
                f"the body's (else [{key}] mount_rpy_deg or [frames] static)"
            )
        return Rotation.identity()

    if got := take("imu"):
        t, v, idx, topic, frame = got
        rot = into_body(topic, frame, "imu")
        gyro, accel = rot.apply(v[:, :3]), rot.apply(v[:, 3:6])
        rec.imu = ImuStream(t, gyro, accel, origin(src, f"{topic} message", idx))
        rec.orientation = imu_orientation(t, v[:, 6:10], v[:, 10:13], rot, src, topic, idx, notes)

    if got := take("mag"):
        t, v, idx, topic, frame = got
        ok = np.isfinite(v).all(axis=1)
        if not ok.all():
            notes.append(f"{topic}: {int((~ok).sum())} messages without a finite field dropped")
        if ok.any():
            b = into_body(topic, frame, "mag").apply(v[ok] * UT_PER_TESLA)
            o = origin(src, f"{topic} message", idx[ok])
            rec.mag = usable_mag(MagStream(t[ok], b, o), notes)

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
        if frame and frame != base and (mount := chain(tf_edges, base, frame)) is not None:
            rec.meta.update(mount_meta(*mount))
            notes.append(f"{topic}: flow mounting {frame} in {base} from {tf_source[frame]}")
        if topics[topic] in (ODOM, TWIST_COV):
            speed_noise(rec, v[:, -1], t, topic)
        if topics[topic] == ODOM and WHEEL_TOPIC.search(topic):
            # Wheel odometry as the speed: the trusted speed itself, nothing to calibrate, its
            # scale error the wheels' radius and slip (a few %), not an uncalibrated flow's.
            speed = rec.meta.setdefault("speed", {})
            speed["scale"], speed["uncalibrated_sigma"] = "none", WHEEL_SCALE_SIGMA
            rec.why["speed.scale"] = (
                f"{topic} is a wheel controller's odometry (by its name): its speed is the "
                "trusted one, with no flow scale to calibrate"
            )
            rec.why["speed.uncalibrated_sigma"] = (
                f"{topic} is a wheel controller's odometry: its scale error is the wheels' "
                f"radius and slip, {WHEEL_SCALE_SIGMA:.0%}, not an uncalibrated flow sensor's"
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
                reference_noise(rec, v[ok, 3:6], topic, "position_covariance")
        else:
            orient: Array | None = v[:, 3:7]
            if not is_rotation(v[:, 3:7]).all():
                notes.append(f"{topic}: orientation not a unit quaternion: position only")
                orient = None
            rec.reference = ReferenceStream(t, v[:, :3], orient, None, o)
            if v.shape[1] > 7:
                reference_noise(rec, v[:, 7:10], topic, "pose covariance")


def reference_noise(rec: Recording, var: Array, topic: str, what: str) -> None:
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


def speed_noise(rec: Recording, var: Array, t: Array, topic: str) -> None:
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


def imu_orientation(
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
    ok = (var[:, 0] != -1.0) & is_rotation(q)
    if not ok.any():
        return None
    if not ok.all():
        notes.append(f"{topic}: orientation in {int(ok.sum())} of {len(ok)} messages only")
    body = Rotation.from_quat(q[ok], scalar_first=True) * mount.inv()
    sigma = np.where(var[ok] > 0.0, np.sqrt(np.abs(var[ok])), np.nan)
    o = origin(src, f"{topic} message", idx[ok])
    return OrientationStream(t[ok], body.as_quat(scalar_first=True), sigma, o)
