"""Readers and writers: files in, validated `Log` out (and trajectories back to files).

Readers know nothing about estimation; each converts its format's units and frames at the
boundary into the project's (SI, body x forward / y left / z up, world ENU).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ..atomic import special_kind
from ..errors import InputError
from ..log import Log
from .formats import sniff_format
from .logdir import read_log_dir, write_log_dir
from .recording import ReadOptions, Recording, log_recording
from .trajfile import read_trajectory, write_trajectory

# Every input `read_log` and `read_recording` accept, for help texts and errors.
READS = (
    "a log directory, ROS 1 bag, ROS 2 bag, MCAP, PX4 ULog, MAVLink .tlog, ArduPilot "
    "DataFlash .bin or Crazyflie uSD log"
)

__all__ = [
    "READS",
    "ReadOptions",
    "Recording",
    "read_log",
    "read_log_dir",
    "read_recording",
    "read_trajectory",
    "sniff_format",
    "write_log_dir",
    "write_trajectory",
]


def read_recording(path: str | Path, options: ReadOptions | None = None) -> Recording:
    """What a log directory, ROS bag, MCAP, ULog, tlog, DataFlash or Crazyflie file holds,
    as streams."""
    p = Path(path)
    if p.is_dir() and sniff_format(p) == "logdir":
        return log_recording(read_log_dir(p))
    if not p.exists():
        raise InputError(str(p), "no such file or directory")
    kind = special_kind(p)
    if kind is not None:
        raise InputError(str(p), f"is {kind}, not a recording file")
    rec = _read_format(p, options)
    if options is not None and options.topic("orientation") == "-":
        rec.orientation = None  # "-": no orientation stream, whatever the format
    return rec


def _read_format(p: Path, options: ReadOptions | None) -> Recording:
    fmt = sniff_format(p)
    if fmt in ("ros1", "ros2", "mcap"):
        from .rosbag import read_rosbag

        return read_rosbag(p, options)
    if fmt == "ulog":
        from .ulog import read_ulog

        return read_ulog(p, options)
    if fmt == "crazyflie":
        from .crazyflie import read_crazyflie

        return read_crazyflie(p, options)
    if fmt == "dataflash":
        from .ardupilot import read_dataflash

        return read_dataflash(p, options)
    if fmt == "tlog":
        from .mavlink import read_tlog

        return read_tlog(p, options)
    raise InputError(
        str(p),
        f"unsupported input: expected {READS} (see docs/readers.md)",
    )


def read_log(
    path: str | Path,
    options: ReadOptions | None = None,
    on_note: Callable[[str], None] | None = None,
) -> Log:
    """Read any supported recording into a validated Log: a log directory, or a container
    file (`read_recording`) read with `options` (topic choice, truncated files). `on_note`
    hears what a reader dropped or assumed (e.g. how much of a truncated file was lost)."""
    p = Path(path)
    if p.is_dir() and sniff_format(p) == "logdir":
        return read_log_dir(p, options.flow_kind if options is not None else "")
    if not p.exists():
        raise InputError(str(p), "no such file or directory")
    rec = read_recording(p, options)
    if on_note is not None:
        for note in rec.notes:
            on_note(note)
    return rec.to_log()
