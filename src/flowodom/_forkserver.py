"""The first module the report's fork server imports (`plots.render.PRELOAD`): there it
ignores SIGINT, and keeps a worker that outlived its pool from printing a traceback.

A Ctrl-C reaches the whole process group. The fork server is started with SIGINT ignored
(`render._start_fork_server`), except off the main thread, where no handler can be changed:
then this module, whose import is the package's lazy `__init__` alone, ignores it before the
seconds of importing matplotlib, and the workers take that disposition (multiprocessing's
fork server restores it in each child).

A Ctrl-C early in a report ends it while the pool's workers are still being forked: a worker
forked then finds the pool's semaphore already unlinked and dies in unpickling its start-up,
and the fork server printed that `FileNotFoundError` on the user's terminal, after the report's
own "interrupted" line. Nobody waits for that worker, so it goes quietly; every other
exception is printed as before. Imported anywhere else, this module does nothing.
"""

from __future__ import annotations

import signal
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
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.excepthook = quiet_orphans
