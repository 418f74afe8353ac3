"""One MAVLink message's values in the reader's units: shared by the tlog reader and the live
MAVLink source (`flowodom live --mavlink`), so a file and a link convert alike.

Values stay in the autopilot's FRD / NED axes (the caller turns them into FLU / ENU with
`recording.frd_to_flu`); times are the vehicle's clock in seconds.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .recording import QUALITY_FULL_SCALE

G = 9.80665
DOWNWARD = 25  # MAV_SENSOR_ROTATION_PITCH_270: facing down
AUTOPILOT_PX4 = 12  # HEARTBEAT.autopilot (MAV_AUTOPILOT_PX4)
AUTOPILOT_INVALID = 8  # HEARTBEAT.autopilot of a ground station or companion, not a vehicle
# HEARTBEAT.type (MAV_TYPE) of rotorcraft, whose accelerometer senses thrust.
MULTIROTOR_TYPES = {
    2: "quadrotor", 3: "coaxial", 4: "helicopter", 13: "hexarotor", 14: "octorotor",
    15: "tricopter", 29: "dodecarotor", 35: "decarotor",
}  # fmt: skip

# The message types each stream accepts, in order of preference for the default choice.
TLOG_IMU = ("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU")
TLOG_FLOW = ("OPTICAL_FLOW_RAD", "OPTICAL_FLOW")
TLOG_HEIGHT = ("DISTANCE_SENSOR",)
TLOG_GPS = ("GPS_RAW_INT", "GLOBAL_POSITION_INT")
TLOG_WHEELS = ("WHEEL_DISTANCE",)
TLOG_ATTITUDE = ("ATTITUDE_QUATERNION", "ATTITUDE")  # the autopilot's own attitude (its EKF)
# The IMU messages carry the magnetometer too: HIGHRES_IMU in gauss, the others in milligauss
# (ArduPilot's RAW_IMU holds SCALED_IMU's values).
TLOG_MAG = ("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU")
UT_PER_GAUSS = 100.0
# HIGHRES_IMU.fields_updated: the bits of xmag, ymag, zmag.
HIGHRES_MAG_BITS = 0x1C0

# ArduPilot fills RAW_IMU with the scaled values of SCALED_IMU (milli-rad/s, milli-g); PX4 with
# the sensors' raw counts, whose scale the message does not carry.
RAW_IMU_FROM_PX4 = (
    "RAW_IMU from a PX4 autopilot holds raw sensor counts without their scale: "
    "stream HIGHRES_IMU instead (topics.imu)"
)


def attitude_quats(v: ArrayLike) -> NDArray[np.float64]:
    """(N, 4) qw qx qy qz of FRD in NED as they are (ATTITUDE_QUATERNION), or from (N, 3) roll
    pitch yaw (rad, ZYX: ATTITUDE, DataFlash ATT); NaN rows for non-finite angles."""
    a = np.atleast_2d(np.asarray(v, dtype=np.float64))
    if a.shape[1] == 4:
        return a
    from scipy.spatial.transform import Rotation

    out = np.full((len(a), 4), np.nan)
    ok = np.isfinite(a).all(axis=1)
    out[ok] = Rotation.from_euler("ZYX", a[ok, ::-1]).as_quat(scalar_first=True)
    return out


def multirotor_heartbeat(msg: Any) -> str | None:
    """What a vehicle's HEARTBEAT says it is, when a rotorcraft ('HEARTBEAT type 2
    (quadrotor)'); None for another vehicle or a ground station's heartbeat."""
    kind = MULTIROTOR_TYPES.get(int(msg.type))
    if kind is None or int(msg.autopilot) == AUTOPILOT_INVALID:
        return None
    return f"HEARTBEAT type {int(msg.type)} ({kind})"


def message_time(msg: Any, recv: float) -> float:
    """The message's own time stamp (s): time_usec, else time_boot_ms, else `recv`."""
    if hasattr(msg, "time_usec"):
        return float(msg.time_usec) * 1e-6
    if hasattr(msg, "time_boot_ms"):
        return float(msg.time_boot_ms) * 1e-3
    return recv


def message_values(msg: Any) -> tuple[float, ...] | None:
    """(gx gy gz ax ay az) rad/s m/s^2 FRD; (fx fy height quality kind dt) for flow, quality
    0..1 (the message's 0..255 scaled); (range m,);
    (lat lon alt) for GPS; the wheels' cumulative distances (m); the attitude of FRD in NED as
    (qw qx qy qz) from ATTITUDE_QUATERNION or (roll pitch yaw) rad from ATTITUDE. None for a
    sample that carries no valid value."""
    name = msg.get_type()
    if name == "HIGHRES_IMU":
        return (msg.xgyro, msg.ygyro, msg.zgyro, msg.xacc, msg.yacc, msg.zacc)
    if name in TLOG_IMU:  # milli-rad/s and milli-g (ArduPilot fills RAW_IMU with these too)
        g = np.array([msg.xgyro, msg.ygyro, msg.zgyro]) * 1e-3
        a = np.array([msg.xacc, msg.yacc, msg.zacc]) * 1e-3 * G
        return (*g, *a)
    if name == "OPTICAL_FLOW_RAD":
        if msg.integration_time_us <= 0:
            return None
        dt = msg.integration_time_us * 1e-6
        q = msg.quality / QUALITY_FULL_SCALE
        return (msg.integrated_x / dt, msg.integrated_y / dt, msg.distance, q, 1.0, dt)
    if name == "OPTICAL_FLOW":
        q = msg.quality / QUALITY_FULL_SCALE
        return (msg.flow_comp_m_x, msg.flow_comp_m_y, msg.ground_distance, q, 0.0, 0.0)
    if name == "DISTANCE_SENSOR":
        ok = msg.orientation == DOWNWARD and msg.min_distance <= msg.current_distance
        ok = ok and msg.current_distance <= msg.max_distance
        return (msg.current_distance * 1e-2 if ok else np.nan,)
    if name == "GPS_RAW_INT":
        if msg.fix_type < 3:
            return None
        return (msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
    if name == "GLOBAL_POSITION_INT":
        if msg.lat == 0 and msg.lon == 0:  # the autopilot's "no position yet"
            return None
        return (msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
    if name == "ATTITUDE_QUATERNION":
        return (msg.q1, msg.q2, msg.q3, msg.q4)
    if name == "ATTITUDE":
        return (msg.roll, msg.pitch, msg.yaw)
    if name == "WHEEL_DISTANCE":
        if not 1 <= msg.count <= 8:
            return None
        return tuple(float(d) for d in msg.distance[: msg.count])
    return None


def mag_values(msg: Any) -> tuple[float, float, float] | None:
    """The magnetometer of an IMU message (`TLOG_MAG`) in uT, FRD; None when the message
    carries none (all zero: no magnetometer; HIGHRES_IMU without its mag bits updated)."""
    name = msg.get_type()
    if name == "HIGHRES_IMU":
        if getattr(msg, "fields_updated", HIGHRES_MAG_BITS) & HIGHRES_MAG_BITS == 0:
            return None
        scale = UT_PER_GAUSS
    elif name in TLOG_MAG:
        scale = UT_PER_GAUSS * 1e-3
    else:
        return None
    v = (float(msg.xmag), float(msg.ymag), float(msg.zmag))
    if v == (0.0, 0.0, 0.0):
        return None
    return (v[0] * scale, v[1] * scale, v[2] * scale)


def flow_time(t: Any, kind: Any, dt: Any) -> Any:
    """Flow sample times (s; floats or arrays) from message times, the values' kind (1:
    angular) and integration interval dt (s): an integrated rate (OPTICAL_FLOW_RAD) is the
    mean over its interval, so it belongs to the interval's middle."""
    return t - 0.5 * np.where((kind > 0) & (dt > 0), dt, 0.0)


def wheel_speeds(
    t0: float, d0: tuple[float, ...], t1: float, d1: tuple[float, ...]
) -> tuple[float, ...] | None:
    """Wheel surface speeds (m/s) over (t0, t1] from two cumulative distance readings (m), or
    None when the readings do not make an interval (same time, different wheel counts)."""
    if not t1 > t0 or len(d0) != len(d1):
        return None
    return tuple((b - a) / (t1 - t0) for a, b in zip(d0, d1, strict=True))
