"""One rule of truth against reference: evaluate, compare and report score a simulated log
against its truth.csv (and say so); a reference file is scored as itself."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flowodom.cli import main


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("judge")
    args = ["simulate", "moses-lake-night", "-o", str(d / "log"), "--set", "scale=0.05"]
    assert main(args) == 0
    assert main(["run", str(d / "log"), "-o", str(d / "traj.csv")]) == 0
    return d


def test_every_command_scores_a_simulated_log_against_its_truth(
    sim_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = sim_run
    capsys.readouterr()
    args = ["evaluate", str(d / "traj.csv"), "--reference", str(d / "log"), "-o", str(d / "e")]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "traj.csv against truth.csv (the simulator's exact truth)" in out
    assert f"--reference {d / 'log' / 'reference.csv'}" in out  # how to get the other
    truth_m = json.loads((d / "e" / "metrics.json").read_text())

    ref = str(d / "log" / "reference.csv")
    assert main(["evaluate", str(d / "traj.csv"), "--reference", ref, "-o", str(d / "r")]) == 0
    assert "traj.csv against reference.csv" in capsys.readouterr().out
    ref_m = json.loads((d / "r" / "metrics.json").read_text())
    # The noisy GPS-INS gives another answer (that is why one rule is needed).
    assert ref_m["distance_error_percent"] != pytest.approx(truth_m["distance_error_percent"])

    assert main(["compare", str(d / "log"), "-o", str(d / "c"), "--only", "full"]) == 0
    assert "variants against truth.csv" in capsys.readouterr().out
    (full,) = json.loads((d / "c" / "compare.json").read_text())
    assert full["distance_error_percent"] == pytest.approx(
        truth_m["distance_error_percent"], abs=1e-9
    )
    assert main(["report", str(d / "log"), "-o", str(d / "report.html")]) == 0
    assert "report, against truth.csv" in capsys.readouterr().out
