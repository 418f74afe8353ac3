"""Gaps, time jumps and splits (docs/gaps.md): the covariance grows by what the silent sensor
did not measure, each gap is reported once and marked, a split is refused or restarted, and
batch and streaming agree on all of it."""

from __future__ import annotations

import math
import warnings
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flowodom import Odometer, run
from flowodom.cli import main
from flowodom.errors import FlowodomWarning, InputError
from flowodom.estimator.gaps import GAP_FLOW, GAP_IMU, GAP_SPLIT, LOST_VAR
from flowodom.io import write_log_dir
from flowodom.log import Log
from synth import feed, planar_log

RATE_SIGMA, SPEED_SIGMA = 0.1, 0.5  # the defaults, rad/s and m/s


@pytest.fixture(scope="module")
def log() -> Log:
    return planar_log(duration=60.0, speed=0.5, yaw_rate=0.05)


def _drop(log: Log, name: str, a: float, b: float) -> Log:
    """The log without stream `name`'s samples in [a, b) s."""
    s = getattr(log, name)
    keep = (s.t < a) | (s.t >= b)
    arrays = {
        f.name: getattr(s, f.name)[keep]
        for f in fields(s)
        if isinstance(getattr(s, f.name), np.ndarray) and len(getattr(s, f.name)) == len(keep)
    }
    return replace(log, **{name: replace(s, **arrays)})


def _jump(log: Log, at: float, by: float) -> Log:
    """Every stream's time from `at` on moved by `by` s (a clock jump)."""
    return replace(
        log,
        imu=replace(log.imu, t=np.where(log.imu.t >= at, log.imu.t + by, log.imu.t)),
        flow=replace(log.flow, t=np.where(log.flow.t >= at, log.flow.t + by, log.flow.t)),
    )


def _run(log: Log, *sets: str) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        return run(log, sets=sets)


def _cov_at(res: Any, t: float) -> np.ndarray:
    tr = res.trajectory
    return tr.cov[int(np.searchsorted(tr.t, t))]


def test_imu_dropout_grows_the_attitude_by_the_unmeasured_rate(log: Log) -> None:
    base = _run(log)
    res = _run(_drop(log, "imu", 20.0, 30.0))
    gap = 30.0 - (20.0 - 1.0 / 200.0)  # from the last sample before to the first after
    c, c0 = _cov_at(res, 30.2), _cov_at(base, 30.2)
    # Yaw integrates the same gyro noise either way; the gap adds (rate_sigma T)^2 exactly.
    assert c[5, 5] - c0[5, 5] == pytest.approx((RATE_SIGMA * gap) ** 2, rel=1e-9)
    # Within the gap the poses made from flow already carry the growth so far.
    c_in, c0_in = _cov_at(res, 25.0), _cov_at(base, 25.0)
    t_in = res.trajectory.t[np.searchsorted(res.trajectory.t, 25.0)]
    assert c_in[5, 5] - c0_in[5, 5] == pytest.approx((RATE_SIGMA * (t_in - 19.995)) ** 2, rel=1e-6)
    (message,) = res.warnings
    assert message.startswith("imu: gap of 10.0 s from t = 19.995 s")
    flags = res.trajectory.extra["gap"]
    tr = res.trajectory.t
    # Marked: the flow poses more than max_imu_s into the silence, and the first after it.
    in_gap = (tr > 19.995 + 0.5) & (tr < 30.0)
    assert np.all(flags[in_gap] == GAP_IMU)
    assert flags[np.searchsorted(tr, 30.0)] == GAP_IMU
    assert np.count_nonzero(flags) == np.count_nonzero(in_gap) + 1


def test_flow_dropout_grows_the_position_by_the_unmeasured_velocity(log: Log) -> None:
    base = _run(log)
    res = _run(_drop(log, "flow", 20.0, 30.0))
    tr = res.trajectory
    k = int(np.searchsorted(tr.t, 30.0))
    gap = tr.t[k] - tr.t[k - 1]
    assert gap == pytest.approx(10.0, abs=0.02)
    c, c0 = tr.cov[k], _cov_at(base, tr.t[k])
    horizontal, horizontal0 = c[0, 0] + c[1, 1], c0[0, 0] + c0[1, 1]
    added = 2.0 * (SPEED_SIGMA * gap) ** 2
    # The noise over the interval is integrated either way (to within the turning velocity's
    # share over 10 s, under 1 % of it); the gap adds (speed_sigma T)^2 per axis.
    assert horizontal - horizontal0 == pytest.approx(added, rel=2e-3)
    assert horizontal > horizontal0 + added * 0.99
    assert c[5, 5] == pytest.approx(c0[5, 5], rel=1e-9)  # the gyro was there
    assert tr.extra["gap"][k] == GAP_FLOW and np.count_nonzero(tr.extra["gap"]) == 1
    (message,) = res.warnings
    assert "flow: gap of 10.0 s from t = 19.99" in message and "max_flow_s = 1.00 s" in message


def test_pose_at_grows_over_a_flow_silence(log: Log) -> None:
    short = _drop(log, "flow", 20.0, 100.0)
    odo = Odometer.for_log(short)
    feed(odo, short)
    pose = odo.pose
    assert pose is not None
    later = odo.pose_at(pose.t + 5.0)
    assert later is not None
    grown = later.cov[0, 0] - pose.cov[0, 0]
    assert grown >= (SPEED_SIGMA * 5.0) ** 2
    # Not a gap yet: only the noise and the heading's share.
    soon = odo.pose_at(pose.t + 0.5)
    assert soon is not None and soon.cov[0, 0] - pose.cov[0, 0] < 0.01
    # Stamped at the time it is grown to; position and attitude are the last flow pose's.
    assert later.t == pose.t + 5.0 and soon.t == pose.t + 0.5
    np.testing.assert_array_equal(later.position, pose.position)


def _stream(log: Log, *sets: str) -> Odometer:
    odo = Odometer.for_log(log, sets=sets, history=None)
    feed(odo, log)
    return odo


@pytest.mark.parametrize("restart", [False, True])
def test_batch_and_stream_agree_over_gaps(log: Log, restart: bool) -> None:
    gappy = _drop(_drop(log, "imu", 12.0, 17.0), "flow", 30.0, 33.5)
    sets = ("gaps.on_split=restart", "gaps.split_s=3") if restart else ()
    res = _run(gappy, *sets)
    odo = _stream(gappy, *sets)
    tr, st = res.trajectory, odo.trajectory()
    assert len(tr) == len(st)
    np.testing.assert_allclose(st.position, tr.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(st.cov_upper, tr.cov_upper, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(st.extra["gap"], tr.extra["gap"])
    assert odo.warnings == res.warnings and len(res.warnings) == 2
    if restart:
        assert {int(f) for f in tr.extra["gap"]} >= {GAP_IMU | GAP_SPLIT, GAP_FLOW | GAP_SPLIT}


def test_a_time_jump_is_refused_with_its_place(log: Log) -> None:
    jumped = _jump(log, 30.0, 1e6)
    with pytest.raises(InputError) as err:
        _run(jumped)
    text = str(err.value)
    assert "sample 6000" in text and "'t'" in text and "follows 29.995 s" in text
    assert "gaps.split_s = 60.0 s" in text and "\n" not in text
    odo = Odometer.for_log(jumped, history=None)
    with pytest.raises(InputError, match=r"imu time 1\.00003e\+06 s follows 29\.995 s"):
        feed(odo, jumped)
    # Refused alone: the state is that before the sample, so the odometer carries on.
    count = odo.count
    odo.add_flow(29.999, 0.5, 0.0, 0.4)
    assert odo.count == count + 1


def test_a_time_jump_restarts_without_moving(log: Log) -> None:
    jumped = _jump(log, 30.0, 1e6)
    res = _run(jumped, "gaps.on_split=restart")
    tr = res.trajectory
    k = int(np.searchsorted(tr.t, 1e6))
    # Held across the jump, not carried 1e6 s along the old velocity (500 km).
    assert np.linalg.norm(tr.position[k] - tr.position[k - 1]) < 0.01
    gap = tr.t[k] - tr.t[k - 1]
    sigma = np.sqrt(np.diag(tr.cov[k]))
    assert sigma[0] >= SPEED_SIGMA * gap and sigma[1] >= SPEED_SIGMA * gap
    # The heading is lost, not 1e5 rad uncertain: an angle anywhere on the circle (besides
    # the gyro's white noise integrated over the interval, as always).
    white = 7.27e-4**2 * gap
    assert tr.cov[k][5, 5] == pytest.approx(tr.cov[k - 1][5, 5] + LOST_VAR + white, rel=1e-9)
    assert tr.extra["gap"][k] == GAP_IMU | GAP_FLOW | GAP_SPLIT
    assert [m.split(":")[0] for m in res.warnings] == ["imu", "flow"]
    assert all("dead reckoning restarted" in m for m in res.warnings)
    # Symmetric positive semi-definite throughout.
    for c in tr.cov[k - 2 : k + 50]:
        assert np.array_equal(c, c.T)
        assert np.linalg.eigvalsh(c / np.max(np.diag(c))).min() > -1e-12
    # After it, the same motion: the path from the restart is the one from 30 s on.
    base = _run(log).trajectory
    kb = int(np.searchsorted(base.t, 30.0))
    moved = tr.position[-1] - tr.position[k]
    moved_base = base.position[-1] - base.position[kb]
    np.testing.assert_allclose(moved, moved_base, atol=0.05)


def test_streams_that_do_not_overlap_are_refused(log: Log) -> None:
    shifted = replace(log, flow=replace(log.flow, t=log.flow.t + 1000.0))
    with pytest.raises(InputError, match="do not overlap in time"):
        _run(shifted)


def test_the_odometer_refuses_a_duplicate_time_in_one_stream() -> None:
    odo = Odometer({"initial": {"attitude": "config"}, "attitude": {"gravity_tilt": False}})
    odo.add_imu(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 9.8))
    odo.add_flow(0.0, 0.1, 0.0, 0.4)  # the same time in another stream is fine
    with pytest.raises(InputError, match=r"time 0\.0 s is duplicated in the IMU stream"):
        odo.add_imu(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 9.8))
    odo.add_imu(0.01, (0.0, 0.0, 0.0), (0.0, 0.0, 9.8))
    with pytest.raises(
        InputError, match=r"time 0\.0 s is duplicated in the flow stream|before the previous"
    ):
        odo.add_flow(0.0, 0.1, 0.0, 0.4)
    odo.add_flow(0.01, 0.1, 0.0, 0.4)
    with pytest.raises(InputError, match=r"time 0\.01 s is duplicated in the flow stream"):
        odo.add_flow(0.01, 0.1, 0.0, 0.4)
    assert odo.count == 2


def test_cli_refuses_a_split_in_one_line(log: Log, tmp_path: Path, capsys) -> None:
    d = tmp_path / "log"
    write_log_dir(_jump(log, 30.0, 3600.0), d)
    out = tmp_path / "traj.csv"
    code = main(["run", str(d), "-o", str(out)])
    _, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if "error" in line]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err
    assert "imu.csv" in lines[0] and "row 6002" in lines[0] and "gaps.split_s" in lines[0]
    assert not out.exists()
    code = main(["run", str(d), "-o", str(out), "--set", "gaps.on_split=restart"])
    _, err = capsys.readouterr()
    assert code == 0 and err.count("gap of 3600 s") == 2
    assert "gap" in out.read_text().splitlines()[0].split(",")


def test_defaults_leave_normal_jitter_alone() -> None:
    # A 0.3 s flow gap and a 0.05 s IMU hiccup: the Crazyflie's worst (0.27 s and 0.04 s).
    log = planar_log(duration=30.0, speed=0.4, yaw_rate=0.1)
    res = _run(_drop(_drop(log, "imu", 10.0, 10.05), "flow", 20.0, 20.3))
    assert not [m for m in res.warnings if "gap" in m]
    assert not np.any(res.trajectory.extra["gap"])
    assert math.isfinite(res.trajectory.cov[-1].sum())
