"""The compiled estimator's layouts (`state`, `parameters`) and the kernel cache's sources."""

from __future__ import annotations

import numpy as np

from flowodom import _kernel
from flowodom import parameters as P
from flowodom import state as S
from flowodom.config import default_config
from flowodom.estimator.start import StartInputs, initial_pose, initial_state


def test_every_layout_field_is_named_by_its_module_constant() -> None:
    for module, layouts in ((S, (S._s, S._win, S._rec, S._bin, S._out, S._ev)), (P, (P._p,))):
        for layout in layouts:
            ends = 0
            for name, (offset, size) in layout.fields.items():
                assert getattr(module, name) == offset, name
                assert offset == ends  # consecutive, no overlap
                ends = offset + size
            assert ends == layout.size
    assert S.SIZE == S._s.size and P.SIZE == P._p.size
    assert len(S.EXTRA_COLUMNS) == S.OUT_WIDTH - S.OUT_EXTRA
    assert S.WINDOW_COLUMNS[0] == "t_start" and len(S.WINDOW_COLUMNS) == S.REC_SIZE
    assert S.EVENT_WIDTH >= S.MAX_WHEELS


def test_describe_names_the_state() -> None:
    pose = initial_pose(default_config(), StartInputs(accel=np.array([[0.0, 0.0, 9.81]])))
    st = initial_state(pose)
    d = S.describe(st)
    assert sum(len(v) for v in d.values()) == S.SIZE
    np.testing.assert_array_equal(d["Q"], pose.quat)
    np.testing.assert_array_equal(d["COV"], pose.cov.ravel())
    assert np.isnan(d["STAT_T0"][0])


def test_kernel_cache_covers_every_module_the_kernel_is_built_from() -> None:
    names = {p.relative_to(_kernel._PACKAGE).as_posix() for p in _kernel.kernel_sources()}
    # Every module that compiles a kernel function ...
    for p in _kernel._PACKAGE.rglob("*.py"):
        if "@kernel(" in p.read_text():
            assert p.relative_to(_kernel._PACKAGE).as_posix() in names
    # ... and what their compiled code freezes or inlines from elsewhere.
    assert {"state.py", "parameters.py", "rotations.py", "_kernel.py"} <= names
    assert {"calibration/online.py", "calibration/scale.py", "io/csvfloat.py"} <= names
    assert {"estimator/odometry.py", "estimator/covariance.py", "estimator/aiding.py"} <= names
    # Not the command line, the simulator or evaluation.
    assert not any(n.startswith(("cli/", "sim/", "evaluate/")) for n in names)
