"""The vehicle's clock as a live link's time stamps show it: glitches and resets.

Within one message type, stamps advance by the type's interval; a stamp more than `JUMP_S`
from the type's previous one has jumped. What comes next tells what it was:

- back on the old clock: a glitch. The jumped stamp alone is refused (counted): one IMU
  message stamped 1e6 s ahead would otherwise make every later sample late.
- ahead, and the next stamp follows it: the stream was silent that long (a gap, which the
  estimator grows its covariance over and reports, docs/gaps.md).
- back, and `CONFIRM` stamps in a row follow it: the clock restarted (an autopilot reboot).
  Said once per type, and from then on its stamps are carried onto the old clock: the new
  clock starts where the old one ended plus the receipt time that passed between, so the
  reboot is a gap as long as it took, and no sample is dropped as late.

Samples whose stamps are in doubt are held until the next one decides (one sample's delay,
only at a jump).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Generic, TypeVar

JUMP_S = 2.0  # a stamp this far from its type's previous one jumped
CONFIRM = 3  # stamps in a row on a clock that restarted, before it is taken as a reset

Item = TypeVar("Item")
Released = list[tuple[float, Item]]


@dataclass
class _Track(Generic[Item]):
    last: float = math.nan  # the latest stamp taken, on the current clock (s)
    wall: float = math.nan  # its receipt time (s, a monotonic clock)
    shift: float = 0.0  # added to the current clock's stamps: onto the first clock
    epoch: int = 0  # the resets this type has followed
    held: list[tuple[float, float, Item]] = field(default_factory=list)  # (stamp, wall, item)


class VehicleClock(Generic[Item]):
    """Per-type stamp tracking for a live source (`mavlink.MavlinkSource`)."""

    def __init__(self) -> None:
        self._tracks: dict[str, _Track[Item]] = {}
        self.glitches: dict[str, int] = {}  # per type: stamps refused as off their clock
        self.warnings: list[str] = []  # one per reset
        # Each reset's shift: every type's clock restarts with the vehicle, so a type that
        # jumps back after another has confirmed a reset follows it at once, with its shift.
        self._shifts: list[float] = []

    def place(self, name: str, t: float, wall: float, item: Item) -> Released[Item]:
        """The samples this `name` stamp `t` (s), received at `wall` (s, monotonic), releases,
        each as (time on the type's first clock, item): itself, those it confirms, or none
        (held until the next stamp decides, or refused)."""
        tr = self._tracks.setdefault(name, _Track())
        if not math.isfinite(t):
            self._refused(name, 1)
            return []
        if math.isnan(tr.last):
            return self._take(tr, t, wall, item)
        if not tr.held:
            if abs(t - tr.last) <= JUMP_S:
                return self._take(tr, t, wall, item)
            if t < tr.last and tr.epoch < len(self._shifts):
                tr.epoch, tr.shift = len(self._shifts), self._shifts[-1]
                tr.last = -math.inf
                return self._take(tr, t, wall, item)
            tr.held.append((t, wall, item))
            return []
        if abs(t - tr.held[-1][0]) <= JUMP_S:
            tr.held.append((t, wall, item))
            first = tr.held[0][0]
            if first > tr.last:  # ahead, and followed: a gap
                return self._release(tr)
            if tr.epoch < len(self._shifts):  # back, as another type's confirmed reset
                tr.epoch, tr.shift = len(self._shifts), self._shifts[-1]
                return self._release(tr)
            if len(tr.held) >= CONFIRM:
                return self._reset(name, tr)
            return []
        # Neither follows the held stamps: they were glitches; this one starts afresh.
        self._refused(name, len(tr.held))
        tr.held.clear()
        return self.place(name, t, wall, item)

    def _take(
        self, tr: _Track[Item], t: float, wall: float, item: Item
    ) -> list[tuple[float, Item]]:
        if math.isnan(tr.last) or t > tr.last:
            tr.last, tr.wall = t, wall
        return [(t + tr.shift, item)]

    def _release(self, tr: _Track[Item]) -> Released[Item]:
        held, tr.held = tr.held, []
        tr.last, tr.wall = held[-1][0], held[-1][1]
        return [(t + tr.shift, item) for t, _, item in held]

    def _reset(self, name: str, tr: _Track[Item]) -> Released[Item]:
        first, wall, _ = tr.held[0]
        was = tr.last + tr.shift
        tr.shift = was + max(0.0, wall - tr.wall) - first
        self._shifts.append(tr.shift)
        tr.epoch = len(self._shifts)
        self.warnings.append(
            f"{name}: the vehicle's clock restarted (stamp {first:.6g} s after {tr.last:.6g} s: "
            "an autopilot reboot?); its later times are carried on from before it by the "
            f"receipt time, the {max(0.0, wall - tr.wall):.3g} s between a gap"
        )
        return self._release(tr)

    def _refused(self, name: str, n: int) -> None:
        self.glitches[name] = self.glitches.get(name, 0) + n
