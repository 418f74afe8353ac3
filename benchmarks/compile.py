"""The estimator's first compile, with an empty numba cache, against loading it once cached.

    .venv/bin/python benchmarks/compile.py [--rounds 1]

Target (issue 27): the first `flowodom run` after an install compiles in under 15 s on the
project's 2-core machine. Each round starts a fresh process with an empty NUMBA_CACHE_DIR and
loads the batch kernel (`odometry.preload`) and the streaming one (`live.pipeline.warm_up`),
then a second process loads both from the cache the first wrote: the ratio says what the
compile costs against what every later command pays. Prints each round's CPU and wall times
and the functions compiled.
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

LOAD = (
    "from flowodom.estimator.odometry import preload; preload(); "
    "from flowodom.live.pipeline import warm_up; warm_up()"
)
TARGET_S = 15.0


def _child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed_load(cache: Path) -> tuple[float, float]:
    """Wall and CPU time (s) of a fresh process loading both kernels with `cache` as numba's."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    cpu0, t0 = _child_cpu(), time.perf_counter()
    subprocess.run([sys.executable, "-c", LOAD], env=env, check=True, capture_output=True)
    return time.perf_counter() - t0, _child_cpu() - cpu0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=1, help="empty-cache compiles to time")
    args = ap.parse_args()
    rows = []
    for _ in range(args.rounds):
        with tempfile.TemporaryDirectory() as d:
            cache = Path(d)
            first = timed_load(cache)
            functions = sum(1 for _ in cache.rglob("*.nbi"))
            cached = timed_load(cache)
        rows.append((first, cached, functions))
        print(
            f"compile {first[0]:6.1f} s wall {first[1]:6.1f} s CPU ({functions} functions); "
            f"cached load {cached[0]:4.2f} s wall {cached[1]:4.2f} s CPU",
            flush=True,
        )
    wall = statistics.median(r[0][0] for r in rows)
    cpu = statistics.median(r[0][1] for r in rows)
    load = statistics.median(r[1][0] for r in rows)
    verdict = "met" if wall < TARGET_S else "not met"
    print(
        f"median: first compile {wall:.1f} s wall, {cpu:.1f} s CPU; cached {load:.2f} s wall "
        f"({os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}); "
        f"target < {TARGET_S:g} s: {verdict}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
