"""Keep numba's on-disk cache honest.

numba's `cache=True` keys a compiled function on its own source file only, so after an edit to
a function it calls in another module (or an upgrade in place) a stale machine-code cache would
run. The estimator's kernel spans several modules: when any of them changes, drop the cache.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

_KERNEL_MODULES = (
    "state.py",
    "attitude.py",
    "stationary.py",
    "speed.py",
    "covariance.py",
    "calibration.py",
    "odometry.py",
)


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
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
        stamp.write_text(want)
    except OSError:
        # A read-only install cannot hold a cache anyway; numba then compiles in memory.
        pass
