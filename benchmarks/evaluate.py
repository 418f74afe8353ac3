"""Speed of `flowodom evaluate`: whole process (start-up, reading, every metric) on 100k poses.

Target (issue 27): under 0.8 s wall for 100k poses (issue 6's was 1 s). Prints a table:
`python benchmarks/evaluate.py`. Wall and CPU time (user+sys) are medians of ROUNDS; beside
them, in the same run, the floor no change to flowodom can go under: a process that only
imports numpy, pyarrow's CSV reader and scipy.special (the NEES bounds' and the drift's
quantiles), whose wall on a loaded machine says how loaded it is.
"""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from flowodom.config import build_config
from flowodom.evaluate import evaluate, read_reference, write_metrics
from flowodom.io import read_trajectory, write_trajectory
from flowodom.trajectory import COV_PAIRS, Trajectory


def write_case(d: Path, n: int) -> tuple[Path, Path]:
    """A 100 Hz trajectory of n poses driving a slow circle, and a 50 Hz noisy reference."""
    rng = np.random.default_rng(0)
    t = np.arange(n) * 0.01
    yaw = 0.01 * t
    pos = np.column_stack([30 * np.sin(yaw), 30 * (1 - np.cos(yaw)), 0 * t])
    q = Rotation.from_euler("z", yaw[:, None]).as_quat()[:, [3, 0, 1, 2]]
    cov = np.zeros((n, 6, 6))
    cov[:, 0, 0] = cov[:, 1, 1] = 1e-4 * t + 1e-6
    cov[:, 2, 2] = cov[:, 3, 3] = cov[:, 4, 4] = cov[:, 5, 5] = 1e-6 * t + 1e-8
    upper = np.column_stack([cov[:, i, j] for i, j in COV_PAIRS])
    est = pos + np.cumsum(rng.normal(0, 1e-3, (n, 3)), axis=0)
    rpy = np.column_stack([0 * t, 0 * t, yaw])
    traj = Trajectory(t, est, q, rpy, np.full(n, 0.3), upper)
    traj_p = d / "traj.csv"
    write_trajectory(traj, traj_p)
    tr = t[::2]
    ref_p = d / "reference.csv"
    ref = pos[::2] + rng.normal(0, 0.1, (len(tr), 3))
    qr = q[::2]
    cols = np.column_stack([tr, ref, qr])
    np.savetxt(ref_p, cols, delimiter=",", header="t,x,y,z,qw,qx,qy,qz", comments="", fmt="%.9g")
    return traj_p, ref_p


ROUNDS = 5
FLOOR = "import numpy, pyarrow.csv, scipy.special"


def timed(cmd: list[str], rounds: int = ROUNDS) -> tuple[float, float]:
    """Median wall and median CPU time (user+sys, s) of `rounds` runs of a command."""
    walls, cpus = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run(cmd, check=True, capture_output=True)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        walls.append(time.perf_counter() - t0)
        cpus.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    return statistics.median(walls), statistics.median(cpus)


def main() -> None:
    rows = []
    exe = Path(sys.executable).with_name("flowodom")
    floor, floor_cpu = timed([sys.executable, "-c", FLOOR])
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for n in (10_000, 100_000):
            traj_p, ref_p = write_case(d, n)
            cmd = [str(exe), "evaluate", str(traj_p), "--reference", str(ref_p), "-o", str(d)]
            best, cpu = timed(cmd)
            startup, _ = timed([str(exe), "evaluate", "--help"], 3)
            inproc = np.inf
            for _ in range(3):
                t0 = time.perf_counter()
                cfg = build_config()
                ev = evaluate(read_trajectory(traj_p), read_reference(ref_p), cfg)
                write_metrics(d / "metrics.json", ev.result)
                inproc = min(inproc, time.perf_counter() - t0)
            rows.append((n, best, cpu, startup, inproc))
    print(
        f"{'poses':>8}  {'whole process (s)':>17}  {'its CPU time (s)':>16}  "
        f"{'start-up: evaluate --help (s)':>29}  "
        f"{'read+evaluate+write in-process (s)':>34}  target"
    )
    for n, best, cpu, startup, inproc in rows:
        target = "< 0.8 s whole process" if n == 100_000 else ""
        print(f"{n:>8}  {best:>17.3f}  {cpu:>16.3f}  {startup:>29.3f}  {inproc:>34.3f}  {target}")
    whole, whole_cpu = rows[-1][1], rows[-1][2]
    print(
        f"\nsame-run floor ({FLOOR}): {floor:.3f} s wall, {floor_cpu:.3f} s CPU; 100k poses "
        f"take {whole / floor:.2f}x its wall, {whole_cpu / floor_cpu:.2f}x its CPU "
        f"(medians of {ROUNDS}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)"
    )


if __name__ == "__main__":
    main()
