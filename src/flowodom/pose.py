"""One pose of a streamed estimate (`Pose`): what `Odometer` gives after each flow sample, and
what the live views, sinks and status line show."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from . import state as S
from .trajectory import FULL_FROM_PAIRS

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Pose:
    """The estimate after the latest flow sample."""

    t: float  # s
    position: Array  # ENU m
    quat_wxyz: Array  # body to world, qw qx qy qz
    rpy: Array  # roll, pitch, yaw (rad, ZYX)
    speed: float  # m/s, signed
    cov: Array  # 6x6 over x, y, z (m), roll, pitch, yaw (rad)
    # The whole output row (`state.OUT_*`): the trajectory's columns, extras included.
    row: Array = field(repr=False, compare=False, default_factory=lambda: np.empty(0))

    @classmethod
    def from_row(cls, row: Array) -> Pose:
        """The Pose of one output row (`state.OUT_*` layout)."""
        return cls(
            float(row[S.OUT_T]),
            row[S.OUT_POS : S.OUT_POS + 3],
            row[S.OUT_Q : S.OUT_Q + 4],
            row[S.OUT_RPY : S.OUT_RPY + 3],
            float(row[S.OUT_SPEED]),
            row[S.OUT_COV : S.OUT_COV + 21][FULL_FROM_PAIRS].reshape(6, 6),
            row,
        )

    @property
    def rotation(self) -> Rotation:
        """The attitude as a scipy Rotation (body to world)."""
        from scipy.spatial.transform import Rotation

        return Rotation.from_quat(self.quat_wxyz, scalar_first=True)
