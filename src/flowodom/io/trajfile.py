"""Trajectory files: flowodom's CSV/Parquet (every column), TUM for evo, and the dispatch to
the ROS bag / MCAP writer (`rosbag.write_trajectory_bag`).

TUM is `t tx ty tz qx qy qz qw` (scalar last, as evo and the TUM benchmark write it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import write_atomic_text
from ..trajectory import Trajectory
from .tables import read_table, write_table

FORMATS = ("csv", "tum", "ros1", "ros2", "mcap")


def format_for(path: str | Path) -> str:
    """The trajectory format a file name asks for: ros1 for .bag, mcap for .mcap, else csv
    (Parquet for .parquet)."""
    return {".bag": "ros1", ".mcap": "mcap"}.get(Path(path).suffix.lower(), "csv")


def write_csv(traj: Trajectory, path: str | Path) -> None:
    """CSV (or Parquet for a .parquet name) with every column, written atomically.

    Time and position keep full float64 precision; every other column is written with
    float32's 7 significant digits (1e-7 rad of attitude), in a fraction of the time
    shortest-representation formatting takes.
    """
    cols = traj.columns()
    full = {k: cols.pop(k) for k in ("t", "x", "y", "z")}
    extras = [k for k in cols if k in traj.extra]
    parts = [traj.quat_wxyz, traj.rpy, traj.speed, traj.cov_upper, *(cols[k] for k in extras)]
    write_table(path, full, (list(cols), parts))


def write_tum(traj: Trajectory, path: str | Path) -> None:
    """TUM format `t tx ty tz qx qy qz qw` (for evo and friends), written atomically."""
    rows = np.column_stack([traj.t, traj.position, traj.quat_wxyz[:, [1, 2, 3, 0]]])
    write_atomic_text(path, lambda f: np.savetxt(f, rows, fmt="%.9f"))


def write_trajectory(
    traj: Trajectory,
    path: str | Path,
    fmt: str | None = None,
    *,
    speed_density: float = 0.0,
    gyro_density: float = 0.0,
) -> None:
    """Write a trajectory as `fmt` (FORMATS; default from the name, `format_for`). For bags
    the twist's variances come from the noise densities (m/s and rad/s per sqrt(Hz)):
    white noise averaged over one flow interval dt has variance density^2 / dt."""
    fmt = fmt or format_for(path)
    if fmt == "csv":
        write_csv(traj, path)
    elif fmt == "tum":
        write_tum(traj, path)
    elif fmt in ("ros1", "ros2", "mcap"):
        from .rosbag import write_trajectory_bag

        dt = float(np.median(np.diff(traj.t))) if len(traj) > 1 else 1.0
        var = (speed_density**2 / dt, gyro_density**2 / dt)
        write_trajectory_bag(traj, path, fmt, twist_var=var)
    else:
        raise ValueError(f"unknown trajectory format {fmt!r} (one of {', '.join(FORMATS)})")


def read_trajectory(path: str | Path) -> Trajectory:
    """Read a flowodom trajectory CSV/Parquet."""
    p = Path(path)
    return Trajectory.from_columns(read_table(p, ("t",)), str(p))
