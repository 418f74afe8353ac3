"""Speed of `flowodom batch` with 1 and 2 local workers on the same 16 simulated logs.

    .venv/bin/python benchmarks/batch.py [--logs 16] [--scale 0.5] [--rounds 5]

Target (issue 15): on a 2-core machine, 2 workers take at most 0.6 of the time of 1 worker.
Each run is the whole command (start-up, cluster, tasks, metrics.parquet, summary.html) into a
fresh results directory, so nothing is resumed. A shared VM's speed drifts by tens of percent
within minutes, so the two runs alternate for several rounds and each round's ratio compares
runs made one after the other, in alternating order; the verdict is on the median round.
Prints a table.
"""

from __future__ import annotations

import argparse
import os
import statistics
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
    ap.add_argument("--rounds", type=int, default=5, help="alternating 1- and 2-worker runs")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        logs = []
        for seed in range(args.logs):
            d = root / "logs" / f"m{seed:02d}"
            write_sim(simulate("moses-lake-night", seed, scale=args.scale), d)
            logs.append(str(d))
        exe = [sys.executable, "-m", "flowodom", "batch", *logs, "--quiet", "--reports", "0"]
        rounds = []
        for r in range(max(args.rounds, 1)):
            walls = {}
            # 1-2, 2-1, 1-2, ...: whatever the first run of a pair pays is paid by both.
            for workers in (1, 2) if r % 2 == 0 else (2, 1):
                out = root / f"out{r}-{workers}"
                walls[workers] = timed([*exe, "-o", str(out), "--workers", str(workers)])
            rounds.append((walls[1], walls[2]))
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"flowodom batch: {args.logs} moses-lake-night logs (scale {args.scale}), {cores} cores")
    print(f"{'round':>6}  {'1 worker (s)':>12}  {'2 workers (s)':>13}  {'ratio':>6}")
    for r, (one, two) in enumerate(rounds, 1):
        print(f"{r:>6}  {one:>12.1f}  {two:>13.1f}  {two / one:>6.3f}")
    median = statistics.median(two / one for one, two in rounds)
    verdict = "met" if median <= 0.60 else "not met"
    print(f"median ratio {median:.3f} (target <= 0.60: {verdict})")


if __name__ == "__main__":
    main()
