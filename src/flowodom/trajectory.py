"""`Trajectory`: the estimator's output, one row per flow sample (files: `io.trajfile`).

Columns: t (s), x y z (ENU m), qw qx qy qz (body to world), roll pitch yaw (rad, ZYX),
speed (m/s, signed), then the 21 upper-triangle entries `cov_<a>_<b>` of the covariance over
(x, y, z, roll, pitch, yaw) in m^2, m rad and rad^2, then per-sample extras: height (m, the
range along the optical axis), quality, stationary (0/1), bias_gx..gz (rad/s), scale,
scale_std and scale_source (0 none, 1 manual curve, 2 online, 3 batch, 4 scale 1 for want of
any calibration, 5 wheels as the speed source).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from .errors import InputError

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

Array = NDArray[np.float64]

STATE_NAMES = ("x", "y", "z", "roll", "pitch", "yaw")
COV_PAIRS = tuple((i, j) for i in range(6) for j in range(i, 6))
COV_COLUMNS = tuple(f"cov_{STATE_NAMES[i]}_{STATE_NAMES[j]}" for i, j in COV_PAIRS)
# FULL_FROM_PAIRS[6 * i + j] is the upper-triangle entry holding covariance element (i, j).
FULL_FROM_PAIRS = np.array(
    [COV_PAIRS.index((min(i, j), max(i, j))) for i in range(6) for j in range(6)]
)
# PAIRS_FROM_FULL[m] is the flat (6 i + j) index of upper-triangle entry m.
PAIRS_FROM_FULL = np.array([6 * i + j for i, j in COV_PAIRS])
# Every covariance entry, in COV_COLUMNS order: what a trajectory's `cov_kept` is by default.
COV_ALL = tuple(range(len(COV_PAIRS)))
POSE_COLUMNS = ("t", "x", "y", "z", "qw", "qx", "qy", "qz", "roll", "pitch", "yaw", "speed")


@dataclass
class Trajectory:
    """Poses over time with their 6x6 covariance (order x, y, z, roll, pitch, yaw).

    `cov_upper`'s columns are the entries `cov_kept` (indices of COV_PAIRS), all 21 but in a
    trajectory that keeps only some of them (`keeping`, `batch.run`'s `fields`: the entries an
    evaluation reads); `cov_entry` and `cov_block` find an entry wherever it is held."""

    t: Array
    position: Array  # (N, 3) ENU m
    quat_wxyz: Array  # (N, 4) qw qx qy qz, body to world
    rpy: Array  # (N, 3) rad
    speed: Array  # (N,) m/s
    cov_upper: Array  # (N, 21) upper-triangle covariance entries in COV_COLUMNS order
    extra: dict[str, Array] = field(default_factory=dict)
    cov_kept: tuple[int, ...] = COV_ALL

    def __post_init__(self) -> None:
        if self.cov_upper.shape[1:] != (len(self.cov_kept),):
            raise ValueError(
                f"cov_upper has {self.cov_upper.shape[1:]} columns for {len(self.cov_kept)} entries"
            )

    def __len__(self) -> int:
        return len(self.t)

    @property
    def cov(self) -> Array:
        """(N, 6, 6) covariance over x, y, z (m), roll, pitch, yaw (rad)."""
        return cov_from_pairs(whole_cov(self.cov_upper, self.cov_kept))

    def cov_entry(self, a: str, b: str) -> Array:
        """One covariance entry over time, e.g. cov_entry("x", "yaw") (m rad)."""
        i, j = STATE_NAMES.index(a), STATE_NAMES.index(b)
        return self.cov_upper[:, cov_index(self.cov_kept, i, j)]

    @property
    def yaw(self) -> Array:
        return self.rpy[:, 2]

    @property
    def rotation(self) -> Rotation:
        """The attitudes as one scipy Rotation (body to world)."""
        from scipy.spatial.transform import Rotation

        return Rotation.from_quat(self.quat_wxyz, scalar_first=True)

    def columns(self) -> dict[str, Array]:
        cols: dict[str, Array] = {"t": self.t}
        for i, n in enumerate("xyz"):
            cols[n] = self.position[:, i]
        for i, n in enumerate(("qw", "qx", "qy", "qz")):
            cols[n] = self.quat_wxyz[:, i]
        for i, n in enumerate(("roll", "pitch", "yaw")):
            cols[n] = self.rpy[:, i]
        cols["speed"] = self.speed
        for k, m in enumerate(self.cov_kept):
            cols[COV_COLUMNS[m]] = self.cov_upper[:, k]
        # An extra the sources never provided (e.g. quality from a sensor without one) is all
        # NaN: leave it out rather than write NaN.
        cols.update({k: v for k, v in self.extra.items() if len(v) == 0 or not np.isnan(v).all()})
        return cols

    @classmethod
    def from_columns(cls, cols: Mapping[str, Array], source: str = "<memory>") -> Trajectory:
        missing = [c for c in (*POSE_COLUMNS, *COV_COLUMNS) if c not in cols]
        if missing:
            raise InputError(source, f"not a flowodom trajectory: missing {', '.join(missing[:4])}")
        known = set(POSE_COLUMNS) | set(COV_COLUMNS)
        return cls(
            t=np.asarray(cols["t"], dtype=np.float64),
            position=np.column_stack([cols[c] for c in "xyz"]),
            quat_wxyz=np.column_stack([cols[c] for c in ("qw", "qx", "qy", "qz")]),
            rpy=np.column_stack([cols[c] for c in ("roll", "pitch", "yaw")]),
            speed=np.asarray(cols["speed"], dtype=np.float64),
            cov_upper=np.column_stack([cols[c] for c in COV_COLUMNS]),
            extra={k: np.asarray(v) for k, v in cols.items() if k not in known},
        )


def absent(shape: tuple[int, ...]) -> Array:
    """A field not kept: NaN, read-only, and no memory (one element broadcast to `shape`)."""
    return np.broadcast_to(np.float64(np.nan), shape)


def kept_entries(fields: Collection[str] | None) -> tuple[int, ...]:
    """The covariance entries (indices of COV_PAIRS) that `fields` keep: all for None or
    "cov_upper", else those named by their COV_COLUMNS (e.g. "cov_x_yaw"); () for none."""
    if fields is None or "cov_upper" in fields:
        return COV_ALL
    return tuple(m for m, name in enumerate(COV_COLUMNS) if name in fields)


def keeping(traj: Trajectory, fields: Collection[str]) -> Trajectory:
    """`traj` with only its `fields` (names of its fields, "extra" for all its extras, and
    covariance entries by their COV_COLUMNS as `kept_entries` reads them) as they are, the
    others `absent`: whatever else it held can be let go (some covariance entries: a copy of
    those)."""

    def kept(name: str, a: Array) -> Array:
        return a if name in fields else absent(a.shape)

    entries = kept_entries(fields)
    if entries == traj.cov_kept:
        cov, entries = traj.cov_upper, traj.cov_kept
    elif not entries:
        cov, entries = absent((len(traj), len(COV_ALL))), COV_ALL
    else:
        cov = np.take(traj.cov_upper, [cov_index(traj.cov_kept, *COV_PAIRS[m]) for m in entries], 1)
    return Trajectory(
        kept("t", traj.t),
        kept("position", traj.position),
        kept("quat_wxyz", traj.quat_wxyz),
        kept("rpy", traj.rpy),
        kept("speed", traj.speed),
        cov,
        {k: kept("extra", v) for k, v in traj.extra.items()},
        entries,
    )


def cov_index(kept: tuple[int, ...], i: int, j: int) -> int:
    """The column of covariances holding the entries `kept` (indices of COV_PAIRS) that holds
    element (i, j) (0-5: x, y, z, roll, pitch, yaw); ValueError when it is not kept."""
    m = COV_PAIRS.index((min(i, j), max(i, j)))
    if m not in kept:
        raise ValueError(f"the covariance entry {COV_COLUMNS[m]} is not kept")
    return kept.index(m)


def whole_cov(pairs: Array, kept: tuple[int, ...]) -> Array:
    """`pairs` (N, 21) when they hold every entry (`kept` all of COV_PAIRS); ValueError else."""
    if tuple(kept) != COV_ALL:
        missing = [COV_COLUMNS[m] for m in COV_ALL if m not in kept]
        raise ValueError(f"the whole covariance is needed, without {', '.join(missing[:3])}")
    return pairs


def cov_from_pairs(pairs: Array) -> Array:
    """(N, 6, 6) symmetric covariances from (N, 21) upper-triangle entries in COV_COLUMNS order."""
    return np.take(pairs, FULL_FROM_PAIRS, axis=1).reshape(-1, 6, 6)  # take: 8x fancy indexing


def cov_block(pairs: Array, idx: tuple[int, ...], kept: tuple[int, ...] = COV_ALL) -> Array:
    """(N, d, d) covariance over the states `idx` (e.g. (0, 1, 5): x, y, yaw) from (N, k)
    covariance entries `kept` (default all 21, in COV_COLUMNS order): one gather, never the
    whole (N, 6, 6) on the way (a 6 h log's is 0.6 GB)."""
    sub = np.array([[cov_index(kept, i, j) for j in idx] for i in idx])
    return np.take(pairs, sub, axis=1)


def pairs_from_cov(cov: Array) -> Array:
    """(N, 21) upper-triangle entries in COV_COLUMNS order of (N, 6, 6) covariances."""
    return np.take(cov.reshape(-1, 36), PAIRS_FROM_FULL, axis=1)
