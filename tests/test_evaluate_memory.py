"""Evaluation of a long trajectory in bounded memory (issue 28): no (N, d, d) covariances or
full-size FFT temporaries beyond analytic bounds of the inputs' size (tracemalloc peaks), and
the same numbers as the whole-array formulas."""

from __future__ import annotations

import tracemalloc
import warnings
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from flowodom import quat
from flowodom.evaluate import errors
from flowodom.evaluate.associate import Associated
from flowodom.evaluate.errors import RefNoise, autocorrelation_time, error_series
from flowodom.rotations import wrap_angle

N = 300_000
MB = 1e6


def association(n: int) -> Associated:
    rng = np.random.default_rng(0)
    q = np.zeros((n, 4))
    q[:, 0] = np.cos(0.5 * rng.normal(size=n))
    q[:, 3] = np.sqrt(1.0 - q[:, 0] ** 2)
    cov = np.zeros((n, 21))
    cov[:, [0, 6, 11, 15, 18, 20]] = rng.uniform(1e-4, 1e-2, (n, 6))
    cov[:, 1] = 0.5e-4  # x-y
    pos = rng.normal(size=(n, 3))
    return Associated(np.arange(n) * 0.01, np.arange(n), pos, q, cov, np.ones(n), 0.9 * pos, q)


def test_error_series_holds_no_covariance_blocks_of_the_whole_series(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(errors, "BLOCK", 1 << 12)  # blocks of 32 kB a column
    a = association(N)
    noise = RefNoise(0.1, 0.1, 0.01)
    tracemalloc.start()
    try:
        s = error_series(a, noise)
        kept, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # What it returns (errors, sigmas, NEES, yaws: 15 floats a row) and blocks: the whole
    # position error, the track's cosine and sine, the variances and the (N, 3, 3) blocks
    # were 13 floats a row more, and 27 before the NEES went in blocks.
    assert kept < 16 * 8 * N
    assert peak - kept < 2 * MB < 8 * N
    # The same numbers as the whole-array formulas, row for row.
    e = a.est_pos - a.ref_pos
    yaw = quat.yaw(a.ref_quat)
    c, s_ = np.cos(yaw), np.sin(yaw)
    p = {m: a.est_cov_upper[:, m] for m in (0, 1, 6, 11, 20)}  # xx, xy, yy, zz, yaw yaw
    r2 = noise.xy**2
    want = {
        "east": (e[:, 0], p[0] + r2),
        "north": (e[:, 1], p[6] + r2),
        "up": (e[:, 2], p[11] + noise.z**2),
        "along": (
            c * e[:, 0] + s_ * e[:, 1],
            c * c * p[0] + 2 * c * s_ * p[1] + s_ * s_ * p[6] + r2,
        ),
        "cross": (
            -s_ * e[:, 0] + c * e[:, 1],
            s_ * s_ * p[0] - 2 * c * s_ * p[1] + c * c * p[6] + r2,
        ),
        "heading": (wrap_angle(quat.yaw(a.est_quat) - yaw), p[20] + noise.yaw**2),
    }
    assert list(s.error) == list(s.sigma) == list(want)
    for k, (err, var) in want.items():
        np.testing.assert_array_equal(s.error[k], err)
        np.testing.assert_array_equal(s.sigma[k], np.sqrt(np.maximum(var, 0.0)))
    # Without a reference attitude: no heading, the track is the estimate's own.
    no_att = error_series(replace(a, ref_quat=None), noise)
    est = quat.yaw(a.est_quat)
    assert list(no_att.error) == list(want)[:5] and no_att.nees_dof == 2
    np.testing.assert_array_equal(
        no_att.error["along"], np.cos(est) * e[:, 0] + np.sin(est) * e[:, 1]
    )
    # The NEES of the blocks is the whole series' solve.
    cov = a.est_cov_block((0, 1, 5))
    cov[:, 0, 0] += noise.xy**2
    cov[:, 1, 1] += noise.xy**2
    cov[:, 2, 2] += noise.yaw**2
    e = np.column_stack([s.error["east"], s.error["north"], s.error["heading"]])
    want = np.einsum("ij,ij->i", e, np.linalg.solve(cov, e[:, :, None])[:, :, 0])
    np.testing.assert_array_equal(s.nees, want)


def whole_array_tau(x: np.ndarray, c: float = 5.0) -> float:
    """Sokal's automatic window from the autocorrelation of the whole zero-padded series."""
    n = len(x)
    y = x - x.mean()
    size = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(y, size)
    acf = np.fft.irfft(f * np.conj(f), size)[:n]
    taus = 2.0 * np.cumsum(acf / acf[0]) - 1.0
    window = np.flatnonzero(np.arange(n) >= c * taus)
    return float(max(taus[int(window[0]) if window.size else n - 1], 1.0))


def test_autocorrelation_time_is_the_whole_array_formula_in_less_memory() -> None:
    rng = np.random.default_rng(1)
    walk = np.cumsum(rng.normal(size=N))
    # Up to a block: the whole zero-padded series' transform itself, the same numbers.
    n = errors.ACF_BLOCK
    for x in (
        walk[:n],
        rng.normal(size=n),
        rng.chisquare(3, 5000),
        np.cumsum(rng.normal(size=70001)),
    ):
        assert autocorrelation_time(x) == whole_array_tau(x)
    # Longer: block against block, the same sums within rounding, and tau with them.
    for x in (walk, rng.normal(size=N), np.cumsum(rng.normal(size=3 * n + 17))):
        y = x - x.mean()
        size = 1 << (2 * len(y) - 1).bit_length()
        f = np.fft.rfft(y, size)
        whole = np.fft.irfft(f * np.conj(f), size)[: len(y)]
        assert np.max(np.abs(errors.lagged_products(y) - whole)) < 2e-15 * whole[0]
        assert autocorrelation_time(x) == pytest.approx(whole_array_tau(x), rel=1e-12)


def test_autocorrelation_time_in_blocks_holds_no_transform_of_the_whole_series(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    walk = np.cumsum(np.random.default_rng(1).normal(size=N))
    b = 1 << 14
    peaks = []
    for block in (N, b):  # the whole series' transform, then 19 blocks
        monkeypatch.setattr(errors, "ACF_BLOCK", block)
        tracemalloc.start()
        try:
            autocorrelation_time(walk)
            peaks.append(tracemalloc.get_traced_memory()[1])
        finally:
            tracemalloc.stop()
    # In blocks: the series less its mean and its lags (2 floats a sample), the blocks' spectra
    # (2 more) and a few transforms of two blocks. The whole zero-padded transform and its
    # inverse took twice the padded size (2^20) more, and pocketfft's buffers beside.
    assert peaks[1] < 8 * (4 * N + 12 * b)
    assert peaks[0] > 8 * 2 * (1 << 20) > peaks[1]


def test_the_blocks_lagged_products_are_the_direct_sums(monkeypatch: pytest.MonkeyPatch) -> None:
    # Blocks of 64 samples: lags across one, two and many blocks, a last block part-filled.
    monkeypatch.setattr(errors, "ACF_BLOCK", 64)
    rng = np.random.default_rng(5)
    for n in (65, 128, 129, 1000):
        y = rng.normal(size=n) + np.linspace(0.0, 3.0, n)
        direct = np.correlate(y, y, "full")[n - 1 :]
        np.testing.assert_allclose(
            errors.lagged_products(y), direct, rtol=0, atol=1e-12 * direct[0]
        )


def _track(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.005, 0.015, n))
    pos = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    q = rng.normal(size=(n, 4))
    return t, pos, q / np.linalg.norm(q, axis=1, keepdims=True)


def test_the_blocked_steps_are_the_whole_array_formulas() -> None:
    from flowodom import quat
    from flowodom.evaluate.drift import BLOCK, distance_travelled
    from flowodom.evaluate.metrics import jump_measure, position_noise, savgol2
    from flowodom.robust import MAD_TO_SIGMA

    n = 3 * BLOCK + 17
    t, pos, q = _track(n)
    w = ((t[1:-1] - t[:-2]) / (t[2:] - t[:-2]))[:, None]
    mid = (1.0 - w) * pos[:-2] + w * pos[2:]
    jumps = np.concatenate([[0.0], np.linalg.norm(pos[1:-1] - mid, axis=1), [0.0]])
    np.testing.assert_array_equal(jump_measure(t, pos), jumps)
    steps = np.einsum("ij,ij->i", np.diff(pos, axis=0), quat.forward(q)[:-1])
    np.testing.assert_array_equal(
        distance_travelled(pos, q), np.concatenate([[0.0], np.cumsum(steps)])
    )
    d2 = pos[2:] - 2.0 * pos[1:-1] + pos[:-2]
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    assert position_noise(pos) == float(np.max(MAD_TO_SIGMA * mad) / np.sqrt(6.0))
    from scipy.signal import savgol_filter

    np.testing.assert_allclose(
        savgol2(pos, 31), savgol_filter(pos, 31, 2, axis=0, mode="interp"), atol=1e-9
    )


def test_association_interpolates_block_by_block_as_over_the_whole() -> None:
    from flowodom import quat
    from flowodom.evaluate.associate import BLOCK, associate
    from flowodom.log import ReferenceStream
    from flowodom.trajectory import Trajectory

    n = 3 * BLOCK + 5
    t, pos, q = _track(n)
    tr, ref_pos, ref_q = t[::3] + 0.001, pos[::3] * 1.01, q[::3]
    ref = ReferenceStream(tr, ref_pos, ref_q)
    traj = Trajectory(t, pos, q, np.zeros((n, 3)), np.zeros(n), np.zeros((n, 21)))
    tracemalloc.start()
    try:
        a = associate(traj, ref, max_gap_s=1.0)
        kept, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    m = len(a)
    # The rows' positions, attitudes and indices kept (8 floats a row); the search's indices,
    # gaps and mask, the reference's normalised attitudes (10 a row) and blocks besides: the
    # whole-length interpolation and slerp took 30 more.
    assert kept < 8 * 8 * m + 1 * MB
    assert peak - kept < 8 * 10 * n + 10 * MB
    j = np.searchsorted(tr, a.t, side="right")
    w = (a.t - tr[j - 1]) / (tr[j] - tr[j - 1])
    np.testing.assert_array_equal(
        a.ref_pos, (1.0 - w[:, None]) * ref_pos[j - 1] + w[:, None] * ref_pos[j]
    )
    qn = ref_q / np.linalg.norm(ref_q, axis=1, keepdims=True)
    np.testing.assert_array_equal(a.ref_quat, quat.slerp(qn[j - 1], qn[j], w))


def _run_and_reference(n: int) -> tuple[object, object]:
    from flowodom.log import ReferenceStream
    from flowodom.trajectory import Trajectory

    rng = np.random.default_rng(4)
    t = np.arange(n) * 0.01
    yaw = np.cumsum(rng.normal(0.0, 0.01, n))
    pos = np.column_stack([np.cumsum(np.cos(yaw)), np.cumsum(np.sin(yaw)), np.zeros(n)]) * 0.01
    q = np.column_stack([np.cos(yaw / 2), np.zeros(n), np.zeros(n), np.sin(yaw / 2)])
    cov = np.zeros((n, 21))
    grow = np.linspace(1e-4, 1e-1, n)
    cov[:, [0, 6, 11, 15, 18, 20]] = grow[:, None] * [1.0, 1.0, 1.0, 1e-3, 1e-3, 1e-2]
    est = pos + np.cumsum(rng.normal(0.0, 1e-3, (n, 3)), axis=0)
    traj = Trajectory(t, est, q, np.zeros((n, 3)), np.ones(n), cov)
    ref = ReferenceStream(t[::5], pos[::5], q[::5])
    return traj, ref


def test_an_evaluation_keeping_thinned_series_has_the_same_metrics_in_less_memory() -> None:
    from flowodom.config import build_config
    from flowodom.evaluate.metrics import evaluate

    traj, ref = _run_and_reference(N)
    lengths: list[int] = []

    def series(x: np.ndarray) -> np.ndarray:
        lengths.append(len(x))
        return x[::1000].copy()

    for align in ("none", "yaw"):
        cfg = build_config(sets=[f"evaluate.align={align}"])
        kept, peaks = [], []
        for hook in (None, series):
            tracemalloc.start()
            try:
                ev = evaluate(traj, ref, cfg, series=hook)
                kept.append(tracemalloc.get_traced_memory()[0])
                peaks.append(tracemalloc.get_traced_memory()[1])
            finally:
                tracemalloc.stop()
            if hook is None:
                whole, errs = ev.result.to_json(), ev.errors
            else:
                assert ev.result.to_json() == whole
                assert set(lengths) == {len(ev.assoc)} and len(lengths) == 2 * 6 + 4
                # What is kept is the hook's of each whole series.
                for k in errs.error:
                    np.testing.assert_array_equal(ev.errors.error[k], errs.error[k][::1000])
                    np.testing.assert_array_equal(ev.errors.sigma[k], errs.sigma[k][::1000])
                for a, b in ((ev.errors.nees, errs.nees), (ev.errors.t, errs.t)):
                    np.testing.assert_array_equal(a, b[::1000])
                lengths.clear()
            del ev
        # The series (15 floats a row) are not held past their sums (one component's at a
        # time), through the NEES's transform and what follows, and in the Evaluation; the
        # peak is no higher.
        assert kept[1] < kept[0] - 8 * 14 * N
        assert peaks[1] < peaks[0] + 1 * MB


def test_an_unaligned_evaluation_reads_only_the_covariance_entries_it_keeps() -> None:
    from flowodom.config import build_config
    from flowodom.evaluate.errors import READS
    from flowodom.evaluate.metrics import evaluate, reads
    from flowodom.trajectory import COV_COLUMNS, keeping

    traj, ref = _run_and_reference(20_000)
    # Cross terms of x, y and yaw, so that the NEES reads them.
    for pair, scale in (("cov_x_y", 0.3), ("cov_x_yaw", 0.02), ("cov_y_yaw", -0.02)):
        a, b = pair[4:].split("_")
        traj.cov_upper[:, COV_COLUMNS.index(pair)] = scale * np.sqrt(
            traj.cov_entry(a, a) * traj.cov_entry(b, b)
        )
    lean = keeping(traj, reads("none"))
    assert lean.cov_upper.shape == (len(traj), len(READS)) == (len(traj), 7)
    for name in READS:
        a, b = name[4:].split("_")
        np.testing.assert_array_equal(lean.cov_entry(a, b), traj.cov_entry(a, b))
    whole = evaluate(traj, ref, build_config())
    kept = evaluate(lean, ref, build_config())
    assert kept.result.to_json() == whole.result.to_json()
    np.testing.assert_array_equal(kept.errors.nees, whole.errors.nees)
    for k in whole.errors.sigma:
        np.testing.assert_array_equal(kept.errors.sigma[k], whole.errors.sigma[k])
    # An alignment rotates the whole covariance: it says what is missing, and reads() keeps it.
    with pytest.raises(ValueError, match="whole covariance is needed, without cov_x_z"):
        evaluate(lean, ref, build_config(sets=["evaluate.align=yaw"]))
    assert keeping(traj, reads("yaw")).cov_upper is traj.cov_upper


def whole_neighbour_offsets(t: np.ndarray, pos: np.ndarray, q: np.ndarray) -> tuple[Any, Any]:
    """The glitch search's offsets over the whole series at once (before its blocks)."""
    from flowodom.evaluate.glitches import _pairs

    n = len(t)
    h = min(_pairs(t), (n - 1) // 2)
    off_p, off_q = np.full((n, h), np.nan), np.full((n, h), np.nan)
    qn = q / np.linalg.norm(q, axis=1, keepdims=True)
    for k in range(1, h + 1):
        lo, mid, hi = slice(0, n - 2 * k), slice(k, n - k), slice(2 * k, n)
        w = ((t[mid] - t[lo]) / np.maximum(t[hi] - t[lo], 1e-12))[:, None]
        d = pos[mid] - ((1.0 - w) * pos[lo] + w * pos[hi])
        off_p[mid, k - 1] = np.sqrt(np.einsum("ij,ij->i", d, d))
        a, b = qn[lo], qn[hi]
        b = b * np.sign(np.einsum("ij,ij->i", a, b) + 1e-300)[:, None]
        m = (1.0 - w) * a + w * b
        c = np.abs(np.einsum("ij,ij->i", m, qn[mid]))
        c /= np.maximum(np.sqrt(np.einsum("ij,ij->i", m, m)), 1e-12)
        off_q[mid, k - 1] = 2.0 * np.arccos(np.minimum(c, 1.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the first and last row: no pair
        return np.nanmedian(off_p, axis=1), np.nanmedian(off_q, axis=1)


def test_the_glitch_search_in_blocks_is_the_whole_arrays_search(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from flowodom.evaluate import glitches

    t, pos, q = _track(20_003)
    q[::97] *= 1.5  # not all unit
    want = whole_neighbour_offsets(t, pos, q)
    monkeypatch.setattr(glitches, "ROWS", 1000)  # 21 blocks, the last part-filled
    got = glitches.neighbour_offsets(t, pos, q)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)
    # The two medians returned and one block's (rows, pairs) tables, their medians' copies and
    # the pairs' interpolations: the whole series' two tables alone were 2 x pairs a sample.
    t, pos, q = _track(100_003)
    tracemalloc.start()
    try:
        glitches.neighbour_offsets(t, pos, q)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    h = glitches._pairs(t)
    assert peak < 8 * (2 * len(t) + 20 * h * 1000) < 8 * 2 * h * len(t)
