"""flowodom: optical-flow + IMU dead reckoning with honest covariance.

The pipeline of Dille, Grocholsky and Singh (2009): readers -> validated Log -> attitude, speed
and calibration estimators -> odometry with covariance -> Trajectory -> evaluation -> report.
"""

from .config import build_config, default_config
from .io import read_log
from .log import FlowStream, ImuStream, Log, ReferenceStream, StationaryStream, WheelStream
from .odometry import Odometer, Pose, run
from .trajectory import Trajectory, read_trajectory

__version__ = "0.1.0"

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
