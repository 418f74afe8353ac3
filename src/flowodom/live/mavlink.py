"""A MAVLink link as a live source (`flowodom live --mavlink URL`).

Messages are converted by the same functions as the tlog reader (`io.mavlink_messages`) and
turned from FRD / NED into FLU / ENU at this boundary: the IMU, the magnetometer its messages
carry, the flow, range, GPS, wheels and the autopilot's own attitude. The source waits up to
`live.start_wait_s` (wall clock) after the first IMU message before it lets the estimator
start, to see which message types the link carries (the `[topics]` choice, or the reader's
order of preference), a first GPS fix (the site and the reference's origin) and the aids the
configuration may use; until then it keeps what arrives and afterwards passes on only the
chosen types. The attitude's sources are then decided from what the link carries, as a
run decides them from the log's streams (`estimator.start.resolve_aids`).

Clocks: each message type's clock is compared with the IMU's through the receipt time; a type
more than a minute off (GPS_RAW_INT often carries UNIX time) is re-timed by receipt, as the
tlog reader does.
"""

from __future__ import annotations

import math
import os
import socket
import time
from collections import deque
from typing import Any

import numpy as np

from ..calibration.curves import load_calibration
from ..checks import Origin, is_rotation, mag_median
from ..config import Config, build_config, named, site_at_fix
from ..errors import InputError, describe
from ..estimator.start import StartInputs, orientation_at, resolve_aids
from ..io.mavlink_messages import (
    AUTOPILOT_PX4,
    RAW_IMU_FROM_PX4,
    TLOG_ATTITUDE,
    TLOG_FLOW,
    TLOG_GPS,
    TLOG_HEIGHT,
    TLOG_IMU,
    TLOG_MAG,
    TLOG_WHEELS,
    attitude_quats,
    flow_time,
    mag_values,
    message_time,
    message_values,
    wheel_speeds,
)
from ..io.recording import (
    FRD_SENSOR_MOUNT_RPY_DEG,
    frd_to_flu,
    quat_ned_frd_to_enu_flu,
    unix_date,
)
from ..stream import Odometer
from .clock import JUMP_S, VehicleClock
from .reorder import FLOW, HEIGHT, IMU, MAG, ORIENTATION, REFERENCE, WHEELS, Sample
from .source import Setup
from .status import Status

# By `[topics]` key: the sample kind and the message types, in the readers' order of preference.
# The magnetometer rides in the IMU messages: a type is one of its once a message of that type
# carried a reading (`mag_values`).
FAMILIES = {
    "imu": (IMU, TLOG_IMU),
    "flow": (FLOW, TLOG_FLOW),
    "height": (HEIGHT, TLOG_HEIGHT),
    "reference": (REFERENCE, TLOG_GPS),
    "wheels": (WHEELS, TLOG_WHEELS),
    "orientation": (ORIENTATION, TLOG_ATTITUDE),
    "mag": (MAG, TLOG_MAG),
}
# A message type's own stream, whose count a stamp refused off its clock goes to.
KIND_OF = {name: kind for key, (kind, names) in FAMILIES.items() if key != "mag" for name in names}
WANTED = {name for _, names in FAMILIES.values() for name in names}
CLOCK_JUMP_S = 60.0  # a type whose clock is this far from the IMU's keeps another clock
MAX_EARLY = 100_000  # messages kept while the source waits to start
RECEIVE_BUFFER_BYTES = 4 << 20

Values = tuple[float, ...]
# A message as the clock holds it: receipt time (s), its values, its magnetometer's (or None).
Item = tuple[float, Values, Values | None]


# pymavlink's network links, `KIND:HOST:PORT`; the ones that send need a port to send to.
NETWORK = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")
SENDING = ("udpout", "udpbcast", "tcp")


def check_url(url: str, option: str = "--mavlink") -> None:
    """An InputError naming `option` and `url` for a network link's port that is not one:
    pymavlink would print its own retries ('sleeping') on every attempt, or fail on the
    first packet sent (a traceback mid-run)."""
    kind, _, rest = url.partition(":")
    if kind.lower() not in NETWORK:
        return
    port = rest.rpartition(":")[2]
    low = 1 if kind.lower() in SENDING else 0
    if not (port.isdigit() and low <= int(port) <= 65535):
        raise InputError(f"{option} {url}", f"port {port!r} must be a number within {low}..65535")


def connect(url: str, system_id: int, component_id: int, option: str = "--mavlink") -> Any:
    """A pymavlink connection (udpin:, udpout:, tcp:, a serial device 'DEV,BAUD'), or one
    line naming the URL (and the option that gave it) and the problem."""
    check_url(url, option)
    # ODOMETRY is a MAVLink 2 message: speak version 2 from the start (pymavlink reads this
    # when it loads its dialect).
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    try:
        conn = mavutil.mavlink_connection(
            url,
            source_system=system_id,
            source_component=component_id,
            dialect="ardupilotmega",
            autoreconnect=True,
        )
    except Exception as e:  # pymavlink's own: OSError, ValueError, OverflowError (port 99999)
        raise InputError(url, f"cannot open the MAVLink link: {describe(e)}") from None
    sock = getattr(conn, "port", None)
    if isinstance(sock, socket.socket):
        # Room for a few seconds of a fast link while the estimator starts (the kernel caps
        # it at net.core.rmem_max).
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
    return conn


class MavlinkSource:
    """Samples from a MAVLink link. `config` is the user's configuration (--config/--set),
    laid over the link's own settings (flow kind and FRD mounting) as a log's meta is."""

    def __init__(self, url: str, config: Config, connection: Any | None = None) -> None:
        live = config["live"]
        self.name = url
        self.config = config
        self.connection = connection or connect(url, live["system_id"], live["component_id"])
        self.start_wait_s = live["start_wait_s"]
        self.status: Status | None = None  # counts refused messages when set
        self._arrivals = 0
        self._autopilot = -1
        self._first_imu_wall = math.nan
        self._seen: set[str] = set()
        self._seen_mag: set[str] = set()  # the types that carried a magnetometer reading
        self._chosen: dict[int, str] | None = None  # kind -> message type, once started
        # (type, time, receipt, values, magnetometer) while the source waits to start.
        self._early: deque[tuple[str, float, float, Values, Values | None]] = deque(
            maxlen=MAX_EARLY
        )
        self._offset: dict[str, float] = {}  # per type: receipt minus own time (s)
        self._origin: tuple[float, float, float] | None = None
        self._wheels: tuple[float, Values] | None = None
        self._setup: Setup | None = None
        self.clock: VehicleClock[Item] = VehicleClock()

    @property
    def warnings(self) -> list[str]:
        """Clock resets and glitches, for the run's warnings."""
        c = self.clock
        glitches = [
            f"{name}: {n} message(s) stamped more than {JUMP_S:g} s off the type's clock, "
            "and the next back on it, refused"
            for name, n in c.glitches.items()
        ]
        return [*c.warnings, *glitches]

    def poll(self, timeout: float) -> list[Sample]:
        out: list[Sample] = []
        msg = self.connection.recv_match(blocking=True, timeout=timeout)
        while msg is not None:
            self._take(msg, out)
            msg = self.connection.recv_match(blocking=False)
        if self._chosen is None and self._ready():
            self._start(out)
        return out

    def setup(self) -> Setup | None:
        return self._setup

    def close(self) -> None:
        self.connection.close()

    def _take(self, msg: Any, out: list[Sample]) -> None:
        name = msg.get_type()
        received = time.perf_counter()
        if name == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self._autopilot = msg.autopilot
            return
        if name not in WANTED:
            return
        values = message_values(msg)
        if values is None:
            return
        mag = mag_values(msg) if name in TLOG_MAG else None
        # A stamp off its type's clock is held until the next decides (a glitch, a gap, a
        # reset: `clock`); what it releases is taken in order.
        stamp = message_time(msg, time.time())
        refused = self.clock.glitches.get(name, 0)
        for t, item in self.clock.place(name, stamp, received, (received, values, mag)):
            self._take_stamped(name, t, *item, out)
        refused = self.clock.glitches.get(name, 0) - refused
        if refused and self.status is not None and name in KIND_OF:
            self.status.invalid[KIND_OF[name]] += refused

    def _take_stamped(
        self,
        name: str,
        t: float,
        received: float,
        values: Values,
        mag: Values | None,
        out: list[Sample],
    ) -> None:
        if name not in self._offset:
            self._offset[name] = time.time() - t
        self._seen.add(name)
        if mag is not None:
            self._seen_mag.add(name)
        if name in TLOG_IMU and math.isnan(self._first_imu_wall):
            self._first_imu_wall = received
        if self._chosen is None:
            self._early.append((name, t, received, values, mag))
        else:
            self._convert(name, t, received, values, mag, out)

    def _ready(self) -> bool:
        if math.isnan(self._first_imu_wall) or not self._seen & set(TLOG_FLOW):
            return False
        waited = time.perf_counter() - self._first_imu_wall >= self.start_wait_s
        return waited or (bool(self._seen & set(TLOG_GPS)) and self._all_seen())

    def _seen_of(self, key: str) -> set[str]:
        return self._seen_mag if key == "mag" else self._seen

    def _all_seen(self) -> bool:
        """Every family the configuration names explicitly has arrived, and so has every aid
        it may use (whose absence `auto` would otherwise decide for the whole run)."""
        topics, a = self.config["topics"], self.config["attitude"]
        aids = {
            "mag": a["heading_source"] in ("auto", "mag"),
            "orientation": a["heading_source"] in ("auto", "orientation")
            or a["roll_pitch_source"] in ("auto", "orientation")
            or self.config["initial"]["attitude"] in ("auto", "imu"),
        }
        for key, (_, order) in FAMILIES.items():
            want, seen = topics[key], self._seen_of(key)
            if want == "-":
                continue
            if want and want not in seen or not want and aids.get(key) and not seen & set(order):
                return False
        return True

    def _start(self, out: list[Sample]) -> None:
        topics = self.config["topics"]
        chosen: dict[int, str] = {}
        for key, (kind, order) in FAMILIES.items():
            want = topics[key]
            if want == "-":
                continue
            if want and want not in order:
                raise InputError(self.name, f"topics.{key} = '{want}': expected one of {order}")
            pick = want or next((n for n in order if n in self._seen_of(key)), "")
            if pick:
                chosen[kind] = pick
        if chosen.get(IMU) == "RAW_IMU" and self._autopilot == AUTOPILOT_PX4:
            raise InputError(self.name, RAW_IMU_FROM_PX4)
        self._chosen = chosen
        early, self._early = list(self._early), deque()
        for name, t, received, values, mag in early:
            self._convert(name, t, received, values, mag, out)
        self._setup = self._make_setup(out, self._usable_mag(out))

    def _usable_mag(self, out: list[Sample]) -> str:
        """As the tlog reader leaves out a magnetometer stream in a wrong unit (its median
        field out of range), the link leaves out its magnetometer when the samples seen while
        it waited say so: they are taken out of `out`, the type is no longer passed on, and
        the note saying so is returned ('' when it passed). A single corrupt reading costs
        only itself, in the Odometer."""
        got = [s[3] for s in out if s[1] == MAG]
        if self._chosen is None or not got:
            return ""
        b = np.array(got, dtype=np.float64).reshape(len(got), 3)
        try:
            mag_median(np.linalg.norm(b, axis=1), Origin(self.name, "magnetometer sample", 1))
        except InputError as e:
            self._chosen.pop(MAG, None)
            out[:] = [s for s in out if s[1] != MAG]
            return f"magnetometer left out: {e}"
        return ""

    def _make_setup(self, early: list[Sample], mag_note: str) -> Setup:
        """How the estimator starts, from the link's settings and its `early` samples
        (`mag_note`: why the magnetometer was left out, '' when it was not)."""
        assert self._chosen is not None
        flow = self._chosen[FLOW]
        kind = "angular" if flow == "OPTICAL_FLOW_RAD" else "metric"
        meta = {"flow": {"kind": kind, "mount_rpy_deg": list(FRD_SENSOR_MOUNT_RPY_DEG)}}
        cfg = build_config(meta, [self.config], meta_source=f"{self.name} (MAVLink)")
        if cfg["flow"]["kind"] != kind:
            raise InputError(
                self.name,
                f"{flow} is {kind} flow but {named(cfg, 'flow.kind')} (set it to {kind!r})",
            )
        # The site where the first GPS fix is, on the ground station's date (the tlog reader
        # takes its first receipt's): the magnetic field's model.
        if self._origin is not None:
            cfg = site_at_fix(cfg, self._origin, self.name)
        if not cfg["site"]["date"] and (day := unix_date(time.time())):
            cfg = cfg.replace({"site": {"date": day}}, where=f"{self.name} (the clock's date)")
        chosen = self._chosen
        has_mag = chosen.get(MAG) in self._seen_mag
        has_orientation = chosen.get(ORIENTATION) in self._seen
        calibration = load_calibration(cfg)
        cfg, note = resolve_aids(cfg, has_mag, has_orientation, calibration, self.name, "the link")
        # Dead reckoning starts on the first GPS fix (the reference's origin) when there is one.
        position0 = np.zeros(3) if self._origin is not None else None
        imu_quat, imu_sigma = self._start_attitude(cfg, early)
        start = StartInputs(imu_quat=imu_quat, imu_sigma=imu_sigma, source=self.name)
        notes = tuple(n for n in (mag_note, note) if n)

        def odometer(history: int) -> Odometer:
            odo = Odometer(
                cfg, position0=position0, calibration=calibration, history=history, start=start
            )
            odo.notes = notes
            return odo

        return Setup(cfg, odometer, self._origin)

    def _start_attitude(
        self, cfg: Config, early: list[Sample]
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The autopilot's attitude (FLU in ENU) and its sigmas at the first sample, as a run
        starts from a log's orientation stream (`orientation_at`); with `initial.attitude =
        imu`, an InputError when there is none."""
        got = sorted((s[0], s[3]) for s in early if s[1] == ORIENTATION)
        t0 = min((s[0] for s in early if s[1] in (IMU, FLOW)), default=math.nan)
        t = np.array([e[0] for e in got])
        v = np.array([e[1] for e in got]).reshape(len(got), 7)
        quat, sigma = orientation_at(cfg, t0, t, v[:, :4], v[:, 4:])
        if quat is None and cfg["initial"]["attitude"] == "imu":
            if cfg["topics"]["orientation"] == "-":
                raise InputError(
                    self.name,
                    "initial.attitude = imu needs an orientation: topics.orientation = '-'",
                )
            raise InputError(
                self.name,
                "initial.attitude = imu needs the autopilot's attitude (ATTITUDE_QUATERNION or "
                "ATTITUDE): none usable arrived within live.start_wait_s",
            )
        return quat, sigma

    def _convert(
        self,
        name: str,
        t: float,
        received: float,
        values: Values,
        mag: Values | None,
        out: list[Sample],
    ) -> None:
        chosen = self._chosen
        assert chosen is not None
        imu = chosen.get(IMU)
        if imu is None or name not in chosen.values():
            return
        # A type on another clock than the IMU's (UNIX time) is re-timed through the receipt.
        jump = self._offset[name] - self._offset.get(imu, self._offset[name])
        if abs(jump) > CLOCK_JUMP_S:
            t += jump
        # One message may feed two streams: an IMU message's magnetometer.
        for kind, pick in chosen.items():
            v = mag if kind == MAG else values
            if pick != name or v is None:  # v None: no magnetometer reading in this one
                continue
            sample = self._sample(kind, t, v)
            if sample is None:
                if self.status is not None:
                    self.status.invalid[kind] += 1
                continue
            self._arrivals += 1
            out.append((sample[0], kind, self._arrivals, sample[1], received))

    def _sample(self, kind: int, t: float, v: Values) -> tuple[float, Values] | None:
        """(time, values) in the project's units and frames, or None for an unusable one."""
        if not all(math.isfinite(x) for x in v[:2]):
            return None
        if kind == IMU:
            if not all(math.isfinite(x) for x in v):
                return None
            return t, (v[0], -v[1], -v[2], v[3], -v[4], -v[5])
        if kind == MAG:
            if not all(math.isfinite(x) for x in v):
                return None
            return t, tuple(frd_to_flu(np.asarray(v)).tolist())
        if kind == ORIENTATION:
            # Sigmas not reported (NaN), as the tlog reader's orientation stream has them.
            q = attitude_quats(v)
            if not is_rotation(q)[0]:
                return None
            return t, (*quat_ned_frd_to_enu_flu(q)[0].tolist(), math.nan, math.nan, math.nan)
        if kind == FLOW:
            # The sensor's own distance, unless a range finder is streamed (its readings
            # fill in the height at the flow time, as the reader interpolates them).
            has_range = HEIGHT in (self._chosen or {})
            height = math.nan if has_range or not v[2] > 0.0 else float(v[2])
            # [flow] time_offset_s: the reorder buffer puts the sample where it belongs.
            t_flow = float(flow_time(t, v[4], v[5])) - self.config["flow"]["time_offset_s"]
            return t_flow, (v[0], v[1], height, v[3])
        if kind == HEIGHT:
            return t, v
        if kind == REFERENCE:
            return t, self._enu(v)
        wheels = self._wheels
        self._wheels = (t, v)
        speeds = None if wheels is None else wheel_speeds(wheels[0], wheels[1], t, v)
        return None if speeds is None else (t, speeds)

    def _enu(self, lla: tuple[float, ...]) -> tuple[float, float, float]:
        """A fix (lat deg, lon deg, alt m) as ENU m about the first fix."""
        import pymap3d

        if self._origin is None:
            self._origin = (float(lla[0]), float(lla[1]), float(lla[2]))
        e, n, u = pymap3d.geodetic2enu(lla[0], lla[1], lla[2], *self._origin)
        return float(e), float(n), float(u)
