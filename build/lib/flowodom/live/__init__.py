"""Live odometry: a MAVLink link or a replayed log through one path (docs/live.md).

`source` (ReplaySource; `mavlink.MavlinkSource`) -> `reorder` (time order within
`live.max_latency_s`) -> `pipeline` (one streaming `Odometer`) -> `sink` (trajectory file,
MAVLink ODOMETRY) and `view` (Foxglove), with `status` (rates, drops, latency) on the terminal.
"""

from __future__ import annotations

from .pipeline import Pipeline, Sink, Summary
from .reorder import ReorderBuffer, Sample
from .sink import OdometrySender, TrajectoryFile
from .source import ReplaySource, Setup, Source
from .status import Latency, Status

__all__ = [
    "Latency",
    "OdometrySender",
    "Pipeline",
    "ReorderBuffer",
    "ReplaySource",
    "Sample",
    "Setup",
    "Sink",
    "Source",
    "Status",
    "Summary",
    "TrajectoryFile",
]
