"""A batch run in bounded memory (issue 28): its rows are handed on pass by pass into one
array per field, only the fields asked for are kept, and the numbers are the whole run's."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from flowodom import build_config, run
from flowodom import state as S
from flowodom.estimator import merge
from flowodom.evaluate.errors import READS
from flowodom.evaluate.metrics import EVALUATED, reads
from flowodom.trajectory import COV_COLUMNS, keeping
from test_evaluate_variants import biased_log

MB = 1e6


def test_a_run_keeps_the_fields_asked_for_with_the_whole_runs_numbers() -> None:
    log = biased_log()
    cfg = build_config(log.meta)
    whole = run(log, cfg).trajectory
    lean = run(log, cfg, fields=EVALUATED).trajectory
    assert len(lean) == len(whole) > 10_000
    for name in EVALUATED:
        np.testing.assert_array_equal(getattr(lean, name), getattr(whole, name))
    # The others are NaN and hold no memory: one element broadcast to the field's shape.
    for a in (lean.rpy, lean.speed, *lean.extra.values()):
        assert np.isnan(a).all() and a.strides[0] == 0 and not a.flags.writeable
    assert lean.rpy.shape == whole.rpy.shape and set(lean.extra) == set(whole.extra)
    # `keeping` makes the same of a whole trajectory.
    kept = keeping(whole, EVALUATED)
    assert kept.t is whole.t and kept.cov_upper is whole.cov_upper
    assert kept.rpy.strides == (0, 0) and np.isnan(kept.extra["scale"]).all()
    # Of the covariance, the entries an unaligned evaluation reads: 7 columns of the 21.
    entries = run(log, cfg, fields=reads("none")).trajectory
    columns = sorted(COV_COLUMNS.index(c) for c in READS)  # in COV_COLUMNS order
    np.testing.assert_array_equal(entries.cov_upper, whole.cov_upper[:, columns])
    assert entries.cov_kept == tuple(columns)
    np.testing.assert_array_equal(entries.cov_entry("yaw", "x"), whole.cov_entry("x", "yaw"))
    np.testing.assert_array_equal(keeping(whole, reads("none")).cov_upper, entries.cov_upper)
    with pytest.raises(ValueError, match="cov_x_z is not kept"):
        entries.cov_entry("x", "z")
    with pytest.raises(ValueError, match="unknown trajectory fields"):
        run(log, cfg, fields=("t", "cov_x_w"))


def test_a_runs_memory_is_what_it_keeps_and_one_pass_of_rows(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Passes of 1024 samples: the 120 s log's 12k rows in a dozen passes, as a long log's are.
    monkeypatch.setattr(merge, "PASS_SAMPLES", 1024)
    log = biased_log()
    cfg = build_config(log.meta)
    n = len(log.flow.t)
    run(log, cfg, fields=EVALUATED)  # the kernel loaded: its set-up is not counted
    for fields in (None, EVALUATED, reads("none")):
        tracemalloc.start()
        try:
            traj = run(log, cfg, fields=fields).trajectory
            kept, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        del traj
        columns = S.OUT_WIDTH if fields is None else 1 + 3 + 4 + (21 if fields == EVALUATED else 7)
        assert kept < 8 * columns * n + 0.5 * MB
        # Beside what it keeps: one pass's rows, the flow's payload table (4 columns) and
        # small change; the whole log's rows in one buffer were OUT_WIDTH columns more.
        assert peak - kept < 8 * (S.OUT_WIDTH * 1024 + 4 * n) + 0.5 * MB
