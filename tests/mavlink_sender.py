"""A simulated log as the MAVLink messages an autopilot streams (HIGHRES_IMU, OPTICAL_FLOW,
GPS_RAW_INT, HEARTBEAT), written as a .tlog or played over UDP to `flowodom live`."""

from __future__ import annotations

import random
import struct
import time
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flowodom.log import Log, ReferenceStream
from synth import planar_log

UNIX_US = 1_700_000_000_000_000  # the ground station's clock when the vehicle booted
BOOT_US = 5_000_000  # the log's t = 0 on the vehicle's clock
LAT0, LON0, ALT0 = 47.1, -119.3, 350.0


def rover_log(duration: float, speed: float = 0.3, yaw_rate: float = 0.05) -> Log:
    """A rover on a circle (tests/synth.py's planar log, noisy) with a 5 Hz position
    reference from its exact kinematics."""
    rng = np.random.default_rng(11)
    log = planar_log(duration, speed, yaw_rate, speed_noise=0.005, gyro_noise=5e-4, rng=rng)
    t = np.arange(0.0, duration, 0.2)
    r = speed / yaw_rate
    pos = np.column_stack([r * np.sin(yaw_rate * t), r * (1 - np.cos(yaw_rate * t)), 0 * t])
    return Log(log.imu, log.flow, reference=ReferenceStream(t, pos), meta=log.meta).validate()


def messages(log: Log) -> list[tuple[int, Any]]:
    """(vehicle time us, message) in time order: FLU/ENU turned into the autopilot's FRD."""
    out: list[tuple[int, Any]] = []
    us = lambda t: BOOT_US + int(round(t * 1e6))  # noqa: E731
    imu = log.imu
    for t, g, a in zip(imu.t.tolist(), imu.gyro.tolist(), imu.accel.tolist(), strict=True):
        m = mavlink.MAVLink_highres_imu_message(
            us(t), a[0], -a[1], -a[2], g[0], -g[1], -g[2], 0, 0, 0, 0, 0, 0, 20.0, 0x3F
        )
        out.append((us(t), m))
    f = log.flow
    for t, v, h in zip(f.t.tolist(), f.v.tolist(), f.height.tolist(), strict=True):
        m = mavlink.MAVLink_optical_flow_message(us(t), 0, 0, 0, v[0], -v[1], 200, h, 0, 0)
        out.append((us(t), m))
    ref = log.reference
    assert ref is not None
    lat, lon, alt = pymap3d.enu2geodetic(*ref.position.T, LAT0, LON0, ALT0)
    for k in range(0, len(ref.t), max(1, len(ref.t) // (5 * int(ref.t[-1] - ref.t[0] + 1)))):
        t = float(ref.t[k])
        m = mavlink.MAVLink_gps_raw_int_message(
            us(t),
            3,
            int(round(lat[k] * 1e7)),
            int(round(lon[k] * 1e7)),
            int(alt[k] * 1e3),
            100,
            100,
            0,
            0,
            12,
        )
        out.append((us(t), m))
    for t in np.arange(0.0, log.t_end, 1.0):
        out.append((us(t), mavlink.MAVLink_heartbeat_message(10, 3, 0, 0, 4, 3)))
    out.sort(key=lambda e: e[0])
    return out


def write_tlog(msgs: list[tuple[int, Any]], path: Path) -> Path:
    """The messages as a telemetry log, received the moment they were sent."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    with path.open("wb") as f:
        for t_us, m in msgs:
            f.write(struct.pack(">Q", UNIX_US + t_us) + m.pack(mav))
    return path


def shuffled(
    msgs: list[tuple[int, Any]], jitter_s: float, late: set[int], late_s: float, seed: int = 1
) -> list[tuple[int, Any]]:
    """The messages in arrival order, with their arrival times (us), when each is delayed up
    to `jitter_s` and those at the indices `late` by `late_s` more."""
    rng = random.Random(seed)
    keyed = [
        (t + 1e6 * (rng.uniform(0, jitter_s) + (late_s if k in late else 0.0)), (t, m))
        for k, (t, m) in enumerate(msgs)
    ]
    return [(int(a), m) for a, (_, m) in sorted(keyed, key=lambda e: e[0])]


def play(msgs: list[tuple[int, Any]], conn: Any, rate: float, inbox: list[Any]) -> None:
    """Send the messages over `conn` at `rate` times real time (by their vehicle times),
    collecting what comes back (ODOMETRY) into `inbox`."""
    t0, wall0 = msgs[0][0], time.perf_counter()
    for k, (t_us, m) in enumerate(msgs):
        wait = wall0 + (t_us - t0) * 1e-6 / rate - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        conn.mav.send(m)
        if k % 50 == 0:
            drain(conn, inbox)


def drain(conn: Any, inbox: list[Any]) -> None:
    """Every message waiting on the connection, into `inbox`."""
    while (m := conn.recv_match(blocking=False)) is not None:
        inbox.append(m)
