"""Cost of the velocity scale calibration in the batch pipeline: M IMU samples/s per scale mode.

Run: .venv/bin/python benchmarks/calibration.py [minutes]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from flowodom.config import build_config  # noqa: E402
from flowodom.estimator.odometry import run, run_detailed  # noqa: E402
from run import best_of, make_log  # noqa: E402


def main() -> None:
    minutes = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
    log = make_log(minutes)
    n = len(log.imu.t)
    print(f"{minutes:.0f}-minute log, {n} IMU samples, one core")
    print(f"{'[speed] scale':<16}{'M IMU/s':>10}{'windows':>10}{'accepted':>10}")
    for scale in ("none", "online", "batch"):
        cfg = build_config(log.meta, sets=[f"speed.scale={scale}"])
        res = run_detailed(log, cfg)  # compile / load the cache
        t = best_of(3, lambda cfg=cfg: run(log, cfg))
        w = res.windows
        print(f"{scale:<16}{n / t / 1e6:>10.2f}{len(w):>10}{int(w.accepted.sum()):>10}")


if __name__ == "__main__":
    main()
