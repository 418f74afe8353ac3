"""Peak memory of `flowodom run` and `flowodom report` on long simulated logs (issue 28).

    .venv/bin/python benchmarks/report_memory.py [--hours 1 6] [--keep DIR]

Each log is the `drift-2h` preset stretched to the length asked for (`--set scale=H/2`: 200 Hz
IMU, 100 Hz flow, 20 Hz wheels, 10 Hz reference, 50 Hz truth), simulated once (into DIR with
`--keep`, reused on the next call). Prints per length the peak RSS of the largest process
(`ru_maxrss`, what `/usr/bin/time -v` prints) and the peak of the sum over the whole process
tree (the report draws its figures in worker processes), sampled every 50 ms, and the wall
time. Target (issue 28): the report within a bounded, modest memory, well under 1.5 GB on a
6 h log (it was 7.3 GB: every variant's whole trajectory was held to the end; 2.7 GB, 3.1 GB
for the process tree, since the full run is let go before the variants run; 2.3 and 2.7 GB since
unused CSV columns are not read as text and the evaluation goes in blocks; 1.75 and 2.1 GB (1 h:
551 and 849 MB, from 646 and 950) since the runs hand their rows on pass by pass and keep only
the fields the evaluation reads, the evaluation has no whole-length (N, 3) or (N, 4) temporaries
and holds its error series only until they are summed; 1.39 and 1.73 GB (1 h: 516 and 810 MB,
from 569 and 868; the 6 h report's wall time 169 -> 157 s) since unaligned evaluations keep 7 of
the covariance's 21 entries, the NEES's autocorrelation goes block against block, the evaluation
takes one error component at a time and the reference's glitch search goes in blocks). Left at
the peak: a base of about 0.86 GB (the log and its truth 0.45 GB, the interpreter, numba's code,
what the heap keeps), the trajectory being evaluated (0.26 GB), its association (0.14 GB) and the
evaluation's blocks; a variant's run (its rows, the flow's payload table) peaks as high.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path


def _tree_rss(pid: int) -> int:
    """Resident bytes of `pid` and its descendants (Linux /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    page = os.sysconf("SC_PAGE_SIZE")
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{d}/statm") as f:
                rss[int(d)] = int(f.read().split()[1]) * page
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(d))
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        total += rss.get(p, 0)
        todo += children.get(p, [])
    return total


def _measure_here(cmd: list[str]) -> None:
    """Run `cmd` (in this process, started for it alone, so that RUSAGE_CHILDREN is its own)
    and print its wall time (s), the peak RSS of its largest process and of its process
    tree (MB)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    peak = [0]

    def sample() -> None:
        while proc.poll() is None:
            peak[0] = max(peak[0], _tree_rss(proc.pid))
            time.sleep(0.05)

    watcher = threading.Thread(target=sample, daemon=True)
    watcher.start()
    code = proc.wait()
    wall = time.perf_counter() - t0
    watcher.join()
    largest = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # kB on Linux
    print(code, wall, largest, peak[0] / 1e6)


def measured(cmd: list[str]) -> tuple[float, float, float]:
    """Wall time (s), peak RSS of the largest process and of the process tree (MB) of `cmd`."""
    out = subprocess.run(
        [sys.executable, __file__, "--measure", *cmd], check=True, capture_output=True, text=True
    )
    code, wall, largest, tree = out.stdout.split()
    if code != "0":
        raise SystemExit(f"failed ({code}): {' '.join(cmd)}")
    return float(wall), float(largest), float(tree)


def main() -> None:
    if sys.argv[1:2] == ["--measure"]:
        _measure_here(sys.argv[2:])
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, nargs="+", default=[1.0, 6.0])
    ap.add_argument("--keep", help="simulate the logs here and keep them (default: a temp dir)")
    args = ap.parse_args()
    exe = [sys.executable, "-m", "flowodom"]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.keep) if args.keep else Path(tmp)
        for h in sorted(args.hours):
            log = root / f"drift-{h:g}h"
            if not (log / "imu.csv").exists():
                scale = f"scale={h / 2.0:g}"
                subprocess.run(
                    [*exe, "simulate", "drift-2h", "-o", str(log), "--set", scale],
                    check=True,
                    capture_output=True,
                )
            run = measured([*exe, "run", str(log), "-o", str(Path(tmp) / "traj.csv")])
            report = measured([*exe, "report", str(log), "-o", str(Path(tmp) / "report.html")])
            rows.append((h, run, report))
            print(f"  {h:g} h done", file=sys.stderr)
    print(
        f"{'log':>5}  {'run wall (s)':>12}  {'run RSS (MB)':>12}  {'report wall (s)':>15}  "
        f"{'report RSS (MB)':>15}  {'report tree (MB)':>16}"
    )
    for h, (rw, rr, _), (pw, pr, pt) in rows:
        print(f"{h:>4g}h  {rw:>12.1f}  {rr:>12.0f}  {pw:>15.1f}  {pr:>15.0f}  {pt:>16.0f}")
    print(f"load average {open('/proc/loadavg').read().split()[:3]}; target: report < 1500 MB")


if __name__ == "__main__":
    main()
