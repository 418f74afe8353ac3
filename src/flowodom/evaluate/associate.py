"""Time association: the reference interpolated at the estimate's times.

Positions are interpolated linearly and attitudes by slerp between the two reference samples
that bracket each estimate time. Estimate samples outside the reference's time span, or inside
a reference gap longer than `max_gap_s` (a GPS outage must not be bridged by a straight line),
are left out.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from .. import quat
from ..errors import InputError
from ..log import ReferenceStream
from ..trajectory import COV_ALL, Trajectory, cov_block, cov_from_pairs, whole_cov

Array = NDArray[np.float64]
# Rows per block of the interpolation: its temporaries stay a few MB.
BLOCK = 1 << 16


@dataclass(frozen=True)
class Associated:
    """Estimate and reference on the same times (M samples, all arrays aligned).

    `index` are the rows of the original trajectory kept. `ref_quat` is None when the
    reference has no attitude. Quaternions are qw qx qy qz, body to world.
    """

    t: Array
    index: NDArray[np.int64]
    est_pos: Array  # (M, 3) ENU m
    est_quat: Array  # (M, 4)
    # (M, k) upper-triangle covariance entries over x, y, z, roll, pitch, yaw: those of
    # COV_PAIRS in `cov_kept` (all 21 but for a trajectory that kept only some), a view of the
    # trajectory's rows where they are contiguous, not a copy.
    est_cov_upper: Array
    est_speed: Array  # (M,) m/s
    ref_pos: Array  # (M, 3) ENU m
    ref_quat: Array | None  # (M, 4) or None
    cov_kept: tuple[int, ...] = COV_ALL

    def __len__(self) -> int:
        return len(self.t)

    @property
    def est_cov(self) -> Array:
        """(M, 6, 6) covariance over x, y, z (m), roll, pitch, yaw (rad)."""
        return cov_from_pairs(whole_cov(self.est_cov_upper, self.cov_kept))

    def est_cov_block(self, idx: tuple[int, ...]) -> Array:
        """(M, d, d) covariance over the states `idx` (0-5: x, y, z, roll, pitch, yaw)."""
        return cov_block(self.est_cov_upper, idx, self.cov_kept)

    def with_estimate(self, pos: Array, quat: Array, cov_upper: Array) -> Associated:
        """The same association with a transformed estimate (used by alignment)."""
        return replace(self, est_pos=pos, est_quat=quat, est_cov_upper=cov_upper)


def associate(traj: Trajectory, ref: ReferenceStream, max_gap_s: float = 1.0) -> Associated:
    """Pair every trajectory pose inside the reference's span with the interpolated reference.

    Raises InputError when the two share no time (wrong file, or clocks that differ).
    """
    t = traj.t
    tr = ref.t
    if len(t) < 2 or len(tr) < 1:
        what, n = ("trajectory", len(t)) if len(t) < 2 else ("reference", len(tr))
        raise InputError(ref.origin.source, f"the {what} has {n} poses: nothing to evaluate")
    j = np.searchsorted(tr, t, side="right")
    inside = (t >= tr[0]) & (t <= tr[-1])
    # Bracketing samples tr[j-1] <= t < tr[j] (t == tr[-1] uses the last interval).
    j = np.clip(j, 1, max(len(tr) - 1, 1))
    if len(tr) > 1:
        gap = tr[j] - tr[j - 1]
        inside &= gap <= max_gap_s
    keep = np.flatnonzero(inside)
    if len(keep) < 2:
        raise InputError(
            ref.origin.source,
            f"reference ({tr[0]:.3f}-{tr[-1]:.3f} s) and trajectory ({t[0]:.3f}-{t[-1]:.3f} s) "
            "share fewer than 2 poses in time (different clocks?)",
        )
    # Usually one contiguous run of rows: slices avoid copying a long trajectory.
    rows: slice | NDArray[np.int64] = keep
    if keep[-1] - keep[0] + 1 == len(keep):
        rows = slice(int(keep[0]), int(keep[-1]) + 1)
    tk = t[rows]
    q = None if ref.quat is None else ref.quat / np.linalg.norm(ref.quat, axis=1, keepdims=True)
    if len(tr) > 1:
        jk = j[rows]
        del j
        ref_pos = np.empty((len(tk), 3))
        ref_quat = None if q is None else np.empty((len(tk), 4))
        # Block by block: the same numbers, row for row, without the whole-length
        # temporaries of the interpolation and the slerp (0.4 GB on a 6 h log).
        for i in range(0, len(tk), BLOCK):
            b = slice(i, i + BLOCK)
            lo, hi = jk[b] - 1, jk[b]
            w = ((tk[b] - tr[lo]) / (tr[hi] - tr[lo]))[:, None]
            ref_pos[b] = (1.0 - w) * ref.position[lo] + w * ref.position[hi]
            if ref_quat is not None and q is not None:
                ref_quat[b] = quat.slerp(q[lo], q[hi], w[:, 0])
    else:
        ref_pos = np.repeat(ref.position[:1], len(tk), axis=0)
        ref_quat = None if q is None else np.repeat(q[:1], len(tk), axis=0)
    return Associated(
        t=tk,
        index=keep.astype(np.int64, copy=False),
        est_pos=traj.position[rows],
        est_quat=traj.quat_wxyz[rows],
        est_cov_upper=traj.cov_upper[rows],
        est_speed=traj.speed[rows],
        ref_pos=ref_pos,
        ref_quat=ref_quat,
        cov_kept=traj.cov_kept,
    )
