"""The estimator variants the paper compares, as config overrides.

Full odometry; the reference (INS) attitude in place of the integrated one; wheel odometry;
each velocity-scale method; each section 2.2 improvement switched off. A variant is offered
only when every key it sets exists in `flowodom.config.SCHEMA` (with that value among the
key's choices) and the log has what it needs, so the table grows as features land.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from ..config import SCHEMA
from ..log import Log

Config = Mapping[str, Mapping[str, Any]]
Overrides = dict[str, dict[str, Any]]


@dataclass(frozen=True)
class Variant:
    name: str
    doc: str
    overrides: Overrides


def _has_ref_attitude(log: Log, cfg: Config) -> bool:
    return log.reference is not None and log.reference.quat is not None


def _has_wheels(log: Log, cfg: Config) -> bool:
    return log.wheels is not None


def _has_calibration(log: Log, cfg: Config) -> bool:
    return bool(cfg.get("speed", {}).get("calibration"))


Need = Callable[[Log, Config], bool]

# (name, doc, overrides, what the log or config must provide). Order is the table's order.
_TABLE: tuple[tuple[str, str, Overrides, tuple[Need, ...]], ...] = (
    ("full", "every method as configured", {}, ()),
    (
        "ins-attitude",
        "reference (INS) attitude in place of the integrated attitude",
        {"reference": {"use_attitude": True}},
        (_has_ref_attitude,),
    ),
    (
        "wheels",
        "wheel odometry as the speed source",
        {"speed": {"source": "wheels"}},
        (_has_wheels,),
    ),
    ("scale-none", "flow speed unscaled", {"speed": {"scale": "none"}}, ()),
    (
        "scale-manual",
        "manual height calibration",
        {"speed": {"scale": "manual"}},
        (_has_calibration,),
    ),
    ("scale-online", "online auto-calibration", {"speed": {"scale": "online"}}, (_has_wheels,)),
    ("scale-batch", "post-hoc batch calibration", {"speed": {"scale": "batch"}}, (_has_wheels,)),
    (
        "no-planet-rate",
        "planetary rotation not removed",
        {"attitude": {"remove_planet_rate": False}},
        (),
    ),
    ("no-gyro-bias", "gyro bias not estimated", {"attitude": {"estimate_gyro_bias": False}}, ()),
    ("no-gravity-tilt", "no gravity tilt filter", {"attitude": {"gravity_tilt": False}}, ()),
    (
        "no-rate-clamp",
        "angular rate not clamped while stationary",
        {"attitude": {"clamp_rate_when_stationary": False}},
        (),
    ),
    (
        "no-speed-clamp",
        "speed not clamped while stationary",
        {"speed": {"clamp_when_stationary": False}},
        (),
    ),
    ("no-gyrocompass", "no gyrocompassing", {"attitude": {"gyrocompass": False}}, ()),
)


def _in_schema(overrides: Overrides) -> bool:
    for section, keys in overrides.items():
        if section not in SCHEMA:
            return False
        for key, value in keys.items():
            spec = SCHEMA[section][1].get(key)
            if spec is None or (spec.choices is not None and value not in spec.choices):
                return False
    return True


def _changes(cfg: Config, overrides: Overrides) -> bool:
    return any(cfg[s][k] != v for s, keys in overrides.items() for k, v in keys.items())


def available(log: Log, cfg: Config) -> list[Variant]:
    """The variants this build and this log support. A variant that would not change the
    configuration (a switch already off, the method already chosen) is left out, except
    'full'."""
    out = []
    for name, doc, overrides, needs in _TABLE:
        if not _in_schema(overrides) or not all(n(log, cfg) for n in needs):
            continue
        if overrides and not _changes(cfg, overrides):
            continue
        out.append(Variant(name, doc, overrides))
    return out


def apply(cfg: Config, v: Variant) -> dict[str, dict[str, Any]]:
    """A copy of cfg with the variant's overrides."""
    out = copy.deepcopy({s: dict(k) for s, k in cfg.items()})
    for section, keys in v.overrides.items():
        out[section].update(keys)
    return out
