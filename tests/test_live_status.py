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
