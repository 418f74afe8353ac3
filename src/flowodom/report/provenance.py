"""Where a report came from: flowodom's version, the command line, the date, the input with
its size and SHA-256, and which file, topic or message fed each stream at what rate."""

from __future__ import annotations

import datetime as _dt
import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..checks import Origin
from ..log import Log

CHUNK = 1 << 20


def _streams(log: Log) -> list[tuple[str, Any]]:
    return [
        (name, s)
        for name, s in (
            ("imu", log.imu),
            ("flow", log.flow),
            ("wheels", log.wheels),
            ("stationary", log.stationary),
            ("reference", log.reference),
        )
        if s is not None
    ]


def _files(path: Path, log: Log) -> list[Path]:
    """A log directory's files that were read (the streams' tables and meta.toml), not the
    outputs that may sit beside them; a file itself."""
    if not path.is_dir():
        return [path]
    root = path.resolve()
    read = {Path(s.origin.source).resolve() for _, s in _streams(log)} | {root / "meta.toml"}
    return sorted(p for p in read if p.is_file() and root in p.parents)


def digest(path: Path, log: Log) -> tuple[int, str]:
    """Size (bytes) and SHA-256 of a recording, or of the files of a log directory that were
    read (their names relative to it and contents, in sorted order)."""
    h = hashlib.sha256()
    size = 0
    for f in _files(path, log):
        if path.is_dir():
            h.update(str(f.relative_to(path.resolve())).encode() + b"\0")
        with f.open("rb") as fh:
            while block := fh.read(CHUNK):
                h.update(block)
                size += len(block)
    return size, h.hexdigest()


def _size(n: int) -> str:
    if n < 1024:
        return f"{n} bytes"
    x = n / 1024
    for unit in ("KiB", "MiB"):
        if x < 1024:
            return f"{x:.1f} {unit}"
        x /= 1024
    return f"{x:.1f} GiB"


def _fed_by(o: Origin) -> str:
    """The file, or the file and topic/message, a stream was read from."""
    topic = o.row_name.removesuffix(" message").removesuffix(" record")
    return o.source if topic in ("row", "sample", "message", "record") else f"{o.source} {topic}"


def _rate(t: np.ndarray) -> str:
    if len(t) < 2:
        return f"{len(t)} sample"
    return f"{len(t)} samples, {(len(t) - 1) / (t[-1] - t[0]):.4g} Hz"


def provenance(
    log: Log, command: Sequence[str] | None = None, path: str | Path | None = None
) -> list[tuple[str, str]]:
    """(name, value) rows: version, command, date, input (with size and hash when `path` is
    a file or directory) and one row per stream of the log."""
    rows = [("flowodom", __version__)]
    if command is not None:
        import shlex

        rows.append(("command", shlex.join(["flowodom", *command])))
    rows.append(("date", _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")))
    p = Path(path) if path is not None else Path(log.source)
    if p.exists():
        size, sha = digest(p, log)
        rows.append(("input", f"{p} ({_size(size)}, sha256 {sha})"))
    else:
        rows.append(("input", log.source))
    for name, s in _streams(log):
        rows.append((f"{name} stream", f"{_fed_by(s.origin)}: {_rate(s.t)}"))
    return rows
