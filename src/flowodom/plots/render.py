"""Figures drawn to PNG, in worker processes where the machine has cores for them.

A `Drawing` is one of this package's figure functions with its arguments (arrays, strings,
the evaluation's and calibration's dataclasses): it pickles to another process, which draws
it and sends back the PNG. Drawing is matplotlib's Python, about 0.3 s of one core per figure
whatever its number of points, so a report's 20-odd figures take seconds on one core.

`Renderer(workers)` starts its processes when it is made, from a fork server that has
imported matplotlib (once, for every worker), so a caller makes it before its own work and
the import overlaps that work on another core; `start` hands drawings to the workers while
the caller goes on, `render` waits for them; both keep the drawings' order. With one
worker (`cores()` is 1, or inside a worker of a fleet that has the cores busy already) it
draws in this process, as it does if the processes cannot start.

Not Dask, which the fleet commands run on: a report is seconds long, and Dask's start-up is
seconds. A `LocalCluster` of two single-threaded processes took 6.0 s of CPU (14 s wall on a
loaded 2-core machine) from importing `distributed` to closing it, more than the report's whole
drawing; Dask's local processes scheduler makes a pool for each `compute` (so its processes
start, and import matplotlib, after the caller's work instead of during it, three times in a
report) and blocks the caller: 22 figures took 17-21 s wall on it against 12.5-12.8 s here
(alternating, load 5-7), with spawn's fresh interpreters 10-12 s of CPU more.
"""

from __future__ import annotations

import importlib
import io
import multiprocessing
import os
import signal
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from types import TracebackType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure

# Pixels per inch of the PNGs: the page shows them at this size (a 6.4 in figure, 640 px).
DPI = 100
# zlib's level for the PNGs: on a report's 22 figures level 3 encodes in 0.34 s of CPU against
# the default 6's 0.51 s, for 3 % more bytes (1.09 MB against 1.06 MB); the pixels are the same.
COMPRESS_LEVEL = 3
# What a worker needs to draw and to unpickle a drawing's arguments.
PRELOAD = (
    "flowodom._forkserver",  # first: SIGINT ignored, a worker that outlived its pool quiet
    "matplotlib.figure",
    "matplotlib.backends.backend_agg",
    "flowodom.plots",
    "flowodom.plots.sensors",
    "flowodom.evaluate.drift",
    "flowodom.calibration.curves",
)


@dataclass(frozen=True)
class Drawing:
    """A figure to draw: `draw(*args, **kwargs)`, a module-level figure function."""

    draw: Callable[..., Figure]
    args: tuple[Any, ...] = ()
    kwargs: dict[str, Any] = field(default_factory=dict)

    def figure(self) -> Figure:
        return self.draw(*self.args, **self.kwargs)


def png(fig: Figure) -> bytes:
    """The PNG of a figure at DPI."""
    from .margins import settle

    settle(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, pil_kwargs={"compress_level": COMPRESS_LEVEL})
    return buf.getvalue()


def cores() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _draw(d: Drawing) -> bytes:
    return png(d.figure())


def _preload() -> None:
    """A worker's start (its imports: a no-op after the fork server's preload). A Ctrl-C
    reaches the whole process group: the worker leaves it to the caller, which shuts the pool
    down after the drawings under way (a worker that took it died with a traceback)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for name in PRELOAD:
        importlib.import_module(name)


def _start_fork_server() -> None:
    """Starts multiprocessing's fork server with SIGINT ignored, as it then keeps for its
    preload's seconds and gives its workers (a disposition of SIG_IGN survives exec). A Ctrl-C
    reaches the whole process group, and one during those imports killed the fork server
    with a traceback; it is the caller's to handle. One in the milliseconds of the start is
    dropped here (the next is not). Off the main thread, or under a handler Python did not
    install (which it could not put back), the preload's first module ignores it instead."""
    from multiprocessing import forkserver

    handler = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or handler is None:
        forkserver.ensure_running()
        return
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, handler)


class Renderer:
    """Draws `Drawing`s to PNG on `workers` processes (in this one for workers <= 1)."""

    def __init__(self, workers: int = 1) -> None:
        self._pool: ProcessPoolExecutor | None = None
        if workers <= 1:
            return
        methods = multiprocessing.get_all_start_methods()
        # A fork server, not fork: the caller has threads (progress, prefetching readers),
        # and a child forked while one holds a lock can hang.
        method = "forkserver" if "forkserver" in methods else "spawn"
        ctx = multiprocessing.get_context(method)
        if method == "forkserver":
            ctx.set_forkserver_preload(list(PRELOAD))
            _start_fork_server()
        self._pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_preload)
        # Processes start on submission: these start them all now.
        for _ in range(workers):
            self._pool.submit(_preload)

    def start(self, drawings: Sequence[Drawing]) -> Callable[[], list[bytes]]:
        """Start drawing (on the workers; here, when the result is asked for): returns the
        function that waits for each drawing's PNG, in order."""
        drawings = list(drawings)
        if self._pool is None:
            return lambda: [png(d.figure()) for d in drawings]
        futures = [self._pool.submit(_draw, d) for d in drawings]

        def result() -> list[bytes]:
            try:
                return [f.result() for f in futures]
            except BrokenProcessPool:
                # A worker died (killed, out of memory): draw here rather than fail the report.
                self.close()
                return [png(d.figure()) for d in drawings]

        return result

    def render(self, drawings: Sequence[Drawing]) -> list[bytes]:
        """Each drawing's PNG, in order."""
        return self.start(drawings)()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
