"""The compiled estimator kernel: how its functions are compiled, and its on-disk cache.

Every kernel function is compiled without numba's reference-counting runtime (NRT). With it,
each call that passes an array does an atomic increment and decrement per array argument; on
the per-sample path that was three quarters of the batch run's time. The kernel never
allocates, so it does not need the runtime; the callers own every array.

numba's `cache=True` keys a compiled function on its own source file only, so after an edit to
a function it calls in another module (or an upgrade in place) a stale machine-code cache would
run. The estimator's kernel spans several modules: when any of them changes, drop the cache.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any, TypeVar

from numba import njit

F = TypeVar("F", bound=Callable[..., Any])

_KERNEL_MODULES = (
    "state.py",
    "attitude.py",
    "stationary.py",
    "speed.py",
    "covariance.py",
    "calibration.py",
    "odometry.py",
    "_kernel.py",
    "io/csvfloat.py",
)


# `_nrt` is numba's own switch for the runtime, not in its type stubs. `contract` lets a
# multiply and an add fuse into one FMA (one rounding instead of two; no reordering, no
# change to NaN or infinity handling): the series and the covariance are chains of them.
_OPTIONS: dict[str, Any] = {"cache": True, "_nrt": False, "fastmath": {"contract"}}


def kernel(*, inline: bool = False, nogil: bool = False) -> Callable[[F], F]:
    """Compile a kernel function (cached, no NRT); `inline` inlines it into its callers at
    numba's IR level (small per-sample helpers, where a call costs more than the body);
    `nogil` releases the GIL while it runs (for long calls in threads: releasing it costs
    microseconds per call, which the streaming API cannot afford)."""
    wrap: Callable[[F], F] = njit(inline="always" if inline else "never", nogil=nogil, **_OPTIONS)
    return wrap


def invalidate_if_changed() -> None:
    here = Path(__file__).parent
    digest = hashlib.sha256()
    for name in _KERNEL_MODULES:
        p = here / name
        if p.exists():
            digest.update(p.read_bytes())
    cache = here / "__pycache__"
    stamp = cache / "kernel-sources.sha256"
    want = digest.hexdigest()
    try:
        if stamp.read_text() == want:
            return
    except OSError:
        pass
    try:
        cache.mkdir(exist_ok=True)
        for d in (cache, here / "io" / "__pycache__"):
            for f in list(d.glob("*.nbi")) + list(d.glob("*.nbc")):
                f.unlink(missing_ok=True)
        stamp.write_text(want)
    except OSError:
        # A read-only install cannot hold a cache anyway; numba then compiles in memory.
        pass


def cached_design(key: str, design: Callable[[], list[list[float]]]) -> list[list[float]]:
    """Numbers designed once (a filter's coefficients), from a JSON file beside the compiled
    kernel, keyed by `key` and scipy's version: `design()` runs only on a miss. Importing
    scipy.signal for the design costs ~0.45 s, more than a long log's estimation takes."""
    cache = Path(__file__).parent / "__pycache__" / "designs.json"
    full = f"scipy {metadata.version('scipy')}: {key}"
    try:
        table = json.loads(cache.read_text())
    except (OSError, ValueError):
        table = {}
    if not isinstance(table, dict):
        table = {}  # not ours: start again
    hit = table.get(full)
    if isinstance(hit, list) and all(
        isinstance(row, list) and all(isinstance(x, float) for x in row) for row in hit
    ):
        return hit
    value = design()
    # The newest 32 designs (dicts keep insertion order).
    table = {k: table[k] for k in list(table)[-31:]}
    table[full] = value
    from .atomic import atomic_path

    try:
        with atomic_path(cache) as tmp:
            tmp.write_text(json.dumps(table))
    except OSError:
        pass  # a read-only install designs every time
    return value
