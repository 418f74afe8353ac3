"""Speed and memory of the live path (issue 16's targets), replaying a simulated log.

    .venv/bin/python benchmarks/live.py [--minutes 60]

Per-sample latency from receipt to pose, and to the MAVLink ODOMETRY message sent to a UDP
listener on 127.0.0.1 (p50, p99) with a 1 kHz IMU, replayed as fast as it is processed with
`live.max_latency_s = 0` (the reorder buffer's hold is a setting, added on top by design);
replay speed against real time for a 200 Hz IMU log with the default buffer; resident memory
at 10 % and at the end of the replay. Targets: p99 < 1 ms, replay >= 20x real time, no growth.
"""

from __future__ import annotations

import argparse
import resource
import socket
import sys
import tempfile
import time
from pathlib import Path

from flowodom import build_config
from flowodom.live import OdometrySender, Pipeline, ReplaySource, TrajectoryFile
from flowodom.live.mavlink import connect
from flowodom.live.pipeline import warm_up
from run import make_log


def rss_mb() -> float:
    """Resident memory now (MB), from /proc."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 1e6


class Watch(ReplaySource):
    """A replay that notes the resident memory at 10 % of the samples and at the end."""

    def __init__(self, *a, **k) -> None:  # type: ignore[no-untyped-def]
        super().__init__(*a, **k)
        self.marks: dict[str, float] = {}
        self.taken = 0

    def poll(self, timeout: float):  # type: ignore[no-untyped-def]
        got = super().poll(timeout)
        self.taken += 1
        if self.taken == len(self._t) // 10:
            self.marks["10%"] = rss_mb()
        if got is None:
            self.marks["end"] = rss_mb()
        return got


def replay(minutes: float, imu_rate: float, max_latency: float, odometry: bool) -> dict:
    log = make_log(minutes, imu_rate=imu_rate)
    cfg = build_config(log.meta, sets=[f"live.max_latency_s={max_latency}"])
    src = Watch(log, cfg)
    sinks: list = []
    listener = None
    with tempfile.TemporaryDirectory() as d:
        sinks.append(TrajectoryFile(Path(d) / "traj.csv", "csv", 0.5))
        if odometry:
            listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            listener.bind(("127.0.0.1", 0))
            port = listener.getsockname()[1]
            link = connect(f"udpout:127.0.0.1:{port}", 1, 197)
            sinks.append(OdometrySender(link, 30.0))
        pipe = Pipeline(src, sinks, cfg)
        if odometry:
            sinks[-1].latency = pipe.status.odometry_latency
        t0 = time.perf_counter()
        summary = pipe.run()
        wall = time.perf_counter() - t0
        size = (Path(d) / "traj.csv").stat().st_size / 1e6
    if listener is not None:
        listener.close()
    return {
        "summary": summary,
        "speed": log.t_end / wall,
        "wall": wall,
        "mem": src.marks,
        "file_mb": size,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=60.0)
    args = ap.parse_args()
    warm_up()
    fast = replay(args.minutes, 1000.0, 0.0, True)
    s, mem = fast["summary"], fast["mem"]
    speed = replay(args.minutes, 200.0, 0.05, False)
    rows = [
        ("latency receipt -> pose, 1 kHz IMU, p50", f"{s.pose_p50 * 1e3:.3f} ms", ""),
        ("latency receipt -> pose, 1 kHz IMU, p99", f"{s.pose_p99 * 1e3:.3f} ms", "< 1 ms"),
        ("latency receipt -> ODOMETRY, p50", f"{s.odometry_p50 * 1e3:.3f} ms", ""),
        ("latency receipt -> ODOMETRY, p99", f"{s.odometry_p99 * 1e3:.3f} ms", "< 1 ms"),
        ("replay 1 kHz IMU log, rate max", f"{fast['speed']:.0f}x real time", ""),
        ("replay 200 Hz IMU log, rate max", f"{speed['speed']:.0f}x real time", ">= 20x"),
        (
            "resident memory at 10 % / end (1 kHz)",
            f"{mem['10%']:.0f} / {mem['end']:.0f} MB ({mem['end'] - mem['10%']:+.0f})",
            "no growth",
        ),
        ("trajectory file (1 kHz run)", f"{fast['file_mb']:.0f} MB", ""),
    ]
    print(f"live path, {args.minutes:g} min log replayed")
    w = max(len(r[0]) for r in rows)
    for name, value, target in rows:
        print(f"  {name:<{w}}  {value:>18}  {target}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
