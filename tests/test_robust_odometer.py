"""Property-based robustness of the streaming `Odometer` (docs/robustness.md).

A state machine (hypothesis.stateful) starts an Odometer with a few configuration keys drawn
from their domains in the configuration table, then feeds it IMU, flow, wheel and stationary
samples and asks `pose_at`: mostly plausible samples in time order, some with non-finite or
huge values, times repeated, going back, jumping by a gap or beyond the time bound. The
properties:

- every call returns, or raises the one documented `InputError` (`FlowodomError` at the
  start) with a one-line message; never another exception;
- every pose is finite, its covariance symmetric positive semi-definite, the poses of
  `add_flow` in increasing time, and `pose_at`'s stamped at the time asked with a yaw variance
  at least the latest pose's;
- a refused sample leaves the state as it was (every state array compared);
- the accepted samples, made into a `Log`, give the batch run's poses to 1e-9 when the batch
  run accepts them and they came in its order.

Examples are derandomised (the same every run); FLOWODOM_HYPOTHESIS_EXAMPLES=N runs N random
ones instead.
"""

from __future__ import annotations

import math
import os
import re
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from hypothesis import HealthCheck, event, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, rule

from flowodom import Odometer, run
from flowodom import state as S
from flowodom.config.schema import SCHEMA
from flowodom.errors import FlowodomError, InputError
from flowodom.log import FlowStream, ImuStream, Log, ReferenceStream, StationaryStream, WheelStream
from flowodom.trajectory import cov_from_pairs

_EXAMPLES = int(os.environ.get("FLOWODOM_HYPOTHESIS_EXAMPLES", "0"))

# Sections whose keys shape the estimate (the others are read by evaluation, live, readers).
# initial.time_s cuts a log before a batch run only (Odometer.for_log cuts it too).
_SECTIONS = ("motion", "imu", "flow", "noise", "site", "attitude", "stationary", "speed")
_SECTIONS += ("wheels", "gaps", "online", "initial")
_SKIP = {"initial.time_s", "speed.calibration", "speed.condition"}
_INTERVAL = re.compile(r"([\[(])\s*(\S+),\s*(\S+)\s*([\])])")

# Values beyond the plausible: non-finite, huge, just past or at a bound (log.py), tiny.
ODD = (math.nan, math.inf, -math.inf, 1e308, -1e300, 40.000001, 40.0, 20.0, 2000.0, 1e3)
ODD += (0.0, -0.0, 5e-324, 1e-300)


def _domain_values(key: Any) -> st.SearchStrategy[Any]:
    """A key's values from its domain: its ends (where they belong to it), and inside."""
    if key.choices is not None:
        return st.sampled_from(key.choices)
    if isinstance(key.default, bool):
        return st.booleans()
    m = _INTERVAL.fullmatch(key.domain or "")
    if m is None:
        return st.just(key.default)
    lo, hi = float(m[2]), float(m[3])
    ends = [v for v, ok in ((lo, m[1] == "["), (hi, m[4] == "]")) if ok]
    inside = st.floats(lo, hi, exclude_min=m[1] == "(", exclude_max=m[4] == ")")
    one = st.one_of(st.sampled_from(ends), inside) if ends else inside
    if isinstance(key.default, int):
        one = st.integers(int(max(lo, -1e6)), int(min(hi, 1e6)))
    if isinstance(key.default, list):
        return st.lists(one, min_size=len(key.default), max_size=len(key.default))
    return one


KEYS = {
    f"{section}.{name}": key
    for section in _SECTIONS
    for name, key in SCHEMA[section][1].items()
    if f"{section}.{name}" not in _SKIP
}


@st.composite
def overrides(draw: st.DrawFn) -> dict[str, dict[str, Any]]:
    """A configuration fragment: a plausible base and a few keys anywhere in their domains."""
    cfg: dict[str, dict[str, Any]] = {
        "speed": {"scale": draw(st.sampled_from(["none", "none", "online"]))},
        "initial": {"attitude": draw(st.sampled_from(["auto", "config", "accel"]))},
    }
    if draw(st.booleans()):
        cfg["attitude"] = {"gravity_tilt": False}
    for name in draw(st.lists(st.sampled_from(sorted(KEYS)), max_size=4, unique=True)):
        section, key = name.split(".")
        cfg.setdefault(section, {})[key] = draw(_domain_values(KEYS[name]))
    return cfg


ATTITUDE_CELLS = (0.0, 0.5, -0.5, 1.0, math.nan)  # an attitude0 mostly not a unit quaternion
# Mostly a sensor's ordinary steps; now and then a tie, a step back, a gap or a jump.
STEPS = (0.01,) * 12 + (0.005, 0.02, 0.05, 1e-9, 0.0, -0.003, -1e3, 0.7, 7.0, 100.0, 1e4, 1e10)
TIMES = (math.nan, math.inf, -math.inf, 1e308, -1e10 - 1.0, 1e10)


@st.composite
def times(draw: st.DrawFn, last: float) -> float:
    if draw(st.integers(0, 40)) == 0:
        return draw(st.sampled_from(TIMES))
    base = last if math.isfinite(last) else 0.0
    return base + draw(st.sampled_from(STEPS))


@st.composite
def value(draw: st.DrawFn, plausible: st.SearchStrategy[float]) -> float:
    """A plausible value, one time in about thirty an odd one."""
    return draw(st.sampled_from(ODD) if draw(st.integers(0, 29)) == 0 else plausible)


SMALL = st.floats(-1.0, 1.0)


@dataclass
class Sample:
    kind: int  # state.EV_*
    t: float
    values: tuple[float, ...]


def _snapshot(o: Odometer) -> dict[str, Any]:
    """Everything a refused sample must leave as it was."""
    return {
        "st": None if o._st is None else o._st.copy(),
        "prm": o._prm.copy(),
        "t_last": o._t_last,
        "t_stream": list(o._t_stream),
        "t_first_imu": o._t_first_imu,
        "pending": [(k, t, r.copy()) for k, t, r in o._pending],
        "windows": len(o._windows),
        "count": o.count,
    }


def _equal(x: Any, y: Any) -> bool:
    """Exactly equal, NaN equal to NaN (np.testing's asserts cost a third of this test)."""
    if x is None or y is None:
        return x is y
    a, b = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


def _assert_same(a: dict[str, Any], b: dict[str, Any]) -> None:
    for k in ("st", "prm", "t_first_imu", "t_last", "t_stream", "windows", "count"):
        assert _equal(a[k], b[k]), (k, a[k], b[k])
    assert len(a["pending"]) == len(b["pending"])
    for (k1, t1, r1), (k2, t2, r2) in zip(a["pending"], b["pending"], strict=True):
        assert (k1, t1) == (k2, t2) and _equal(r1, r2), (k1, t1, r1, r2)


def _assert_valid_cov(cov: np.ndarray) -> None:
    assert np.isfinite(cov).all()
    np.testing.assert_array_equal(cov, cov.T)
    eig = np.linalg.eigvalsh(cov)
    assert eig[0] >= -1e-12 * max(float(np.abs(eig).max()), 1e-300), eig


def _assert_valid_row(row: np.ndarray) -> None:
    """A pose's output row: the pose finite, a unit quaternion, and no column infinite (some
    are NaN by design: quality not reported, no scale known yet)."""
    pos, q = row[S.OUT_POS : S.OUT_POS + 3], row[S.OUT_Q : S.OUT_Q + 4]
    assert np.isfinite(row[S.OUT_T]) and np.isfinite(pos).all() and np.isfinite(q).all(), row
    assert np.isfinite(row[S.OUT_RPY : S.OUT_RPY + 3]).all() and np.isfinite(row[S.OUT_SPEED])
    assert abs(np.linalg.norm(q) - 1.0) < 1e-9
    assert not np.isinf(row).any(), row


class OdometerMachine(RuleBasedStateMachine):
    """One Odometer fed an arbitrary sequence of calls."""

    def __init__(self) -> None:
        super().__init__()
        self.o: Odometer | None = None
        self.cfg: dict[str, dict[str, Any]] = {}
        self.accepted: list[Sample] = []
        self.t = 0.0
        self.wheels = 2
        self.quality = False  # whether flow samples report their quality
        self.t_pose = -math.inf
        self.start: tuple[Any, Any] = (None, None)
        self.history: int | None = None

    @initialize(
        cfg=overrides(),
        attitude0=st.integers(0, 9).flatmap(
            lambda i: (
                st.lists(st.sampled_from(ATTITUDE_CELLS), min_size=4, max_size=4)
                if i == 0
                else st.sampled_from([None, None, None, [1.0, 0.0, 0.0, 0.0], [0.6, 0.0, 0.0, 0.8]])
            )
        ),
        position0=st.sampled_from([None] * 6 + [[1.0, -2.0, 0.5], [1e300, 0.0, 0.0]]),
        quality=st.booleans(),
        history=st.sampled_from([None, None, 0, 1, 5]),
        wheels=st.integers(1, 3),
        t0=st.sampled_from([0.0, 1.7e9, -3.0]),
    )
    def start_odometer(self, cfg, attitude0, position0, quality, history, wheels, t0) -> None:
        self.history, self.wheels, self.t, self.quality = history, wheels, t0, quality
        try:
            self.o = Odometer(cfg, attitude0=attitude0, position0=position0, history=history)
        except FlowodomError as e:
            self._one_line(e)
            event("refused at the start")
            event(f"refused at the start: {str(e)[:70]}")
            # Carry on with the plain configuration: the samples' properties still hold.
            cfg, attitude0, position0 = {"speed": {"scale": "none"}}, None, None
            self.o = Odometer(cfg, history=history)
        self.cfg, self.start = cfg, (attitude0, position0)

    def _one_line(self, e: BaseException) -> None:
        text = str(e)
        assert text and "\n" not in text and "np.float64" not in text, text

    def _call(self, kind: int, t: float, values: tuple[float, ...], call: Any) -> Any:
        """Make one call; a refusal must be one InputError line that changed nothing."""
        assert self.o is not None
        before = _snapshot(self.o)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # a numpy RuntimeWarning is a failure
                got = call()
        except InputError as e:
            self._one_line(e)
            _assert_same(before, _snapshot(self.o))
            event("a sample refused")
            return None
        self.accepted.append(Sample(kind, t, values))
        if math.isfinite(t):
            self.t = t
        return got

    def _check_pose(self, pose: Any) -> None:
        _assert_valid_row(pose.row)
        _assert_valid_cov(pose.cov)

    @rule(data=st.data())
    def imu(self, data: st.DataObject) -> None:
        t = data.draw(times(self.t))
        g = tuple(data.draw(value(SMALL)) for _ in range(3))
        a = (data.draw(value(SMALL)), data.draw(value(SMALL)), data.draw(value(st.just(9.8))))
        assert self.o is not None
        self._call(S.EV_IMU, t, g + a, lambda: self.o.add_imu(t, g, a))

    @rule(data=st.data())
    def flow(self, data: st.DataObject) -> None:
        t = data.draw(times(self.t))
        vx = data.draw(value(st.floats(-2.0, 2.0)))
        vy = data.draw(value(st.floats(-0.5, 0.5)))
        h = data.draw(value(st.floats(0.05, 3.0)))
        # Quality reported in every sample or in none, now and then not so.
        reported = self.quality != (data.draw(st.integers(0, 29)) == 0)
        q = data.draw(value(st.floats(0.0, 1.0))) if reported else math.nan
        assert self.o is not None
        pose = self._call(S.EV_FLOW, t, (vx, vy, h, q), lambda: self.o.add_flow(t, vx, vy, h, q))
        if pose is not None:
            self._check_pose(pose)
            assert pose.t == t and pose.t > self.t_pose
            self.t_pose = pose.t

    @rule(data=st.data())
    def wheels(self, data: st.DataObject) -> None:
        t = data.draw(times(self.t))
        # Now and then another number of wheels than before: none, too many, or one more.
        n = data.draw(st.sampled_from([self.wheels] * 20 + [0, self.wheels + 1, 9]))
        v = tuple(data.draw(value(st.floats(-2.0, 2.0))) for _ in range(n))
        assert self.o is not None
        self._call(S.EV_WHEELS, t, v, lambda: self.o.add_wheels(t, v))

    @rule(data=st.data())
    def stationary(self, data: st.DataObject) -> None:
        t = data.draw(times(self.t))
        flag = data.draw(st.booleans())
        assert self.o is not None
        self._call(S.EV_STATIONARY, t, (float(flag),), lambda: self.o.add_stationary(t, flag))

    @rule(n=st.integers(1, 60), dt=st.sampled_from([0.005, 0.01, 0.02]), turn=SMALL)
    def drive(self, n: int, dt: float, turn: float) -> None:
        """A stretch of ordinary driving: IMU and flow samples in the batch order."""
        assert self.o is not None
        o = self.o
        for _ in range(n):
            t = self.t + dt
            g, a = (0.0, 0.0, 0.1 * turn), (0.0, 0.0, 9.81)
            self._call(S.EV_IMU, t, g + a, lambda t=t, g=g, a=a: o.add_imu(t, g, a))
            f = (0.3, 0.0, 0.4, 0.8 if self.quality else math.nan)
            pose = self._call(S.EV_FLOW, t, f, lambda t=t, f=f: o.add_flow(t, *f))
            if pose is not None:
                self._check_pose(pose)
                assert pose.t > self.t_pose
                self.t_pose = pose.t

    @rule(data=st.data())
    def pose_at(self, data: st.DataObject) -> None:
        assert self.o is not None
        latest = self.o.pose
        t = data.draw(st.one_of(times(self.t), st.sampled_from([math.nan, math.inf, 1e308])))
        before = _snapshot(self.o)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                pose = self.o.pose_at(t)
        except InputError as e:
            self._one_line(e)
            return
        finally:
            _assert_same(before, _snapshot(self.o))  # asking changes nothing
        if latest is None:
            assert pose is None
            return
        assert pose is not None
        self._check_pose(pose)
        assert pose.t == (t if t > latest.t else latest.t)
        # Not the whole covariance in the Loewner order: the position's may shrink over the
        # interval where it is correlated with the heading. The heading's only grows.
        assert pose.cov[5, 5] >= latest.cov[5, 5] * (1.0 - 1e-12)

    def teardown(self) -> None:
        o = self.o
        if o is None:
            return
        n = min(o.count, 10**6 if self.history is None else max(self.history, 1))
        poses = o.latest(n)
        for p in poses:
            self._check_pose(p)
        assert all(a.t < b.t for a, b in zip(poses, poses[1:], strict=False))
        if not poses:
            event("no pose")
            return
        batch = self._batch()
        if batch is None:
            return
        event("compared with the batch run")
        rows = batch.trajectory
        assert len(rows) == o.count
        got = np.array([p.row for p in poses])
        t = rows.t[len(rows) - len(poses) :]
        np.testing.assert_array_equal(got[:, S.OUT_T], t)
        want = {
            "position": rows.position,
            "quat": rows.quat_wxyz,
            "cov": cov_from_pairs(rows.cov_upper),
            "speed": rows.speed,
        }
        have = {
            "position": np.array([p.position for p in poses]),
            "quat": np.array([p.quat_wxyz for p in poses]),
            "cov": np.array([p.cov for p in poses]),
            "speed": np.array([p.speed for p in poses]),
        }
        for name, w in want.items():
            np.testing.assert_allclose(have[name], w[len(w) - len(poses) :], 0, 1e-9, err_msg=name)

    def _batch(self) -> Any:
        """The batch run of the accepted samples, or None where it cannot be compared: the
        Odometer has not started (it holds the samples), the samples did not come in the
        batch order or do not make a Log (a changing wheel count, quality in some samples
        only), or the batch run refuses the Log (its checks of whole streams)."""
        o = self.o
        assert o is not None
        if o._st is None:
            event("not started")
            return None
        order = [(s.t, s.kind) for s in self.accepted]
        if order != sorted(order):
            event("not in the batch order")
            return None
        by = {k: [s for s in self.accepted if s.kind == k] for k in range(4)}
        if len({len(s.values) for s in by[S.EV_WHEELS]}) > 1:
            event("the wheel count changed")
            return None
        log = self._log(by)
        if log is None:
            return None
        try:
            # An Odometer fed by hand takes the flow's stamps as given ([flow] time_offset_s
            # is applied where a log or link meets the configuration): so does this run.
            cfg = {**self.cfg, "flow": {**self.cfg.get("flow", {}), "time_offset_s": 0.0}}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return run(log, cfg, progress=False)
        except FlowodomError as e:
            self._one_line(e)
            event("the batch run refuses the samples")
            event(f"refused by the batch run: {str(e)[:80]}")
            return None

    def _log(self, by: dict[int, list[Sample]]) -> Log | None:
        def table(k: int, cols: slice) -> tuple[np.ndarray, np.ndarray]:
            t = np.array([s.t for s in by[k]])
            return t, np.array([s.values[cols] for s in by[k]]).reshape(len(t), -1)

        if not by[S.EV_IMU] or not by[S.EV_FLOW]:
            event("a stream is empty")
            return None
        ti, imu = table(S.EV_IMU, slice(0, 6))
        tf, flow = table(S.EV_FLOW, slice(0, 4))
        kind = str(o.config["flow"]["kind"]) if (o := self.o) else "metric"
        streams: dict[str, Any] = {
            "imu": ImuStream(ti, imu[:, :3], imu[:, 3:]),
            "flow": FlowStream(tf, flow[:, :2], flow[:, 2], flow[:, 3], kind=kind),
        }
        if by[S.EV_WHEELS]:
            tw, speeds = table(S.EV_WHEELS, slice(None))
            names = tuple(f"w{i}" for i in range(speeds.shape[1]))
            streams["wheels"] = WheelStream(tw, speeds, names)
        if by[S.EV_STATIONARY]:
            ts, flag = table(S.EV_STATIONARY, slice(None))
            streams["stationary"] = StationaryStream(ts, flag[:, 0] > 0.5)
        attitude0, position0 = self.start
        if attitude0 is not None or position0 is not None:
            # The start the Odometer was given, as a reference at the log's first time.
            t0 = min(ti[0], tf[0])
            p = np.tile(position0 if position0 is not None else [0.0, 0.0, 0.0], (2, 1))
            q = None if attitude0 is None else np.tile(attitude0, (2, 1))
            if position0 is None:
                # Without a position the batch run must not start from the reference's.
                self.cfg = {**self.cfg, "initial": {**self.cfg["initial"], "position": "config"}}
            streams["reference"] = ReferenceStream(np.array([t0, t0 + 1.0]), p, q)
        return Log(**streams)


OdometerMachine.TestCase.settings = settings(
    max_examples=_EXAMPLES or 100,
    stateful_step_count=40,
    derandomize=not _EXAMPLES,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
TestOdometerProperties = OdometerMachine.TestCase
