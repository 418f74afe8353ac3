"""flowodom: optical-flow + IMU dead reckoning with honest covariance.

The pipeline of Dille, Grocholsky and Singh (2009): readers -> validated Log -> attitude, speed
and calibration estimators -> odometry with covariance -> Trajectory -> evaluation -> report.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .batch import RunResult, run
    from .config import Config, build_config, default_config
    from .errors import FlowodomWarning
    from .io import read_log, read_trajectory, write_trajectory
    from .log import FlowStream, ImuStream, Log, ReferenceStream, StationaryStream, WheelStream
    from .pose import Pose
    from .stream import Odometer
    from .trajectory import Trajectory

__version__ = "0.1.0"

# Imported on first use (PEP 562): `import flowodom.x` then loads only what x needs, so a
# command such as `flowodom evaluate` does not pay for the compiled estimator's imports.
_LAZY = {
    "Config": "config",
    "build_config": "config",
    "default_config": "config",
    "FlowodomWarning": "errors",
    "read_log": "io",
    "read_trajectory": "io",
    "write_trajectory": "io",
    "FlowStream": "log",
    "ImuStream": "log",
    "Log": "log",
    "ReferenceStream": "log",
    "StationaryStream": "log",
    "WheelStream": "log",
    "Odometer": "stream",
    "Pose": "pose",
    "RunResult": "batch",
    "run": "batch",
    "Trajectory": "trajectory",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'flowodom' has no attribute {name!r}")


__all__ = [
    "Config",
    "FlowStream",
    "FlowodomWarning",
    "ImuStream",
    "Log",
    "Odometer",
    "Pose",
    "ReferenceStream",
    "RunResult",
    "StationaryStream",
    "Trajectory",
    "WheelStream",
    "build_config",
    "default_config",
    "read_log",
    "read_trajectory",
    "run",
    "write_trajectory",
]
