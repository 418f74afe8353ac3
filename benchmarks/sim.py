"""Speed table of the simulator (issue 3's target: the two-hour preset simulates in under 20 s).

    .venv/bin/python benchmarks/sim.py [--presets drift-2h moses-lake-night] [--write]

For each preset: simulated duration, IMU samples, wall time of `simulate` (best of --repeat),
IMU samples per second, and with --write the time to write the log directory and truth.csv.
"""

from __future__ import annotations

import argparse
import tempfile
import time

from flowodom.sim import simulate, write_sim


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=["drift-2h", "moses-lake-night"])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--write", action="store_true", help="also time write_sim (CSV files)")
    args = ap.parse_args()
    header = (
        f"{'preset':<18} {'duration':>9} {'IMU samples':>12} {'simulate':>9} {'M samples/s':>12}"
    )
    if args.write:
        header += f" {'write':>8}"
    print(header)
    for preset in args.presets:
        best = float("inf")
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            r = simulate(preset)
            best = min(best, time.perf_counter() - t0)
        n = len(r.log.imu.t)
        row = (
            f"{preset:<18} {r.info['duration_s'] / 60:>7.1f} m {n:>12d} {best:>7.2f} s "
            f"{n / best / 1e6:>12.2f}"
        )
        if args.write:
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                write_sim(r, d)
                row += f" {time.perf_counter() - t0:>6.2f} s"
        print(row)
    print("target: drift-2h simulate < 20 s")


if __name__ == "__main__":
    main()
