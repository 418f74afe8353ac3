"""Atomic file writes: an output appears whole or not at all.

A leaf module (standard library only), so that every layer, from the compiled kernel's design
cache to the report, writes files the same way without importing the table readers.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

# The process's umask (reading it means setting it, so once, at import).
_UMASK = os.umask(0o022)
os.umask(_UMASK)


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside `path` that replaces it only if the block finishes.

    A failure part-way leaves no partial output file behind.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        # mkstemp makes the file private (0600); give it the mode a plain open() would.
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_atomic_text(path: str | Path, write: Callable[[IO[str]], None]) -> None:
    """Write a text file through `write(f)`, atomically."""
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        write(f)
