"""Speed of `flowodom report` on a Crazyflie flight, against `flowodom run` on it in the same run.

    FLOWODOM_REAL_DATA=../shared/data .venv/bin/python benchmarks/report.py [--rounds 5] [LOG]

Target (issue 27): `flowodom report` on a 43 s Crazyflie flight (0425-traj1) in under 5 s wall
on the project's 2-core machine, quiet. Each round runs the whole `flowodom run` and the whole
`flowodom report` of the log one after the other, in alternating order (a shared machine's
speed drifts within minutes): the ratio report / run says what the report adds to the dead
reckoning it starts with, whatever the load; its CPU time (user + system, of the process and
its children) is the wall time the report would take on a quiet core. Prints each stage's
median from the progress lines and the median round. Without LOG or FLOWODOM_REAL_DATA it
reports on a simulated log.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

FLIGHT = "crazyflie-flowdeck/0425-traj1"
# `flowodom: report: drawing the figures: 3.2 s`, the line a step prints when stderr is a pipe.
STEP = re.compile(r"^flowodom: (.+?): ([\d.]+) s$")


def reap_descendants() -> None:
    """Make this process the reaper of its orphaned descendants (Linux): the report's drawing
    processes outlive it (their fork server is left to exit by itself), and their CPU time
    counts in RUSAGE_CHILDREN only once they are waited for here."""
    import ctypes

    pr_set_child_subreaper = 36
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_child_subreaper, 1, 0, 0, 0)


def wait_descendants() -> None:
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            time.sleep(0.05)


def timed(cmd: list[str]) -> tuple[float, float, dict[str, float]]:
    """Wall time, CPU time (with every process it started) and each progress step's time of
    one run of `cmd`."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, check=True, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    wait_descendants()
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime
    steps = {}
    for line in done.stderr.splitlines():
        if m := STEP.match(line):
            # Variant steps are numbered ('variant x (1 of 2)'): one name per kind of step.
            steps[re.sub(r" \(\d+ of \d+\)$", "", m.group(1))] = float(m.group(2))
    return wall, cpu, steps


def flight(arg: str | None, tmp: Path) -> str:
    if arg:
        return arg
    root = os.environ.get("FLOWODOM_REAL_DATA")
    if root and (Path(root) / FLIGHT).exists():
        return str(Path(root) / FLIGHT)
    from flowodom.sim import simulate, write_sim

    write_sim(simulate("moses-lake-night", 0, scale=0.2), tmp / "sim")
    return str(tmp / "sim")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", nargs="?", help=f"default $FLOWODOM_REAL_DATA/{FLIGHT}")
    ap.add_argument("--rounds", type=int, default=5, help="alternating run/report pairs")
    args = ap.parse_args()
    reap_descendants()
    exe = [sys.executable, "-m", "flowodom"]
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        log = flight(args.log, d)
        run = [*exe, "run", log, "-o", str(d / "traj.csv")]
        report = [*exe, "report", log, "-o", str(d / "report.html")]
        subprocess.run(run, check=True, capture_output=True)  # the compile cache, the page cache
        rounds = []
        steps: dict[str, list[float]] = defaultdict(list)
        for r in range(max(args.rounds, 1)):
            got = {}
            for name, cmd in (("run", run), ("report", report))[:: 1 if r % 2 == 0 else -1]:
                got[name] = timed(cmd)
            rounds.append((got["run"][:2], got["report"][:2]))
            for k, v in got["report"][2].items():
                steps[k].append(v)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"flowodom report {log} ({cores} cores, load {os.getloadavg()[0]:.1f})")
    print(
        f"{'round':>5}  {'run wall (s)':>12}  {'report wall (s)':>15}  {'ratio':>6}  "
        f"{'report CPU (s)':>14}"
    )
    for i, ((rw, _), (pw, pc)) in enumerate(rounds, 1):
        print(f"{i:>5}  {rw:>12.2f}  {pw:>15.2f}  {pw / rw:>6.2f}  {pc:>14.2f}")
    med = statistics.median
    print("report's steps (median wall, s):")
    for k, v in steps.items():
        print(f"  {k:<40} {med(v):6.2f}")
    wall = med(p[0] for _, p in rounds)
    print(
        f"median: report {wall:.2f} s wall, {med(p[1] for _, p in rounds):.2f} s CPU; "
        f"report / run {med(p[0] / r[0] for r, p in rounds):.2f} "
        f"(target: < 5 s wall on a quiet 2-core machine: {'met' if wall < 5 else 'not met'})"
    )


if __name__ == "__main__":
    main()
