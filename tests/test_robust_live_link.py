"""Issue 28, the live link: one bad packet costs its sample and a counted warning, never the
run; a vehicle clock that restarts (an autopilot reboot) is said and carried on from, a stamp
far off its clock is refused alone; `live -o` is opened only once the estimator starts
(docs/robustness.md, docs/live.md)."""

from __future__ import annotations

import math
import os
import signal
import socket
import threading
from typing import Any

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from cli_checks import fails, logdir
from flowodom import build_config, read_log
from flowodom.io import write_log_dir
from flowodom.live import Pipeline, ReplaySource
from flowodom.live.clock import CONFIRM, JUMP_S, VehicleClock
from flowodom.live.reorder import FLOW, IMU
from flowodom.live.sink import SinkBase
from mavlink_sender import messages, rover_log
from synth import planar_log
from test_live_mavlink import _Ends, _Messages

__all__ = ["logdir"]  # the fixture


class Collect(SinkBase):
    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []

    def pose(self, pose: Any, received: float) -> None:
        self.rows.append(pose.row.copy())


class Listed:
    """A source delivering given samples a few at a time, started as a replay of `log`."""

    def __init__(self, log: Any, cfg: Any, samples: list[Any]) -> None:
        self.name = "test link"
        self._setup = ReplaySource(log, cfg).setup()
        self.samples = list(samples)

    def poll(self, timeout: float) -> list[Any] | None:
        if not self.samples:
            return None
        got, self.samples = self.samples[:7], self.samples[7:]
        return got

    def setup(self) -> Any:
        return self._setup

    def close(self) -> None:
        pass


@pytest.fixture(scope="module")
def replayed(tmp_path_factory) -> tuple[Any, Any, list[Any]]:
    d = tmp_path_factory.mktemp("live") / "log"
    write_log_dir(planar_log(duration=4.0, speed=0.3, yaw_rate=0.05), d)
    log = read_log(d)
    cfg = build_config(log.meta)
    src = ReplaySource(log, cfg)
    samples: list[Any] = []
    while (got := src.poll(0.1)) is not None:
        samples += got
    return log, cfg, samples


def poses(log: Any, cfg: Any, samples: list[Any]) -> tuple[np.ndarray, Any]:
    sink = Collect()
    summary = Pipeline(Listed(log, cfg, samples), [sink], cfg).run()
    return np.array(sink.rows), summary


# Finite values beyond a bound of checks (gyro 40 rad/s, acceleration 2000 m/s^2, flow
# velocity, height 1000 m, quality 0..1): what one corrupt packet carries.
BAD = {
    "gyro 1e6 rad/s": (IMU, 0, 1e6),
    "accel 1e5 m/s^2": (IMU, 4, 1e5),
    "flow 100 m/s": (FLOW, 0, 100.0),
    "height 5000 m": (FLOW, 2, 5000.0),
    "quality 7": (FLOW, 3, 7.0),
}


def corrupt(samples: list[Any], at: int, kind: int, field: int, value: float) -> list[Any]:
    """`samples` with one more of `kind` after sample `at`, half-way to the next, whose
    `field` is `value`."""
    like = next(s for s in samples[at:] if s[1] == kind)
    t = 0.5 * (samples[at][0] + samples[at + 1][0])
    values = list(like[3])
    values[field] = value
    return [*samples[: at + 1], (t, kind, -1, tuple(values), 0.0), *samples[at + 1 :]]


@pytest.mark.parametrize("name", list(BAD))
def test_one_out_of_range_value_costs_one_sample(replayed, name) -> None:
    """Was exit 2 for the whole run, while NaN in the same field was dropped."""
    log, cfg, samples = replayed
    clean, _ = poses(log, cfg, samples)
    kind, field, value = BAD[name]
    got, summary = poses(log, cfg, corrupt(samples, len(samples) // 2, kind, field, value))
    np.testing.assert_array_equal(got, clean)  # the refused sample changed nothing
    assert sum(summary.invalid) == 1
    assert any("1 sample(s) refused" in w for w in summary.warnings)


@settings(max_examples=25, derandomize=True, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 10_000), st.sampled_from(list(BAD)), st.floats(1.0, 1e300)),
        min_size=1,
        max_size=6,
        unique_by=lambda e: e[0],
    )
)
def test_any_corrupt_packets_cost_only_themselves(replayed, bad) -> None:
    """Property: out-of-range packets anywhere (the start-up window too) leave the poses
    exactly those of the clean stream, each counted."""
    log, cfg, samples = replayed
    clean, _ = poses(log, cfg, samples)
    dirty = samples
    for at, name, scale in sorted(bad, reverse=True):
        kind, field, value = BAD[name]
        dirty = corrupt(dirty, at % (len(samples) - 1), kind, field, value * max(1.0, scale))
    got, summary = poses(log, cfg, dirty)
    np.testing.assert_array_equal(got, clean)
    assert sum(summary.invalid) == len(bad)


def test_the_clock_refuses_a_lone_glitch_and_follows_a_gap() -> None:
    clock: VehicleClock[int] = VehicleClock()
    out = [clock.place("IMU", t, t, k) for k, t in enumerate([0.0, 0.01, 1e6, 0.02, 0.03])]
    assert [o for got in out for o in got] == [(0.0, 0), (0.01, 1), (0.02, 3), (0.03, 4)]
    assert clock.glitches == {"IMU": 1} and clock.warnings == []
    ahead = clock.place("IMU", 10.0, 10.0, 5)
    assert ahead == []  # held until the next says whether it was a gap
    assert clock.place("IMU", 10.01, 10.01, 6) == [(10.0, 5), (10.01, 6)]


@settings(max_examples=100, derandomize=True, deadline=None)
@given(
    st.integers(5, 200),
    st.floats(0.0, 30.0),
    st.sets(st.integers(1, 300), max_size=4),
    st.floats(100.0, 1e7),
)
def test_a_reset_is_said_once_and_times_keep_increasing(cut, down, glitches, jump) -> None:
    """Property: a stream at 100 Hz whose clock restarts at sample `cut` (from t to `down`
    s), with lone stamps `jump` s ahead at `glitches`: what is released increases strictly,
    each glitch is refused, the reset is said once, and after it the times continue from the
    old clock by the receipt time."""
    assume(abs(0.01 * cut - down) > JUMP_S + 0.05)  # within JUMP_S: reordering, not a jump
    # Two glitches in a row, or one at the reset, look like a gap: the clock cannot tell.
    assume(all(abs(a - b) > 1 for a in glitches for b in (*glitches - {a}, cut - 1, cut)))
    clock: VehicleClock[int] = VehicleClock()
    released: list[tuple[float, int]] = []
    n = 320
    for k in range(n):
        wall = 1000.0 + 0.01 * k
        t = 0.01 * k if k < cut else down + 0.01 * (k - cut)
        if k in glitches and k not in (cut, cut + 1, cut + 2, n - 1):
            t += jump
        released += clock.place("IMU", t, wall, k)
    times = [t for t, _ in released]
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    refused = sum(1 for k in glitches if k not in (cut, cut + 1, cut + 2, n - 1))
    restarted = 0.01 * cut - down > 2.0
    assert clock.glitches.get("IMU", 0) == refused
    assert len(clock.warnings) == (1 if restarted else 0)
    assert len(released) == n - refused
    # After a reset the time is the receipt's on the old clock (1000 s = stamp 0).
    last = 0.01 * (n - 1) if restarted else down + 0.01 * (n - 1 - cut)
    assert math.isclose(times[-1], last, abs_tol=1e-6)


def test_an_autopilot_reboot_is_said_and_no_sample_is_dropped() -> None:
    """Every sample after a reboot was dropped as late, silently, exit 0."""
    sent = messages(rover_log(8.0))
    t0 = sent[0][0]
    cut = t0 + 4_000_000
    rebooted = []
    for t, m in sent:
        if t >= cut and hasattr(m, "time_usec"):
            m.time_usec -= cut - 1_000  # the clock restarts at 1 ms
        rebooted.append((t, m))
    cfg = build_config(None, sets=["live.start_wait_s=0"])
    sink = Collect()
    summary = Pipeline(_Ends("test link", cfg, connection=_Messages(rebooted)), [sink], cfg).run()
    # The IMU and flow lose nothing; a 5 Hz GPS fix held to see the reset may come late.
    assert summary.dropped_late[IMU] == summary.dropped_late[FLOW] == 0
    assert sum(summary.dropped_late) <= 1
    assert sum("clock restarted" in w for w in summary.warnings) == 1
    times = np.array([r[0] for r in sink.rows])
    assert np.all(np.diff(times) > 0) and times[-1] > 7.0 - 4.0
    n_flow = sum(1 for _, m in sent if m.get_type() == "OPTICAL_FLOW")
    assert len(sink.rows) >= n_flow - 2 * CONFIRM - 110  # the start-up window's, the reset's


def test_one_stamp_far_ahead_costs_itself() -> None:
    """One IMU message stamped 1e6 s ahead made every later sample late and Ctrl-C exit 2."""
    sent = messages(rover_log(6.0))
    k = next(i for i, (t, m) in enumerate(sent) if m.get_type() == "HIGHRES_IMU" and i > 900)
    sent[k][1].time_usec += 10**12
    cfg = build_config(None, sets=["live.start_wait_s=0"])
    sink = Collect()
    summary = Pipeline(_Ends("test link", cfg, connection=_Messages(sent)), [sink], cfg).run()
    n_imu = sum(1 for _, m in sent if m.get_type() == "HIGHRES_IMU")
    assert sum(summary.dropped_late) == 0 and summary.arrived[IMU] == n_imu - 1
    assert any("refused" in w for w in summary.warnings)
    assert len(sink.rows) > 400


@pytest.mark.parametrize("how", ["busy view port", "bad --send-odometry URL", "port 99999"])
def test_live_output_is_untouched_when_start_up_fails(logdir, tmp_path, capsys, how) -> None:
    """Was truncated before the failure: a 4.8 MB trajectory lost."""
    keep = tmp_path / "keep.csv"
    keep.write_text("an earlier trajectory\n")
    if how == "port 99999":
        fails(capsys, "live", "--mavlink", "udpin:127.0.0.1:99999", "-o", keep)
    elif how == "busy view port":
        with socket.socket() as busy:
            busy.bind(("127.0.0.1", 0))
            busy.listen()
            port = busy.getsockname()[1]
            argv = ["--view", "--view-port", str(port)]
            fails(capsys, "live", "--replay", logdir, "--rate", "max", "-o", keep, *argv)
    else:
        argv = ["--send-odometry", "nonsense:xx"]
        fails(capsys, "live", "--replay", logdir, "--rate", "max", "-o", keep, *argv)
    assert keep.read_text() == "an earlier trajectory\n"


def test_a_live_run_without_flow_is_an_error(tmp_path, capsys) -> None:
    """Was exit 0 with a header-only file and no warning."""
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("the live command's stop handler is set from the main thread only")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "live.csv"
    # Ctrl-C after a while: nothing ever arrives on the link.
    stop = threading.Timer(3.0, os.kill, (os.getpid(), signal.SIGINT))
    stop.start()
    try:
        err = fails(capsys, "live", "--mavlink", f"udpin:127.0.0.1:{port}", "-o", out)
    finally:
        stop.cancel()
    assert "no pose" in err and "0 flow sample(s) arrived" in err
    assert not out.exists()
