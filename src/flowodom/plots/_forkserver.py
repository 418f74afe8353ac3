"""The first module the report's fork server imports (`render.PRELOAD`): there it keeps a
worker that outlived its pool from printing a traceback.

A Ctrl-C early in a report ends it while the pool's workers are still being forked: a worker
forked then finds the pool's semaphore already unlinked and dies in unpickling its start-up,
and the fork server prints that `FileNotFoundError` on the user's terminal, after the report's
own "interrupted" line. Nobody waits for that worker, so it goes quietly; every other
exception is printed as before. Imported anywhere else, it does nothing.
"""

from __future__ import annotations

import sys
from types import FrameType, TracebackType


def _in_fork_server_preload() -> bool:
    """Whether this import runs inside multiprocessing.forkserver's main (its preload)."""
    frame: FrameType | None = sys._getframe(1)
    while frame is not None:
        code = frame.f_code
        if code.co_name == "main" and code.co_filename.endswith("forkserver.py"):
            return True
        frame = frame.f_back
    return False


def _pool_gone(kind: type[BaseException], tb: TracebackType | None) -> bool:
    """Whether this is a worker's start failing on its pool's unlinked semaphore."""
    if not issubclass(kind, FileNotFoundError):
        return False
    while tb is not None:
        if tb.tb_frame.f_code.co_filename.endswith("synchronize.py"):
            return True
        tb = tb.tb_next
    return False


def quiet_orphans(
    kind: type[BaseException], value: BaseException, tb: TracebackType | None
) -> None:
    """The fork server's `sys.excepthook`: silent for a worker whose pool has gone."""
    if not _pool_gone(kind, tb):
        sys.__excepthook__(kind, value, tb)


if _in_fork_server_preload():
    sys.excepthook = quiet_orphans
