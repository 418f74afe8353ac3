"""`flowodom live --mavlink` over UDP on 127.0.0.1: a pymavlink sender plays a simulated log,
the live trajectory equals the batch run of the same messages (as a .tlog), ODOMETRY comes
back with the trajectory's pose and covariance, shuffled and late messages are merged or
counted."""

from __future__ import annotations

import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from scipy.spatial.transform import Rotation

from flowodom import build_config, read_log, read_trajectory, run
from flowodom.cli import main
from flowodom.errors import InputError
from flowodom.live import Pipeline, TrajectoryFile
from flowodom.live.mavframes import QUALITY_FLOW, QUALITY_PREDICTED, quat_enu_flu_to_ned_frd
from flowodom.live.mavlink import MavlinkSource
from mavlink_sender import drain, messages, play, rover_log, shuffled, write_tlog

TIMEOUT_S = 60.0


@pytest.fixture(scope="module")
def msgs() -> list[tuple[int, Any]]:
    return messages(rover_log(20.0))


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def last_time(path: Path) -> float:
    """The time of the last complete line of a growing trajectory CSV (-1 before any)."""
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return -1.0
    return float(lines[-1].split(",")[0]) if len(lines) > 1 else -1.0


def live_run(
    args: list[str], sent: list[tuple[int, Any]], rate: float, out: Path
) -> tuple[list[Any], str]:
    """Start `flowodom live --mavlink udpin:127.0.0.1:PORT -o OUT ARGS`, play `sent` to it,
    wait until the trajectory file reaches the last flow sample (or a timeout), stop it with
    Ctrl-C (SIGINT); returns what came back over the link and its stderr."""
    t_end = max(t for t, m in sent if m.get_type() == "OPTICAL_FLOW") * 1e-6
    port = free_port()
    cmd = [sys.executable, "-m", "flowodom", "live", "--mavlink", f"udpin:127.0.0.1:{port}"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [*cmd, "-o", str(out), *args], stderr=subprocess.PIPE, text=True, env=env
    )
    inbox: list[Any] = []
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1)
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()  # the link is open once it says so
        assert "listening on" in line, line
        play(sent, conn, rate, inbox)
        deadline = time.monotonic() + TIMEOUT_S
        while time.monotonic() < deadline and last_time(out) < t_end - 0.2:
            drain(conn, inbox)
            time.sleep(0.05)
        drain(conn, inbox)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        conn.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    return inbox, line + err


def test_udp_live_equals_batch_and_sends_odometry(
    msgs: list[tuple[int, Any]], tmp_path: Path
) -> None:
    tlog = write_tlog(msgs, tmp_path / "sent.tlog")
    assert main(["run", str(tlog), "-o", str(tmp_path / "run.csv")]) == 0
    out = tmp_path / "live.csv"
    inbox, err = live_run(["--send-odometry"], msgs, 5.0, out)
    batch, live = read_trajectory(tmp_path / "run.csv"), read_trajectory(out)
    assert "0 samples dropped" in err
    assert len(live) == len(batch) > 1000
    np.testing.assert_allclose(live.t, batch.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(live.position, batch.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(live.cov_upper, batch.cov_upper, rtol=0, atol=1e-12)

    index = {round(t * 1e6): k for k, t in enumerate(batch.t)}
    sent_odo = [m for m in inbox if m.get_type() == "ODOMETRY"]
    # A sender stalled by a loaded machine leaves the flow silent: the poses sent meanwhile
    # are the latest one grown to the IMU's time, not flow poses.
    odo = [m for m in sent_odo if m.quality == QUALITY_FLOW]
    fill = [m for m in sent_odo if m.quality == QUALITY_PREDICTED]
    assert len(odo) + len(fill) == len(sent_odo)
    assert all(m.time_usec in index for m in odo)
    # live.odometry_rate_hz = 30: a flow pose every 1/30 s on the flow's 10 ms grid (40 ms),
    # in increasing time, except where a fill-in went ahead of the flow (a stalled machine).
    times = [m.time_usec * 1e-6 for m in sent_odo]
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    dt = float(np.median(np.diff(batch.t)))
    step = np.ceil((1.0 / 30.0) / dt - 1e-9) * dt
    kinds = [m.quality for m in sent_odo]
    steps = [
        times[i] - times[i - 1]
        for i in range(1, len(sent_odo))
        if kinds[i] == kinds[i - 1] == QUALITY_FLOW
    ]
    # A process the machine stalls for seconds sends nothing meanwhile and then only the
    # latest pose (a loaded CI machine did, once: one step of 2.4 s): nearly every step holds.
    assert np.mean(np.array(steps) <= step + 1e-6) >= 0.97, max(steps)
    span = batch.t[-1] - batch.t[0]
    assert span / step * 0.3 < len(odo) <= span / step + 2
    cov = batch.cov
    for m in odo[::7]:
        k = index[m.time_usec]
        x, y, z = batch.position[k]
        assert (m.frame_id, m.child_frame_id) == (20, 12)  # LOCAL_FRD, BODY_FRD
        np.testing.assert_allclose([m.x, m.y, m.z], [y, x, -z], rtol=1e-6, atol=1e-5)
        q = quat_enu_flu_to_ned_frd(tuple(batch.quat_wxyz[k]))
        assert abs(float(np.dot(m.q, q))) == pytest.approx(1.0, abs=1e-6)
        c = m.pose_covariance
        # Upper triangle row-major over (north, east, down, roll, pitch, yaw).
        assert c[0] == pytest.approx(cov[k, 1, 1], rel=1e-5)
        assert c[1] == pytest.approx(cov[k, 1, 0], rel=1e-5, abs=1e-12)
        assert c[6] == pytest.approx(cov[k, 0, 0], rel=1e-5)
        assert c[20] == pytest.approx(cov[k, 5, 5], rel=1e-5)
        assert c[5] == pytest.approx(-cov[k, 1, 5], rel=1e-5, abs=1e-12)  # north-yaw
    last_flow = None  # a fill-in grows the latest flow pose: its variance never shrinks
    for m in sent_odo:
        if m.quality == QUALITY_FLOW:
            last_flow = m
        elif last_flow is not None:
            assert m.time_usec >= last_flow.time_usec
            assert m.pose_covariance[0] >= last_flow.pose_covariance[0] * (1 - 1e-6)


def test_udp_shuffled_messages_merge_and_late_ones_are_counted(
    msgs: list[tuple[int, Any]], tmp_path: Path
) -> None:
    late = {len(msgs) // 5 * i + 3 for i in range(1, 5)}
    sent = shuffled(msgs, 0.03, late, 0.15)
    out = tmp_path / "live.csv"
    _, err = live_run([], sent, 5.0, out)
    live = read_trajectory(out)
    got = re.search(r"(\d+) samples dropped \(late (\d+)", err)
    assert got is not None, err
    n_late = sum(1 for k in late if msgs[k][1].get_type() != "HEARTBEAT")
    assert int(got.group(2)) == n_late
    assert np.all(np.diff(live.t) > 0)
    n_flow = sum(1 for _, m in msgs if m.get_type() == "OPTICAL_FLOW")
    assert len(live) >= n_flow - n_late


class _Messages:
    """A link that delivers a list of messages once (no network), then nothing."""

    def __init__(self, sent: list[tuple[int, Any]]) -> None:
        self.pending = [m for _, m in sent]

    def recv_match(self, blocking: bool = True, timeout: float = 0.0) -> Any:
        return self.pending.pop(0) if self.pending else None

    def close(self) -> None:
        pass


class _Ends(MavlinkSource):
    """The link's source, ending once its messages are taken and it has started."""

    def poll(self, timeout: float) -> Any:
        got = super().poll(timeout)
        return None if not got and not self.connection.pending and self._setup else got


@pytest.mark.parametrize("kind", ["ATTITUDE", "ATTITUDE_QUATERNION"])
def test_live_initial_attitude_imu_from_the_autopilots_attitude(
    msgs: list[tuple[int, Any]], tmp_path: Path, kind: str
) -> None:
    """The rover heads east (ENU yaw 0); the autopilot says yaw 1 rad east of north, roll 0.05,
    pitch 0.1 (FRD/NED): with initial.attitude = imu the live run starts at ENU roll 0.05,
    pitch -0.1, yaw 90 deg - 1 rad, as the tlog reader's run does."""
    rpy = (0.05, 0.1, 1.0)
    if kind == "ATTITUDE":
        att = lambda t: mavlink.MAVLink_attitude_message(t // 1000, *rpy, 0, 0, 0)  # noqa: E731
    else:
        q = Rotation.from_euler("ZYX", rpy[::-1]).as_quat(scalar_first=True)
        att = lambda t: mavlink.MAVLink_attitude_quaternion_message(t // 1000, *q, 0, 0, 0)  # noqa: E731
    head = [(t, m) for t, m in msgs if t < msgs[0][0] + 3_000_000]
    sent = sorted(
        head + [(t, att(t)) for t in range(head[0][0], head[-1][0], 100_000)], key=lambda e: e[0]
    )
    cfg = build_config(None, sets=["initial.attitude=imu", "live.start_wait_s=0"])
    out = tmp_path / "live.csv"
    source = _Ends("test link", cfg, connection=_Messages(sent))
    Pipeline(source, [TrajectoryFile(out, "csv", 0.5)], cfg).run()
    first = read_trajectory(out).rpy[0]
    np.testing.assert_allclose(first, [0.05, -0.1, math.pi / 2 - 1.0], atol=0.01)
    batch = run(read_log(write_tlog(sent, tmp_path / "a.tlog")), cfg).trajectory
    np.testing.assert_allclose(batch.rpy[0], first, atol=1e-7)  # the file: 9 digits
    # Without an attitude on the link it is one line naming what is missing.
    source = _Ends("test link", cfg, connection=_Messages(head))
    with pytest.raises(InputError, match="needs the autopilot's attitude"):
        Pipeline(source, [], cfg).run()
