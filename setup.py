"""The wheel carries the estimator's compiled machine code (`flowodom.precompile`), so that a
`pip install` user's first command does not wait a minute for numba; an editable install
(`make`) compiles in place instead. The rest of the build is pyproject.toml's."""

import os
import subprocess
import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py


class BuildPyWithKernels(build_py):
    def run(self) -> None:
        super().run()
        if self.editable_mode:
            return
        # An in-tree build reuses build/: an earlier build's cache must not ship by default.
        for f in [*Path(self.build_lib).rglob("*.nbi"), *Path(self.build_lib).rglob("*.nbc")]:
            f.unlink()
        if os.environ.get("FLOWODOM_NO_PRECOMPILE", "") not in ("", "0"):
            return
        # numba caches beside the built modules only when no cache directory is named; the
        # build's own PYTHONPATH stays behind it (pip's isolated build finds numpy through it).
        env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_CACHE")}
        path = [os.path.abspath(self.build_lib), env.get("PYTHONPATH", "")]
        env.update(PYTHONPATH=os.pathsep.join(p for p in path if p), PYTHONDONTWRITEBYTECODE="1")
        done = subprocess.run([sys.executable, "-m", "flowodom.precompile"], env=env)
        if done.returncode != 0:
            # A wheel without the cache still works: its first command compiles, and says so.
            self.warn("flowodom: the estimator was not compiled; its first run will compile it")


setup(cmdclass={"build_py": BuildPyWithKernels})
