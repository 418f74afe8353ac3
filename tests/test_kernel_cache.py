"""Where numba keeps the kernel's cache, as flowodom tells it without importing numba: the
same directory numba's own locators choose, and an index for this Python found there."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flowodom import _kernel

PY_TAG = f"py{sys.version_info[0]}{sys.version_info[1]}{getattr(sys, 'abiflags', '')}"


def numba_locator_dir(kind: str, source: Path) -> Path:
    """The cache directory numba's own locator of `kind` gives a function of `source`."""
    from numba.core import caching

    from flowodom.estimator.odometry import run_streams

    py_func = run_streams.py_func  # type: ignore[attr-defined]
    locator = getattr(caching, kind)(py_func, str(source))
    return Path(locator.get_cache_path())


def test_the_cache_directory_is_the_one_numbas_locators_choose(monkeypatch, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from numba.core import config

    source = _kernel._PACKAGE / "estimator" / "odometry.py"
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.delenv("NUMBA_CACHE_LOCATOR_CLASSES", raising=False)
    assert _kernel.numba_cache_dir(source.parent) == numba_locator_dir("InTreeCacheLocator", source)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(config, "CACHE_DIR", str(tmp_path))
    assert _kernel.numba_cache_dir(source.parent) == numba_locator_dir(
        "UserProvidedCacheLocator", source
    )
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    if sys.platform.startswith("linux"):  # a package directory numba cannot write to
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
        monkeypatch.setattr(os, "access", lambda *_a, **_k: False)
        assert _kernel.numba_cache_dir(source.parent) == numba_locator_dir(
            "UserWideCacheLocator", source
        )
    monkeypatch.setenv("NUMBA_CACHE_LOCATOR_CLASSES", "InTreeCacheLocator")
    assert _kernel.numba_cache_dir(source.parent) is None


def test_cached_looks_only_where_numba_will_and_for_this_python(monkeypatch, tmp_path) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    home = _kernel.numba_cache_dir(_kernel._PACKAGE / "estimator")
    assert home is not None and home.parent == tmp_path
    assert not _kernel.cached()
    home.mkdir()
    (home / "odometry.run_streams-189.py27.nbi").write_bytes(b"")
    (tmp_path / f"odometry.run_streams-189.{PY_TAG}.nbi").write_bytes(b"")  # not its place
    assert not _kernel.cached()
    (home / f"odometry.run_streams-189.{PY_TAG}.nbi").write_bytes(b"")
    assert _kernel.cached()


def test_after_loading_the_kernel_its_cache_is_seen() -> None:
    """The file name `cached` looks for is the one numba writes."""
    from flowodom.estimator.odometry import preload

    preload()
    assert _kernel.cached()


def test_a_calibration_file_and_the_cache_need_no_numba() -> None:
    code = (
        "import sys\nfrom flowodom import _kernel\n_kernel.cached()\n"
        "from flowodom.calibration import BUILTIN, calibration_file\n"
        "from flowodom.calibration.curves import builtin_calibrations\n"
        "calibration_file(BUILTIN + builtin_calibrations()[0])\n"
        "print('numba' in sys.modules)\n"
        "from flowodom.calibration import batch, fit_batch, Windows\n"
        "print(callable(fit_batch), batch.__name__, 'numba' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["False", "True", "flowodom.calibration.batch", "True"]


def test_an_unknown_calibration_name_is_an_attribute_error() -> None:
    import flowodom.calibration as calibration

    with pytest.raises(AttributeError, match="fit_bacth"):
        _ = calibration.fit_bacth  # type: ignore[attr-defined]


def test_the_cache_travels_with_the_package(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """What a wheel carries (setup.py, `flowodom.precompile`): the package and its cache
    elsewhere, every file with a new time, load the kernel from that cache, compiling nothing."""
    from flowodom.estimator.odometry import preload

    preload()  # the cache exists wherever numba keeps it here
    dest = tmp_path / "flowodom"
    shutil.copytree(_kernel._PACKAGE, dest, ignore=shutil.ignore_patterns("__pycache__"))
    for source in {p.parent for p in _kernel._PACKAGE.rglob("*.py")}:
        cache = _kernel.numba_cache_dir(source)
        if cache is None or not cache.is_dir():
            continue
        into = dest / source.relative_to(_kernel._PACKAGE) / "__pycache__"
        into.mkdir(exist_ok=True)
        for f in [*cache.glob("*.nbi"), *cache.glob("*.nbc"), *cache.glob(_kernel._STAMP)]:
            shutil.copyfile(f, into / f.name)
    later = time.time() + 1000
    for f in dest.rglob("*"):
        os.utime(f, (later, later))
    code = (
        "from flowodom.estimator.odometry import preload, run_streams\n"
        "preload()\n"
        "s = run_streams.stats\n"
        "print(s.cache_path, sum(s.cache_hits.values()), sum(s.cache_misses.values()))"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_CACHE")}
    env["PYTHONPATH"] = str(tmp_path)
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    path, hits, misses = done.stdout.split()
    assert Path(path) == dest / "estimator" / "__pycache__"
    assert (int(hits), int(misses)) == (1, 0)


def test_precompile_with_a_cache_loads_it_silently() -> None:
    """`python -m flowodom.precompile` (make's install step, a wheel's build) says nothing and
    compiles nothing where the cache is there (the notice is for a compile only)."""
    from flowodom.estimator.odometry import preload

    preload()
    done = subprocess.run(
        [sys.executable, "-m", "flowodom.precompile"], capture_output=True, text=True, check=True
    )
    assert done.stderr == ""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc takes no directory")
def test_without_a_directory_numba_may_cache_in_the_kernel_compiles_in_memory() -> None:
    """A read-only install and home leave numba no cache locator: the kernel still imports
    and runs (compiled on every run), where `cache=True` alone raised at import. (/proc
    refuses a new directory even to root.)"""
    env = {
        **os.environ,
        "NUMBA_CACHE_LOCATOR_CLASSES": "UserProvidedCacheLocator",
        "NUMBA_CACHE_DIR": "/proc/self/flowodom-no-cache",
    }
    code = "from flowodom.rotations import fast_atan2\nprint(fast_atan2(1.0, 1.0))"
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert float(done.stdout) == pytest.approx(math.pi / 4, abs=1e-6)
