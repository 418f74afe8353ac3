"""The online calibration learning against the log's reference (`[online] source = reference`,
issue 13 section 4): a GPS before an outage teaches the flow's scale, which then carries the
dead reckoning across the outage; batch, chunked and streaming runs give the same numbers; a
log without a reference is a one-line error."""

from __future__ import annotations

import csv
import dataclasses
import math
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cli_checks import fails
from flowodom import FlowodomWarning, Odometer, run, sim
from flowodom import state as S
from flowodom.batch import log_streams, run_chunks
from flowodom.calibration import online, scale
from flowodom.calibration.verdicts import R_SHORT, REASONS
from flowodom.config import build_config
from flowodom.errors import InputError
from flowodom.estimator.params import make_params
from flowodom.io import write_log_dir
from flowodom.log import Log
from synth import feed, planar_log

REF = ("online.source=reference",)


def _quiet(log: Log, sets: list[str]) -> object:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        return run(log, sets=sets)


def _path(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1).sum())


@pytest.fixture(scope="module")
def drive() -> sim.SimResult:
    """The paper's rover on sand at night, about 300 m, with a GPS-INS reference (0.15 m
    Gauss-Markov error, no jumps): the flow reads about 10 % fast at its height."""
    return sim.simulate(
        "moses-lake-night", 3, {"path": {"length_m": 300.0}, "reference": {"jumps_per_h": 0.0}}
    )


def test_a_scale_learned_before_an_outage_carries_the_dead_reckoning_across_it(
    drive: sim.SimResult,
) -> None:
    """With initial.time_s half way, the log before it teaches the scale against the GPS-INS;
    dead reckoning from there on uses it: the distance driven in the outage (against the
    truth's) is within 1 % where the uncalibrated flow is 10 % long, and the learned scale is
    the truth's mean scale over the outage within 2 reported sigma."""
    log, truth = drive.log, drive.truth
    t_out = float(log.imu.t[0] + 0.5 * (log.imu.t[-1] - log.imu.t[0]))
    sets = [f"initial.time_s={t_out}", "online.window_s=20"]
    plain = _quiet(log, [*sets, "speed.scale=none"]).trajectory  # type: ignore[attr-defined]
    res = _quiet(log, [*sets, *REF])
    learned = res.trajectory  # type: ignore[attr-defined]
    after = truth.t >= learned.t[0]
    true_path = _path(truth.position[after])
    err_plain = _path(plain.position) / true_path - 1.0
    err = _path(learned.position) / true_path - 1.0
    assert err_plain > 0.08 and abs(err) < 0.01, (err_plain, err)
    # Every pose of the outage uses the learned scale, none falls back.
    assert np.all(learned.extra["scale_source"] == scale.SRC_ONLINE)
    moving = after & ~truth.stationary
    s_true = float(truth.flow_scale[moving].mean())
    s, sd = np.median(learned.extra["scale"]), np.median(learned.extra["scale_std"])
    assert 0.0 < sd < 0.03 and abs(s - s_true) < 2.0 * sd, (s, sd, s_true)
    # The windows before the outage are judged against the reference, none after it.
    w = res.windows  # type: ignore[attr-defined]
    assert w.source == "reference" and "reference_speed" in w.columns()
    ends = w.column("t_end")
    assert w.accepted.sum() >= 15 and np.all(ends[w.accepted] <= t_out)
    assert set(np.array(w.reasons)[ends > t_out + 20.0]) == {"no reference"}


@pytest.fixture(scope="module")
def short() -> Log:
    """40 m with a steadier GPS (0.03 m), its fixes ending two thirds of the way: the outage."""
    log = sim.simulate(
        "moses-lake-night",
        5,
        {
            "path": {"length_m": 40.0, "start_stop_s": 5.0, "end_stop_s": 5.0, "stop_every": 0},
            "reference": {"jumps_per_h": 0.0, "noise_m": 0.03},
        },
    ).log
    ref = log.reference
    assert ref is not None
    keep = ref.t < ref.t[0] + 2.0 / 3.0 * (ref.t[-1] - ref.t[0])
    cut = dataclasses.replace(ref, t=ref.t[keep], position=ref.position[keep], quat=ref.quat[keep])
    return dataclasses.replace(log, reference=cut)


SHORT_SETS = [*REF, "online.window_s=6"]


def test_the_reference_stops_and_the_scale_goes_on(short: Log) -> None:
    """Where the fixes end, the windows say so and the scale stays the one learned."""
    res = _quiet(short, SHORT_SETS)
    w, tr = res.windows, res.trajectory  # type: ignore[attr-defined]
    assert short.reference is not None
    t_end = short.reference.t[-1]
    ok = w.accepted
    assert ok.sum() >= 5 and np.all(w.column("t_end")[ok] <= t_end)
    late = tr.t > t_end + 6.0
    assert np.ptp(tr.extra["scale"][late]) < 0.01 and np.all(tr.extra["scale"][late] > 1.05)


@pytest.mark.parametrize("sets", [SHORT_SETS, list(REF)], ids=["fixed", "grown"])
def test_streaming_and_chunks_give_the_batch_numbers(short: Log, sets: list[str]) -> None:
    """The Odometer fed the same samples (the reference through add_reference), and the log
    run in chunks with the reference from its head, equal the batch run to 1e-9, with fixed
    windows and with windows grown for the reference's noise."""
    res = _quiet(short, sets)
    batch = res.trajectory  # type: ignore[attr-defined]
    odo = Odometer.for_log(short, sets=sets, history=None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        feed(odo, short, reference=True)
    streamed = odo.trajectory()
    assert len(streamed) == len(batch)
    np.testing.assert_allclose(streamed.position, batch.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(streamed.cov_upper, batch.cov_upper, rtol=0, atol=1e-9)
    np.testing.assert_allclose(streamed.extra["scale"], batch.extra["scale"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(odo.windows.records, res.windows.records)  # type: ignore[attr-defined]
    times, data = log_streams(short)
    tables = [(data[0], data[1]), (data[2],), (data[3],), (data[4],)]
    chunks = [[(t, tab, 0)] if len(t) else [] for t, tab in zip(times[:4], tables, strict=True)]
    rows: list[np.ndarray] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        chunked = run_chunks(short, chunks, rows.append, sets=sets)
    out = np.concatenate(rows)
    np.testing.assert_allclose(out[:, S.OUT_POS : S.OUT_POS + 3], batch.position, atol=1e-9)
    np.testing.assert_array_equal(chunked.windows.records, res.windows.records)  # type: ignore[attr-defined]
    # A read-only reference (as pyarrow reads it) runs through the same compiled merge: one
    # signature, not a second compile of the whole step in the middle of a run.
    from flowodom.estimator.odometry import run_streams

    frozen = replace(short.reference, t=short.reference.t.copy())  # type: ignore[arg-type]
    frozen.t.flags.writeable = False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        run_chunks(replace(short, reference=frozen), chunks, rows.append, sets=sets)
    assert len(run_streams.signatures) == 1


def test_streaming_from_initial_time_carries_what_was_learned_before(short: Log) -> None:
    """Odometer.for_log with initial.time_s learns over the log before it as the batch run
    does: fed the log from there on, the same poses, scale and windows."""
    ref = short.reference
    assert ref is not None
    sets = [*SHORT_SETS, f"initial.time_s={float(ref.t[-1]):.6f}"]
    res = _quiet(short, sets)
    batch = res.trajectory  # type: ignore[attr-defined]
    odo = Odometer.for_log(short, sets=sets, history=None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        feed(odo, short.after(float(ref.t[-1])))
    streamed = odo.trajectory()
    assert np.all(streamed.extra["scale_source"] == scale.SRC_ONLINE)
    np.testing.assert_allclose(streamed.position, batch.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(streamed.extra["scale"], batch.extra["scale"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(odo.windows.records, res.windows.records)  # type: ignore[attr-defined]


def test_no_reference_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = planar_log(duration=5.0)
    sets = [*REF, "speed.scale=online"]
    with pytest.raises(InputError, match=r"online.source = 'reference' .*needs a reference stream"):
        run(log, sets=sets)
    with pytest.raises(InputError, match=r"online.source = 'reference' .*needs a reference stream"):
        Odometer.for_log(log, sets=sets)
    write_log_dir(log, tmp_path / "log")
    out = tmp_path / "traj.csv"
    sets_args = [a for s in sets for a in ("--set", s)]
    err = fails(capsys, "run", tmp_path / "log", "-o", out, *sets_args)
    assert "needs a reference stream" in err and not out.exists()


def test_the_windows_file_records_the_verdicts_against_the_reference(
    short: Log, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Without wheels the windows file is still written (the reference was the source), with
    the batch run's verdicts."""
    from flowodom.cli import main

    write_log_dir(dataclasses.replace(short, wheels=None), tmp_path / "log")
    args = [a for s in SHORT_SETS for a in ("--set", s)]
    assert main(["run", str(tmp_path / "log"), "-o", str(tmp_path / "traj.csv"), *args]) == 0
    printed = capsys.readouterr().out
    with open(tmp_path / "calibration_windows.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert "reference_speed" in table[0] and "wheel_speed" not in table[0]
    res = _quiet(dataclasses.replace(short, wheels=None), SHORT_SETS)
    want = res.windows.columns()  # type: ignore[attr-defined]
    assert [r["reason"] for r in table] == list(want["reason"])
    np.testing.assert_allclose([float(r["scale"]) for r in table], want["scale"], rtol=1e-9)
    n_ok = int(sum(r["accepted"] == "1" for r in table))
    assert n_ok >= 5 and f"{n_ok} of {len(table)} calibration windows accepted" in printed


def test_a_live_replay_feeds_the_reference_and_gives_the_batch_numbers(
    short: Log, tmp_path: Path
) -> None:
    from flowodom import read_trajectory
    from flowodom.config import for_log
    from flowodom.live import Pipeline, ReplaySource, TrajectoryFile

    cfg = for_log(short, None, SHORT_SETS)
    batch = _quiet(short, SHORT_SETS).trajectory  # type: ignore[attr-defined]
    out = tmp_path / "live.csv"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        Pipeline(ReplaySource(short, cfg), [TrajectoryFile(out, "csv", 0.5)], cfg).run()
    live = read_trajectory(out)
    assert np.all(live.extra["scale_source"][-100:] == scale.SRC_ONLINE)
    np.testing.assert_allclose(live.position, batch.position, rtol=0, atol=1e-9)
    # The trajectory file keeps the scale to 7 digits.
    np.testing.assert_allclose(live.extra["scale"], batch.extra["scale"], rtol=1e-6, atol=0)


def test_a_bad_reference_sample_is_refused_with_what_is_wrong() -> None:
    odo = Odometer({"online": {"source": "reference"}})
    with pytest.raises(InputError, match="non-finite value nan"):
        odo.add_reference(0.0, [math.nan, 0.0, 0.0])
    with pytest.raises(InputError, match="position_enu must be 3 numbers"):
        odo.add_reference(0.0, [1.0, 2.0])
    odo.add_reference(0.0, [1.0, 2.0, 3.0])
    with pytest.raises(InputError, match="duplicated in the reference stream"):
        odo.add_reference(0.0, [1.0, 2.0, 3.0])
    # Learning against the wheels, a reference sample is not the estimator's: checked, unused.
    odo = Odometer()
    with pytest.raises(InputError, match="is not finite"):
        odo.add_reference(0.0, [math.nan, 0.0, 0.0])
    odo.add_reference(5.0, [1.0, 2.0, 3.0])
    odo.add_reference(1.0, [1.0, 2.0, 3.0])
    assert odo.t_last == -math.inf


def test_windows_grow_for_the_reference_noise_unless_a_length_is_given(short: Log) -> None:
    """online.window_s unset: 3 s windows, grown 3 s at a time against a noisy reference (to
    60 s at most), so that none the reference covered is too short for its noise but where the
    fixes end; given, or with a noiseless reference, fixed windows of that length, most of
    them too short for this GPS at 3 s."""
    grown = _quiet(short, list(REF)).windows  # type: ignore[attr-defined]
    span = grown.column("t_end") - grown.column("t_start")
    periods = span / 3.0
    np.testing.assert_allclose(periods, np.round(periods), rtol=0, atol=1e-6)
    assert periods.max() > 1.5 and span.max() <= 60.0
    covered = np.array(grown.reasons) != "no reference"
    assert grown.accepted.sum() >= 5
    assert np.count_nonzero(np.array(grown.reasons)[covered] == REASONS[R_SHORT]) <= 1
    fixed = _quiet(short, [*REF, "online.window_s=3"]).windows  # type: ignore[attr-defined]
    np.testing.assert_allclose(fixed.column("t_end") - fixed.column("t_start"), 3.0, atol=1e-6)
    reasons = np.array(fixed.reasons)
    covered = reasons != "no reference"
    assert np.count_nonzero(reasons[covered] == REASONS[R_SHORT]) > covered.sum() // 2
    noiseless = _quiet(short, [*REF, "reference.sigma_xy_m=0"]).windows  # type: ignore[attr-defined]
    fixed0 = _quiet(short, [*REF, "reference.sigma_xy_m=0", "online.window_s=3"]).windows  # type: ignore[attr-defined]
    np.testing.assert_array_equal(noiseless.records, fixed0.records)


@pytest.mark.parametrize(
    ("window", "advice"),
    [
        ("nan", "windows grow to 60 s at most: set online.window_s longer"),
        ("6", "lengthen online.window_s, or leave it nan to size them from the noise"),
    ],
)
def test_windows_too_short_for_the_noise_are_warned_about_with_what_to_change(
    window: str, advice: str
) -> None:
    """Most windows the reference covered too short for its 1 m noise (28.3 m each): the
    warning says how far a window must go, and what to change, grown windows or given ones."""
    cfg = build_config(sets=[*REF, "reference.sigma_xy_m=1", f"online.window_s={window}"])
    prm = make_params(cfg, None, 100.0)
    st = np.zeros(S.SIZE)
    st[S.ONLINE_NREF], st[S.ONLINE_NSHORT] = 10.0, 6.0
    (warned,) = online.warnings(st, prm)
    assert "6 of 10 windows" in warned and "each needs 28.3 m of travel); " + advice in warned
    st[S.ONLINE_NSHORT] = 5.0
    assert online.warnings(st, prm) == ()
