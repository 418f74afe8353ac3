"""A stream's start and end are gaps like any other (docs/gaps.md, docs/robustness.md): an
IMU that starts after the flow or stops before it is silent over those poses (warned,
marked, the attitude's covariance grown), and silent past gaps.split_s it is a split,
refused in one line, whether it started late, stopped early or kept time in another unit.
A stream in ms beside one in s is told from the streams' ends, in every path."""

from __future__ import annotations

import math
import warnings
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flowodom import Odometer, run
from flowodom.cli import main
from flowodom.errors import FlowodomWarning, InputError
from flowodom.estimator.gaps import GAP_IMU, LOST_VAR
from flowodom.io import write_log_dir
from flowodom.log import Log
from synth import feed, planar_log

RATE_SIGMA = 0.1  # gaps.rate_sigma's default, rad/s
FIRST_FLOW = 0.003  # planar_log's first flow time (s)


@pytest.fixture(scope="module")
def log() -> Log:
    return planar_log(duration=160.0, speed=0.5, yaw_rate=0.05)


def _imu_within(log: Log, a: float, b: float) -> Log:
    """The log with its IMU samples only in [a, b) s (the flow whole)."""
    s = log.imu
    keep = (s.t >= a) & (s.t < b)
    arrays = {
        f.name: getattr(s, f.name)[keep]
        for f in fields(s)
        if isinstance(getattr(s, f.name), np.ndarray) and len(getattr(s, f.name)) == len(keep)
    }
    return replace(log, imu=replace(s, **arrays))


def _run(log: Log, *sets: str) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        return run(log, sets=sets)


def _at(res: Any, t: float) -> int:
    return int(np.searchsorted(res.trajectory.t, t))


def test_an_imu_that_starts_late_is_a_gap(log: Log) -> None:
    late = _imu_within(log, 10.0, math.inf)
    base, res = _run(log), _run(late)
    silence = 10.0 - FIRST_FLOW
    tr, tb = res.trajectory, base.trajectory
    # Once the IMU is there, the yaw variance carries (rate_sigma T)^2 more than with it all
    # along: what the silent gyro did not measure.
    k = _at(res, 10.2)
    assert tr.cov[k][5, 5] - tb.cov[k][5, 5] == pytest.approx((RATE_SIGMA * silence) ** 2, 1e-6)
    # Within the silence the poses already carry the growth so far.
    k = _at(res, 5.0)
    grown = (RATE_SIGMA * (tr.t[k] - FIRST_FLOW)) ** 2
    assert tr.cov[k][5, 5] - tb.cov[k][5, 5] == pytest.approx(grown, rel=1e-6)
    assert res.warnings[0].startswith("imu: gap of 10.0 s from t = 0.003 s")
    flags = tr.extra["gap"].astype(int)
    silent = (tr.t > FIRST_FLOW + 0.5) & (tr.t < 10.0)
    assert silent.sum() > 900 and np.all(flags[silent] & GAP_IMU)
    assert not np.any(flags[tr.t < FIRST_FLOW + 0.5])
    # The streaming estimator says and grows the same.
    odo = Odometer.for_log(late, history=None)
    feed(odo, late)
    st_ = odo.trajectory()
    np.testing.assert_allclose(st_.cov_upper, tr.cov_upper, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(st_.extra["gap"], tr.extra["gap"])
    assert odo.warnings == res.warnings


def test_an_imu_that_stops_early_grows_to_the_end(log: Log) -> None:
    res = _run(_imu_within(log, 0.0, 130.0))
    tr = res.trajectory
    last_imu = 130.0 - 1.0 / 200.0
    k = len(tr) - 1
    # 30 s silent at the end: the heading's variance is that of an angle anywhere.
    assert tr.cov[k][5, 5] >= LOST_VAR
    assert np.all(tr.extra["gap"].astype(int)[tr.t > last_imu + 0.5] & GAP_IMU)
    assert any(m.startswith(f"imu: no sample after t = {last_imu:.6g} s") for m in res.warnings)


CASES = {
    "starts 61 s late": (lambda lg: _imu_within(lg, 61.0, math.inf), "the first flow sample"),
    "stops 100 s early": (lambda lg: _imu_within(lg, 0.0, 60.0), "its last sample"),
}


@pytest.mark.parametrize("case", CASES)
def test_an_imu_silent_past_split_s_is_refused(log: Log, tmp_path: Path, capsys, case) -> None:
    make, since = CASES[case]
    bad = make(log)
    with pytest.raises(InputError) as err:
        _run(bad)
    text = str(err.value)
    assert f"imu: no sample from {since}" in text and "gaps.split_s = 60.0 s" in text
    assert "flow" in text and "'t'" in text and "\n" not in text
    d = tmp_path / "log"
    write_log_dir(bad, d)
    out = tmp_path / "traj.csv"
    code = main(["run", str(d), "-o", str(out)])
    _, stderr = capsys.readouterr()
    lines = [line for line in stderr.splitlines() if "error" in line]
    assert code == 2 and len(lines) == 1 and "Traceback" not in stderr
    assert "flow.csv" in lines[0] and "row" in lines[0] and not out.exists()
    # With gaps.on_split = restart the run goes on and says so.
    res = _run(bad, "gaps.on_split=restart")
    assert any(m.startswith("imu:") for m in res.warnings)
    assert np.all(np.isfinite(res.trajectory.position))


@settings(
    max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    start=st.floats(0.0, 75.0, allow_nan=False),
    stop=st.floats(0.0, 75.0, allow_nan=False),
)
def test_any_imu_start_and_end_is_a_gap_or_a_split(log: Log, start: float, stop: float) -> None:
    cut = _imu_within(log, start, 160.0 - stop)
    ti, tf = cut.imu.t, cut.flow.t
    late, early = ti[0] - tf[0], tf[-1] - ti[-1]
    if late > 60.0 or early > 60.0:
        with pytest.raises(InputError, match=r"imu.*gaps\.split_s = 60\.0 s"):
            _run(cut)
        return
    res = _run(cut)
    tr = res.trajectory
    silence = np.where(tr.t < ti[0], tr.t - tf[0], tr.t - ti[-1])
    silent = (silence > 0.5) & ((tr.t < ti[0]) | (tr.t > ti[-1]))
    flags = tr.extra["gap"].astype(int)
    assert np.all(flags[silent] & GAP_IMU)
    # Each silent pose's yaw variance holds at least the growth its silence so far gives.
    need = np.minimum((RATE_SIGMA * silence[silent]) ** 2, LOST_VAR)
    assert np.all(tr.cov[silent][:, 5, 5] >= need * (1 - 1e-9))
    assert (late > 0.5) == any(m.startswith("imu: gap of") for m in res.warnings)
    assert (early > 0.5) == any(m.startswith("imu: no sample after") for m in res.warnings)


def _in_ms(log: Log, stream: str) -> Log:
    s = getattr(log, stream)
    return replace(log, **{stream: replace(s, t=s.t * 1000.0)})


@pytest.mark.parametrize("stream", ["imu", "flow"])
def test_times_in_ms_beside_s_are_one_line(log: Log, tmp_path: Path, capsys, stream) -> None:
    bad = _in_ms(log, stream)
    with pytest.raises(InputError) as err:
        _run(bad)
    assert f"{stream} times run" in str(err.value) and "in ms beside s?" in str(err.value)
    d = tmp_path / "log"
    write_log_dir(bad, d)
    # The CLI reads a CSV log in chunks (the ends known only at the end) or whole (Parquet):
    # each names the stream's file and its time field, and says ms.
    for out, sets in (("t.csv", ()), ("t.parquet", ()), ("t.csv", ("attitude.imu_rate_hz=200",))):
        argv = ["run", str(d), "-o", str(tmp_path / out), *(a for x in sets for a in ("--set", x))]
        code = main(argv)
        stderr = capsys.readouterr().err
        lines = [line for line in stderr.splitlines() if "error" in line]
        assert code == 2 and len(lines) == 1 and "Traceback" not in stderr, stderr
        assert f"{stream}.csv" in lines[0] and "field 't'" in lines[0] and "ms" in lines[0]
        assert not (tmp_path / out).exists()
