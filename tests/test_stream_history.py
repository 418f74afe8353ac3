"""`Odometer(history=N)`: the poses kept are bounded (the last N), the estimate is not."""

from __future__ import annotations

import numpy as np
import pytest

from flowodom import Odometer, build_config
from flowodom.errors import InputError
from synth import feed, planar_log


def test_history_keeps_the_last_poses_and_the_same_estimate() -> None:
    log = planar_log(duration=6.0, speed=0.3, yaw_rate=0.05)
    cfg = build_config(log.meta)
    full = Odometer(cfg, history=None)
    feed(full, log)
    every = full.trajectory()
    assert len(every) == len(log.flow.t)
    for n in (0, 1, 7):
        odo = Odometer(cfg, history=n)
        feed(odo, log)
        kept = odo.trajectory()
        assert len(kept) == n
        np.testing.assert_array_equal(kept.t, every.t[len(every) - n :])
        np.testing.assert_array_equal(kept.cov_upper, every.cov_upper[len(every) - n :])
        assert odo.pose is not None and full.pose is not None
        np.testing.assert_array_equal(odo.pose.position, full.pose.position)
        assert odo._out.shape[0] == max(n, 1)  # constant memory whatever the length


def test_negative_history_is_refused() -> None:
    with pytest.raises(InputError, match="history"):
        Odometer(build_config(None), history=-1)
