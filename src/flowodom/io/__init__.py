"""Readers and writers: files in, validated `Log` out (and trajectories back to files).

Readers know nothing about estimation; each converts its format's units and frames at the
boundary into the project's (SI, body x forward / y left / z up, world ENU).
"""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from ..log import Log
from .logdir import read_log_dir, write_log_dir

__all__ = ["read_log", "read_log_dir", "write_log_dir"]


def read_log(path: str | Path) -> Log:
    """Read any supported recording into a validated Log (today: a log directory)."""
    p = Path(path)
    if p.is_dir():
        return read_log_dir(p)
    if not p.exists():
        raise InputError(str(p), "no such file or directory")
    raise InputError(str(p), "unsupported input: expected a log directory (see docs/log-format.md)")
