"""Saturation and unit mistakes (docs/gaps.md, "Clipped IMU" and "A gyro in deg/s"): a gyro
clipped on a turning rover is reported span by span and its heading covariance pays for the
rate it could not measure; a gyro in deg/s is told from how far it turns gravity against the
accelerometer; on untouched logs neither changes a number nor says a word."""

from __future__ import annotations

import math
import os
import re
import warnings
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom import FlowodomWarning, Odometer, build_config, run, sim
from flowodom import state as S
from flowodom.estimator.gaps import GAP_CLIP
from flowodom.estimator.gyro_units import ratio
from flowodom.log import Log
from synth import feed, planar_log

CLIP = 0.1  # rad/s
SPAN = re.compile(r"gyro z clipped at (\S+) rad/s from t = (\S+) to (\S+) s")


@pytest.fixture(scope="module")
def rover() -> sim.SimResult:
    """A slow rover turning in place at up to 8 deg/s between straight legs."""
    over = {
        "path.length_m": 200.0,
        "path.stop_every": 0,
        "path.start_stop_s": 20.0,
        "path.end_stop_s": 5.0,
    }
    return sim.simulate("moses-lake-night", 0, over)


def _gyro(log: Log, gyro: np.ndarray) -> Log:
    return replace(log, imu=replace(log.imu, gyro=gyro))


def _until(log: Log, t_end: float) -> Log:
    """IMU and flow before t_end (s), nothing else: short enough to feed sample by sample."""

    def cut(s: Any) -> Any:
        keep = s.t < t_end
        arrays = {
            f.name: getattr(s, f.name)[keep]
            for f in fields(s)
            if isinstance(getattr(s, f.name), np.ndarray) and len(getattr(s, f.name)) == len(keep)
        }
        return replace(s, **arrays)

    return Log(cut(log.imu), cut(log.flow), meta=log.meta).validate()


def _clipped(log: Log) -> Log:
    g = log.imu.gyro.copy()
    g[:, 2] = np.clip(g[:, 2], -CLIP, CLIP)
    return _gyro(log, g)


def _run(log: Log, *sets: str) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        return run(log, build_config(log.meta, sets=sets))


def _true_spans(log: Log, run: int = 10) -> list[tuple[float, float]]:
    """Each run of `run` or more readings at +-CLIP: from the sample before it to its last."""
    t, at = log.imu.t, np.abs(log.imu.gyro[:, 2]) >= CLIP
    edges = np.flatnonzero(np.diff(at.astype(int)))
    starts, ends = edges[::2] + 1, edges[1::2]
    return [(t[a - 1], t[b]) for a, b in zip(starts, ends, strict=False) if b - a + 1 >= run]


def _yaw_error(res: Any, truth: sim.Truth) -> tuple[float, float]:
    """Final heading error and its claimed 1-sigma (rad)."""
    tr = res.trajectory
    yaw = np.unwrap(Rotation.from_quat(truth.quat[:, [1, 2, 3, 0]]).as_euler("ZYX")[:, 0])
    err = (tr.rpy[-1, 2] - np.interp(tr.t[-1], truth.t, yaw) + math.pi) % (2 * math.pi) - math.pi
    return abs(err), math.sqrt(tr.cov[-1, 5, 5])


def test_a_clipped_gyro_is_reported_span_by_span_and_its_heading_sigma_covers_the_error(
    rover: sim.SimResult,
) -> None:
    clipped = _clipped(rover.log)
    spans = _true_spans(clipped)
    assert len(spans) >= 3  # every turn in place is clipped
    res = _run(clipped)
    found = [SPAN.search(w) for w in res.warnings]
    found = [m for m in found if m]
    assert len(found) == min(len(spans), 8)
    for m, (t0, t1) in zip(found, spans, strict=False):
        assert float(m.group(1)) in (CLIP, -CLIP)
        assert float(m.group(2)) == pytest.approx(t0, abs=1e-5)
        assert float(m.group(3)) == pytest.approx(t1, abs=1e-5)
    err, sigma = _yaw_error(res, rover.truth)
    # The case: tens of degrees off; the claimed sigma now covers it.
    assert math.degrees(err) > 10.0
    assert err < 3.0 * sigma
    # The growth is (clip_excess c T)^2 per span, summed: independently recomputed, it is the
    # bulk of the final yaw variance (the rest: the initial 0.5 deg and the gyro noise).
    grown = sum((CLIP * (t1 - t0)) ** 2 for t0, t1 in spans)
    base = _run(clipped, "imu.clip_excess=0")
    assert sigma**2 - base.trajectory.cov[-1, 5, 5] == pytest.approx(grown, rel=0.02)
    # Without the growth the claim is the unclipped one, and the error far outside it.
    err0, sigma0 = _yaw_error(base, rover.truth)
    assert err0 == pytest.approx(err, abs=1e-9) and err0 > 10.0 * sigma0
    # Poses made after clipped readings carry the bit; the heading's variance jumps at them.
    bits = res.trajectory.extra["gap"].astype(int)
    tr = res.trajectory
    t0, t1 = spans[0]
    inside = (tr.t > t0 + 0.1) & (tr.t <= t1)
    assert np.all(bits[inside] & GAP_CLIP) and not np.any(bits[tr.t < t0] & GAP_CLIP)


def test_a_known_full_scale_clips_at_once_as_the_runs_do(rover: sim.SimResult) -> None:
    clipped = _clipped(rover.log)
    by_run = _run(clipped).trajectory
    by_range = _run(clipped, f"imu.gyro_range_rad_s={CLIP}", "imu.clip_run=1000000").trajectory
    # A span's variance is (c T)^2 from its start either way: the run catches up at its
    # tenth reading; the range also takes the one-sample flickers over it (tiny).
    assert by_range.cov[-1, 5, 5] == pytest.approx(by_run.cov[-1, 5, 5], rel=1e-5)
    t0, _ = _true_spans(clipped)[0]
    early = np.flatnonzero((by_run.t > t0 + 0.012) & (by_run.t < t0 + 0.04))  # 3-7 readings in
    assert np.all(by_range.cov[early, 5, 5] > by_run.cov[early, 5, 5] + (CLIP * 0.01) ** 2)
    assert np.all(by_range.extra["gap"][early].astype(int) & GAP_CLIP)
    assert not np.any(by_run.extra["gap"][early].astype(int) & GAP_CLIP)


def test_readings_past_the_full_scale_that_vary_are_one_span(rover: sim.SimResult) -> None:
    """A part whose real range is wider than the configured one reads on past it, never twice
    the same: each stretch beyond the range is still one span, its variance (c T)^2."""
    g = _clipped(rover.log).imu.gyro.copy()
    over = np.abs(g[:, 2]) >= CLIP
    rng = np.random.default_rng(3)
    g[over, 2] = np.sign(g[over, 2]) * (CLIP + rng.uniform(0.0, 1e-3, int(over.sum())))
    log = _gyro(rover.log, g)
    spans = _true_spans(log, run=1)  # a flicker past the range is a span too
    assert sum(t1 - t0 > 1.0 for t0, t1 in spans) >= 3
    res = _run(log, f"imu.gyro_range_rad_s={CLIP}", "imu.clip_run=1000000")
    found = [m for m in (SPAN.search(w) for w in res.warnings if "longest" not in w) if m]
    assert len(found) == min(len(spans), 8)
    assert any(f"{len(spans) - 8} more clipped IMU spans" in w for w in res.warnings)
    for m, (t0, t1) in zip(found, spans, strict=False):
        assert float(m.group(2)) == pytest.approx(t0, abs=0.006)  # from its first reading on
        assert float(m.group(3)) == pytest.approx(t1, abs=1e-5)
    base = _run(log, f"imu.gyro_range_rad_s={CLIP}", "imu.clip_run=1000000", "imu.clip_excess=0")
    grown = res.trajectory.cov[-1, 5, 5] - base.trajectory.cov[-1, 5, 5]
    # c is the latest reading, up to 1 % over the range: the growth within 2 % of (CLIP T)^2.
    assert grown == pytest.approx(sum((CLIP * (t1 - t0)) ** 2 for t0, t1 in spans), rel=0.03)


def test_without_clipping_nothing_changes(rover: sim.SimResult) -> None:
    res = _run(rover.log)
    off = _run(rover.log, "imu.clip_run=1000000", "imu.clip_excess=0")
    for name in ("position", "rpy", "cov_upper"):
        np.testing.assert_array_equal(getattr(res.trajectory, name), getattr(off.trajectory, name))
    assert not np.any(res.trajectory.extra["gap"].astype(int) & GAP_CLIP)
    assert not [w for w in res.warnings if "clipped" in w or "deg/s" in w]


def test_a_clipped_accelerometer_is_reported_and_streaming_agrees(rover: sim.SimResult) -> None:
    """The accelerometer's z clipped at its 10th percentile (nine samples in ten read it), and
    the gyro's: the Odometer, fed sample by sample, gives the batch run's warnings and
    covariance."""
    log = _clipped(rover.log)
    log = _until(log, _true_spans(log)[1][1] + 2.0)
    acc = log.imu.accel.copy()
    top = float(np.quantile(acc[:, 2], 0.1))
    acc[:, 2] = np.minimum(acc[:, 2], top)
    log = replace(log, imu=replace(log.imu, accel=acc))
    res = _run(log)
    accel = [w for w in res.warnings if "accel z clipped" in w]
    value = re.search(r"clipped at (\S+) m/s", accel[0]) if accel else None
    assert value and float(value.group(1)) == pytest.approx(top, rel=1e-3)
    assert any("more clipped IMU spans; the longest" in w for w in res.warnings)
    odo = Odometer.for_log(log)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        feed(odo, log)
    clip = [w for w in res.warnings if "clipped" in w]
    assert [w for w in odo.warnings if "clipped" in w] == clip
    assert odo.pose is not None
    np.testing.assert_allclose(odo.pose.cov, res.trajectory.cov[-1], rtol=1e-9, atol=1e-12)


def test_a_gyro_in_deg_s_is_told_by_the_accelerometer(rover: sim.SimResult) -> None:
    deg = _gyro(rover.log, np.degrees(rover.log.imu.gyro))
    res = _run(deg)
    said = [w for w in res.warnings if "looks like deg/s" in w]
    assert len(said) == 1
    assert float(re.search(r"gravity (\S+) times", said[0]).group(1)) > 20.0  # type: ignore[union-attr]
    plain = _run(rover.log)
    assert not [w for w in plain.warnings if "deg/s" in w]
    # The statistic itself on the untouched drive's first 150 s, sample by sample.
    head = _until(rover.log, 150.0)
    odo = Odometer.for_log(head)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        feed(odo, head)
    r, n = ratio(odo._st)
    assert n > 40 and 0.3 < r < 3.0


REAL = os.environ.get("FLOWODOM_REAL_DATA")


@pytest.mark.skipif(not REAL, reason="FLOWODOM_REAL_DATA not set")
@pytest.mark.parametrize("name", ["crazyflie-flowdeck/0425-traj1", "ros1-bag/ardrone-test3.bag"])
def test_real_logs_are_neither_clipped_nor_in_deg_s(name: str) -> None:
    from flowodom.io import read_log

    path = Path(str(REAL)) / name
    if not path.exists():
        pytest.skip(f"{path} absent")
    res = _run(read_log(path))
    assert not [w for w in res.warnings if "clipped" in w or "deg/s" in w]
    assert not np.any(res.trajectory.extra["gap"].astype(int) & GAP_CLIP)


def test_chunks_cut_inside_a_clipped_span_give_the_whole_runs_numbers(
    rover: sim.SimResult,
) -> None:
    from test_chunks import SETS, _run_chunked

    log = _clipped(rover.log)
    log = _until(log, _true_spans(log)[1][1] + 2.0)
    t0, t1 = _true_spans(log)[0]
    ti, tf = log.imu.t, log.flow.t
    # Inside the first span: before its tenth reading (not yet clipped) and after.
    imu_cuts = [int(np.searchsorted(ti, t0)) + k for k in (1, 5, 12)] + [7000]
    flow_cuts = [int(np.searchsorted(tf, t0)) + 2, int(np.searchsorted(tf, t1)), 9000]
    rows, res = _run_chunked(log, [imu_cuts, flow_cuts, [], []])
    whole = _run(log, *SETS)
    np.testing.assert_allclose(rows[:, S.OUT_COV : S.OUT_COV + 21], whole.trajectory.cov_upper)
    np.testing.assert_array_equal(rows[:, S.OUT_GAP], whole.trajectory.extra["gap"])
    assert res.warnings == whole.warnings  # type: ignore[attr-defined]
    assert any("gyro z clipped" in w for w in whole.warnings)


def test_a_level_vehicles_gyro_noise_is_not_read_as_deg_s() -> None:
    # A planar drive: gravity never turns, the accelerometer is exact (its windows' turn is
    # 0), the gyro has white noise (2e-4 rad/s/sqrt(Hz): 3e-4 rad a 2 s window) and a bias.
    log = planar_log(duration=120.0, speed=0.5, yaw_rate=0.05, gyro_noise=2e-4)
    gyro = log.imu.gyro.copy()
    gyro[:, 2] += 0.004
    level = replace(log, imu=replace(log.imu, gyro=gyro))
    assert not [w for w in _run(level).warnings if "deg/s" in w]
    # The same gyro in deg/s: 57 times the noise, 0.016 rad a window, still told.
    deg = replace(log, imu=replace(log.imu, gyro=np.degrees(gyro)))
    said = [w for w in _run(deg).warnings if "looks like deg/s" in w]
    assert len(said) == 1
