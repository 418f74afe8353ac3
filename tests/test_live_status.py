"""The live status: within the terminal's width, a rarely published stream is not stale, and
off a terminal a plain line every few seconds."""

from __future__ import annotations

import io

import numpy as np
import pytest

from flowodom.live import status as st
from flowodom.live.reorder import KIND_NAMES
from flowodom.pose import Pose

IMU, FLOW, STATIONARY = (KIND_NAMES.index(k) for k in ("imu", "flow", "stationary"))


def busy(s: st.Status) -> Pose:
    """Every stream heard, latencies recorded: the longest line there is."""
    for k in range(len(KIND_NAMES)):
        for i in range(3):
            s.arrival(k, 0.01 * i)
    s.check(0.0)
    s.check(1.0)
    s.invalid[FLOW] = 12345
    for x in (1e-4, 3e-3):
        s.pose_latency.add(x)
    cov = np.eye(6) * 0.25
    return Pose(
        1234.5,
        np.array([-1234.56, 9876.54, -12.3]),
        np.array([1.0, 0, 0, 0]),
        np.zeros(3),
        1.0,
        cov,
    )


@pytest.mark.parametrize("width", [40, 60, 80, 100, 200])
def test_the_status_line_fits_the_width_and_keeps_the_pose(width: int) -> None:
    s = st.Status(1.0)
    pose = busy(s)
    line = s.line(pose, dropped=7, held=3, width=width)
    assert len(line) <= width
    assert line.startswith("t 1234.5 s")
    full = s.line(pose, dropped=7, held=3)
    if len(full) <= width:
        assert line == full  # nothing left out that fitted
    else:
        assert "STALE" not in line and len(line) < len(full)


def test_a_rarely_published_stream_is_not_stale_between_its_samples() -> None:
    s = st.Status(stale_s=1.0)
    for i in range(4):  # the stationary flag every 3 s, the IMU at 100 Hz
        s.arrival(STATIONARY, 3.0 * i)
    for i in range(901):
        s.arrival(IMU, 0.01 * i)
    s.check(11.0)  # 2 s after the stationary flag's last sample: within 5 of its intervals
    assert not s.stale(STATIONARY) and s.stale(IMU)
    assert s.events == ["imu silent for 2.0 s"]
    s.check(9.0 + 5 * 3.0 + 0.1)
    assert s.stale(STATIONARY)  # five of its own intervals without one: stale


def test_off_a_terminal_a_plain_line_every_few_seconds(monkeypatch: pytest.MonkeyPatch) -> None:
    out = io.StringIO()
    s = st.Status(1.0, out, tty=False)
    pose = busy(s)
    clock = iter([0.0, 1.0, 4.9, 5.1, 9.0, 10.2])
    monkeypatch.setattr(st.time, "perf_counter", lambda: next(clock))
    for _ in range(6):
        s.show(pose, 0, 0)
    s.finish()
    lines = out.getvalue().splitlines()
    assert len(lines) == 3 and "\r" not in out.getvalue()
    assert all(line.startswith("flowodom: t 1234.5 s") for line in lines)


def test_a_links_streams_fit_80_columns_keeping_the_imu_flow_and_any_stale_one() -> None:
    """A MAVLink link's streams (an IMU message's magnetometer, the autopilot's attitude at
    2 Hz): on a 79-column line the pose and the IMU's and flow's rates stay, the other rates
    go before the drop count, a stale one stays; the 2 Hz attitude is stale only after five
    of its intervals."""
    rates = {"imu": 250, "flow": 50, "reference": 5, "mag": 250, "orientation": 2, "height": 50}
    kinds = {name: KIND_NAMES.index(name) for name in rates}
    s = st.Status(stale_s=0.5)
    s.check(0.0)
    for name, hz in rates.items():
        for i in range(1, hz * 2 + 1):
            s.arrival(kinds[name], i / hz)
    s.check(2.0)
    s.pose_latency.add(1e-3)
    pose = Pose(
        123.4,
        np.array([-12.34, 56.78, -1.2]),
        np.array([1.0, 0, 0, 0]),
        np.zeros(3),
        1.0,
        np.eye(6) * 0.01,
    )
    where = "t 123.4 s  -12.34 56.78 -1.20 m +-0.14"
    every = f"{where} | imu 250 flow 50 ref 5 mag 250 ori 2 rng 50 Hz | drop 0 held 3"
    assert s.line(pose, dropped=0, held=3).startswith(f"{every} | lat 1.0")
    assert s.line(pose, dropped=0, held=3, width=len(every)) == every  # no latency
    line = s.line(pose, dropped=0, held=3, width=79)
    assert line == f"{where} | imu 250 flow 50 Hz | drop 0 held 3"
    # Every stream but the attitude goes on; it is not stale 2.4 s (4.8 of its intervals) on.
    for name, hz in rates.items():
        if name != "orientation":
            for i in range(1, int(hz * 2.4) + 1):
                s.arrival(kinds[name], 2.0 + i / hz)
    s.check(4.4)
    assert not any(s.stale(k) for k in kinds.values())
    s.check(4.6)
    assert [k for k in kinds.values() if s.stale(k)] == [kinds["orientation"]]
    assert s.events == ["orientation silent for 2.6 s"]
    line = s.line(pose, dropped=0, held=3, width=79)
    assert line == f"{where} | imu 250 flow 50 ori 0 STALE Hz"
