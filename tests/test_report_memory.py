"""The report in bounded memory (issue 28): a variant's row is evaluated on its whole
trajectory, only the rows the figures draw are kept of it, and the figures are the same."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flowodom import build_config, run
from flowodom import report as report_module
from flowodom.evaluate import variants as var
from flowodom.report import figures
from flowodom.trajectory import Trajectory
from test_evaluate_variants import biased_log


def _trajectory(n: int) -> Trajectory:
    rng = np.random.default_rng(1)
    t = np.arange(n) * 0.01
    pos = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    return Trajectory(
        t, pos, q, np.zeros((n, 3)), rng.normal(size=n), rng.normal(size=(n, 21)),
        {"height": rng.normal(size=n)},
    )  # fmt: skip


@pytest.mark.parametrize("n", [3, 2 * figures.MAX_POINTS - 1, 123_457, 10 * figures.MAX_POINTS])
def test_thinned_trajectory_is_bounded_and_draws_the_same_points(n: int) -> None:
    full = _trajectory(n)
    thin = figures.thin_trajectory(full)
    assert len(thin) < 2 * figures.MAX_POINTS
    assert len(thin) == min(n, -(-n // max(1, n // figures.MAX_POINTS)))
    # What the figures take of it (the tracks, the heights) is what they took of the whole.
    for a, b in zip(figures._xy(thin), figures._xy(full), strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(
        figures._thin(thin.t, thin.position[:, 2]),
        figures._thin(full.t, full.position[:, 2]),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(
        thin.extra["height"], full.extra["height"][:: max(1, n // figures.MAX_POINTS)]
    )
    assert thin.cov_upper.shape == (len(thin), 21)


def test_thinned_series_are_copies_not_views_of_the_whole() -> None:
    x = np.arange(50 * figures.MAX_POINTS, dtype=np.float64)
    (thin,) = figures._thin(x)
    assert thin.base is None and len(thin) == figures.MAX_POINTS
    t, peaks = figures._peaks(x, x)
    assert t.base is None and peaks.base is None


def test_report_keeps_thinned_variants_and_their_rows_from_the_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from flowodom.plots import render

    monkeypatch.setattr(render, "png", lambda fig: b"\x89PNG\r\n\x1a\n")
    monkeypatch.setattr(figures, "MAX_POINTS", 100)  # the 120 s log's 12k poses are thinned
    seen: dict[str, Any] = {}
    drawn = report_module.variant_figures

    def variant_figures(full: Any, against: Any, runs: Any, *rest: Any) -> Any:
        seen["runs"] = runs
        return drawn(full, against, runs, *rest)

    def render_html(title: str, words: Any, prov: Any, summaries: Any, rows: Any, *a: Any) -> str:
        seen["rows"] = rows
        return "<html></html>"

    monkeypatch.setattr(report_module, "variant_figures", variant_figures)
    monkeypatch.setattr(report_module, "render_html", render_html)
    log = biased_log()
    cfg = build_config(log.meta)
    traj = run(log, cfg).trajectory
    report_module.write_report(log, traj, cfg, tmp_path / "r.html")
    whole, _ = var.run_variants(log, cfg, figures.FIGURE_VARIANTS)
    kept = seen["runs"]
    assert [r.variant.name for r in kept] == [r.variant.name for r in whole]
    assert len(kept) >= 2
    for k, w in zip(kept, whole, strict=True):
        assert len(w.trajectory) > 10_000 and len(k.trajectory) < 200
        np.testing.assert_array_equal(
            k.trajectory.position, w.trajectory.position[:: len(w.trajectory) // 100]
        )
    # The rows are those of the whole trajectories, number for number.
    full = var.VariantRun(var.Variant("full", "every method as configured", {}), traj)
    assert seen["rows"] == var.table([full, *whole], log.reference, cfg)


def test_run_report_lets_the_full_trajectory_go_before_the_variants_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """While the variants run, no trajectory as long as the full run's is alive but the
    variant's own; the page is the one `write_report` makes of the same run."""
    import gc

    from flowodom.plots import render

    monkeypatch.setattr(render, "png", lambda fig: b"\x89PNG\r\n\x1a\n")
    monkeypatch.setattr(figures, "MAX_POINTS", 100)
    log = biased_log()
    cfg = build_config(log.meta)
    n = len(log.flow.t)
    alive: list[int] = []
    run_variants = var.run_variants

    def counted(*a: Any, **kw: Any) -> Any:
        gc.collect()
        alive.append(sum(isinstance(o, Trajectory) and len(o) > n // 2 for o in gc.get_objects()))
        return run_variants(*a, **kw)

    monkeypatch.setattr(var, "run_variants", counted)
    result = report_module.run_report(log, cfg, tmp_path / "a.html")
    assert alive == [0]
    assert 10 < len(result.trajectory) < 200  # thinned, as the figures draw it
    whole = run(log, cfg)
    report_module.write_report(
        log, whole.trajectory, whole.config, tmp_path / "b.html", warnings=whole.warnings
    )
    assert alive == [0, 1]  # write_report's caller holds its trajectory
    a, b = (
        re.sub(r"\d\d:\d\d:\d\d UTC", "", (tmp_path / f).read_text()) for f in ("a.html", "b.html")
    )
    assert a == b  # but for the time each was made
