"""The online calibration's window verdicts (paper section 2.3): why a window was refused, the
trusted sources it may be judged against, the verdict of a window against a reference (shared by
the online calibration and `calibrate reference`), whether an online window against a noisy
reference grows to be long enough for it (`grows`), and the table of a run's verdicts
(`Windows`, `calibration_windows.csv`). A leaf of `calibration`: compiled code and tables only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import parameters as P
from .. import state as S
from .._kernel import kernel

Array = NDArray[np.float64]

# Window verdicts, in the order the heuristics are tested (the first failing one is reported).
REASONS = (
    "accepted",
    "no flow or wheel data",
    "stationary",
    "below noise floor",
    "wheels disagree on direction",
    "wheel speeds disagree",
    "yaw rate",
    "slope",
    "flow quality",
    "flow and wheels disagree on direction",
    "implausible scale",
    # Against a reference (here and in `calibrate reference`).
    "no reference",
    "too short for the reference's noise",
    "rotating",
)
(
    R_OK,
    R_NO_DATA,
    R_STATIONARY,
    R_NOISE_FLOOR,
    R_DIRECTION,
    R_WHEELS,
    R_YAW,
    R_SLOPE,
    R_QUALITY,
    R_FLOW_DIRECTION,
    R_IMPLAUSIBLE,
    R_NO_REFERENCE,
    R_SHORT,
    R_ROTATING,
) = range(len(REASONS))
SOURCES = ("wheels", "reference")  # [online] source, as P.ONLINE_SOURCE holds it
SOURCE_WHEELS, SOURCE_REFERENCE = range(len(SOURCES))
PLAUSIBLE = (1.0 / 3.0, 3.0)  # a window's flow/wheel ratio outside this is a fault, not a scale
NOISE_RATIO = 20.0  # a window's reference displacement at least this many times its noise
# Windows sized for the noise are this much longer than it needs (at the median speed in
# `calibrate reference`, in the flow's own travel online): room for a scale up to 1.6 and for
# the speed's spread.
WINDOW_MARGIN = 1.6
# A grown window ends by this (s): a vehicle too slow to cover the travel in it is better served
# by fixed windows of a length the user gives (the run's warning says so), and windows longer
# than the default memory_s would each forget most of the point before them.
MAX_WINDOW_S = 60.0


@kernel()
def noise_travel(sigma_xy: float) -> float:
    """The reference displacement (m) a window needs against the noise of its two ends, each
    sigma_xy m (1 sigma per axis): NOISE_RATIO times sqrt(2) sigma_xy, 28 sigma_xy."""
    return NOISE_RATIO * math.sqrt(2.0) * sigma_xy


@kernel()
def reference_verdict(
    covered: bool,
    stationary: bool,
    d_ref: float,
    scale: float,
    spin: float,
    sigma_xy: float,
    min_distance: float,
    max_spin: float,
) -> int:
    """The verdict (a REASONS index) of a window against a reference: covered by it, the
    vehicle moving (no stationary verdict, a reference displacement d_ref of at least
    min_distance m), d_ref long against the noise of its two ends (each sigma_xy m), the body's
    rotation rate (largest, rad/s) under max_spin, and the flow-over-reference ratio plausible."""
    if not covered:
        return R_NO_REFERENCE
    if stationary or d_ref < min_distance:
        return R_STATIONARY
    if d_ref < noise_travel(sigma_xy):
        return R_SHORT
    if spin > max_spin:
        return R_ROTATING
    if not PLAUSIBLE[0] < scale < PLAUSIBLE[1]:
        return R_IMPLAUSIBLE
    return R_OK


@kernel()
def grows(st: Array, prm: Array, span: float) -> bool:
    """Whether the open window, `span` s long, goes on for another period: against a noisy
    reference (P.ONLINE_TRAVEL), while the flow has moved less than that since the window's
    first fix and nothing has refused it for good (a stop, a low flow quality, a fast spin)."""
    travel = prm[P.ONLINE_TRAVEL]
    w = S.ONLINE_WIN
    if travel <= 0.0 or st[w + S.WIN_NR] == 0.0 or span + prm[P.ONLINE_WINDOW] > MAX_WINDOW_S:
        return False
    if st[w + S.WIN_STAT] > 0.0 or st[w + S.WIN_QMIN] < prm[P.ONLINE_MIN_QUALITY]:
        return False
    if st[w + S.WIN_SPIN] > prm[P.ONLINE_MAX_SPIN] ** 2:
        return False
    # The flow's travel, not the reference's: a window closed when its noisy reference first
    # reached the distance would end on an error that lengthens it, and learn a scale too low.
    moved = math.hypot(
        st[S.ONLINE_DISP] - st[w + S.WIN_D0], st[S.ONLINE_DISP + 1] - st[w + S.WIN_D0 + 1]
    )
    return moved < travel


@dataclass(frozen=True)
class Windows:
    """Every closed window's verdict: columns of `state.WINDOW_COLUMNS` (reason as a REASONS
    index), judged against `source` (`SOURCES`)."""

    records: Array  # (N, S.REC_SIZE)
    source: str = "wheels"

    def __len__(self) -> int:
        return len(self.records)

    def column(self, name: str) -> Array:
        return self.records[:, S.WINDOW_COLUMNS.index(name)]

    @property
    def accepted(self) -> NDArray[np.bool_]:
        return self.column("accepted") > 0.5

    @property
    def reasons(self) -> list[str]:
        return [REASONS[int(r)] for r in self.column("reason")]

    def columns(self) -> dict[str, Any]:
        """The table of `calibration_windows.csv`: t_start, t_end, height, wheel_speed (or
        reference_speed), flow_speed, scale, accepted (0/1), reason (text)."""
        trusted = "reference_speed" if self.source == "reference" else "wheel_speed"
        cols: dict[str, Any] = {
            trusted if n == "wheel_speed" else n: self.column(n) for n in S.WINDOW_COLUMNS[:-2]
        }
        cols["accepted"] = self.accepted.astype(np.int64)
        cols["reason"] = np.array(self.reasons, dtype=object)
        return cols


def empty_windows(source: str = "wheels") -> Windows:
    return Windows(np.empty((0, S.REC_SIZE)), source)


def windows_of(records: Sequence[Array], prm: Array) -> Windows:
    """The verdicts of a run (rows of S.REC_SIZE) with the source its parameters judge by."""
    source = SOURCES[int(prm[P.ONLINE_SOURCE])]
    if not len(records):
        return empty_windows(source)
    return Windows(np.asarray(np.concatenate(records)).reshape(-1, S.REC_SIZE), source)
