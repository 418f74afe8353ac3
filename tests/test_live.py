"""`flowodom live --replay`: the live path (reorder buffer, streaming odometer, sinks) gives
the batch run's numbers, merges out-of-order samples and counts the ones too late."""

from __future__ import annotations

import math
import random
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from flowodom import build_config, read_log, read_trajectory, run
from flowodom.cli import main
from flowodom.io import write_log_dir
from flowodom.live import Pipeline, ReorderBuffer, ReplaySource, TrajectoryFile
from flowodom.live.reorder import FLOW, IMU, HeightTrack
from flowodom.live.status import Latency
from mavlink_sender import rover_log


@pytest.fixture(scope="module")
def simlog(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("live") / "log"
    write_log_dir(rover_log(30.0), path)
    return path


def test_replay_at_max_rate_writes_what_run_writes(simlog: Path, tmp_path: Path) -> None:
    assert main(["run", str(simlog), "-o", str(tmp_path / "run.csv")]) == 0
    out = tmp_path / "live.csv"
    assert main(["live", "--replay", str(simlog), "--rate", "max", "-o", str(out)]) == 0
    batch, live = read_trajectory(tmp_path / "run.csv"), read_trajectory(out)
    assert len(live) == len(batch) > 2000
    for a, b in (
        (live.t, batch.t),
        (live.position, batch.position),
        (live.quat_wxyz, batch.quat_wxyz),
        (live.cov_upper, batch.cov_upper),
        (live.extra["scale"], batch.extra["scale"]),
    ):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    # Same text, column for column (the pose, covariance and every extra run writes).
    run_lines = (tmp_path / "run.csv").read_text().splitlines()
    live_lines = out.read_text().splitlines()
    names = run_lines[0].split(",")
    cols = [live_lines[0].split(",").index(n) for n in names]
    for a, b in zip(run_lines[1::97], live_lines[1::97], strict=True):
        cells = b.split(",")
        assert a.split(",") == [cells[c] for c in cols]


class Shuffled:
    """A source that delivers another's samples shuffled within `jitter_s` (vehicle time),
    with the samples at `late` indices held back `late_s` more."""

    def __init__(self, inner: ReplaySource, jitter_s: float, late: set[int], late_s: float):
        self.inner, self.name = inner, inner.name
        rng = random.Random(4)
        keyed = []
        k = 0
        while (got := inner.poll(0.0)) is not None:
            for s in got:
                delay = rng.uniform(0.0, jitter_s) + (late_s if k in late else 0.0)
                keyed.append((s[0] + delay, s))
                k += 1
        keyed.sort(key=lambda e: e[0])
        self.samples = [s for _, s in keyed]
        self.at = 0

    def poll(self, timeout: float):  # type: ignore[no-untyped-def]
        if self.at >= len(self.samples):
            return None
        self.at += 64
        return self.samples[self.at - 64 : self.at]

    def setup(self):  # type: ignore[no-untyped-def]
        return self.inner.setup()

    def close(self) -> None:
        self.inner.close()


def test_shuffled_within_the_buffer_is_the_batch_run_and_late_samples_are_counted(
    simlog: Path, tmp_path: Path
) -> None:
    log = read_log(simlog)
    cfg = build_config(log.meta)
    batch = run(log, cfg).trajectory
    n_imu = len(log.imu.t)
    # 30 ms of shuffling inside the 50 ms buffer: the batch run's samples and numbers.
    out = tmp_path / "a.csv"
    src = Shuffled(ReplaySource(log, cfg), 0.03, set(), 0.0)
    summary = Pipeline(src, [TrajectoryFile(out, "csv", 0.5)], cfg).run()
    traj = read_trajectory(out)
    assert sum(summary.dropped_late) == 0 and summary.poses == len(batch)
    np.testing.assert_allclose(traj.position, batch.position, rtol=0, atol=1e-9)
    # Six IMU samples 120 ms late (beyond the buffer): dropped and counted, never applied.
    late = {1000, 1600, 2500, 3100, 4000, n_imu // 2}
    src = Shuffled(ReplaySource(log, cfg), 0.03, late, 0.12)
    kinds = [src.samples[i][1] for i in range(len(src.samples))]
    assert kinds.count(IMU) == n_imu
    out = tmp_path / "b.csv"
    summary = Pipeline(src, [TrajectoryFile(out, "csv", 0.5)], cfg).run()
    traj = read_trajectory(out)
    late_kinds = [k for k in (IMU, FLOW) if summary.dropped_late[k]]
    assert sum(summary.dropped_late) >= 6 and late_kinds
    assert np.all(np.diff(traj.t) > 0) and summary.poses == len(traj)
    assert len(traj) + summary.dropped_late[FLOW] == len(batch)
    assert np.isfinite(traj.position).all() and np.isfinite(traj.cov_upper).all()


def test_reorder_buffer_releases_in_time_order_and_drops_late() -> None:
    buf = ReorderBuffer(0.05)
    out: list = []
    times = [0.00, 0.03, 0.01, 0.02, 0.10, 0.04, 0.20]
    for i, t in enumerate(times):
        buf.push((t, IMU, i, (), 0.0))
        buf.pop_ready(out)
    # At 0.20 everything up to 0.15 is out; 0.04 came while 0.05 was still open.
    assert [s[0] for s in out] == [0.00, 0.01, 0.02, 0.03, 0.04, 0.10]
    buf.push((0.08, IMU, 9, (), 0.0))  # older than 0.10, already released: too late
    buf.push((0.20, IMU, 10, (), 0.0))  # the same time twice: the first is kept
    buf.flush(out)
    assert [s[0] for s in out][-1] == 0.20 and len(out) == 7
    assert buf.dropped_late[IMU] == 1 and buf.dropped_duplicate[IMU] == 1


def test_height_track_interpolates_and_holds() -> None:
    h = HeightTrack()
    assert math.isnan(h.at(1.0))
    for t, v in ((1.0, 0.4), (1.1, math.nan), (1.2, 0.6), (1.3, 0.0)):
        h.add(t, v)
    assert h.at(1.1) == pytest.approx(0.5) and h.at(0.5) == 0.4 and h.at(9.0) == 0.6


def test_latency_quantiles() -> None:
    lat = Latency()
    for v in np.linspace(1e-4, 1e-3, 1001):
        lat.add(float(v))
    assert lat.quantile(0.5) == pytest.approx(5.5e-4, rel=0.05)
    assert lat.quantile(0.99) == pytest.approx(9.9e-4, rel=0.05)


def test_bad_rate_and_parquet_output_are_one_line_errors(
    simlog: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["live", "--replay", str(simlog), "--rate", "0"]) == 2
    out = str(tmp_path / "x.parquet")
    assert main(["live", "--replay", str(simlog), "--rate", "max", "-o", out]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(e.startswith("flowodom: error:") for e in err)


class _Link:
    """A pymavlink connection's `mav.odometry_send`, kept."""

    def __init__(self) -> None:
        self.mav = self
        self.sent: list[dict[str, float]] = []

    def odometry_send(self, **fields: float) -> None:
        self.sent.append(fields)


def test_odometry_keeps_coming_while_the_flow_is_silent(simlog: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Flow stops at 10 s while the IMU goes on: every wall-clock period a fill-in is sent,
    stamped at the latest IMU time (quality 1), its variance growing, in increasing time."""
    from flowodom import Odometer
    from flowodom.live.mavframes import QUALITY_FLOW, QUALITY_PREDICTED
    from flowodom.live.sink import OdometrySender

    log = read_log(simlog)
    cfg = build_config(log.meta)
    odo = Odometer.for_log(log)
    link = _Link()
    sender = OdometrySender(link, cfg["live"]["odometry_rate_hz"])
    sender.start(type("Setup", (), {"config": cfg})())  # type: ignore[arg-type]
    wall = [0.0]
    monkeypatch.setattr("time.perf_counter", lambda: wall[0])
    imu, flow = log.imu, log.flow
    j = 0
    for i in range(len(imu.t)):
        while j < len(flow.t) and flow.t[j] < min(imu.t[i], 10.0):  # time order, IMU first
            pose = odo.add_flow(flow.t[j], *flow.v[j], flow.height[j])
            if pose is not None:
                sender.pose(pose, wall[0])
            j += 1
        odo.add_imu(imu.t[i], imu.gyro[i], imu.accel[i])
        if imu.t[i] > 10.0 and i % 10 == 0:  # 20 ticks a second of wall clock, flow silent
            wall[0] += 0.05
            sender.tick(wall[0], odo, True)
        if imu.t[i] > 15.0:
            break
    flows = [m for m in link.sent if m["quality"] == QUALITY_FLOW]
    fills = [m for m in link.sent if m["quality"] == QUALITY_PREDICTED]
    assert len(flows) > 200
    assert abs(len(fills) - 5.0 * 20) <= 2  # every tick: 50 ms apart is over the 1/30 s period
    t = [m["time_usec"] for m in link.sent]
    assert all(b > a for a, b in zip(t, t[1:], strict=False))
    assert fills[-1]["time_usec"] == pytest.approx(15.0e6, abs=1e4)
    var = [m["pose_covariance"][0] for m in fills]
    assert all(b >= a for a, b in zip(var, var[1:], strict=False)) and var[-1] > 2 * var[0]


def test_replay_never_writes_onto_its_input(simlog: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    imu = simlog / "imu.csv"
    before = imu.read_bytes()
    assert main(["live", "--replay", str(simlog), "--rate", "max", "-o", str(imu)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "imu.csv" in err[0] and "input" in err[0]
    assert imu.read_bytes() == before


def test_replay_warns_as_run_does(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """The Odometer's warnings (here a gyro clipped at 0.07 rad/s on a 0.08 rad/s circle)
    reach live's stderr, line for line as run's."""
    log = rover_log(20.0, yaw_rate=0.08)
    gyro = log.imu.gyro.copy()
    gyro[:, 2] = np.minimum(gyro[:, 2], 0.07)
    path = tmp_path / "log"
    write_log_dir(replace(log, imu=replace(log.imu, gyro=gyro)), path)
    capsys.readouterr()

    def warned(args: list[str]) -> list[str]:
        assert main(args) == 0
        return [w for w in capsys.readouterr().err.splitlines() if "clipped" in w]

    ran = warned(["run", str(path), "-o", str(tmp_path / "run.csv")])
    lived = warned(["live", "--replay", str(path), "--rate", "max", "-o", str(tmp_path / "l.csv")])
    assert len(ran) == 9 and "more clipped IMU spans" in ran[-1]
    assert lived == ran


def test_the_trajectory_file_waits_for_a_slow_disk_and_reports_a_failed_one(
    simlog: Path, tmp_path: Path, monkeypatch
) -> None:  # type: ignore[no-untyped-def]
    """A replay faster than the disk waits for the writer (at most QUEUED_FLUSHES flushes
    held: memory stays flat); a writer whose disk fails is reported as one error, not waited
    for forever."""
    import threading
    import time

    from flowodom import Odometer
    from flowodom.live.sink import QUEUED_FLUSHES
    from flowodom.live.source import Setup

    log = read_log(simlog)
    odo = Odometer.for_log(log)
    for t, g, a in zip(log.imu.t[:400], log.imu.gyro[:400], log.imu.accel[:400], strict=True):
        odo.add_imu(t, g, a)
    j = int(np.searchsorted(log.flow.t, log.imu.t[399], side="right"))
    got = odo.add_flow(log.flow.t[j], *log.flow.v[j], log.flow.height[j])  # a pose to write
    assert got is not None
    slow = 0.05
    monkeypatch.setattr(TrajectoryFile, "_text", lambda self, rows: time.sleep(slow) or b"")
    setup = Setup(odo.config, lambda history: odo)
    out = TrajectoryFile(tmp_path / "slow.csv", "csv", 0.0)
    out.start(setup)
    t0 = time.perf_counter()
    for k in range(30):
        out.pose(got, 0.0)
        out.tick(float(k + 1), odo, False)
        assert out._queue.qsize() <= QUEUED_FLUSHES
    # 30 flushes of 50 ms each through a queue of 8: the producer waited for the writer.
    assert time.perf_counter() - t0 >= (30 - QUEUED_FLUSHES - 2) * slow
    out.close()
    monkeypatch.undo()
    if not Path("/dev/full").exists():
        return
    full = TrajectoryFile("/dev/full", "csv", 0.0)
    full.start(setup)
    done = threading.Event()

    def flood() -> None:
        with pytest.raises(Exception) as e:
            for k in range(1000):
                full.pose(got, 0.0)
                full.tick(float(k + 1), odo, False)
            full.close()
        assert "cannot write" in str(e.value)
        done.set()

    worker = threading.Thread(target=flood, daemon=True)
    worker.start()
    worker.join(timeout=20.0)
    assert done.is_set(), "the pipeline hung on a writer that had stopped"
