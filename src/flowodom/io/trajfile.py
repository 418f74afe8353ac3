"""Trajectory files: flowodom's CSV/Parquet (every column), TUM and KITTI pose files (read
and, for TUM, written, as evo does), and the dispatch to the ROS bag / MCAP writer.

TUM is `t tx ty tz qx qy qz qw` per line (scalar last, as evo and the TUM benchmark write it,
`#` comments); KITTI is the 12 numbers of a 3x4 pose matrix [R | t] per line, row-major, with
no time: the line's index stands in for it (one pose per frame). Which one a file is comes
from its content, whatever its name (TUM files often end in .txt).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.typing import NDArray

from ..atomic import atomic_path, write_atomic_text
from ..checks import Origin, check_finite, check_quaternions, check_time
from ..errors import InputError
from ..trajectory import COV_COLUMNS, STATE_NAMES, Trajectory
from .formats import refuse_special
from .tables import csv_rows, read_table, write_table

Array = NDArray[np.float64]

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
    full, names, parts = _csv_columns(traj)
    write_table(path, full, (names, parts))


def _csv_columns(traj: Trajectory) -> tuple[dict[str, Array], list[str], list[Array]]:
    """The CSV's full-precision columns, then the names and arrays of the float32 ones."""
    cols = traj.columns()
    full = {k: cols.pop(k) for k in ("t", "x", "y", "z")}
    extras = [k for k in cols if k in traj.extra]
    parts = [traj.quat_wxyz, traj.rpy, traj.speed, traj.cov_upper, *(cols[k] for k in extras)]
    return full, list(cols), parts


@contextmanager
def csv_writer(path: str | Path) -> Iterator[Callable[[Trajectory], None]]:
    """Write a trajectory CSV block by block, as `write_csv` writes it whole (a run too long
    to hold: `flowodom run` on a day-long log): yields `write(traj)` for each block in order
    (the blocks are formatted and written in a thread while the caller makes the next one;
    it must not change them); the file appears, atomically, when the block ends, and never
    on an error."""
    blocks: queue.Queue[Trajectory | None] = queue.Queue(maxsize=1)
    failed: list[BaseException] = []

    def drain(f: BinaryIO) -> None:
        header = True
        while (traj := blocks.get()) is not None:
            if failed:
                continue
            try:
                full, names, parts = _csv_columns(traj)
                if header:
                    f.write((",".join([*full, *names]) + "\n").encode())
                    header = False
                tail = [p[:, None] if p.ndim == 1 else p for p in parts]
                f.write(csv_rows(full, np.concatenate(tail, axis=1, dtype=np.float32)))
            except BaseException as e:  # re-raised in the caller's thread
                failed.append(e)

    with atomic_path(path) as tmp, tmp.open("wb") as f:
        thread = threading.Thread(target=drain, args=(f,), name="flowodom-csv", daemon=True)
        thread.start()

        def write(traj: Trajectory) -> None:
            if failed:
                raise failed[0]
            blocks.put(traj)

        try:
            yield write
        finally:
            blocks.put(None)
            thread.join()
        if failed:
            raise failed[0]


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
        from .bag_writer import write_trajectory_bag

        dt = float(np.median(np.diff(traj.t))) if len(traj) > 1 else 1.0
        var = (speed_density**2 / dt, gyro_density**2 / dt)
        write_trajectory_bag(traj, path, fmt, twist_var=var)
    else:
        raise ValueError(f"unknown trajectory format {fmt!r} (one of {', '.join(FORMATS)})")


def sniff_poses(path: str | Path) -> str | None:
    """'tum' or 'kitti' from the first line that is not a comment (8 or 12 fields separated
    by white space, starting with a number: one of them not a number is the file's error, for
    `read_poses` to name), else None."""
    refuse_special(path, "a trajectory or reference file")
    try:
        with Path(path).open("rb") as f:
            head = f.read(4096)
    except OSError:
        return None
    for raw in head.decode("utf-8", "replace").splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        try:
            float(fields[0])
        except ValueError:
            return None
        return {8: "tum", 12: "kitti"}.get(len(fields)) if "," not in line else None
    return None


# Each format's numbers on a line, by name (KITTI: the rotation r_ij and translation of [R | t]).
POSE_FIELDS = {
    "tum": ("t", "tx", "ty", "tz", "qx", "qy", "qz", "qw"),
    "kitti": tuple(
        f"r{i}{j}" if j < 4 else f"t{'xyz'[i - 1]}" for i in (1, 2, 3) for j in (1, 2, 3, 4)
    ),
}


def read_poses(path: str | Path) -> tuple[Array, Array, Array, Origin]:
    """A TUM or KITTI file's times (s; KITTI: the line index), positions (m) and attitudes
    (qw qx qy qz), with the origin for error messages (each pose's line)."""
    p = Path(path)
    fmt = sniff_poses(p)
    if fmt is None:
        raise InputError(str(p), "not a TUM (t tx ty tz qx qy qz qw) or KITTI (3x4 pose) file")
    rows, lines = _pose_rows(p, POSE_FIELDS[fmt])
    origin = Origin(str(p), "line", rows=lines)
    if fmt == "tum":
        return rows[:, 0], rows[:, 1:4], rows[:, [7, 4, 5, 6]], origin
    from scipy.spatial.transform import Rotation

    m = rows.reshape(-1, 3, 4)
    quat = Rotation.from_matrix(m[:, :, :3]).as_quat(scalar_first=True)
    return np.arange(len(rows), dtype=np.float64), m[:, :, 3].copy(), quat, origin


def _pose_rows(p: Path, names: tuple[str, ...]) -> tuple[Array, NDArray[np.int64]]:
    """The numbers of a pose file's lines (`#` comments and blank lines skipped) and each
    row's line number; an InputError naming the line and the field of the first bad cell."""
    try:
        raw = p.read_bytes()
        rows = np.loadtxt(p, comments="#", ndmin=2, dtype=np.float64)
    except OSError as e:
        raise InputError(str(p), f"cannot read: {e.strerror}") from None
    except ValueError:
        rows = np.empty((0, 0))  # found below, with its line and field
    if rows.shape[1:] == (len(names),) and np.isfinite(rows).all():
        # The lines numpy skipped, when they are all at the top (a header): every line below
        # them is a pose's.
        skipped = raw.count(b"\n") + (not raw.endswith(b"\n")) - len(rows)
        head = raw.split(b"\n", skipped)[:skipped] if skipped > 0 else []
        if not any(line.split(b"#", 1)[0].strip() for line in head):
            return rows, np.arange(1, len(rows) + 1, dtype=np.int64) + max(skipped, 0)
    lines = raw.decode("utf-8", "replace").splitlines()
    # numpy's parser says only that a file is bad (or skipped lines below a header): this
    # scan says where.
    data = [(k + 1, line.split("#", 1)[0].split()) for k, line in enumerate(lines)]
    data = [(k, cells) for k, cells in data if cells]
    rows = np.full((len(data), len(names)), np.nan)
    for i, (k, cells) in enumerate(data):
        if len(cells) != len(names):
            message = f"has {len(cells)} numbers, a line has {len(names)}"
            raise InputError(str(p), message, row=k, row_name="line")
        try:
            rows[i] = [float(x) for x in cells]
        except ValueError:
            j = next(j for j, x in enumerate(cells) if not _is_number(x))
            message = f"{cells[j]!r} is not a number"
            raise InputError(str(p), message, row=k, field=names[j], row_name="line") from None
    bad = np.argwhere(~np.isfinite(rows))
    if bad.size:
        i, j = (int(x) for x in bad[0])
        message = f"value {rows[i, j]!r} is not finite"
        raise InputError(str(p), message, row=data[i][0], field=names[j], row_name="line")
    return rows, np.array([k for k, _ in data], dtype=np.int64)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_trajectory(path: str | Path) -> Trajectory:
    """A trajectory from a flowodom CSV/Parquet file (every column), or a TUM or KITTI pose
    file (poses only: covariance, speed and extras unknown, NaN)."""
    p = Path(path)
    if p.is_dir():
        raise InputError(str(p), "is a directory, not a trajectory file (expected .csv, TUM...)")
    if p.suffix != ".parquet" and sniff_poses(p) is not None:
        t, pos, quat, origin = read_poses(p)
        from ..quat import rpy_from_quat

        n = len(t)
        nan = np.full(n, np.nan)
        traj = Trajectory(t, pos, quat, rpy_from_quat(quat), nan, np.full((n, 21), np.nan))
    else:
        traj = Trajectory.from_columns(read_table(p, ("t",)), str(p))
        origin = Origin(str(p))
    check_trajectory(traj, origin)
    return traj


def check_trajectory(traj: Trajectory, o: Origin) -> None:
    """What `flowodom run` writes and evaluation relies on: times finite and increasing,
    positions finite, unit quaternions, and each variance (the covariance's diagonal) at or
    above 0 (NaN: not known, as in a TUM file); an InputError naming the row and field."""
    check_time(traj.t, o)
    check_finite(traj.position, o, ("x", "y", "z"))
    check_quaternions(traj.quat_wxyz, o)
    var = traj.cov_upper[:, [COV_COLUMNS.index(f"cov_{n}_{n}") for n in STATE_NAMES]]
    bad = np.argwhere(~(np.isnan(var) | ((var >= 0.0) & (var < np.inf))))
    if bad.size:
        i, j = (int(x) for x in bad[0])
        raise o.error(
            f"variance {float(var[i, j])!r} is not a number >= 0",
            i,
            f"cov_{STATE_NAMES[j]}_{STATE_NAMES[j]}",
        )
