"""Compile the estimator's kernels ahead of the first command: `python -m flowodom.precompile`.

numba compiles the estimator on its first call (about a minute on 2 cores) and caches the
machine code beside the package. `make`'s install step runs this module on the checkout, and a
wheel's build (`setup.py`) runs it on the package being built, so the wheel carries the cache.
From numba 0.68 on, the cache is keyed on each source file's content (not its path or time),
on the CPU, on numba's version and on Python's, so a wheel built where it is installed (`pip
install .`, `pip install git+URL`) loads it on its first command. Anywhere else (another CPU,
`NUMBA_CACHE_DIR` set, another numba) numba compiles as before, after the one-line notice.

It needs only numpy and numba (a wheel's build environment has nothing else): the kernels that
need more (the CSV formatter, the DataFlash walk) are compiled on first use, in seconds.
"""

from __future__ import annotations

import sys


def compile_kernels() -> None:
    """Load (compiling where not cached) the batch kernel and the streaming one it shares."""
    from .estimator.odometry import preload
    from .live.pipeline import warm_up

    preload()
    warm_up()


def main() -> int:
    from . import _kernel

    if not _kernel.cached():
        print(f"flowodom: note: {_kernel.COMPILE_NOTICE}", file=sys.stderr, flush=True)
    compile_kernels()
    return 0


if __name__ == "__main__":
    sys.exit(main())
