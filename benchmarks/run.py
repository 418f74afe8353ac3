"""Speed table of the estimator (issue 2's targets), with ahrs and filterpy on the same data.

    .venv/bin/python benchmarks/run.py [--minutes 60] [--cli]

Targets: batch >= 5 M IMU samples/s on one core with the full 6-D covariance (full default
pipeline); `flowodom run` on a one-hour CSV log (200 Hz IMU, 100 Hz flow, 20 Hz wheels) under
3 s wall time (issue 27: median of 3, with its CPU time and the cores it kept busy, CPU / wall,
beside the machine's load: on 2 cores busy with other work, wall says more of them than of
the run); streaming under 10 us per IMU sample. `--cli`: only the `flowodom run` row. ahrs
and filterpy come from the `bench` extra (`make bench` installs it); they are skipped when
absent.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from flowodom import Odometer, build_config, run
from flowodom.io import write_log_dir
from flowodom.log import FlowStream, ImuStream, Log, WheelStream


def make_log(minutes: float, seed: int = 0, imu_rate: float = 200.0) -> Log:
    """A rover driving laps (straight runs, turns, stops) with noisy IMU (200 Hz unless
    `imu_rate`), 100 Hz flow and 20 Hz wheels."""
    rng = np.random.default_rng(seed)
    duration = 60.0 * minutes
    ti = np.arange(0.0, duration, 1 / imu_rate)
    tf = np.arange(0.002, duration, 1 / 100)
    tw = np.arange(0.004, duration, 1 / 20)
    phase = (ti % 120.0) / 120.0
    yaw_rate = np.where((phase > 0.5) & (phase < 0.6), 0.1, 0.0)
    gyro = rng.normal(0.0, 1e-3, (len(ti), 3))
    gyro[:, 2] += yaw_rate
    accel = rng.normal(0.0, 0.05, (len(ti), 3))
    accel[:, 2] += 9.80665
    pf = (tf % 120.0) / 120.0
    speed = np.where(pf < 0.5, 0.3, np.where(pf > 0.9, 0.0, 0.02))
    v = np.column_stack([speed + rng.normal(0, 0.003, len(tf)), rng.normal(0, 0.003, len(tf))])
    pw = (tw % 120.0) / 120.0
    ws = np.where(pw < 0.5, 0.3, np.where(pw > 0.9, 0.0, 0.02))
    wheels = np.column_stack([ws + rng.normal(0, 0.005, len(tw)) for _ in range(4)])
    return Log(
        ImuStream(ti, gyro, accel),
        FlowStream(tf, v, np.full(len(tf), 0.4), rng.uniform(0.5, 1.0, len(tf))),
        WheelStream(tw, wheels, ("fl", "fr", "rl", "rr")),
        meta={"site": {"latitude_deg": 47.1}},
    ).validate()


def best_of(n: int, fn) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_batch(log: Log) -> list[tuple[str, str, str]]:
    cfg = build_config(log.meta)
    run(log, cfg)  # compile / load the cache
    n_imu = len(log.imu.t)
    whole = best_of(3, lambda: run(log, cfg))
    rows = [
        (
            "batch run(), full default pipeline",
            f"{n_imu / whole / 1e6:.2f} M IMU/s",
            ">= 5 M IMU/s",
        ),
    ]
    off = build_config(
        log.meta,
        sets=[
            "attitude.remove_planet_rate=false",
            "attitude.estimate_gyro_bias=false",
            "attitude.gravity_tilt=false",
            "attitude.clamp_rate_when_stationary=false",
            "speed.scale=none",
        ],
    )
    run(log, off)
    t21 = best_of(3, lambda: run(log, off))
    rows.append(("batch run(), section 2.1 only", f"{n_imu / t21 / 1e6:.2f} M IMU/s", ""))
    return rows


def bench_cli(log: Log) -> list[tuple[str, str, str]]:
    with tempfile.TemporaryDirectory() as d:
        write_log_dir(log, Path(d) / "log")
        exe = Path(sys.executable).parent / "flowodom"
        cmd = [str(exe), "run", str(Path(d) / "log"), "-o", str(Path(d) / "traj.csv")]
        subprocess.run(cmd, check=True, capture_output=True)  # warm the compile cache
        walls, cpus = [], []
        for _ in range(3):
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            walls.append(time.perf_counter() - t0)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
        size = sum(f.stat().st_size for f in (Path(d) / "log").glob("*.csv")) / 1e6
    minutes = (log.imu.t[-1] - log.imu.t[0]) / 60.0
    wall, cpu = statistics.median(walls), statistics.median(cpus)
    load = os.getloadavg()[0]
    return [
        (
            f"flowodom run, {minutes:.0f}-min CSV log ({size:.0f} MB)",
            f"{wall:.2f} s wall (median of 3)",
            "< 3 s for 60 min",
        ),
        (
            "  its CPU time (user+sys), cores kept busy",
            f"{cpu:.2f} s CPU, {cpu / wall:.2f} cores",
            f"load average {load:.1f} on {os.cpu_count()} cores",
        ),
    ]


def bench_streaming(log: Log, seconds: float = 60.0) -> list[tuple[str, str, str]]:
    """Feed the first minute sample by sample, in time order, as a live system would."""
    cfg = build_config(log.meta)
    t_end = log.imu.t[0] + seconds
    imu = [
        ("imu", t, g, a)
        for t, g, a in zip(
            log.imu.t.tolist(), log.imu.gyro.tolist(), log.imu.accel.tolist(), strict=True
        )
        if t < t_end
    ]
    flow = [
        ("flow", t, v, h)
        for t, v, h in zip(
            log.flow.t.tolist(), log.flow.v.tolist(), log.flow.height.tolist(), strict=True
        )
        if t < t_end
    ]
    events = sorted(imu + flow, key=lambda e: (e[1], e[0] == "flow"))
    warm = Odometer(cfg, attitude0=(1.0, 0.0, 0.0, 0.0))  # compile / load the cache
    for i in range(400):  # past the start-up window (initial tilt, nominal IMU rate)
        warm.add_imu(i / 200.0, (0.0, 0.0, 0.0), (0.0, 0.0, 9.8))
        warm.add_flow(i / 200.0 + 0.001, 0.1, 0.0, 0.4)
    odo = Odometer(cfg, attitude0=(1.0, 0.0, 0.0, 0.0))
    spent = {"imu": 0.0, "flow": 0.0}
    for kind, t, x, y in events:
        t0 = time.perf_counter()
        if kind == "imu":
            odo.add_imu(t, x, y)
        else:
            odo.add_flow(t, x[0], x[1], y)
        spent[kind] += time.perf_counter() - t0
    return [
        ("streaming Odometer.add_imu", f"{spent['imu'] / len(imu) * 1e6:.2f} us/sample", "< 10 us"),
        (
            "streaming Odometer.add_flow (returns the pose)",
            f"{spent['flow'] / len(flow) * 1e6:.2f} us/sample",
            "",
        ),
    ]


def bench_others(log: Log) -> list[tuple[str, str, str]]:
    rows: list[tuple[str, str, str]] = []
    n = min(len(log.imu.t), 200_000)
    gyro = log.imu.gyro[:n]
    try:
        from ahrs.filters import AngularRate

        t = best_of(1, lambda: AngularRate(gyr=gyro, frequency=200.0))
        rows.append(("ahrs AngularRate (gyro only)", f"{n / t / 1e6:.3f} M IMU/s", "for scale"))
    except ImportError:
        rows.append(("ahrs AngularRate", "not installed (make bench)", ""))
    try:
        from filterpy.kalman import ExtendedKalmanFilter

        ekf = ExtendedKalmanFilter(dim_x=6, dim_z=1)
        ekf.Q = np.eye(6) * 1e-6
        m = 20_000

        def predict() -> None:
            for _ in range(m):
                ekf.F = np.eye(6)
                ekf.predict()

        t = best_of(1, predict)
        rows.append(("filterpy EKF predict (6 states)", f"{m / t / 1e6:.3f} M/s", "for scale"))
    except ImportError:
        rows.append(("filterpy EKF predict", "not installed (make bench)", ""))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--minutes", type=float, default=60.0, help="length of the synthetic log")
    ap.add_argument("--cli", action="store_true", help="only the `flowodom run` measurement")
    args = ap.parse_args()
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    log = make_log(args.minutes)
    if args.cli:
        rows = bench_cli(log)
    else:
        rows = bench_batch(log) + bench_cli(log) + bench_streaming(log) + bench_others(log)
    w = max(len(r[0]) for r in rows)
    print(f"{'measurement':<{w}}  {'result':<26}  target")
    print("-" * (w + 40))
    for name, value, target in rows:
        print(f"{name:<{w}}  {value:<26}  {target}")
    print(
        f"\n(log: {args.minutes:.0f} min, {len(log.imu.t)} IMU, {len(log.flow.t)} flow, "
        f"{len(log.wheels.t) if log.wheels else 0} wheel samples; one core)"
    )


if __name__ == "__main__":
    main()
