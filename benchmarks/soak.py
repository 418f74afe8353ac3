"""Soak: `flowodom run` on a day-long CSV log (issue 14, section 5): wall time and max RSS.

    .venv/bin/python benchmarks/soak.py [--hours 24] [--keep DIR]

The log (200 Hz IMU, 100 Hz flow, 20 Hz wheels: `run.make_log`'s rover, hour after hour) is
written to a temporary directory an hour at a time, so making it needs no more memory than
running it. Target: max RSS under 600 MB whatever the length (the run reads and writes in
chunks through the same compiled step).
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv

sys.path.insert(0, str(Path(__file__).parent))
from run import make_log  # noqa: E402


def write_day(d: Path, hours: int) -> float:
    """The log directory of `hours` hours; returns its size in MB."""
    d.mkdir(parents=True, exist_ok=True)
    files = {name: (d / f"{name}.csv").open("wb") for name in ("imu", "flow", "wheels")}
    for h in range(hours):
        log = make_log(60.0, seed=h)
        shift = 3600.0 * h  # the rover's lap (120 s) divides the hour: the signals join up
        tables = {
            "imu": {"t": log.imu.t + shift}
            | {k: log.imu.gyro[:, i] for i, k in enumerate(("gx", "gy", "gz"))}
            | {k: log.imu.accel[:, i] for i, k in enumerate(("ax", "ay", "az"))},
            "flow": {
                "t": log.flow.t + shift,
                "vx": log.flow.v[:, 0],
                "vy": log.flow.v[:, 1],
                "height": log.flow.height,
                "quality": log.flow.quality,
            },
        }
        assert log.wheels is not None
        w = log.wheels
        tables["wheels"] = {"t": w.t + shift} | {n: w.speed[:, i] for i, n in enumerate(w.names)}
        for name, cols in tables.items():
            options = pacsv.WriteOptions(include_header=h == 0, quoting_style="none")
            pacsv.write_csv(pa.table(cols), files[name], write_options=options)
        print(f"  wrote hour {h + 1} of {hours}", file=sys.stderr)
    for f in files.values():
        f.close()
    (d / "meta.toml").write_text("[site]\nlatitude_deg = 47.1\n")
    return sum(p.stat().st_size for p in d.glob("*.csv")) / 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=int, default=24)
    ap.add_argument("--keep", help="write the log here and keep it (default: a temp dir)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(args.keep) if args.keep else Path(tmp) / "log"
        if not (d / "imu.csv").exists():
            size = write_day(d, args.hours)
        else:
            size = sum(p.stat().st_size for p in d.glob("*.csv")) / 1e6
        exe = Path(sys.executable).parent / "flowodom"
        out = Path(tmp) / "traj.csv"
        t0 = time.perf_counter()
        subprocess.run([str(exe), "run", str(d), "-o", str(out)], check=True)
        wall = time.perf_counter() - t0
        rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # kB on Linux
        rows = sum(1 for _ in out.open("rb")) - 1
        print(f"{args.hours} h log ({size:.0f} MB CSV): {wall:.1f} s wall, max RSS {rss:.0f} MB")
        print(f"  {rows} poses, {out.stat().st_size / 1e6:.0f} MB trajectory; target < 600 MB")
        print(f"  load average {open('/proc/loadavg').read().split()[:3]}")


if __name__ == "__main__":
    main()
