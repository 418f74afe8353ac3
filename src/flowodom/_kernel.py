"""The compiled estimator kernel: how its functions are compiled, and its on-disk cache.

Every kernel function is compiled without numba's reference-counting runtime (NRT). With it,
each call that passes an array does an atomic increment and decrement per array argument; on
the per-sample path that was three quarters of the batch run's time. The kernel never
allocates, so it does not need the runtime; the callers own every array.

numba's `cache=True` keys a compiled function on its own source file only, so after an edit to
a function it calls (whose machine code the caller's embeds) or a constant it freezes from
another module (or an upgrade in place) a stale machine-code cache would run. So the cache is
dropped whenever any module the kernel is built from changes: every module of the package
that compiles a kernel function, and every package module those import (found from their
import lines, not kept by hand). Importing this module checks that, before any kernel function
can load its cache.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

# `_nrt` is numba's own switch for the runtime, not in its type stubs. `contract` lets a
# multiply and an add fuse into one FMA (one rounding instead of two; no reordering, no
# change to NaN or infinity handling): the series and the covariance are chains of them.
_OPTIONS: dict[str, Any] = {"cache": True, "_nrt": False, "fastmath": {"contract"}}
_PACKAGE = Path(__file__).parent
_STAMP = "kernel-sources.json"  # beside numba's cache of the package's own modules
# What a command says before numba compiles the kernel (without a cache: minutes in silence).
# The time is this project's 2-core machines', idle to loaded; the cache then loads in a third
# of a second.
COMPILE_NOTICE = "compiling the estimator (first run after install only, about 1 to 2 min)"
# `from . import a, b as c`, `from .x.y import z`, `from .. import p as P`: relative imports.
_IMPORT = re.compile(r"^\s*from\s+(\.+)([\w.]*)\s+import\s+(\([^)]*\)|[^\n]*)", re.MULTILINE)


def kernel(*, nogil: bool = False) -> Callable[[F], F]:
    """Compile a kernel function (cached, no NRT); `nogil` releases the GIL while it runs (for
    long calls in threads: releasing it costs microseconds per call, which the streaming API
    cannot afford).

    Nothing is inlined at numba's level: LLVM inlines the small helpers into their callers
    anyway (the callee's code is linked into the caller's), at the same speed, while numba's
    inlining typed every helper again at each call site: 151 s of the first compile against
    61 s without it (2 cores)."""
    from numba import njit  # here: looking at the cache (`cached`) needs no numba

    def wrap(func: F) -> F:
        try:
            compiled: F = njit(nogil=nogil, **_OPTIONS)(func)
        except RuntimeError as e:
            if "no locator available" not in str(e):
                raise
            # No directory numba may cache in (a read-only install and home): it compiles in
            # memory, on every run.
            compiled = njit(nogil=nogil, **{**_OPTIONS, "cache": False})(func)
        return compiled

    return wrap


def numba_cache_dir(source_dir: Path) -> Path | None:
    """The directory numba caches the compiled functions of `source_dir`'s modules in, chosen
    as its locators choose it (numba.core.caching): $NUMBA_CACHE_DIR/<dir>_<sha1 of its path>,
    else the directory's __pycache__ when writable, else the user-wide cache (on Linux); None
    where that cannot be told without importing numba (other systems' user-wide cache,
    NUMBA_CACHE_LOCATOR_CLASSES)."""
    if os.environ.get("NUMBA_CACHE_LOCATOR_CLASSES"):
        return None
    path = os.path.abspath(source_dir)
    sub = f"{os.path.basename(path)}_{hashlib.sha1(path.encode()).hexdigest()}"
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"]) / sub
    tree = Path(path) / "__pycache__"
    if os.access(tree if tree.exists() else tree.parent, os.W_OK):
        return tree
    if sys.platform.startswith("linux"):
        user = os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")
        return Path(user) / "numba" / sub
    return None


def cached() -> bool:
    """Whether numba's cache index of the batch kernel, for this Python, is where numba will
    look for it: a look at file names, without importing numba or loading the cache. (A stale
    cache is dropped when this module is imported, so what it sees is what numba will load; an
    index for another CPU it cannot tell from the name.)"""
    d = numba_cache_dir(_PACKAGE / "estimator")
    tag = f"py{sys.version_info[0]}{sys.version_info[1]}{getattr(sys, 'abiflags', '')}"
    return d is not None and next(d.glob(f"odometry.run_streams-*.{tag}.nbi"), None) is not None


def _module_file(base: Path, name: str) -> Path | None:
    p = base.joinpath(*name.split(".")) if name else base
    for candidate in (p.with_suffix(".py"), p / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _imports(path: Path, text: str) -> set[Path]:
    """The package modules a module imports relatively: each imported name that is a module,
    and the module (or package __init__) that any other imported name is defined in."""
    out: set[Path] = set()
    for dots, mod, names in _IMPORT.findall(text):
        base = path.parent
        for _ in range(len(dots) - 1):
            base = base.parent
        for name in names.strip("()").replace("\n", " ").split(","):
            sub = name.split(" as ")[0].split("#")[0].strip()
            if not sub:
                continue
            f = _module_file(base, f"{mod}.{sub}" if mod else sub)
            if f is None:
                f = _module_file(base, mod)  # an attribute of that module
            if f is not None:
                out.add(f)
    return {p for p in out if _PACKAGE in p.parents or p.parent == _PACKAGE}


def kernel_sources() -> list[Path]:
    """Every module of the package a compiled kernel is built from (see the module doc)."""
    texts = {p: p.read_text() for p in _PACKAGE.rglob("*.py")}
    todo = [p for p, text in texts.items() if "@kernel(" in text]
    seen = {_PACKAGE / "_kernel.py", *todo}
    while todo:
        p = todo.pop()
        for dep in _imports(p, texts[p]):
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return sorted(seen)


def _invalidate_if_changed() -> None:
    home = numba_cache_dir(_PACKAGE)
    if home is None:
        return  # numba's own check (each function's source file) is all there is
    stamp_file = home / _STAMP
    files = sorted(_PACKAGE.rglob("*.py"))
    stat = [[str(p), p.stat().st_mtime_ns, p.stat().st_size] for p in files]
    try:
        stamp = json.loads(stamp_file.read_text())
    except (OSError, ValueError):
        stamp = {}
    if isinstance(stamp, dict) and stamp.get("stat") == stat:
        return
    digest = hashlib.sha256()
    for p in kernel_sources():
        digest.update(p.read_bytes())
    want = digest.hexdigest()
    try:
        if not (isinstance(stamp, dict) and stamp.get("digest") == want):
            caches = {numba_cache_dir(d) for d in {p.parent for p in files}}
            for d in (d for d in caches if d is not None):
                for f in [*d.glob("*.nbi"), *d.glob("*.nbc")]:
                    f.unlink(missing_ok=True)
        home.mkdir(parents=True, exist_ok=True)
        stamp_file.write_text(json.dumps({"stat": stat, "digest": want}))
    except OSError:
        # Nowhere writable: numba cannot keep a cache either (`kernel` compiles in memory).
        pass


_invalidate_if_changed()
