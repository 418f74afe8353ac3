"""Atomic file writes: an output appears whole or not at all.

A leaf module (the standard library and `errors` only), so that every layer, from the compiled
kernel's design cache to the report, writes files the same way without importing the readers.

Only regular files are written. The rename that puts a finished file in place would replace a
device node, a named pipe or a socket with a regular file, and a stream cannot be taken back
after a failure part-way, so those (and '-', standard output) are refused (docs/robustness.md).
A symbolic link is written through: the file it points to is replaced, the link stays.

A temporary file's name says whose it is (`.NAME.HOST.PID.XXXXXXXX.tmp`): one left by a
process that was killed (kill -9, a power cut) is removed by the next write of the same
output on that host, and a live writer's never is (`remove_stale`).
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import stat
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

from .errors import OutputError

# The process's umask (reading it means setting it, so once, at import).
_UMASK = os.umask(0o022)
os.umask(_UMASK)

_KINDS = (
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a named pipe"),
    (stat.S_ISSOCK, "a socket"),
)


def special_kind(path: str | Path) -> str | None:
    """What `path` is when it exists and is neither a regular file nor a directory (symbolic
    links followed): 'a named pipe', 'a character device'... Reading one would block (a pipe)
    or never end (/dev/zero), so readers refuse them as writers do."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None  # missing or unreadable: the reader's own error says so
    return next((kind for test, kind in _KINDS if test(mode)), None)


_HOST = socket.gethostname().replace("/", "_")
_OWNED = re.compile(r"(\d+)\.\w{8}(\.tmp)?")  # what follows `temp_prefix`: PID.XXXXXXXX[.tmp]


def temp_prefix(target: Path) -> str:
    """The hidden name prefix of a temporary file or directory beside `target`: its name,
    this host and this process (`remove_stale` reads them back)."""
    return f".{target.name}.{_HOST}.{os.getpid()}."


def remove_stale(target: Path) -> None:
    """Remove the temporary files (and directories) beside `target` that a process of this
    host which no longer runs left: it was killed before it could. Best effort: what cannot
    be removed stays, and nothing else is touched."""
    head = f".{target.name}.{_HOST}."
    try:
        names = [n for n in os.listdir(target.parent) if n.startswith(head)]
    except OSError:
        return
    for name in names:
        owned = _OWNED.fullmatch(name[len(head) :])
        if owned is None or _alive(int(owned.group(1))):
            continue
        p = target.parent / name
        try:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
        except OSError:
            continue


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's (EPERM): running
        return True
    return True


def file_target(path: str | Path) -> Path:
    """Where an output file named `path` goes (symbolic links followed); OutputError for a
    name that cannot be replaced by a regular file: '', '-', a directory, a device, a pipe."""
    name = os.fspath(path)
    if name == "":
        raise OutputError("''", "empty output path")
    if name == "-":
        raise OutputError(
            "-", "writing to standard output is not supported: outputs are files, written whole"
        )
    target = Path(os.path.realpath(name))
    try:
        mode = target.stat().st_mode
    except FileNotFoundError:
        return target
    except OSError as e:
        raise OutputError(name, f"cannot write: {e.strerror}") from None
    if stat.S_ISDIR(mode):
        raise OutputError(name, "is a directory (give a file name)")
    kind = special_kind(target)
    if kind is not None:
        raise OutputError(
            name, f"is {kind}, not a regular file: outputs are only written to regular files"
        )
    return target


def writable_target(path: str | Path) -> Path:
    """`file_target(path)`, checked ahead by creating and removing a file in the nearest
    directory that exists: a command refuses an output it cannot write before it does any
    work, rather than after."""
    target = file_target(path)
    d = target.parent
    while not d.exists():
        d = d.parent
    with reported(path):
        fd, probe = tempfile.mkstemp(prefix=".flowodom-probe-", dir=d)
        os.close(fd)
        os.unlink(probe)
    return target


@contextmanager
def reported(path: str | Path) -> Iterator[None]:
    """Turn a failed write (permissions, a full disk, a read-only file system) into one line."""
    try:
        yield
    except OutputError:
        raise
    except OSError as e:
        raise OutputError(os.fspath(path), f"cannot write: {e.strerror or e}") from None


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside `path` that replaces it only if the block finishes.

    A failure part-way leaves no partial output file behind; an OSError on the way is an
    OutputError naming `path`.
    """
    target = file_target(path)
    # The directories this creates, deepest first: a failure removes them again, so a run
    # written as it goes (a day-long log in blocks) leaves nothing behind either.
    created = [d for d in (target.parent, *target.parent.parents) if not d.exists()]
    with reported(path):
        done = False
        tmp = ""
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            remove_stale(target)
            fd, tmp = tempfile.mkstemp(prefix=temp_prefix(target), suffix=".tmp", dir=target.parent)
            os.close(fd)
            yield Path(tmp)
            # mkstemp makes the file private (0600); give it the mode a plain open() would.
            os.chmod(tmp, 0o666 & ~_UMASK)
            os.replace(tmp, target)
            done = True
        finally:
            if tmp and os.path.exists(tmp):
                os.unlink(tmp)
            for d in created if not done else ():
                try:
                    d.rmdir()
                except OSError:  # not empty: something else was put there meanwhile
                    break


def write_atomic_text(path: str | Path, write: Callable[[IO[str]], None]) -> None:
    """Write a text file through `write(f)`, atomically."""
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        write(f)
