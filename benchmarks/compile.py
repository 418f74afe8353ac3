"""The estimator's first compile, with an empty numba cache, against loading it once cached;
and, with --wheel, the first `flowodom run` of a pip user, whose wheel carries the cache.

    .venv/bin/python benchmarks/compile.py [--rounds 1] [--wheel [LOG]]

Target (issue 27): the first `flowodom run` after an install takes under 15 s on the
project's 2-core machine. Each round starts a fresh process with an empty NUMBA_CACHE_DIR and
loads the batch kernel (`odometry.preload`) and the streaming one (`live.pipeline.warm_up`),
then a second process loads both from the cache the first wrote: the ratio says what the
compile costs against what every later command pays. Prints each round's CPU and wall times
and the functions compiled.

--wheel builds the wheel as `pip install .` does in a fresh venv (an isolated build, whose
setup.py compiles the estimator into it: `flowodom.precompile`), installs it apart (`pip
--target`, beside this environment's dependencies) and times the first and the second
`flowodom run` of LOG (default $FLOWODOM_REAL_DATA/crazyflie-flowdeck/0425-traj9, else a
simulated log) from it, with no NUMBA_CACHE_DIR: what a user who installed with pip waits
for, against every later run.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LOAD = "from flowodom.precompile import compile_kernels; compile_kernels()"
TARGET_S = 15.0
ROOT = Path(__file__).resolve().parents[1]
FLIGHT = "crazyflie-flowdeck/0425-traj9"


def _child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """Wall and CPU time (s) of a command run to completion."""
    cpu0, t0 = _child_cpu(), time.perf_counter()
    subprocess.run(cmd, env=env, check=True, capture_output=True)
    return time.perf_counter() - t0, _child_cpu() - cpu0


def timed_load(cache: Path) -> tuple[float, float]:
    """Wall and CPU time (s) of a fresh process loading both kernels with `cache` as numba's."""
    return timed([sys.executable, "-c", LOAD], {**os.environ, "NUMBA_CACHE_DIR": str(cache)})


def wheel_first_run(log: str | None) -> int:
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_CACHE")}
        pip = [sys.executable, "-m", "pip", "--no-input", "--disable-pip-version-check"]
        # A copy: pip builds in the source tree, whose build/ may hold an earlier build's cache.
        src = tmp / "src"
        skip = (".*", "build", "__pycache__", "*.egg-info", "demo-out", "out", "*.nb[ic]")
        shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(*skip))
        # From a venv of its own, as a user's pip would: no numpy or numba but the isolated
        # build's (this environment's packages would hide a build that cannot see them).
        subprocess.run([sys.executable, "-m", "venv", str(tmp / "venv")], check=True)
        clean = [str(tmp / "venv" / "bin" / "python"), *pip[1:]]
        build = timed([*clean, "wheel", "--no-deps", "-w", str(tmp / "wheel"), str(src)], env)
        wheel = next((tmp / "wheel").glob("flowodom-*.whl"))
        site = tmp / "site"
        subprocess.run(
            [*pip, "install", "--no-deps", "--target", str(site), str(wheel)],
            check=True,
            capture_output=True,
        )
        carried = sum(1 for _ in site.rglob("*.nbi"))
        if log is None:
            root = os.environ.get("FLOWODOM_REAL_DATA")
            if root and (Path(root) / FLIGHT).exists():
                log = str(Path(root) / FLIGHT)
            else:
                from flowodom.sim import simulate, write_sim

                write_sim(simulate("moses-lake-night", 0, scale=0.2), tmp / "sim")
                log = str(tmp / "sim")
        env["PYTHONPATH"] = str(site)  # before this environment's own (editable) flowodom
        run = [sys.executable, "-m", "flowodom", "run", log, "-o", str(tmp / "traj.csv")]
        first, second = timed(run, env), timed(run, env)
    verdict = "met" if first[0] < TARGET_S else "not met"
    print(
        f"wheel build {build[0]:.1f} s wall {build[1]:.1f} s CPU, carrying {carried} compiled "
        f"functions; first run {first[0]:.2f} s wall {first[1]:.2f} s CPU; second run "
        f"{second[0]:.2f} s wall {second[1]:.2f} s CPU ({os.cpu_count()} cores, load "
        f"{os.getloadavg()[0]:.1f}); target first run < {TARGET_S:g} s: {verdict}"
    )
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=1, help="empty-cache compiles to time")
    ap.add_argument(
        "--wheel", nargs="?", const="", metavar="LOG", help="a pip user's first run (above)"
    )
    args = ap.parse_args()
    if args.wheel is not None:
        return wheel_first_run(args.wheel or None)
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
