"""Figures (checked on the data they plot), the HTML report, and the evaluate/compare/report
commands."""

from __future__ import annotations

import base64
import html
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flowodom import __version__, build_config, plots, run
from flowodom.cli import main
from flowodom.evaluate import evaluate, sig
from flowodom.evaluate.metrics import jump_measure
from flowodom.io import write_log_dir, write_trajectory
from flowodom.io.tables import write_table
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


def test_the_altitude_legend_leaves_a_take_off_visible() -> None:
    """A flight that climbs from 0 to 1 m over its first 3 s and hovers: no plotted point of
    either line lies under the legend (in the upper left, dozens of them did)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    t = np.linspace(0.0, 42.0, 400)
    up = np.clip(t / 3.0, 0.0, 1.0)
    fig = plots.altitude({"flowodom": (t, up + 0.02)}, (t, up))
    ax = fig.axes[0]
    FigureCanvasAgg(fig).draw()  # the layout and the legend's place are made by a draw
    box = ax.get_legend().get_window_extent()
    for line in ax.lines:
        xy = ax.transData.transform(line.get_xydata())
        inside = (
            (xy[:, 0] >= box.x0)
            & (xy[:, 0] <= box.x1)
            & (xy[:, 1] >= box.y0)
            & (xy[:, 1] <= box.y1)
        )
        assert not inside.any(), line.get_label()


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


# The tests of one report page share it: on one xdist worker (make test: --dist loadgroup).
REPORT_PAGE = pytest.mark.xdist_group("report-page")


@pytest.fixture(scope="module")
def cli_report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`flowodom report` of the biased circle with its reference as truth.csv too (as the
    simulator writes it), made once for the tests of its page."""
    d = tmp_path_factory.mktemp("report")
    log = biased_log()
    write_log_dir(log, d / "log")
    ref = log.reference
    truth = dict(zip("txyz", [ref.t, *ref.position.T], strict=True))
    write_table(d / "log" / "truth.csv", {**truth, **dict(zip(QUAT, ref.quat.T, strict=True))})
    assert main(["report", str(d / "log"), "-o", str(d / "report.html")]) == 0
    return d / "report.html"


@REPORT_PAGE
def test_report_contains_every_figure_the_data_allow(cli_report: Path) -> None:
    page = cli_report.read_text()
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
    log = biased_log()
    cfg = build_config(log.meta)
    ev = evaluate(run(log, cfg).trajectory, log.reference, cfg)
    assert f"<td>{sig(ev.result.to_json()['final_position_error_m'])} (" in page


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
    out, err = capsys.readouterr()
    assert "full" in out and "ins-attitude" in out
    rows = json.loads((tmp_path / "compare.json").read_text())
    by = {r["variant"]: r for r in rows}
    # The reference attitude removes the gyro's heading error; the integrated run keeps it.
    assert by["ins-attitude"]["final_position_error_m"] < 0.1 * by["full"]["final_position_error_m"]
    assert (tmp_path / "compare.png").read_bytes().startswith(b"\x89PNG")
    # Every variant not run says why, once.
    assert err.count("variant not run: wheels: the log has no wheel odometry") == 1
    assert "variant not run: scale-manual: no calibration file" in err
    assert "wheels" not in by


@REPORT_PAGE
def test_report_command_gives_the_verdict_warnings_and_provenance(cli_report: Path) -> None:
    page = cli_report.read_text()
    verdict = page[page.index("<h2>Verdict</h2>") : page.index("<h2>Provenance</h2>")]
    # The truth leads the verdict when there is one.
    assert "Against the simulator&#x27;s truth: distance travelled" in verdict
    assert any(f"is {w} its 95 % bounds" in verdict for w in ("below", "inside", "above"))
    log = biased_log()
    warnings = run(log, build_config(log.meta)).warnings
    for w in warnings:
        assert f"Warning: {html.escape(w)}" in verdict
    assert warnings or "The run gave no warnings." in verdict
    prov = page[page.index("<h2>Provenance</h2>") : page.index("<h2>Accuracy")]
    assert f"<dt>flowodom</dt><dd>{__version__}</dd>" in prov
    assert "flowodom report " in prov and "sha256 " in prov and "UTC" in prov
    assert re.search(r"imu stream</dt><dd>[^<]*imu.csv: \d+ samples, [\d.]+ Hz", prov)
    # Captions only of what is there: no wheels in this log.
    assert "wheel odometry against" not in page


QUAT = ("qw", "qx", "qy", "qz")
BROWSER = next((b for b in ("chromium", "chromium-browser") if shutil.which(b)), None)

# Run in the page once it has loaded: the images that did not decode and how much wider than
# the window the page is; the answer goes into the title, which --dump-dom prints.
CHECK = """<script>window.addEventListener('load', () => {
  const imgs = [...document.images];
  const broken = imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.alt);
  const over = document.documentElement.scrollWidth - window.innerWidth;
  document.title = 'CHECK' + JSON.stringify({images: imgs.length, broken, over}) + 'END';
});</script>"""


@REPORT_PAGE
@pytest.mark.skipif(BROWSER is None, reason="no Chromium installed (apt-get install chromium)")
def test_report_loads_every_image_and_fits_the_window(cli_report: Path, tmp_path: Path) -> None:
    page = cli_report.read_text()
    checked = tmp_path / "checked.html"
    checked.write_text(page.replace("</body>", CHECK + "</body>"))
    for width in (1280, 700):
        args = [
            str(BROWSER),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            f"--user-data-dir={tmp_path / f'profile-{width}'}",
            f"--window-size={width},900",
            "--virtual-time-budget=10000",
            "--dump-dom",
            checked.as_uri(),
        ]
        dom = subprocess.run(args, capture_output=True, text=True, timeout=120).stdout
        found = re.search(r"CHECK(.*?)END", dom)
        assert found, f"the check did not run: {dom[:300]!r}"
        result = json.loads(html.unescape(found.group(1)))
        assert result["images"] == page.count("<figure ") > 10
        assert result["broken"] == []
        assert result["over"] <= 0, f"the page is {result['over']} px wider than {width} px"


@pytest.fixture
def undrawn(monkeypatch: pytest.MonkeyPatch) -> None:
    """Figures built but not rasterised: for tests of which figures a report has (drawing
    them is most of a report's time)."""
    from flowodom.plots import render

    monkeypatch.setattr(render, "png", lambda fig: b"\x89PNG\r\n\x1a\n")


def test_report_without_reference_shows_the_paths(tmp_path: Path, undrawn: None) -> None:
    import dataclasses

    log = dataclasses.replace(biased_log(), reference=None)
    cfg = build_config(log.meta)
    page = write_report(log, run(log, cfg).trajectory, cfg, tmp_path / "r.html").read_text()
    figs = set(figure_ids(page))
    assert {"fig6-overhead", "fig7-altitude"} <= figs
    assert not figs & {"fig3-drift", "fig13-east", "fig8-jumps"}
    assert "Accuracy and consistency" not in page


def test_report_shows_the_manual_calibration_when_configured(tmp_path: Path, undrawn: None) -> None:
    from flowodom.calibration import Calibration, fit_curve, write_calibration

    h = np.array([0.2, 0.3, 0.4, 0.5, 0.6])
    curve = fit_curve(h, 1.0 + 0.1 * h + 0.2 * h * h)
    write_calibration(tmp_path / "cal.toml", Calibration({"day": curve}))
    log = biased_log()
    cfg = build_config(log.meta, sets=[f'speed.calibration="{tmp_path / "cal.toml"}"'])
    page = write_report(log, run(log, cfg).trajectory, cfg, tmp_path / "r.html").read_text()
    assert "fig9-calibration" in figure_ids(page)
    fig = plots.calibration({"day": curve})
    points = fig.axes[0].lines[0]
    np.testing.assert_allclose(points.get_xdata(), h)
    np.testing.assert_allclose(points.get_ydata(), 1.0 + 0.1 * h + 0.2 * h * h)


def test_altitude_warning_when_the_range_climbs_and_the_altitude_does_not() -> None:
    import dataclasses

    from flowodom.report import altitude_warning

    log = biased_log()
    traj = run(log, build_config(log.meta)).trajectory
    assert altitude_warning(log, traj) is None  # a rover: its range stays put
    f = log.flow
    climbing = dataclasses.replace(log, flow=dataclasses.replace(f, height=f.height + f.t / 60.0))
    text = altitude_warning(climbing, traj)
    assert text is not None and "range changes by +2.0 m" in text


def test_figures_drawn_on_worker_processes_are_the_ones_drawn_here() -> None:
    from flowodom.plots.render import Drawing, Renderer

    t = np.linspace(0.0, 10.0, 200)
    drawings = [
        Drawing(plots.yaw, (t, 0.1 * t, 0.11 * t), {"reference_label": "truth"}),
        Drawing(plots.altitude, ({"odometry": (t, np.sin(t))},)),
    ]
    here = Renderer(1).render(drawings)
    with Renderer(2) as workers:
        assert workers.render(drawings) == here
    assert all(png.startswith(b"\x89PNG\r\n\x1a\n") for png in here)


def test_the_drawing_workers_leave_a_ctrl_c_to_the_caller() -> None:
    # A Ctrl-C reaches the whole process group; a worker that took it died with a traceback
    # (2-3 s into a report). Each worker ignores SIGINT from its start.
    from flowodom.plots.render import Renderer

    # What this process had (ignored already when the suite was started in the background).
    before = signal.getsignal(signal.SIGINT)
    with Renderer(2) as workers:
        assert workers._pool is not None
        got = [workers._pool.submit(signal.getsignal, signal.SIGINT) for _ in "abcd"]
        assert {f.result(timeout=60) for f in got} == {signal.SIG_IGN}
    assert signal.getsignal(signal.SIGINT) is before


@pytest.mark.parametrize("where", ["main", "thread"])
def test_the_fork_server_ignores_a_ctrl_c_from_its_first_import(tmp_path, where: str) -> None:
    # It imports numpy and matplotlib for seconds before multiprocessing's own code ignores
    # SIGINT, and a Ctrl-C then killed it with a traceback (1.5 and 2 s into a report). A
    # probe preloaded first records what it had: the report started it ignored. Off the main
    # thread no handler can be changed: the probe comes after the preload's first module,
    # which ignores it there, before anything heavy. In a fresh process each time, since a
    # fork server starts once per process.
    (tmp_path / "sigprobe.py").write_text(
        "import os, signal\n"
        f"with open({str(tmp_path / 'seen')!r}, 'a') as f:\n"
        "    f.write(f'{os.getpid()} {signal.getsignal(signal.SIGINT)!r}\\n')\n"
    )
    at = 0 if where == "main" else 1
    script = (
        "import signal, threading\n"
        # Python's own handler, however the suite was started (a shell's background job
        # inherits SIGINT ignored, and so would the fork server).
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "from flowodom.plots import render\n"
        f"render.PRELOAD = render.PRELOAD[:{at}] + ('sigprobe',) + render.PRELOAD[{at}:]\n"
        "def make():\n"
        "    with render.Renderer(2):\n"
        "        pass\n"
        + (
            "make()\n"
            if where == "main"
            else "t = threading.Thread(target=make)\nt.start()\nt.join()\n"
        )
        + "assert signal.getsignal(signal.SIGINT) is signal.default_int_handler\n"
    )
    # On the path by the environment: the fork server is a fresh interpreter.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    done = subprocess.run([sys.executable, "-c", script], env=env, timeout=120)
    assert done.returncode == 0
    seen = (tmp_path / "seen").read_text().splitlines()
    # Imported once, by the fork server (its workers are forked with it imported; that they
    # ignore SIGINT is the test above).
    assert len(seen) == 1 and seen[0].endswith("<Handlers.SIG_IGN: 1>")


def test_a_worker_whose_pool_has_gone_exits_without_a_traceback(capsys) -> None:
    # A Ctrl-C while the pool's workers are forked: one forked as the report exits finds the
    # pool's semaphore unlinked. Its FileNotFoundError is exactly this one, from unpickling a
    # semaphore whose name no longer exists.
    import multiprocessing.synchronize

    before = signal.getsignal(signal.SIGINT)
    from flowodom import _forkserver

    semaphore = multiprocessing.synchronize.SemLock.__new__(multiprocessing.synchronize.SemLock)
    with pytest.raises(FileNotFoundError) as gone:
        semaphore.__setstate__((0, 1, 1, f"/flowodom-gone-{os.getpid()}"))
    _forkserver.quiet_orphans(gone.type, gone.value, gone.tb)
    assert capsys.readouterr().err == ""
    # Everything else is printed as before, a FileNotFoundError elsewhere too.
    for error in (FileNotFoundError("traj.csv"), ValueError("bad")):
        try:
            raise error
        except Exception as e:
            _forkserver.quiet_orphans(type(e), e, e.__traceback__)
        assert f"{type(error).__name__}: {error}" in capsys.readouterr().err
    # Imported anywhere but the fork server's preload, it leaves the hook and SIGINT alone.
    assert sys.excepthook is not _forkserver.quiet_orphans
    assert signal.getsignal(signal.SIGINT) is before
