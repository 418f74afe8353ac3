"""The wheel carries the estimator's compiled machine code (`flowodom.precompile`), so that a
`pip install` user's first command does not wait a minute for numba; an editable install
(`make`) compiles in place instead. The rest of the build is pyproject.toml's."""

import os
import subprocess
import sys

from setuptools import setup
from setuptools.command.build_py import build_py


class BuildPyWithKernels(build_py):
    def run(self) -> None:
        super().run()
        if self.editable_mode or os.environ.get("FLOWODOM_NO_PRECOMPILE"):
            return
        # numba caches beside the built modules only when no cache directory is named.
        env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_CACHE")}
        env.update(PYTHONPATH=os.path.abspath(self.build_lib), PYTHONDONTWRITEBYTECODE="1")
        done = subprocess.run([sys.executable, "-m", "flowodom.precompile"], env=env)
        if done.returncode != 0:
            # A wheel without the cache still works: its first command compiles, and says so.
            self.warn("flowodom: the estimator was not compiled; its first run will compile it")


setup(cmdclass={"build_py": BuildPyWithKernels})
