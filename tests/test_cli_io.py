"""`flowodom convert`, `inspect` and `run` on container files: a PX4 flow vehicle converted
with its sensor model runs with no further settings, and moves the way PX4's flow says."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from flowodom.cli import main as cli_main
from flowodom.io import read_log_dir, read_trajectory
from ulog_writer import SENSOR_COMBINED, SENSOR_OPTICAL_FLOW, ULogWriter

HEIGHT = 0.8  # m
SPEED = 0.6  # m/s
N = 1000  # 200 Hz IMU, 5 s


def flow_ulog(path: Path, direction: str) -> Path:
    """A level, non-rotating PX4 vehicle moving at SPEED forward or to the right.

    PX4's flow (FRD sensor axes, z down the optical axis) for ground velocity v at height h:
    flow = omega + (z x v) / h, so forward gives +y flow and rightward gives -x flow."""
    w = ULogWriter(0)
    w.fmt(
        "sensor_combined",
        SENSOR_COMBINED,
    )
    w.fmt(
        "sensor_optical_flow",
        SENSOR_OPTICAL_FLOW,
    )
    imu, flow = w.add("sensor_combined"), w.add("sensor_optical_flow")
    angle = SPEED / HEIGHT * 0.01  # rad over the 10 ms interval
    pixel = [0.0, angle] if direction == "forward" else [-angle, 0.0]
    for k in range(N):
        ts = 1_000_000 + 5000 * k
        w.data(imu, {"timestamp": ts, "accelerometer_m_s2": [0.0, 0.0, -9.80665]})
        if k % 2 == 0:
            w.data(
                flow,
                {
                    "timestamp": ts,
                    "timestamp_sample": ts,
                    "device_id": 0x6C << 16,  # PMW3901
                    "pixel_flow": pixel,
                    "distance_m": HEIGHT,
                    "integration_timespan_us": 10_000,
                    "quality": 255,
                },
            )
    path.write_bytes(w.bytes())
    return path


@pytest.mark.parametrize(("direction", "body_axis"), [("forward", 0), ("right", 1)])
def test_convert_px4_then_run_without_settings(
    tmp_path: Path, direction: str, body_axis: int, capsys: pytest.CaptureFixture[str]
) -> None:
    src = flow_ulog(tmp_path / "f.ulg", direction)
    out = tmp_path / "logdir"
    assert cli_main(["convert", str(src), "-o", str(out)]) == 0
    meta = tomllib.loads((out / "meta.toml").read_text())
    assert meta["flow"]["kind"] == "angular"
    assert meta["flow"]["mount_rpy_deg"] == [180.0, 0.0, 0.0]
    assert meta["flow"]["min_height_m"] == pytest.approx(0.08)
    log = read_log_dir(out)
    assert log.flow.kind == "angular" and len(log.flow.t) == N // 2
    traj_p = tmp_path / "traj.csv"
    assert cli_main(["run", str(out), "-o", str(traj_p), "--set", "motion.model=holonomic"]) == 0
    traj = read_trajectory(traj_p)
    dist = SPEED * (traj.t[-1] - traj.t[0])
    expected = np.zeros(3)
    expected[body_axis] = dist if direction == "forward" else -dist  # right = -y (FLU)
    np.testing.assert_allclose(traj.position[-1], expected, atol=1e-3 * dist)
    # The file itself runs too (read_log dispatch), to the same trajectory.
    direct = tmp_path / "direct.csv"
    assert cli_main(["run", str(src), "-o", str(direct), "--set", "motion.model=holonomic"]) == 0
    np.testing.assert_allclose(read_trajectory(direct).position, traj.position, atol=1e-9)


def test_run_writes_mcap_and_ros1(tmp_path: Path) -> None:
    src = flow_ulog(tmp_path / "f.ulg", "forward")
    csv = tmp_path / "t.csv"
    assert cli_main(["run", str(src), "-o", str(csv)]) == 0
    traj = read_trajectory(csv)
    for name in ("t.mcap", "t.bag"):
        out = tmp_path / name
        assert cli_main(["run", str(src), "-o", str(out)]) == 0
        with AnyReader([out]) as r:
            msgs = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages()]
        assert len(msgs) == len(traj)
        p = msgs[-1].pose.pose.position
        np.testing.assert_allclose([p.x, p.y, p.z], traj.position[-1], atol=1e-9)
        # The CSV keeps covariance at float32 precision; the bag has the full float64.
        np.testing.assert_allclose(msgs[-1].pose.covariance.reshape(6, 6), traj.cov[-1], rtol=1e-6)
        # Twist variance from the speed noise density over one flow interval (10 ms).
        assert msgs[-1].twist.covariance[0] == pytest.approx(0.02**2 / 0.01, rel=1e-6)


def test_convert_writes_a_file_without_flow_and_run_refuses_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    w = ULogWriter(0)
    w.fmt(
        "sensor_combined",
        [("uint64_t", "timestamp"), ("float[3]", "gyro_rad"), ("float[3]", "accelerometer_m_s2")],
    )
    i = w.add("sensor_combined")
    for k in range(10):
        w.data(i, {"timestamp": 1000 * k, "accelerometer_m_s2": [0.0, 0.0, -9.8]})
    src = tmp_path / "noflow.ulg"
    src.write_bytes(w.bytes())
    out = tmp_path / "out"
    # Issue 13: a recording without flow still converts (an IMU to look at, a reference).
    assert cli_main(["convert", str(src), "-o", str(out)]) == 0
    assert "no flow stream: no flow.csv written" in capsys.readouterr().err
    assert (out / "imu.csv").exists() and not (out / "flow.csv").exists()
    assert cli_main(["run", str(src), "-o", str(tmp_path / "t.csv")]) == 2
    err = capsys.readouterr().err
    assert "no flow stream in this PX4 ULog (expected sensor_optical_flow" in err
    assert not (tmp_path / "t.csv").exists()  # no half-written output
