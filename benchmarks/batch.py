"""Speed of `flowodom batch` with 1 and 2 local workers on the same 16 simulated logs.

    .venv/bin/python benchmarks/batch.py [--logs 16] [--scale 0.5]

Target (issue 15): on a 2-core machine, 2 workers take at most 0.6 of the time of 1 worker.
Each run is the whole command (start-up, cluster, tasks, metrics.parquet, summary.html) into a
fresh results directory, so nothing is resumed. Prints a table.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from flowodom.sim import simulate, write_sim


def timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=int, default=16)
    ap.add_argument("--scale", type=float, default=0.5, help="moses-lake-night shortened")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        logs = []
        for seed in range(args.logs):
            d = root / "logs" / f"m{seed:02d}"
            write_sim(simulate("moses-lake-night", seed, scale=args.scale), d)
            logs.append(str(d))
        exe = [sys.executable, "-m", "flowodom", "batch", *logs, "--quiet", "--reports", "0"]
        rows = []
        for workers in (1, 2):
            out = root / f"out{workers}"
            rows.append((workers, timed([*exe, "-o", str(out), "--workers", str(workers)])))
    base = rows[0][1]
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"flowodom batch: {args.logs} moses-lake-night logs (scale {args.scale}), {cores} cores")
    print(f"{'workers':>7}  {'wall (s)':>9}  {'vs 1 worker':>11}  {'target':>7}")
    for workers, wall in rows:
        target = "-" if workers == 1 else "<= 0.60"
        print(f"{workers:>7}  {wall:>9.1f}  {wall / base:>11.2f}  {target:>7}")


if __name__ == "__main__":
    main()
