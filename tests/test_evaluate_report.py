"""Figures (checked on the data they plot), the HTML report, and the evaluate/compare/report
commands."""

from __future__ import annotations

import base64
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from flowodom import build_config, plots, run
from flowodom.cli import main
from flowodom.evaluate import evaluate
from flowodom.evaluate.metrics import jump_measure
from flowodom.io import write_log_dir, write_trajectory
from flowodom.report import write_report
from test_evaluate import random_walk_case
from test_evaluate_variants import biased_log


def test_overhead_and_altitude_plot_the_given_tracks() -> None:
    t = np.linspace(0, 10, 50)
    a, b = (t, np.sin(t)), (t, np.cos(t))
    fig = plots.overhead({"one": a, "two": b}, reference=(t, t * 0.0), reference_label="truth")
    ax = fig.axes[0]
    by = {ln.get_label(): ln for ln in ax.lines}
    assert {"truth", "one", "two", "start", "end"} <= set(by)
    np.testing.assert_array_equal(by["one"].get_xydata(), np.column_stack(a))
    np.testing.assert_array_equal(by["two"].get_xydata(), np.column_stack(b))
    # Start and end marked in the track's colour.
    np.testing.assert_array_equal(by["start"].get_xydata(), [[a[0][0], a[1][0]]])
    np.testing.assert_array_equal(by["end"].get_xydata(), [[a[0][-1], a[1][-1]]])
    assert by["start"].get_color() == by["one"].get_color() != by["two"].get_color()
    zoom = plots.overhead({"one": a}, reference=(t, t * 0.0), zoom_end_m=2.0).axes[0]
    assert zoom.get_xlim() == pytest.approx((8.0, 12.0))
    alt = plots.altitude({"one": (t, 2 * t)}, (t, t)).axes[0]
    np.testing.assert_array_equal(alt.lines[1].get_ydata(), 2 * t)


def test_overhead_grid_draws_one_panel_per_track_on_equal_shared_axes() -> None:
    t = np.linspace(0, 10, 50)
    tracks = {f"v{i}": (t, np.sin(t) + i) for i in range(5)}
    fig = plots.overhead_grid(tracks, (t, 0 * t), reference_label="reference")
    shown = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in shown] == list(tracks)
    for ax, (x, y) in zip(shown, tracks.values(), strict=True):
        lines = {ln.get_label(): ln for ln in ax.lines}
        np.testing.assert_array_equal(lines[ax.get_title()].get_ydata(), y)
        assert ax.get_xlim() == shown[0].get_xlim() and ax.get_ylim() == shown[0].get_ylim()
        assert ax.get_aspect() == 1.0
        lo, hi = ax.get_xlim()
        assert lo <= x.min() and hi >= x.max()


def test_error_figure_plots_the_error_and_three_sigma() -> None:
    t = np.arange(100.0)
    e = np.sin(t)
    s = 0.1 + 0.01 * t
    ax = plots.error_with_bounds(t, e, s, "heading", "deg", 57.0).axes[0]
    np.testing.assert_allclose(ax.lines[0].get_ydata(), 57.0 * e)
    np.testing.assert_allclose(ax.lines[1].get_ydata(), 3 * 57.0 * s)
    np.testing.assert_allclose(ax.lines[2].get_ydata(), -3 * 57.0 * s)
    inside = np.mean(np.abs(e) <= 3 * s)
    assert f"{inside:.1%}" in ax.get_title()


def test_drift_figure_plots_the_fit_and_rms() -> None:
    from flowodom.evaluate.drift import drift

    d = drift(random_walk_case(1.2, 2.5, hours=2.0, seed=1, rate=1.0))
    fig = plots.drift(d)
    dist, head = fig.axes
    rms = [ln for ln in dist.lines if ln.get_label() == "RMS"][0]
    np.testing.assert_allclose(rms.get_xdata(), d.distance.windows_s / 60.0)
    np.testing.assert_allclose(rms.get_ydata(), d.distance.rms)
    fit = [ln for ln in head.lines if ln.get_label() == "fit"][0]
    np.testing.assert_allclose(
        fit.get_ydata(), d.heading.model(fit.get_xdata() * 60.0) * math.degrees(1.0)
    )
    rate = d.heading.rate * 60.0 * math.degrees(1.0)
    assert f"{rate:.3g}" in head.get_title()


def test_jump_figure_plots_the_jump_measure() -> None:
    t = np.arange(0.0, 5.0, 0.1)
    pos = np.column_stack([t, 0 * t, 0 * t])
    pos[25:, 0] += 1.0
    j = jump_measure(t, pos)
    ax = plots.jumps({"ref": (t, j)}).axes[0]
    assert ax.get_yscale() == "log"
    np.testing.assert_allclose(ax.lines[0].get_ydata(), np.maximum(j, 1e-6))


def figure_ids(page: str) -> dict[str, bytes]:
    found = re.findall(
        r"<figure id='([^']+)'><img alt='[^']+' src='data:image/png;base64,([^']+)'", page
    )
    return {k: base64.b64decode(v) for k, v in found}


def test_report_contains_every_figure_the_data_allow(tmp_path: Path) -> None:
    log = biased_log()
    cfg = build_config(log.meta)
    result = run(log, cfg)
    traj = result.trajectory
    path = write_report(log, result, tmp_path / "r.html", truth=log.reference)
    page = path.read_text()
    figs = figure_ids(page)
    expected = {
        "fig3-drift",
        "fig4-yaw",
        "fig6-overhead",
        "fig7-altitude",
        "fig8-jumps",
        "fig13-east",
        "fig14-north",
        "fig15-heading",
        "error-up",
        "error-along",
        "error-cross",
        "nees",
        "sensor-flow",
        "sensor-range",
        "sensor-accel",
        "sensor-roll-pitch",
        "sensor-speed",
        "sensor-scale",
    }
    assert expected <= set(figs)
    assert all(png.startswith(b"\x89PNG\r\n\x1a\n") for png in figs.values())
    assert "[reference]" in page and "use_attitude" in page  # the configuration used
    assert "against truth" in page and "against reference" in page
    assert "ins-attitude" in page  # the variants table
    ev = evaluate(traj, log.reference, cfg)
    assert f"{ev.metrics['final_position_error_m']:.3f}" in page


def test_evaluate_command_writes_metrics_and_prints_a_table(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = biased_log()
    traj = run(log, build_config(log.meta)).trajectory
    write_trajectory(traj, tmp_path / "traj.csv")
    write_log_dir(log, tmp_path / "log")
    assert (
        main(
            [
                "evaluate",
                str(tmp_path / "traj.csv"),
                "--reference",
                str(tmp_path / "log"),
                "-o",
                str(tmp_path / "out"),
                "--align",
                "yaw",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "drift heading (deg/sqrt h)" in out and "alignment" in out and "yaw (" in out
    ate = next(line for line in out.splitlines() if line.startswith("ATE (m)"))
    assert all(k in ate for k in ("rmse", "mean", "median", "std", "min", "max"))
    # The NEES in words, with what it means for the covariance.
    nees = next(line for line in out.splitlines() if line.startswith("mean NEES"))
    assert any(f"{w} [" in nees for w in ("below", "inside", "above")) and "covariance" in nees
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["alignment"]["method"] == "yaw"
    assert m["poses"] == len(traj)


def test_evaluate_command_bad_reference_is_one_line_and_no_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = biased_log()
    write_trajectory(run(log, build_config(log.meta)).trajectory, tmp_path / "traj.csv")
    (tmp_path / "ref.csv").write_text("t,x,y,z\n0,0,0,0\n1,abc,0,0\n")
    code = main(
        [
            "evaluate",
            str(tmp_path / "traj.csv"),
            "--reference",
            str(tmp_path / "ref.csv"),
            "-o",
            str(tmp_path / "out"),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert "ref.csv" in err and "row 3" in err and "'x'" in err
    assert not (tmp_path / "out" / "metrics.json").exists()


def test_compare_and_report_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = biased_log()
    write_log_dir(log, tmp_path / "log")
    assert main(["compare", str(tmp_path / "log"), "-o", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "full" in out and "ins-attitude" in out
    rows = json.loads((tmp_path / "compare.json").read_text())
    by = {r["variant"]: r for r in rows}
    # The reference attitude removes the gyro's heading error; the integrated run keeps it.
    assert by["ins-attitude"]["final_position_error_m"] < 0.1 * by["full"]["final_position_error_m"]
    assert (tmp_path / "compare.png").read_bytes().startswith(b"\x89PNG")
    assert main(["report", str(tmp_path / "log"), "-o", str(tmp_path / "report.html")]) == 0
    page = (tmp_path / "report.html").read_text()
    assert {"fig6-overhead", "fig13-east"} <= set(figure_ids(page))


def test_report_without_reference_shows_the_paths(tmp_path: Path) -> None:
    import dataclasses

    log = dataclasses.replace(biased_log(), reference=None)
    cfg = build_config(log.meta)
    page = write_report(log, run(log, cfg), tmp_path / "r.html").read_text()
    figs = set(figure_ids(page))
    assert {"fig6-overhead", "fig7-altitude"} <= figs
    assert not figs & {"fig3-drift", "fig13-east", "fig8-jumps"}
    assert "Accuracy and consistency" not in page


def test_report_shows_the_manual_calibration_when_configured(tmp_path: Path) -> None:
    from flowodom.calibration import Calibration, fit_curve, write_calibration

    h = np.array([0.2, 0.3, 0.4, 0.5, 0.6])
    curve = fit_curve(h, 1.0 + 0.1 * h + 0.2 * h * h)
    write_calibration(tmp_path / "cal.toml", Calibration({"day": curve}))
    log = biased_log()
    cfg = build_config(log.meta, sets=[f'speed.calibration="{tmp_path / "cal.toml"}"'])
    page = write_report(log, run(log, cfg), tmp_path / "r.html").read_text()
    assert "fig9-calibration" in figure_ids(page)
    fig = plots.calibration({"day": curve})
    points = fig.axes[0].lines[0]
    np.testing.assert_allclose(points.get_xdata(), h)
    np.testing.assert_allclose(points.get_ydata(), 1.0 + 0.1 * h + 0.2 * h * h)
