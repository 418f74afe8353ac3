"""The first module the report's fork server imports (`render.PRELOAD`): there it ignores
SIGINT before the seconds of importing matplotlib.

A Ctrl-C reaches the whole process group. The fork server ignores SIGINT itself only after
its preload, so one in those seconds killed it with a traceback; and its workers take the
disposition it had then (multiprocessing.forkserver restores it in each child), so they
leave the Ctrl-C to the report, which shuts them down. Imported anywhere else, it does
nothing.
"""

from __future__ import annotations

import signal
import sys
from types import FrameType


def _in_fork_server_preload() -> bool:
    """Whether this import runs inside multiprocessing.forkserver's main (its preload)."""
    frame: FrameType | None = sys._getframe(1)
    while frame is not None:
        code = frame.f_code
        if code.co_name == "main" and code.co_filename.endswith("forkserver.py"):
            return True
        frame = frame.f_back
    return False


if _in_fork_server_preload():
    signal.signal(signal.SIGINT, signal.SIG_IGN)
