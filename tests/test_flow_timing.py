"""Flow timing (issue 25, items 2 and 3): `[flow] time_offset_s` moves every flow sample
earlier wherever a log meets its configuration (batch, streaming, replay alike), and
check-axes finds it from the lag of the flow's rotation behind the gyro; check-axes on flow
stamped at the middle or at the end of its interval, and its translation gain against a noisy
GPS."""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom import Odometer, run
from flowodom.axes import check_axes, signed_permutations
from flowodom.config import build_config
from flowodom.io import read_log
from flowodom.log import FlowStream, ImuStream, Log, ReferenceStream
from synth import feed, planar_log

G = 9.80665
R_TRUE = signed_permutations()[2]


def _rocking(duration: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    ti = np.arange(0.0, duration, 0.002)
    w = np.column_stack(
        [0.4 * np.sin(2 * np.pi * 1.3 * ti), 0.3 * np.sin(2 * np.pi * 1.9 * ti + 1), 0 * ti]
    )
    return ti, w


def _interval_means(ti: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Exact means of the piecewise-linear w over each [lo, hi] (the trapezoid integral)."""
    cum = np.vstack([np.zeros(3), np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(ti)[:, None], 0)])
    at = [np.column_stack([np.interp(b, ti, cum[:, i]) for i in range(3)]) for b in (lo, hi)]
    return (at[1] - at[0]) / (hi - lo)[:, None]


def _log(lag: float, stamp: str, dt: float = 0.1) -> Log:
    """Flow from a sensor integrating over dt, its rate shown `lag` s after the motion, stamped
    at its interval's end ('end') or middle ('middle')."""
    ti, w = _rocking()
    end = np.arange(1.0, 29.0, dt)
    mean = _interval_means(ti, w, end - dt - lag, end - lag)
    t = end if stamp == "end" else end - 0.5 * dt
    flow = FlowStream(t, mean @ R_TRUE[:, :2], np.ones(len(t)), np.full(len(t), np.nan), "angular")
    return Log(ImuStream(ti, w, np.tile([0.0, 0.0, G], (len(ti), 1))), flow).validate()


@pytest.mark.parametrize(("stamp", "integration"), [("middle", "trapezoid"), ("end", "interval")])
def test_check_axes_on_interval_stamped_flow(stamp: str, integration: str) -> None:
    """Each stamping rule with its own interval: no lag, the rotation gain 1 (the gyro
    averaged over the interval the sample is the mean of)."""
    rep = check_axes(_log(0.0, stamp), integration=integration)
    assert np.array_equal(rep.best.r_bs, R_TRUE)
    assert rep.time_offset_s == pytest.approx(0.0, abs=0.003)
    assert rep.best.gain == pytest.approx(1.0, abs=0.01)


def test_check_axes_finds_the_flow_lag() -> None:
    """Flow shown 150 ms late: the lag found to a few ms, and the mounting and gain judged
    with it taken off (at lag 0 the rotation lines up with the wrong axes)."""
    rep = check_axes(_log(0.15, "middle"))
    assert rep.time_offset_s == pytest.approx(0.15, abs=0.003)
    assert np.array_equal(rep.best.r_bs, R_TRUE)
    assert rep.best.gain == pytest.approx(1.0, abs=0.02)
    rep2 = check_axes(_log(0.15, "middle").flow_shifted(0.15))
    assert rep2.time_offset_s == pytest.approx(0.0, abs=0.003)


def test_translation_gain_against_a_noisy_gps_is_not_diluted() -> None:
    """Flying at 1.3 m/s over a 10 m height with a 5 Hz GPS of 1 m noise: the translation gain
    of the exact flow is 1 within 5 % (over one flow interval the GPS's noise is ten times its
    motion, and a regression on it shrinks the gain towards 0)."""
    rng = np.random.default_rng(5)
    ti, w = _rocking(120.0)
    w[:, 2] = 0.05  # a slow turn: the track curves
    tf = np.arange(1.0, 119.0, 0.1)
    yaw = 0.05 * tf
    v_world = 1.3 * np.column_stack([np.cos(yaw), np.sin(yaw), 0 * tf])
    vb = Rotation.from_rotvec(np.column_stack([0 * tf, 0 * tf, yaw])).inv().apply(v_world)
    h = 10.0
    s = 1.0  # R_TRUE's optical axis points down
    trans = np.column_stack([-s * vb @ R_TRUE[:, 1], s * vb @ R_TRUE[:, 0]]) / h
    rot = _interval_means(ti, w, tf - 0.05, tf + 0.05) @ R_TRUE[:, :2]
    flow = FlowStream(tf, rot + trans, np.full(len(tf), h), np.full(len(tf), np.nan), "angular")
    tg = np.arange(0.0, 120.0, 0.2)
    pos = np.column_stack([np.sin(0.05 * tg), 1 - np.cos(0.05 * tg), 0 * tg]) * (1.3 / 0.05)
    pos += rng.normal(0.0, 1.0, pos.shape)
    quat = Rotation.from_rotvec(np.column_stack([0 * tg, 0 * tg, 0.05 * tg])).as_quat(
        scalar_first=True
    )
    log = Log(
        ImuStream(ti, w, np.tile([0.0, 0.0, G], (len(ti), 1))),
        flow,
        reference=ReferenceStream(tg, pos, quat),
    ).validate()
    rep = check_axes(log)
    assert rep.translation_gain == pytest.approx(1.0, abs=0.05)


def test_time_offset_is_applied_alike_in_batch_and_streaming() -> None:
    log = planar_log(duration=8.0, speed=0.4, yaw_rate=0.1)
    sets = ["flow.time_offset_s=0.15"]
    batch = run(log, sets=sets).trajectory
    assert np.array_equal(batch.position, run(log.flow_shifted(0.15)).trajectory.position)
    assert not np.array_equal(batch.t, run(log).trajectory.t)
    odo = Odometer.for_log(log, sets=sets, history=None)
    feed(odo, log.flow_shifted(0.15))
    assert np.allclose(odo.trajectory().position, batch.position, atol=1e-9, rtol=0)


REAL = os.environ.get("FLOWODOM_REAL_DATA")


@pytest.mark.skipif(not REAL, reason="FLOWODOM_REAL_DATA not set")
def test_quad122a_flow_is_150_ms_late() -> None:
    """The shared data's README: quad122a's flow is stamped about 150 ms after the motion it
    shows. With it taken off, the rotation gain is about 1 (0.10 before, at lag 0) and the
    translation gain against the GPS near the distance ratio (0.62 before)."""
    log = read_log(Path(str(REAL)) / "px4flow-quad" / "quad122a")
    cfg = build_config(log.meta)
    rep = check_axes(log, min_height_m=cfg["flow"]["min_height_m"])
    assert 0.14 < rep.time_offset_s < 0.165
    assert 0.85 < rep.best.gain < 1.1
    assert 0.95 < rep.translation_gain < 1.2
    assert not math.isnan(rep.lag_corr) and rep.lag_corr > 0.8
    # A run takes the same lag from the flight's first 30 s.
    got = _quiet_run(log)
    assert 0.14 < got.config["flow"]["time_offset_s"] < 0.165
    assert any(n.startswith("flow timing:") for n in got.notes)


ANGULAR = ["flow.kind=angular"]


def _quiet_run(log: Log, sets: list[str] | None = None):  # type: ignore[no-untyped-def]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return run(log, sets=sets or [])


def test_a_run_adds_the_lag_its_angular_flow_shows() -> None:
    """Flow shown 120 ms late: `run` finds the lag to 3 ms and says so in a note, with the
    numbers of a run told that offset and not looking; the replay (`Odometer.for_log`) takes
    it too; `flow.lag_from_gyro = false` keeps the configured offset; a lag already
    configured leaves nothing to add; flow on time gets no offset and no note."""
    log = _log(0.12, "middle")
    found = _quiet_run(log, ANGULAR)
    offset = found.config["flow"]["time_offset_s"]
    assert offset == pytest.approx(0.12, abs=0.003)
    assert any(n.startswith("flow timing:") and "ms late" in n for n in found.notes)
    told = _quiet_run(log, [*ANGULAR, f"flow.time_offset_s={offset!r}", "flow.lag_from_gyro=false"])
    assert np.array_equal(found.trajectory.position, told.trajectory.position)
    assert not any(n.startswith("flow timing:") for n in told.notes)
    odo = Odometer.for_log(log, sets=ANGULAR, history=None)
    assert any(n.startswith("flow timing:") for n in odo.notes)
    feed(odo, log.flow_shifted(offset))
    assert np.allclose(odo.trajectory().position, found.trajectory.position, atol=1e-9, rtol=0)
    off = _quiet_run(log, [*ANGULAR, "flow.lag_from_gyro=false"])
    assert off.config["flow"]["time_offset_s"] == 0.0
    configured = _quiet_run(log, [*ANGULAR, "flow.time_offset_s=0.12"])
    assert configured.config["flow"]["time_offset_s"] == 0.12
    on_time = _quiet_run(_log(0.0, "middle"), ANGULAR)
    assert on_time.config["flow"]["time_offset_s"] == 0.0
    assert not any(n.startswith("flow timing:") for n in on_time.notes)


def test_a_chunked_run_finds_the_lag_the_whole_run_finds(tmp_path: Path) -> None:
    """A log directory read in small chunks (4 s of the 500 Hz IMU each): its head holds the
    seconds the lag is found in (`flowlag.HEAD_S`), so the chunked run takes the whole run's
    offset and gives its numbers."""
    from flowodom import state as S
    from flowodom.batch import run_chunks
    from flowodom.flowlag import HEAD_S
    from flowodom.io import read_log_dir, write_log_dir
    from flowodom.io.logdir import read_log_dir_chunks

    ti, w = _rocking(60.0)
    end = np.arange(1.0, 59.0, 0.1)
    mean = _interval_means(ti, w, end - 0.1 - 0.12, end - 0.12)
    t = end - 0.05
    flow = FlowStream(t, mean @ R_TRUE[:, :2], np.ones(len(t)), np.full(len(t), np.nan), "angular")
    log = Log(ImuStream(ti, w, np.tile([0.0, 0.0, G], (len(ti), 1))), flow).validate()
    d = tmp_path / "log"
    write_log_dir(log, d)
    whole = _quiet_run(read_log_dir(d), ANGULAR)
    assert whole.config["flow"]["time_offset_s"] == pytest.approx(0.12, abs=0.003)
    head, chunks = read_log_dir_chunks(d, rows=2000, head_s=HEAD_S)
    assert head.imu.t[-1] >= head.flow.t[0] + HEAD_S
    rows: list[np.ndarray] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        got = run_chunks(head, chunks, rows.append, sets=ANGULAR)
    assert got.config["flow"]["time_offset_s"] == whole.config["flow"]["time_offset_s"]
    assert any(n.startswith("flow timing:") for n in got.notes)
    out = np.concatenate(rows)
    np.testing.assert_allclose(
        out[:, S.OUT_POS : S.OUT_POS + 3], whole.trajectory.position, atol=1e-9
    )


def test_a_run_of_velocity_flow_imports_no_scipy_ndimage() -> None:
    """Only an angular flow sensor's lag search filters with scipy.ndimage, whose import
    (0.3-0.5 s) every `flowodom run` paid."""
    import subprocess
    import sys

    code = (
        "import sys; import flowodom.cli.run, flowodom.chunked, flowodom.batch;"
        "print('scipy.ndimage' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_lag_is_searched_once_per_log_and_offset(monkeypatch: pytest.MonkeyPatch) -> None:
    """A log run again (a report's, compare's, tune's variants) reuses its lag search: the
    same offset and notes as a first run, one search per content and offset (another log of
    the same numbers reuses it too), and a log whose flow was changed in place is searched
    again and gets its own lag."""
    from flowodom import flowlag

    calls: list[float] = []
    search = flowlag.flow_lag

    def counted(log: Log, *a: object, **kw: object) -> flowlag.LagFit:
        calls.append(float(log.flow.t[0]))
        return search(log, *a, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(flowlag, "flow_lag", counted)
    monkeypatch.setattr(flowlag, "_SEARCHED", {})
    log = _log(0.12, "middle")
    first = _quiet_run(log, ANGULAR)
    again = _quiet_run(log, [*ANGULAR, "attitude.estimate_gyro_bias=false"])
    assert len(calls) == 1
    assert again.config["flow"]["time_offset_s"] == first.config["flow"]["time_offset_s"]
    assert [n for n in again.notes if n.startswith("flow timing:")] == [
        n for n in first.notes if n.startswith("flow timing:")
    ]
    _quiet_run(log, [*ANGULAR, "flow.time_offset_s=0.05"])
    assert len(calls) == 2  # another offset: searched again
    twin = _log(0.12, "middle")
    other = _quiet_run(twin, ANGULAR)
    assert len(calls) == 2
    assert np.array_equal(other.trajectory.position, first.trajectory.position)
    twin.flow.v[:] = _log(0.0, "middle").flow.v  # on time now, in place
    on_time = _quiet_run(twin, ANGULAR)
    assert len(calls) == 3 and on_time.config["flow"]["time_offset_s"] == 0.0
