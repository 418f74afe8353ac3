"""Which reader a path wants, from its first bytes: light on purpose (no reader imported), as
every command sniffs its input before it reads it."""

from __future__ import annotations

from pathlib import Path

from ..atomic import special_kind
from ..errors import InputError

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROS1_MAGIC = b"#ROSBAG V2.0\n"


def refuse_special(path: str | Path, what: str = "a recording file") -> None:
    """An InputError for a named pipe, a device or a socket: reading one blocks (a pipe) or
    never ends (/dev/zero). Every sniff and reader asks before it opens a file."""
    kind = special_kind(path)
    if kind is not None:
        raise InputError(str(path), f"is {kind}, not {what}")


def sniff_bag(path: Path) -> str | None:
    """'ros1', 'mcap', 'ros2' (a rosbag2 directory or .db3) or None."""
    refuse_special(path)
    if path.is_dir():
        return "ros2" if (path / "metadata.yaml").exists() else None
    with path.open("rb") as f:
        head = f.read(13)
    if head.startswith(ROS1_MAGIC):
        return "ros1"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(b"SQLite format") and path.suffix == ".db3":
        return "ros2"
    return None


def sniff_format(path: str | Path) -> str | None:
    """'logdir', 'ros1', 'ros2', 'mcap', 'ulog', 'dataflash', 'crazyflie' or 'tlog' from the
    first bytes (tlog, which has no magic, by its extension); None when unrecognised."""
    p = Path(path)
    if p.is_dir():
        return sniff_bag(p) or "logdir"
    if (bag := sniff_bag(p)) is not None:
        return bag
    with p.open("rb") as f:
        head = f.read(8)
    if head.startswith(b"ULog"):
        return "ulog"
    if head.startswith(b"\xa3\x95"):
        return "dataflash"
    if head.startswith(b"\xbc"):  # Crazyflie uSD event log
        return "crazyflie"
    if p.suffix.lower() == ".tlog":
        return "tlog"
    return None
