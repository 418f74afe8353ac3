"""One configuration key (`Key`) and the numeric limits many keys share: the pieces the
configuration table (`schema`) is written in."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Key:
    """One configuration key: default, meaning, allowed strings or numeric interval."""

    default: Any
    doc: str
    choices: tuple[str, ...] | None = None
    domain: str | None = None


# Numeric limits shared by many keys: a density or sigma this large (squared, it must stay far
# from overflow) means a unit mistake, not a sensor.
DENSITY = "[0, 1e3]"
SIGMA_DEG = "[0, 180]"
TIME_S = "(0, 1e7]"
# The domain of a string key holding an ISO date (or nothing).
DATE = "date"
