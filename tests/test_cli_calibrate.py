"""`flowodom calibrate manual|batch` and the calibration side of `flowodom run`."""

from __future__ import annotations

import numpy as np
import pytest

from flowodom import calibration as cal
from flowodom import state as S
from flowodom.cli import main
from flowodom.io import write_log_dir
from flowodom.io.tables import read_table
from test_calibration import PLAIN, Seg, drive

SETS = [a for s in PLAIN for a in ("--set", s)]


def _logs(tmp_path, heights_scales):
    paths = []
    for i, (h, s) in enumerate(heights_scales):
        log = drive([Seg(5.0, parked=True), Seg(30.0, height=h)], scale=lambda x, s=s: 0 * x + s)
        p = tmp_path / f"run{i}"
        write_log_dir(log, p)
        paths.append(str(p))
    return paths


def test_manual_calibration_file_is_used_by_run(tmp_path, capsys):
    runs = _logs(tmp_path, [(0.2, 1.0), (0.3, 1.05), (0.4, 1.08), (0.5, 1.09)])
    out = tmp_path / "cal.toml"
    fig = tmp_path / "fig9.png"
    # 30 s at 0.5 m/s: 15 m each.
    args = ["calibrate", "manual", *runs, "-o", str(out), "--distance", *["15"] * 4]
    assert main([*args, "--condition", "night", "--plot", str(fig), *SETS]) == 0
    text = capsys.readouterr().out
    assert "[night] s(h)" in text and fig.stat().st_size > 1000
    curve = cal.read_calibration(out).curve("night")
    np.testing.assert_allclose(curve.scales, [1.0, 1.05, 1.08, 1.09], rtol=2e-3)
    # The exact wheels cover the 15 m: no slip.
    wheels = cal.read_calibration(out).wheels
    assert wheels is not None and abs(wheels.slip) < 2e-3 and "wheel slip" in text
    # A curve of the default condition added later keeps the night one.
    assert main(["calibrate", "manual", runs[0], "-o", str(out), "--distance", "15", *SETS]) == 0
    assert set(cal.read_calibration(out).curves) == {"default", "night"}
    # run with the manual curve: speed = flow / s(h).
    traj = tmp_path / "traj.csv"
    run_args = ["run", runs[2], "-o", str(traj), *SETS, "--set", f"speed.calibration={out}"]
    assert main([*run_args, "--set", "speed.scale=manual", "--set", "speed.condition=night"]) == 0
    cols = read_table(traj, ("speed", "scale"))
    moving = cols["speed"] > 0.1
    np.testing.assert_allclose(cols["speed"][moving], 0.5 * 1.08 / cols["scale"][moving])
    assert np.abs(cols["scale"][moving] / 1.08 - 1).max() < 0.01


def test_run_writes_windows_and_warns_once(tmp_path, capsys):
    (run,) = _logs(tmp_path, [(0.3, 1.1)])
    traj = tmp_path / "out" / "traj.csv"
    assert main(["run", run, "-o", str(traj), *SETS]) == 0
    captured = capsys.readouterr()
    assert captured.err.count("warning: speed scale") == 1
    w = read_table(traj.parent / "calibration_windows.csv", ("t_start",), ("reason",))
    assert list(w) == list(S.WINDOW_COLUMNS)
    assert "stationary" in set(w["reason"]) and "accepted" in set(w["reason"])
    np.testing.assert_allclose(w["scale"][w["accepted"] == 1], 1.1, rtol=1e-9)


def test_batch_calibration_command(tmp_path, capsys):
    (run,) = _logs(tmp_path, [(0.3, 1.1)])
    out, windows = tmp_path / "batch.toml", tmp_path / "w.csv"
    args = ["calibrate", "batch", run, "-o", str(out), "--windows", str(windows)]
    assert main([*args, "--plot", str(tmp_path / "fig12.png"), *SETS]) == 0
    c = cal.read_calibration(out)
    assert c.curve("default").coefficients[0] == pytest.approx(1.1, rel=1e-9)
    assert len(c.segments) == 1 and windows.exists()
    assert "windows accepted" in capsys.readouterr().out
    # With a file declaring 2 % wheel slip, the fit is against 2 % less ground, and the batch
    # file keeps the slip.
    slipping = tmp_path / "slip.toml"
    cal.write_calibration(slipping, cal.Calibration(wheels=cal.WheelSlip(0.02, 0.0, np.zeros(0))))
    given = ["--set", f"speed.calibration={slipping}"]
    assert main(["calibrate", "batch", run, "-o", str(out), *SETS, *given]) == 0
    c = cal.read_calibration(out)
    assert c.curve("default").coefficients[0] == pytest.approx(1.1 * 1.02, rel=1e-9)
    assert c.wheels is not None and c.wheels.slip == 0.02


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    runs = _logs(tmp_path, [(0.3, 1.1)])
    out = tmp_path / "cal.toml"
    assert main(["calibrate", "manual", *runs, "-o", str(out), "--distance", "1", "2"]) == 2
    assert "--distance: 2 distances for 1 runs" in capsys.readouterr().err
    # No reference and no distance.
    assert main(["calibrate", "manual", *runs, "-o", str(out), *SETS]) == 2
    assert "needs a reference" in capsys.readouterr().err
    # A manual scale without a calibration file; a file without the condition.
    assert main(["run", runs[0], "-o", str(tmp_path / "t.csv"), "--set", "speed.scale=manual"]) == 2
    assert "'manual' needs a [speed] calibration file" in capsys.readouterr().err
    (tmp_path / "bad.toml").write_text('format = "flowodom-calibration"\n')
    sets = ["--set", f"speed.calibration={tmp_path / 'bad.toml'}"]
    assert main(["run", runs[0], "-o", str(tmp_path / "t.csv"), *sets]) == 2
    assert "no curve for speed.condition = 'default' (has: none)" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "t.csv").exists()


def test_calibration_figure_draws_points_and_fit():
    from flowodom import plots

    c = cal.fit_curve([0.2, 0.3, 0.4, 0.5], [1.0, 1.05, 1.07, 1.08])
    fig = plots.calibration({"night": c})
    points, line = fig.axes[0].lines[:2]
    np.testing.assert_allclose(points.get_ydata(), c.scales)
    np.testing.assert_allclose(line.get_ydata(), c(line.get_xdata()))


def test_batch_without_trustworthy_windows_says_why(tmp_path, capsys):
    p = tmp_path / "turning"
    write_log_dir(drive([Seg(20.0, yaw_rate=0.1)]), p)
    assert main(["calibrate", "batch", str(p), "-o", str(tmp_path / "b.toml"), *SETS]) == 2
    assert "none of 6 windows accepted (wheel speeds disagree: 6)" in capsys.readouterr().err
    assert not (tmp_path / "b.toml").exists()


def test_batch_merges_into_a_manual_file_and_says_what_changed(tmp_path, capsys):
    runs = _logs(tmp_path, [(0.2, 1.0), (0.3, 1.05), (0.4, 1.08), (0.5, 1.09)])
    out = tmp_path / "cal.toml"
    manual = ["calibrate", "manual", *runs, "-o", str(out), "--distance", *["15"] * 4]
    assert main([*manual, "--condition", "night", *SETS]) == 0
    text = capsys.readouterr().out
    assert "[night] s(h) = " in text and "+ -" not in text and "inf" not in text
    before = cal.read_calibration(out)
    # The README's order: the batch fit of a log of the default condition goes into the same
    # file.
    assert main(["calibrate", "batch", runs[1], "-o", str(out), *SETS]) == 0
    text = capsys.readouterr().out
    after = cal.read_calibration(out)
    assert set(after.curves) == {"night", "default"}
    np.testing.assert_array_equal(after.curve("night").scales, before.curve("night").scales)
    assert after.wheels is not None and after.wheels.slip == before.wheels.slip
    assert "[default] added" in text and "[night] kept" in text and "wheel slip" in text
    assert "segment 1, the whole log: s(h) = " in text and "[default] over all accepted" in text


def test_calibrate_refuses_to_overwrite_another_file(tmp_path, capsys):
    (run,) = _logs(tmp_path, [(0.3, 1.1)])
    out = tmp_path / "notes.toml"
    out.write_text("title = 'my notes'\n")
    assert main(["calibrate", "batch", run, "-o", str(out), *SETS]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not a flowodom calibration file" in err
    assert out.read_text() == "title = 'my notes'\n"


def test_manual_calibration_warns_of_implausible_slip_and_relabelling(tmp_path, capsys):
    import dataclasses

    paths = []
    for i, h in enumerate((0.2, 0.3, 0.4)):
        log = drive([Seg(5.0, parked=True), Seg(30.0, height=h)])
        log = dataclasses.replace(log, meta={"speed": {"condition": "day"}})
        paths.append(tmp_path / f"day{i}")
        write_log_dir(log, paths[-1])
    # 15 m driven, 14 m claimed: the wheels then seem to slip 7 %.
    args = ["calibrate", "manual", *map(str, paths), "-o", str(tmp_path / "c.toml")]
    assert main([*args, "--distance", "14", "14", "14", "--condition", "night", *SETS]) == 0
    err = capsys.readouterr().err
    assert "implausible" in err and "--distance" in err
    assert err.count("--condition relabels it 'night'") == 3


# What earlier versions wrote for a run that named no condition: its curve labelled by their
# default condition, the simulator's lighting "day". s(0.3 m) = 1.1 and 1.25.
DAY = cal.fit_curve([0.2, 0.3, 0.4], [1.08, 1.1, 1.12])
NIGHT = cal.fit_curve([0.2, 0.3, 0.4], [1.23, 1.25, 1.27])


def _manual_run(tmp_path, curves, *sets):
    """`flowodom run` of a 0.5 m/s drive at 0.3 m whose flow reads 1.1 times the speed, with
    a manual scale from a file of `curves`: the exit status and the moving samples' speed."""
    (log,) = _logs(tmp_path, [(0.3, 1.1)])
    path, traj = tmp_path / "old.toml", tmp_path / "t.csv"
    cal.write_calibration(path, cal.Calibration(curves))
    args = ["run", log, "-o", str(traj), *SETS, "--set", f"speed.calibration={path}"]
    status = main([*args, "--set", "speed.scale=manual", *(a for s in sets for a in ("--set", s))])
    if status:
        return status, None, path
    speed = read_table(traj, ("speed",))["speed"]
    return status, speed[speed > 0.1], path


def test_an_earlier_day_only_file_applies_its_curve_with_a_note(tmp_path, capsys):
    """A file of earlier versions holds [condition.day] only: a run of the default condition
    applies that curve (the speed is 0.5 m/s: 1.1 taken out) and says why."""
    status, speed, path = _manual_run(tmp_path, {"day": DAY})
    assert "[condition.day]" in path.read_text() and status == 0
    np.testing.assert_allclose(speed, 0.5, rtol=0.01)
    err = capsys.readouterr().err
    assert (
        f"note: {path} has no [condition.default]: its [condition.day] applies (the default "
        "condition's name when it was written; --set speed.condition=day says so)"
    ) in err
    # Said so, the same curve and no note.
    status, said, _ = _manual_run(tmp_path / "said", {"day": DAY}, "speed.condition=day")
    np.testing.assert_array_equal(said, speed)
    assert "has no [condition.default]" not in capsys.readouterr().err


def test_day_applies_a_newer_files_default_curve_and_the_run_names_it(tmp_path, capsys):
    """A run told `day` (as runs of earlier versions were, e.g. with the Crazyflie's built-in
    file, now labelled default) applies a file's default curve with a note; the run's
    closing note names the curve it applied, not the condition it was told."""
    status, speed, path = _manual_run(tmp_path, {"default": DAY}, "speed.condition=day")
    assert status == 0
    np.testing.assert_allclose(speed, 0.5, rtol=0.01)
    err = capsys.readouterr().err
    assert f"{path} has no [condition.day]: its [condition.default] applies" in err
    assert f"calibration {path} [default]" in err and f"calibration {path} [day]" not in err


def test_an_earlier_day_and_night_file_applies_its_day_curve_as_it_did(tmp_path, capsys):
    """With day and night curves, the default condition is given the day one, as earlier
    versions gave it (0.5 m/s: 1.1 taken out, where night's 1.25 would give 0.44)."""
    status, speed, path = _manual_run(tmp_path, {"day": DAY, "night": NIGHT})
    assert status == 0
    np.testing.assert_allclose(speed, 0.5, rtol=0.01)
    assert "has no [condition.default]: its [condition.day] applies" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("curves", "sets", "message"),
    [
        (
            {"day": DAY},
            ["speed.condition=night"],
            "no curve for speed.condition = 'night' (has: day)",
        ),
        (
            {"dusk": DAY, "night": NIGHT},
            [],
            "no curve for speed.condition = 'default' (has: dusk, night)",
        ),
        ({"night": NIGHT}, [], "no curve for speed.condition = 'default' (has: night)"),
    ],
)
def test_a_condition_the_file_lacks_is_one_line_and_exit_2(tmp_path, capsys, curves, sets, message):
    """A condition named that the file lacks, or the default one in a file of several curves
    none of them day's, is never replaced by another curve."""
    status, _, path = _manual_run(tmp_path, curves, *sets)
    err = capsys.readouterr().err.strip()
    assert status == 2 and not (tmp_path / "t.csv").exists()
    assert err.splitlines()[-1] == (
        f"flowodom: error: {path}: {message}: set [speed] condition to one of them"
    )
