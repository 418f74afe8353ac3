"""What a Log's values may be and where they came from: an `Origin` names the file and the
row or message of a sample, so an error can point at it; a `Bound` is a value's physical range
with what a value outside it usually means (a unit mix-up); the unit checks look at the
accelerometer's and the height's medians over blocks; time, quaternion and finiteness checks.
`log` applies them in `Log.validate()`, the live and streaming paths sample by sample.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .errors import InputError

Array = NDArray[np.float64]

# Seconds since 1970 are 1.7e9 and since boot far fewer; beyond 1e10 s (the year 2286) a time
# is in ms, us or ns, or corrupt.
MAX_TIME_S = 1e10
MAX_HEIGHT_M = 1000.0
# No flow sensor ranges the ground from closer than 0.1 mm; a height of 5e-324 m would make
# the image-motion rate (speed over height) infinite.
MIN_HEIGHT_M = 1e-4
MAX_ACCEL = 2000.0  # m/s^2, 200 g
MAX_IMAGE_RATE = 100.0  # rad/s
MAX_DISTANCE_M = 1e7


@dataclass(frozen=True)
class Bound:
    """A plausibility bound on a stream's values: |value| <= `limit` `unit`; beyond it the
    value is in a wrong unit or corrupt (`why`). The readers' streams and the streaming
    `Odometer`'s samples are held to the same bounds."""

    limit: float
    what: str
    unit: str
    why: str

    def message(self, v: float) -> str:
        return f"{self.what} {float(v):.6g} exceeds {self.limit:g} {self.unit}: {self.why}"

    def check(self, a: Array, o: Origin, names: Sequence[str]) -> None:
        """Every value of the (N, k) array `a`; an error at the first beyond the bound."""
        high = np.argwhere(np.abs(a) > self.limit)
        if high.size:
            i, j = high[0]
            raise o.error(self.message(a[i, j]), int(i), names[j])

    def check_sample(self, values: Sequence[float], names: Sequence[str], where: str) -> None:
        """One sample's values (plain floats: a streaming sample costs no array)."""
        if max(map(abs, values)) <= self.limit:  # the usual case, without a Python loop
            return
        for v, name in zip(values, names, strict=False):
            if abs(v) > self.limit:
                raise InputError(where, self.message(v), field=name)


TIME = Bound(
    MAX_TIME_S,
    "time",
    "s",
    "beyond the year 2286 in UNIX time: looks like ms, us or ns, or a corrupt value (the log "
    "format wants seconds)",
)
# A gyro in deg/s reads tens to hundreds during ordinary turns; no ground vehicle or hobby
# drone spins at 40 rad/s (2300 deg/s), and commodity gyros saturate below that.
GYRO = Bound(40.0, "gyro value", "rad/s", "looks like deg/s (the log format wants rad/s)")
# Commodity accelerometers saturate at 16 g, high-g ones at 200 g.
ACCEL = Bound(
    MAX_ACCEL, "accelerometer value", "m/s^2", "no accelerometer reads 200 g: a corrupt value"
)
HEIGHT = Bound(
    MAX_HEIGHT_M,
    "height",
    "m",
    "no optical-flow sensor tracks the ground from there: a corrupt reading",
)
METRIC_FLOW = Bound(
    20.0, "flow velocity", "m/s", "looks like mm/s or counts (the log format wants m/s)"
)
ANGULAR_FLOW = Bound(
    MAX_IMAGE_RATE,
    "image-motion rate",
    "rad/s",
    "no flow sensor tracks that (a PMW3901 tops out near 7 rad/s): looks like counts",
)
WHEEL_SPEED = Bound(
    50.0,
    "wheel speed",
    "m/s",
    "looks like rad/s, rpm or mm/s (the log format wants surface speed in m/s)",
)
POSITION = Bound(
    MAX_DISTANCE_M,
    "position",
    "m",
    "farther from the origin than the Earth's radius: a corrupt value",
)
# The geomagnetic field is 22-67 uT at the surface; a magnetometer's hard iron adds tens to a
# few hundred, and commodity sensors saturate below 2000 uT (20 gauss).
MAG = Bound(
    5000.0, "magnetometer value", "uT", "looks like nT or milligauss (the log format wants uT)"
)
IMU_NAMES = ("gx", "gy", "gz", "ax", "ay", "az")
MAG_NAMES = ("mx", "my", "mz")
QUAT_NAMES = ("qw", "qx", "qy", "qz")


def quality_problem(q: float) -> str | None:
    """Why a reported flow quality cannot be used (None when it can): it runs from 0 to 1."""
    if 0.0 <= q <= 1.0:
        return None
    return f"quality {float(q):.4g} is outside 0..1 (0: no tracking, 1: best)"


def height_problem(h: float) -> str:
    """Why a height (m) below `MIN_HEIGHT_M` cannot be used."""
    return f"height {float(h):.4g} must be > 0 m (at least {MIN_HEIGHT_M:g} m: no range is closer)"


@dataclass(frozen=True)
class Origin:
    """Where a stream came from, so an error can name the file and the row or message.

    `rows[i]` is the row (CSV line) or message number of sample i; when absent it is `first + i`.
    """

    source: str
    row_name: str = "row"
    first: int = 2
    rows: NDArray[np.int64] | None = None
    # One value given in code (the Odometer's start pose), not a table: no row to name.
    single: bool = False

    def row(self, i: int) -> int:
        return int(self.rows[i]) if self.rows is not None else self.first + int(i)

    def error(self, message: str, i: int | None = None, field: str | None = None) -> InputError:
        row = None if i is None or self.single else self.row(i)
        return InputError(self.source, message, row=row, field=field, row_name=self.row_name)


def unknown_origin(name: str) -> Origin:
    return Origin(source=f"<{name}>", row_name="sample", first=0)


def check_accel_scale(accel: Array, o: Origin) -> None:
    """The median specific force of (N, 3) `accel` is about 1 g: in m/s^2, not g or mg."""
    if len(accel):
        accel_median(np.linalg.norm(accel, axis=1), o)


def accel_median(norm: Array, o: Origin, i: int | None = None) -> None:
    """The unit check of accelerometer magnitudes (m/s^2) `norm`: their median is about 1 g
    (the error at sample i when given)."""
    median = float(np.median(norm))
    if median < 1.3:
        raise o.error(
            f"median accelerometer magnitude {median:.3g} is below 1.3: looks like g "
            "(the log format wants m/s^2; the Moon's gravity is 1.62 m/s^2)",
            i,
            "ax",
        )
    if median > 50.0:
        raise o.error(
            f"median accelerometer magnitude {median:.4g} is above 50 (5 g): looks like mg "
            "or counts (the log format wants m/s^2)",
            i,
            "ax",
        )


def height_median(height: Array, o: Origin, i: int | None = None) -> None:
    """The unit check of heights (m): their median is no more than 100 m, not mm."""
    median = float(np.median(height))
    if median > 100.0:
        raise o.error(
            f"median height {median:.4g} m is implausible: looks like mm (the log format "
            "wants metres)",
            i,
            "height",
        )


def mag_median(norm: Array, o: Origin) -> None:
    """The unit check of magnetic field magnitudes (uT) `norm`: the median is the Earth's field
    (22-67 uT) give or take the iron around the sensor, not gauss, tesla or milligauss."""
    median = float(np.median(norm))
    if median < 2.0:
        raise o.error(
            f"median magnetic field {median:.3g} is below 2: looks like gauss or tesla "
            "(the log format wants microtesla; 1 gauss = 100 uT)",
            None,
            "mx",
        )
    if median > 400.0:
        raise o.error(
            f"median magnetic field {median:.4g} is above 400: looks like milligauss or nT "
            "(the log format wants microtesla; 1 mG = 0.1 uT)",
            None,
            "mx",
        )


# The unit checks look at the medians of blocks of this many samples of a stream, the last
# block taking the remainder (up to twice as many): a stretch in the wrong unit shows in any
# log, and a log read in chunks is checked on the same blocks as read whole.
UNIT_BLOCK = 1 << 14


class UnitCheck:
    """A stream's unit check (`check(values, origin, index)`, `accel_median` or
    `height_median`) over its blocks of `UNIT_BLOCK` values as they come in pieces (`add`,
    then `finish`): the blocks, and so the verdict, of the whole stream's check whatever the
    pieces. `blocks` limits it to the first blocks (None: all). Holds at most two blocks'
    values."""

    def __init__(
        self,
        check: Callable[[Array, Origin, int | None], None],
        o: Origin,
        blocks: int | None = None,
    ) -> None:
        self._check, self._origin = check, o
        self._left = blocks  # blocks still to check (None: every one)
        self._held: list[Array] = []
        self._n = 0  # values held
        self._first = 0  # index in the stream of the first held value

    def add(self, values: Array) -> None:
        if self._left == 0:
            return
        self._held.append(values)
        self._n += len(values)
        if self._n >= 2 * UNIT_BLOCK:
            held = np.concatenate(self._held)
            while len(held) >= 2 * UNIT_BLOCK and self._left != 0:
                self._check(held[:UNIT_BLOCK], self._origin, self._first)
                held, self._first = held[UNIT_BLOCK:], self._first + UNIT_BLOCK
                self._left = None if self._left is None else self._left - 1
            self._held, self._n = ([held], len(held)) if self._left != 0 else ([], 0)

    def finish(self) -> None:
        """The last block's check: the whole stream's when it is the only one (no row)."""
        if self._n and self._left != 0:
            held = np.concatenate(self._held)
            self._check(held, self._origin, None if self._first == 0 else self._first)


def accel_check(o: Origin) -> UnitCheck:
    """The accelerometer's unit check; `add` takes specific-force magnitudes (m/s^2). About
    1 g holds all along, so every block is checked."""
    return UnitCheck(accel_median, o)


def height_check(o: Origin) -> UnitCheck:
    """The flow's unit check; `add` takes heights (m). Only the first block: a log starts near
    the ground, where heights in mm stand out, while a drone may later cruise above 100 m."""
    return UnitCheck(height_median, o, blocks=1)


def check_blocks(check: UnitCheck, values: Array) -> None:
    check.add(values)
    check.finish()


def check_time(t: Array, o: Origin) -> None:
    if t.ndim != 1 or len(t) == 0:
        raise o.error("stream is empty (no data rows)")
    check_finite(t[:, None], o, ("t",))
    TIME.check(t[:, None], o, ("t",))
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0.0)
    if bad.size:
        i = int(bad[0]) + 1
        what = "duplicated" if dt[bad[0]] == 0.0 else "decreasing"
        raise o.error(
            f"time {float(t[i])!r} s is {what} (previous {float(t[i - 1])!r} s): time must "
            "strictly increase",
            i,
            "t",
        )


def is_rotation(q: Array) -> NDArray[np.bool_]:
    """Which of (N, 4) quaternions are unit ones, to 1 % (a unit quaternion rounded in a log);
    False for NaN."""
    return np.abs(np.linalg.norm(q, axis=1) - 1.0) <= 1e-2


def check_quaternions(q: Array, o: Origin) -> None:
    """(N, 4) qw qx qy qz, each finite and a rotation (`is_rotation`)."""
    check_finite(q, o, QUAT_NAMES)
    n = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(~is_rotation(q))
    if bad.size:
        raise o.error(
            f"quaternion norm {n[bad[0]]:.4g} is not 1 (order qw, qx, qy, qz)", int(bad[0]), "qw"
        )


def check_finite(a: Array, o: Origin, names: tuple[str, ...]) -> None:
    ok = np.isfinite(a)
    if not ok.all():
        i, j = np.argwhere(~ok)[0]
        raise o.error(f"value {a[i, j]} is not finite", int(i), names[int(j)])


def check_best_quality(origin: Origin, min_quality: float, best: float) -> None:
    """An InputError when the flow's best quality `best` is below `min_quality`
    (flow.min_quality): every sample would be dropped, nothing dead-reckoned."""
    if not best >= min_quality:
        raise origin.error(
            f"every flow sample's quality is below flow.min_quality = {min_quality:g} (the "
            f"highest is {best:g}): no pose to dead-reckon",
            field="quality",
        )


def no_poses(origin: Origin, samples: int, variant: str = "") -> InputError:
    """The error of a run in which none of the `samples` flow samples gave a pose."""
    return origin.error(
        f"none of the {samples} flow samples gave a pose"
        + (f" in variant {variant}" if variant else "")
        + ": each was dropped (quality below flow.min_quality, a range below "
        "flow.min_height_m, or the optical axis more than 84 deg from the vertical)"
    )
