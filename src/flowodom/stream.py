"""Streaming dead reckoning: the compiled step fed one sample at a time (`Odometer`).

The same `odometry.step` as the batch run, with the same set-up (`start`), so a log fed sample
by sample in time order gives the batch run's numbers (tested to 1e-9). `Odometer.for_log`
starts one with exactly the configuration and start pose `batch.run` would use for a log.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import state as S
from .calibration import online
from .calibration.curves import Calibration, load_calibration
from .checks import (
    ACCEL,
    ANGULAR_FLOW,
    GYRO,
    HEIGHT,
    IMU_NAMES,
    MAG,
    MAG_NAMES,
    METRIC_FLOW,
    MIN_HEIGHT_M,
    POSITION,
    TIME,
    WHEEL_SPEED,
    Bound,
    Origin,
    check_accel_scale,
    check_finite,
    check_quaternions,
    height_problem,
    quality_problem,
)
from .config import Config, ConfigLayer, build_config, for_log, named
from .constants import STANDARD_GRAVITY
from .errors import ConfigError, FlowodomError, InputError, SplitError
from .estimator import gaps, tilt
from .estimator.odometry import grow_covariance, rows_to_trajectory, state_warnings, step, write_row
from .estimator.params import make_params, nominal_imu_rate
from .estimator.start import (
    StartInputs,
    feeds_reference,
    initial_pose,
    initial_state,
    setup,
    start_inputs,
)
from .log import Log
from .pose import Pose
from .trajectory import Trajectory

Array = NDArray[np.float64]

# Where the errors about the start pose point: values given in code, not a file's rows.
_ORIGIN = Origin("Odometer", single=True)
# By event kind (state.EV_*).
_STREAMS = ("IMU", "flow", "wheels", "stationary", "reference", "magnetometer", "orientation")
# Each stream's values by their log-format columns (an angular flow's wx, wy are vx, vy here).
_FIELDS = (
    ("gx", "gy", "gz", "ax", "ay", "az"),
    ("vx", "vy", "height", "quality"),
    tuple(f"wheel {i + 1}" for i in range(S.MAX_WHEELS)),
    ("stationary",),
    ("x", "y", "z"),
    ("mx", "my", "mz"),
    ("qw", "qx", "qy", "qz", "sigma_roll", "sigma_pitch", "sigma_yaw"),
)
# The bounds a file's streams are held to (checks.py), by the sample's values they apply to.
Checks = tuple[tuple[Bound, slice, tuple[str, ...]], ...]
_IMU_CHECKS: Checks = ((GYRO, slice(0, 3), IMU_NAMES[:3]), (ACCEL, slice(3, 6), IMU_NAMES[3:]))
_FLOW_CHECKS: dict[str, Checks] = {
    kind: ((bound, slice(0, 2), names), (HEIGHT, slice(2, 3), ("height",)))
    for kind, bound, names in (
        ("metric", METRIC_FLOW, ("vx", "vy")),
        ("angular", ANGULAR_FLOW, ("wx", "wy")),
    )
}
_WHEEL_CHECKS: Checks = (
    (WHEEL_SPEED, slice(0, S.MAX_WHEELS), tuple(f"wheel {i}" for i in range(S.MAX_WHEELS))),
)
_REFERENCE_CHECKS: Checks = ((POSITION, slice(0, 3), ("x", "y", "z")),)
_MAG_CHECKS: Checks = ((MAG, slice(0, 3), MAG_NAMES),)
ANGLE_SIGMA = Bound(2 * math.pi, "orientation sigma", "rad", "looks like degrees (rad wanted)")
# The sigmas' (rad) bound: no angle's 1-sigma is over 2 pi (the quaternion's norm is
# `check_quaternions`').
_ORIENTATION_CHECKS: Checks = (
    (ANGLE_SIGMA, slice(4, 7), ("sigma_roll", "sigma_pitch", "sigma_yaw")),
)


def _fast_limit(checks: Checks) -> float:
    """The smallest bound of `checks` (inf without any): a sample whose values' magnitudes
    sum to no more passes every one of them."""
    return min((bound.limit for bound, _, _ in checks), default=math.inf)


class Odometer:
    """Streaming dead reckoning: feed samples in time order, read `pose` at any time.

    `attitude0` (qw qx qy qz) and `position0` (ENU m) fix the start; otherwise `[initial]`
    decides, and a tilt from the accelerometer makes the odometer hold the first
    `accel_window_s` seconds of samples until it knows it. At equal time stamps feed the IMU
    sample first (the batch order).

    `history` is how many of the latest poses `trajectory()` (and calibration window verdicts,
    `windows`) it keeps: 0 (default) keeps only the latest pose (`pose`), so a long stream
    uses constant memory; None keeps everything.
    """

    def __init__(
        self,
        config: Config | Mapping[str, Any] | None = None,
        *,
        attitude0: Sequence[float] | Array | None = None,
        position0: Sequence[float] | Array | None = None,
        calibration: Calibration | None = None,
        history: int | None = 0,
        start: StartInputs | None = None,
    ) -> None:
        if history is not None and history < 0:
            raise InputError("Odometer", f"history = {history!r} must be >= 0 or None")
        self.config = config if isinstance(config, Config) else build_config(None, [config or {}])
        if self.config["speed"]["scale"] == "batch":
            raise self.config.error("speed.scale", "speed.scale = 'batch' is post hoc: use run()")
        if calibration is None:
            calibration = load_calibration(self.config)
        self._calibration = calibration
        self._prm = np.empty(0)
        self._windows: deque[Array] = deque(maxlen=history)
        # Output rows: a ring of the last `history` poses (at least the latest), or every pose.
        self._history = history
        self._out = np.empty((1024 if history is None else max(history, 1), S.OUT_WIDTH))
        self._row = np.full(S.EVENT_WIDTH, np.nan)
        self._t_last = -math.inf
        # Each stream's latest time: a time repeated within one stream is an error (as in a
        # file); across streams equal times are ordinary.
        self._t_stream = [-math.inf] * len(_STREAMS)
        # What `for_log` chose for itself (the heading's source) and why.
        self.notes: tuple[str, ...] = ()
        self._flow_checks = _FLOW_CHECKS[self.config["flow"]["kind"]]
        # By event kind (state.EV_*): what the fast path of `_feed` holds a sample's sum to.
        checks = (
            _IMU_CHECKS,
            self._flow_checks,
            _WHEEL_CHECKS,
            (),
            _REFERENCE_CHECKS,
            _MAG_CHECKS,
            _ORIENTATION_CHECKS,
        )
        self._fast = [_fast_limit(c) for c in checks]
        # The reference is a stream of the estimator only while the calibration learns from it.
        self._uses_reference = feeds_reference(self.config)
        self._st: Array | None = None
        self._pending: list[tuple[int, float, Array]] = []
        self._t_first_imu = math.nan
        # What the start is known from besides the IMU's start-up window (which it waits for).
        start = start or StartInputs()
        if attitude0 is not None:
            quat = _vector(attitude0, 4, "attitude0")
            check_quaternions(quat[None, :], _ORIGIN)
            start = replace(start, quat=quat)
        if position0 is not None:
            position = _vector(position0, 3, "position0")
            check_finite(position[None, :], _ORIGIN, ("x", "y", "z"))
            POSITION.check(position[None, :], _ORIGIN, ("x", "y", "z"))
            start = replace(start, position=position)
        self._start_inputs = start
        ini = self.config["initial"]
        mode = ini["attitude"]
        needs_accel = mode in ("accel", "track") or (mode == "auto" and start.quat is None)
        att = self.config["attitude"]
        needs_rate = tilt.gravity_on(att) and att["imu_rate_hz"] <= 0.0
        if start.quat is None and mode == "reference":
            message = f"{named(self.config, 'initial.attitude')} needs attitude0"
            raise InputError("Odometer", message, field="attitude0")
        if needs_accel or needs_rate:
            self._check_setup()
        else:
            self._start(np.empty(0), None)

    @classmethod
    def for_log(
        cls,
        log: Log,
        config: ConfigLayer | Sequence[ConfigLayer] | None = None,
        sets: Iterable[str] = (),
        calibration: Calibration | None = None,
        history: int | None = 0,
    ) -> Odometer:
        """An Odometer set up as `batch.run(log, config, sets)` would be: the log's own
        settings under `config` and `sets`, starting as the batch run starts (from the log's
        reference, the IMU's own orientation or the reference's course, as `[initial]`
        says), with what the online calibration learned against the reference before
        `initial.time_s` (`start.learned_before`). Feed it the log's samples in time order
        (from `initial.time_s` when set), the flow's at their stamps minus `[flow]
        time_offset_s` and the lag `[flow] lag_from_gyro` finds (`flowlag.timed`, as `run` and
        a replay take them)."""
        ready = setup(log, for_log(log, config, sets), calibration, own_wheels=False)
        start = replace(start_inputs(ready.config, ready.log), learned=ready.learned)
        odo = cls(ready.config, calibration=ready.calibration, history=history, start=start)
        odo._windows.extend(ready.windows.records)
        odo.notes = ready.notes
        return odo

    def _check_setup(self) -> None:
        """What the set-up can refuse without a sample, refused now rather than at the end of
        the start-up window: the parameters (but the tilt filter's design, which needs the
        window's IMU rate) and the initial pose (from a stand-in level accelerometer)."""
        no_tilt = {"gravity_tilt": False, "roll_pitch_source": "gyro"}
        make_params(self.config.replace({"attitude": no_tilt}), self._calibration)
        level = np.array([[0.0, 0.0, STANDARD_GRAVITY]])
        initial_pose(self.config, replace(self._start_inputs, accel=level, gyro=np.zeros((1, 3))))

    def _start(self, imu_t: Array, imu: Array | None) -> None:
        """Set up from the start-up window's IMU samples (gyro, accel columns), exactly as
        `run` does."""
        start = self._start_inputs
        if imu is not None:
            # The start-up window is where a stream in g or mg shows, as a file's median does.
            check_accel_scale(imu[:, 3:6], _ORIGIN)
            start = replace(start, accel=imu[:, 3:6], gyro=imu[:, :3])
        pose = initial_pose(self.config, start)
        rate = nominal_imu_rate(self.config, imu_t)
        self._prm = make_params(self.config, self._calibration, rate)
        self._st = initial_state(pose, start.learned)

    def _feed(self, kind: int, t: float, values: Sequence[float], checks: Checks = ()) -> bool:
        t = float(t)
        # The usual sample passes in a few C-level operations: in time, and its values' sum
        # of magnitudes (NaN and inf never pass) within the smallest bound of its checks.
        if not (
            self._t_stream[kind] < t
            and self._t_last <= t
            and -TIME.limit <= t <= TIME.limit
            and sum(map(abs, values)) <= self._fast[kind]
        ):
            self._check(kind, t, values, checks)
        previous = self._t_last, self._t_stream[kind]
        self._t_last = t
        self._t_stream[kind] = t
        row = self._row
        row[:] = np.nan
        row[: len(values)] = values
        try:
            return self._hold(kind, t, row) if self._st is None else self._step(kind, t, row)
        except InputError:
            self._t_last, self._t_stream[kind] = previous  # refused: as if never fed
            raise

    def _hold(self, kind: int, t: float, row: Array) -> bool:
        """Before the start: keep the sample until the start-up window is complete, then
        start and run everything held (whether a pose was written)."""
        self._pending.append((kind, t, row.copy()))
        first_imu = self._t_first_imu
        if kind == S.EV_IMU and math.isnan(first_imu):
            self._t_first_imu = t
        window = self.config["initial"]["accel_window_s"]
        if not t >= self._t_first_imu + window:  # also while no IMU sample came (nan)
            return False
        t_end = self._t_first_imu + window
        first = [e for e in self._pending if e[0] == S.EV_IMU and e[1] <= t_end]
        pending, self._pending = self._pending, []
        kept = len(self._windows)  # those learned before initial.time_s (`for_log`) stay
        try:
            self._start(np.array([e[1] for e in first]), np.array([e[2][:6] for e in first]))
            wrote = False
            for kind_p, t_p, row_p in pending:
                # A copy: the step turns the payload in place (the IMU's mounting), and the
                # held rows must stay as fed should the release be refused.
                wrote = self._step(kind_p, t_p, row_p.copy()) or wrote
        except FlowodomError as e:
            # Refused at the release (an accelerometer in g, a tilt filter the IMU's rate
            # cannot have, a split among the samples held): not started, this sample refused.
            self._st, self._prm, self._pending = None, np.empty(0), pending[:-1]
            self._t_first_imu = first_imu
            while len(self._windows) > kept:
                self._windows.pop()
            if isinstance(e, InputError):
                raise
            # The configuration's own source (a fragment) says less than the key the message names.
            key = e.key if isinstance(e, ConfigError) else None
            text = e.message if isinstance(e, ConfigError) else str(e)
            raise InputError(
                "Odometer", text, field=key if key and key not in text else None
            ) from None
        return wrote

    def _check(self, kind: int, t: float, values: Sequence[float], checks: Checks) -> None:
        """Every check of a sample, each with its own message (InputError)."""
        _check_time(t)
        if not t >= self._t_last:
            raise InputError(
                "Odometer",
                f"time {t!r} s is before the previous sample {self._t_last!r} s",
                field="t",
            )
        if not t > self._t_stream[kind]:
            raise InputError(
                "Odometer",
                f"time {t!r} s is duplicated in the {_STREAMS[kind]} stream: time must "
                "strictly increase within a stream",
                field="t",
            )
        for v, name in zip(values, _FIELDS[kind], strict=False):
            if not math.isfinite(v):
                message = f"non-finite value {float(v)!r} at t = {t!r} s"
                raise InputError("Odometer", message, field=name)
        for bound, part, names in checks:
            bound.check_sample(values[part], names, "Odometer")

    def _step(self, kind: int, t: float, row: Array) -> bool:
        assert self._st is not None
        k = int(self._st[S.NOUT])
        if self._history is not None:
            k %= len(self._out)
        elif k == len(self._out):
            self._out = np.concatenate([self._out, np.empty_like(self._out)])
        nwin = self._st[S.ONLINE_NWIN]
        wrote = bool(step(kind, t, row, self._st, self._prm, self._out, k))
        split = gaps.refused(self._st, self._prm) if self._st[S.GAP_STOP] != 0.0 else None
        if split is not None:
            # The sample was not processed (the state is as before it): refuse it alone,
            # and forget the refusal's record too.
            self._st[S.GAP_STOP : S.GAP_STOP + 4] = 0.0
            raise SplitError("Odometer", split[2])
        if self._st[S.ONLINE_NWIN] > nwin:
            self._windows.append(self._st[S.ONLINE_LAST : S.ONLINE_LAST + S.REC_SIZE].copy())
        return wrote

    def add_imu(self, t: float, gyro: Sequence[float], accel: Sequence[float]) -> None:
        """IMU sample: gyro rad/s, accel m/s^2 (specific force), body frame."""
        values = (gyro[0], gyro[1], gyro[2], accel[0], accel[1], accel[2])
        self._feed(S.EV_IMU, t, values, _IMU_CHECKS)

    def add_flow(
        self, t: float, vx: float, vy: float, height: float, quality: float = math.nan
    ) -> Pose | None:
        """Flow sample (sensor frame m/s; with [flow] kind = angular, rad/s about the sensor axes,
        docs/angular-flow.md), height m; returns the new pose, None if held/dropped."""
        if not height >= MIN_HEIGHT_M:
            raise InputError("Odometer", f"{height_problem(height)} at t = {t!r} s", field="height")
        bad_quality = None if math.isnan(quality) else quality_problem(quality)
        if bad_quality:
            raise InputError("Odometer", bad_quality, field="quality")
        values = (vx, vy, height) if math.isnan(quality) else (vx, vy, height, quality)
        return self.pose if self._feed(S.EV_FLOW, t, values, self._flow_checks) else None

    def add_wheels(self, t: float, speeds: Sequence[float]) -> None:
        """Wheel surface speeds (m/s, forward positive), up to `state.MAX_WHEELS` wheels."""
        if not 1 <= len(speeds) <= S.MAX_WHEELS:
            message = f"1 to {S.MAX_WHEELS} wheel speeds expected, got {len(speeds)}"
            raise InputError("Odometer", message, field="speeds")
        self._feed(S.EV_WHEELS, t, tuple(speeds), _WHEEL_CHECKS)

    def add_stationary(self, t: float, stationary: bool) -> None:
        """The vehicle's own knowledge that it is parked (from t on)."""
        self._feed(S.EV_STATIONARY, t, (1.0 if stationary else 0.0,))

    def add_mag(self, t: float, field_ut: Sequence[float]) -> None:
        """Magnetometer sample: the field (uT) as measured on the sensor's axes, before iron
        correction and `[mag] mount_rpy_deg` (`[attitude] heading_source`)."""
        self._feed(S.EV_MAG, t, (field_ut[0], field_ut[1], field_ut[2]), _MAG_CHECKS)

    def add_orientation(
        self,
        t: float,
        quat_wxyz: Sequence[float],
        sigma_rpy: Sequence[float] = (math.nan, math.nan, math.nan),
    ) -> None:
        """The vehicle's own attitude (autopilot, AHRS): qw qx qy qz body to world (ENU, or as
        `[imu] orientation_frame` and `orientation_north` say) and its roll, pitch, yaw
        1-sigma (rad; NaN: not reported, `[attitude] orientation_sigma_deg`)."""
        q = _vector(quat_wxyz, 4, "quat_wxyz")
        check_quaternions(q[None, :], _ORIGIN)
        sig = tuple(0.0 if math.isnan(s) else float(s) for s in sigma_rpy[:3])
        self._feed(S.EV_ORIENTATION, t, (q[0], q[1], q[2], q[3], *sig), _ORIENTATION_CHECKS)

    def add_reference(self, t: float, position_enu: Sequence[float]) -> None:
        """A reference position (ENU m: motion capture, a GPS fix) for the online calibration
        to learn against with `[online] source = reference` (otherwise, and with
        `initial.time_s`, where the reference is the outage's: `for_log`, only checked)."""
        p = _vector(position_enu, 3, "position_enu")
        if self._uses_reference:
            self._feed(S.EV_REFERENCE, t, (p[0], p[1], p[2]), _REFERENCE_CHECKS)
            return
        # Not a stream of the estimator: its values are checked, its times are not ordered.
        check_finite(p[None, :], _ORIGIN, ("x", "y", "z"))
        POSITION.check(p[None, :], _ORIGIN, ("x", "y", "z"))

    @property
    def pose(self) -> Pose | None:
        """The estimate after the latest flow sample (None before the first)."""
        if self._st is None or self._st[S.NOUT] == 0:
            return None
        return Pose.from_row(self._out[(int(self._st[S.NOUT]) - 1) % len(self._out)].copy())

    def pose_at(self, t: float) -> Pose | None:
        """The latest pose with its covariance grown to time t (s) as the estimator grows it
        over an interval without flow (the last velocity, speed and gyro noise): what is known
        at t when the flow sensor has gone silent, stamped t. Position and attitude stay
        those of the last flow sample. A later time no sample could have (NaN, inf, beyond
        1e10 s) is an InputError: the covariance would grow without bound."""
        pose = self.pose
        if pose is None or t <= pose.t:  # -inf too: `t_last` before any sample
            return pose
        _check_time(t)
        assert self._st is not None
        st = self._st.copy()
        grow_covariance(st, self._prm, t)
        out = np.empty((1, S.OUT_WIDTH))
        write_row(st, self._prm, t, out, 0)
        return Pose.from_row(out[0])

    @property
    def count(self) -> int:
        """Poses made so far (kept or not)."""
        return 0 if self._st is None else int(self._st[S.NOUT])

    def latest(self, n: int) -> list[Pose]:
        """The last n poses made, oldest first, as far as they are kept (`history`; the latest
        always is): e.g. the poses made at once when the start-up window is released."""
        count = self.count
        kept = count if self._history is None else min(count, max(self._history, 1))
        slots = np.arange(count - min(n, kept), count)
        if self._history is not None:
            slots %= len(self._out)
        return [Pose.from_row(self._out[k].copy()) for k in slots]

    @property
    def t_last(self) -> float:
        """Time (s) of the latest sample fed (-inf before the first)."""
        return self._t_last

    @property
    def windows(self) -> online.Windows:
        """The closed calibration windows' verdicts kept (`history`), oldest first."""
        source = self.config["online"]["source"]
        if not self._windows:
            return online.empty_windows(source)
        return online.Windows(np.array(self._windows), source)

    @property
    def warnings(self) -> tuple[str, ...]:
        """Gaps, clipped IMU spans, a gyro in deg/s and calibration fallbacks so far, as
        messages (empty when none)."""
        if self._st is None:
            return ()
        return state_warnings(self._st, self._prm)

    def trajectory(self) -> Trajectory:
        """The poses kept (`history`): every pose so far with history=None, else the last
        `history` of them, oldest first."""
        n = 0 if self._st is None else int(self._st[S.NOUT])
        if self._history is None:
            return rows_to_trajectory(self._out[:n].copy())
        keep = min(n, self._history)
        slots = np.arange(n - keep, n) % len(self._out)
        return rows_to_trajectory(self._out[slots])


def _check_time(t: float) -> None:
    """A time (s) a sample may have: finite and within the bound of a file's times."""
    if not math.isfinite(t):
        raise InputError("Odometer", f"time {t!r} s is not finite", field="t")
    TIME.check_sample((t,), ("t",), "Odometer")


def _vector(v: Sequence[float] | Array, n: int, name: str) -> Array:
    """`v` as n floats, or an InputError saying what it is."""
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("Odometer", f"{name} must be {n} numbers") from None
    if a.shape != (n,):
        raise InputError("Odometer", f"{name} must be {n} numbers, got shape {a.shape}")
    return a
