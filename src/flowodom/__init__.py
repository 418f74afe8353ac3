"""flowodom: optical-flow + IMU dead reckoning with honest covariance.

The pipeline of Dille, Grocholsky and Singh (2009): readers -> validated Log -> attitude, speed
and calibration estimators -> odometry with covariance -> Trajectory -> evaluation -> report.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .config import build_config, default_config
    from .io import read_log
    from .log import FlowStream, ImuStream, Log, ReferenceStream, StationaryStream, WheelStream
    from .odometry import Odometer, Pose, run
    from .trajectory import Trajectory, read_trajectory

__version__ = "0.1.0"

# Imported on first use (PEP 562): `import flowodom.x` then loads only what x needs, so a
# command such as `flowodom evaluate` does not pay for the compiled estimator's imports.
_LAZY = {
    "build_config": "config",
    "default_config": "config",
    "read_log": "io",
    "FlowStream": "log",
    "ImuStream": "log",
    "Log": "log",
    "ReferenceStream": "log",
    "StationaryStream": "log",
    "WheelStream": "log",
    "Odometer": "odometry",
    "Pose": "odometry",
    "run": "odometry",
    "Trajectory": "trajectory",
    "read_trajectory": "trajectory",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'flowodom' has no attribute {name!r}")


__all__ = [
    "FlowStream",
    "ImuStream",
    "Log",
    "Odometer",
    "Pose",
    "ReferenceStream",
    "StationaryStream",
    "Trajectory",
    "WheelStream",
    "build_config",
    "default_config",
    "read_log",
    "read_trajectory",
    "run",
]
