"""The Dask side of the fleet commands: a client on a local cluster or an existing scheduler,
and `execute`, which keeps a bounded number of tasks in flight and hands each result back as
it arrives (with a progress bar), so the client holds result rows, never one future per task.
"""

from __future__ import annotations

import math
import os
import sys
import time
import warnings
import weakref
from collections.abc import Callable, Iterable, Iterator
from contextlib import ExitStack, contextmanager
from typing import TYPE_CHECKING, Any, TypeVar

from ..errors import FlowodomError, InputError

if TYPE_CHECKING:
    from distributed import Client

T = TypeVar("T")
R = TypeVar("R")

# How long a command waits for an existing scheduler, and for its first worker (s).
CONNECT_TIMEOUT_S = 20.0
WORKER_TIMEOUT_S = 120.0


def default_workers() -> int:
    """One worker process per core this process may use."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(cores or 1, 1)


PRE_SPAWN = "distributed.nanny.pre-spawn-environ"
# Clients on the local clusters `connect` started, which it alone closes.
_OWNED: weakref.WeakSet[Client] = weakref.WeakSet()


def _worker_environ() -> dict[str, object]:
    """Dask's environment for a worker process, without its MALLOC_TRIM_THRESHOLD_: glibc
    then hands every freed block over 64 KiB back to the system, and a task's numpy arrays
    are mapped and faulted in anew each time (a task ran 45 % slower in a worker than in the
    client). A worker runs one log at a time, so its memory stays bounded by one log without
    it."""
    import dask

    env = dict(dask.config.get(PRE_SPAWN, default={}) or {})
    env.pop("MALLOC_TRIM_THRESHOLD_", None)
    return env


# Dask's diagnostics, at a coarser grain on the local clusters `connect` starts: every 20 ms
# each server times its event loop, and every 10 ms a worker samples its task's stack for the
# dashboard's profile. Idle, that took 4 % of a core in the client and 2.5-3 % in each worker;
# at these intervals 2 % and 1 %. Each entry is (Dask's default, ours); a value the user has
# configured is kept.
DIAGNOSTICS = {
    "distributed.admin.tick.interval": ("20ms", "1s"),
    "distributed.worker.profile.interval": ("10ms", "100ms"),
}


def _diagnostics() -> dict[str, str]:
    import dask

    return {k: ours for k, (default, ours) in DIAGNOSTICS.items() if dask.config.get(k) == default}


def _warm_kernel(note: Callable[[str], None]) -> None:
    """With no cache of the estimator's kernel yet (a fresh install), compile it once here, so
    that local workers starting together load numba's cache instead of each compiling it (a
    minute of CPU and hundreds of MB each). With one, nothing: loading it here too would take
    a second of CPU from the workers starting beside it."""
    from .. import _kernel

    if not _kernel.cached():
        from ..estimator.odometry import preload

        note(_kernel.COMPILE_NOTICE)
        preload()


@contextmanager
def connect(
    scheduler: str | None = None,
    workers: int | None = None,
    on_note: Callable[[str], None] | None = None,
) -> Iterator[Client]:
    """A Dask client: on `scheduler` (or $DASK_SCHEDULER_ADDRESS) when given, else on a
    `LocalCluster` of `workers` single-threaded processes (default one per core) bound to
    127.0.0.1. Tells `on_note` what it is doing while it starts (seconds: the import of Dask,
    its processes, the first worker) and the dashboard address."""
    note = on_note or (lambda _m: None)
    address = scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS") or None
    n = workers if workers is not None else default_workers()
    if not address and n < 1:
        raise FlowodomError(f"--workers must be at least 1, got {n}")
    note(f"connecting to the Dask scheduler {address}" if address else f"starting {_local(n)}")
    import logging

    import dask
    from distributed import Client, LocalCluster

    with ExitStack() as stack:
        if address:
            try:
                client = stack.enter_context(Client(address, timeout=f"{CONNECT_TIMEOUT_S}s"))
            except (OSError, TimeoutError, ValueError) as e:
                raise InputError(address, f"cannot connect to the Dask scheduler: {e}") from None
        else:
            stack.enter_context(dask.config.set({PRE_SPAWN: _worker_environ(), **_diagnostics()}))
            with warnings.catch_warnings():
                # Another cluster has 8787: Dask takes a free port, and the note below names it.
                warnings.filterwarnings("ignore", r"Port \d+ is already in use", UserWarning)
                cluster = stack.enter_context(
                    LocalCluster(
                        n_workers=0,
                        # What n_workers=n would give each (started with none, a worker gets
                        # the memory of one core instead).
                        memory_limit=1.0 / n,
                        threads_per_worker=1,
                        processes=True,
                        host="127.0.0.1",
                        dashboard_address="127.0.0.1:8787",
                        silence_logs=logging.CRITICAL,
                    )
                )
            # Said before the workers start: the client below waits seconds for the loop
            # that spawns them.
            note(f"Dask dashboard: {cluster.dashboard_link}")
            # The worker processes start now; they load the kernel with their first task, from
            # numba's cache (which, on a fresh install, this one compiles first).
            cluster.scale(n)
            _warm_kernel(note)
            client = stack.enter_context(Client(cluster))
            _OWNED.add(client)
        if address:
            note(f"Dask dashboard: {client.dashboard_link}")
        _wait_for_worker(client, note)
        yield client


def _local(n: int) -> str:
    return f"a local Dask cluster of {n} worker process{'es' if n != 1 else ''}"


# How long `connect` waits for the first worker before it says it is waiting (s).
QUIET_WAIT_S = 3.0


def _wait_for_worker(client: Client, note: Callable[[str], None]) -> None:
    """Until a worker has joined (workers of a loaded machine take seconds to start), saying
    so when it takes longer than QUIET_WAIT_S; a FlowodomError after WORKER_TIMEOUT_S."""
    try:
        client.wait_for_workers(1, timeout=QUIET_WAIT_S)
        return
    except TimeoutError:
        note(f"waiting for a Dask worker to join (at most {WORKER_TIMEOUT_S:.0f} s)")
    try:
        client.wait_for_workers(1, timeout=WORKER_TIMEOUT_S - QUIET_WAIT_S)
    except TimeoutError:
        raise FlowodomError(
            f"no Dask worker joined {getattr(client.scheduler, 'address', 'the scheduler')} "
            f"within {WORKER_TIMEOUT_S:.0f} s"
        ) from None


def release_workers(client: Client) -> None:
    """No more tasks: the worker processes of a local cluster `connect` started exit now,
    while the client writes its outputs, instead of after them. Any other cluster (remote,
    or the caller's own) is left as it is."""
    if client in _OWNED and client.cluster is not None:
        client.cluster.scale(0)


def _threads(client: Client) -> int:
    return max(sum(int(n) for n in client.nthreads().values()), 1)


# How often `execute` asks the scheduler how many worker threads there are (s): workers join a
# starting local cluster one by one, and an adaptive cluster at any time.
THREADS_CHECK_S = 1.0
# Where stderr is no terminal, a progress line this often (s); `execute` looks whether one is
# due at least every WAIT_S while no task finishes (it used to look only when one did, and the
# lines of 20 s tasks came 11-25 s apart).
LINE_EVERY_S = 10.0
WAIT_S = 0.1


class ProgressLines:
    """Progress where stderr is no terminal (CI logs, pipes): a plain line at once, then
    every `every_s` seconds of `clock`, and the last one, instead of a bar's carriage
    returns."""

    def __init__(
        self,
        total: int,
        desc: str,
        every_s: float = LINE_EVERY_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.total, self.desc, self.every_s, self.clock = total, desc, every_s, clock
        self.t0 = clock()
        self.last = -math.inf

    def show(self, done: int, failed: int) -> None:
        now = self.clock()
        if done < self.total and now - self.last < self.every_s:
            return
        self.last = now
        elapsed = now - self.t0
        left = self.total - done
        eta = f", about {elapsed / done * left:.0f} s left" if done and left else ""
        print(
            f"flowodom: {self.desc}: {done}/{self.total} tasks, {failed} failed, "
            f"{elapsed:.0f} s{eta}",
            file=sys.stderr,
            flush=True,
        )


def as_they_come(queue: Any, tick: Callable[[], None], wait_s: float = WAIT_S) -> Iterator[Any]:
    """The futures of `queue` (a `distributed.as_completed`) as they complete, calling
    `tick()` before each and at least every `wait_s` while none does (iterating the queue
    itself blocks until one completes). The queue puts a future before it notifies its
    condition, so one that completes while this looks is not missed."""
    cond = queue.thread_condition
    while not queue.is_empty():
        tick()
        with cond:
            if not queue.has_ready():
                cond.wait(timeout=wait_s)
        if queue.has_ready():
            yield next(queue)


def execute(
    client: Client,
    tasks: Iterable[T],
    fn: Callable[[T], R],
    on_done: Callable[[T, R | BaseException], bool],
    total: int,
    progress: bool = True,
    desc: str = "tasks",
    on_idle: Callable[[], None] | None = None,
    lines: ProgressLines | None = None,
) -> int:
    """Run `fn(task)` on the cluster for every task; `on_done(task, result)` gets each result
    (or the exception of a task whose worker died) as it completes and says whether the task
    failed. At most a few tasks per worker thread are queued at once, counting the threads
    again every THREADS_CHECK_S as workers join. `on_idle()` is called once, when no task is
    left to hand out and fewer are in flight than there are worker threads: a worker is idle,
    and the client may start on what follows without slowing the tasks still running.
    Progress is a bar on a terminal, else `lines` (default: a line every LINE_EVERY_S, the
    first at once), also while no task finishes. Returns the number of failures."""
    from distributed import as_completed
    from tqdm import tqdm

    threads = _threads(client)
    checked = time.monotonic()
    pending = iter(tasks)
    exhausted = False
    inflight: dict[Any, T] = {}
    queue = as_completed()

    def top_up() -> None:
        nonlocal exhausted, on_idle
        while not exhausted and len(inflight) < 2 * threads + 2:
            task = next(pending, None)
            if task is None:
                exhausted = True
                break
            fut = client.submit(fn, task, pure=False)
            inflight[fut.key] = task
            queue.add(fut)
        if exhausted and on_idle is not None and len(inflight) < threads:
            on_idle()
            on_idle = None

    top_up()
    failed = done = 0
    tty = progress and sys.stderr.isatty()
    if progress and not tty:
        lines = lines or ProgressLines(total, desc)
    else:
        lines = None
    with tqdm(
        total=total, unit="task", desc=desc, disable=not tty, file=sys.stderr, smoothing=0.05
    ) as bar:
        redrawn = time.monotonic()

        def tick() -> None:
            nonlocal redrawn
            if lines is not None:
                lines.show(done, failed)
            elif tty and time.monotonic() - redrawn >= 1.0:
                bar.refresh()  # its elapsed time goes on while no task finishes
                redrawn = time.monotonic()

        for fut in as_they_come(queue, tick):
            task = inflight.pop(fut.key)
            result: Any
            try:
                result = fut.result()
            except Exception as e:  # a worker died under the task (memory, a crash)
                result = e
            fut.release()
            if on_done(task, result):
                failed += 1
                bar.set_postfix(failed=failed, refresh=False)
            bar.update(1)
            done += 1
            if time.monotonic() - checked >= THREADS_CHECK_S:
                threads, checked = _threads(client), time.monotonic()
            top_up()
        if lines is not None and done:
            lines.show(done, failed)
    return failed
