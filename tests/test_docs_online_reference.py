"""The online calibration's documented commands against a reference (docs/calibration.md, issue
29 item 3) run as shown on a simulated drive and learn the flow's scale: within what the
reference's noise allows of the truth's scale over the windows they learned from, a bound
that excludes no calibration."""

from __future__ import annotations

import csv
import math
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from flowodom import default_config, read_log, read_trajectory
from flowodom.calibration import scale
from flowodom.cli import main
from flowodom.config import for_log
from flowodom.sim import read_truth

DOC = Path(__file__).resolve().parents[1] / "docs" / "calibration.md"


def reference_commands() -> list[list[str]]:
    """Each distinct `flowodom run` line of the doc's plain blocks that learns against the
    reference, as its arguments (line continuations joined, comments cut)."""
    out: list[list[str]] = []
    for block in re.findall(r"(?ms)^```\n(.*?)^```", DOC.read_text()):
        for line in block.replace("\\\n", " ").splitlines():
            if not line.startswith("flowodom run "):
                continue  # printed output (a note's apostrophe is no shell quote)
            args = shlex.split(line, comments=True)
            if args[:2] == ["flowodom", "run"] and "online.source=reference" in args:
                if args[1:] not in out:
                    out.append(args[1:])
    return out


def test_the_doc_shows_the_reference_commands_without_a_window_length() -> None:
    cmds = reference_commands()
    assert len(cmds) == 2 and sum("initial.time_s=600" in c for c in cmds) == 1
    assert not any(a.startswith("online.window_s") for c in cmds for a in c)


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The README's rover at three tenths of the preset: 210 m in 911 s, the GPS-INS's 0.15 m
    Gauss-Markov error (no jumps: a fault, not the noise the windows are sized for)."""
    d = tmp_path_factory.mktemp("docs") / "moses"
    sets = ["--set", "scale=0.3", "--set", "reference.jumps_per_h=0"]
    assert main(["simulate", "moses-lake-night", "-o", str(d), *sets]) == 0
    return d


@pytest.mark.parametrize("cmd", reference_commands(), ids=lambda c: " ".join(c[4:]))
def test_a_documented_reference_command_learns_the_scale(
    cmd: list[str], drive: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The scale in use after the last accepted window is the truth's over the accepted
    windows, weighted as the fit forgets them (exp(-t / memory_s), the clock's time bounding
    the moving time the fit counts), within 3 sigma of the reference's noise: each window's
    reference displacement d errs along it by the difference of two errors of sigma_xy_m,
    at most sqrt(2) sigma_xy_m (their Gauss-Markov correlation only lessens it, and makes the
    windows' errors no more than uncorrelated), relatively sqrt(2) sigma_xy_m / d."""
    monkeypatch.chdir(tmp_path)
    assert main([str(drive) if a == "LOG" else a for a in cmd]) == 0
    tr = read_trajectory(tmp_path / "traj.csv")
    with open(tmp_path / "calibration_windows.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["accepted"] == "1"]
    assert len(rows) >= 10, len(rows)
    t0, t1 = (np.array([float(r[k]) for r in rows]) for k in ("t_start", "t_end"))
    truth = read_truth(drive)
    t, pos = truth["t"], np.column_stack([truth["x"], truth["y"]])
    speed, s_flow = np.abs(truth["speed"]), truth["flow_scale"]
    s_true, d_true = np.empty(len(rows)), np.empty(len(rows))
    for i, (a, b) in enumerate(zip(np.searchsorted(t, t0), np.searchsorted(t, t1), strict=True)):
        # The flow's displacement over the true one: its scale weighted by the speed.
        s_true[i] = np.sum(s_flow[a:b] * speed[a:b]) / np.sum(speed[a:b])
        d_true[i] = float(np.linalg.norm(pos[b - 1] - pos[a]))
    sigma_xy = for_log(read_log(drive))["reference"]["sigma_xy_m"]
    w = np.exp(-(t1[-1] - t1) / default_config()["online"]["memory_s"])
    want = float(np.sum(w * s_true) / np.sum(w))
    rel = math.sqrt(2.0) * sigma_xy / d_true
    bound = 3.0 * float(np.sqrt(np.sum((w * s_true * rel) ** 2)) / np.sum(w))
    k = int(np.searchsorted(tr.t, t1[-1]))
    assert tr.extra["scale_source"][k] == scale.SRC_ONLINE
    learned = float(tr.extra["scale"][k])
    assert abs(learned - want) < bound < want - 1.0, (learned, want, bound)
