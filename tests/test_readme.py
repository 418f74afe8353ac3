"""Every command the README shows runs as shown: its shell blocks' `flowodom` lines in order
(on a shorter simulated drive, and on a shared Crazyflie flight for FLIGHT), its Python block
after them. `make` lines are what `.ci/run` itself runs."""

from __future__ import annotations

import os
import re
import shlex
from pathlib import Path

import pytest

from flowodom.cli import main

README = Path(__file__).resolve().parents[1] / "README.md"
REAL = os.environ.get("FLOWODOM_REAL_DATA")
FLIGHT = "crazyflie-flowdeck/0425-traj9"
# The README's drive, shortened for the test (the commands are the same).
SHORTER = {"scale=0.1": "scale=0.02"}


def blocks(lang: str) -> list[str]:
    """The README's fenced blocks of `lang` ('' for plain ones)."""
    return re.findall(rf"(?ms)^```{lang}\n(.*?)^```", README.read_text())


def commands() -> list[list[str]]:
    """Each `flowodom ...` line of the plain blocks as its arguments, comments cut."""
    out = []
    for b in blocks(""):
        for line in b.splitlines():
            if line.startswith("flowodom "):
                args = shlex.split(line, comments=True)[1:]
                out.append([SHORTER.get(a, a) for a in args])
    return out


def test_the_readme_shows_commands_and_every_block_is_known() -> None:
    cmds = commands()
    assert {c[0] for c in cmds} >= {"inspect", "check-axes", "run", "evaluate", "report"}
    for b in blocks(""):
        for line in b.splitlines():
            assert line.startswith(("flowodom ", "make ")), f"README line not tested: {line}"


@pytest.mark.xdist_group("readme")
def test_every_readme_command_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    flight = None
    if REAL and (Path(REAL) / FLIGHT).exists():
        flight = str(Path(REAL) / FLIGHT)
    ran = 0
    for args in commands():
        if "FLIGHT" in args:
            if flight is None:
                continue  # the shared data is not here: its block is skipped, the rest runs
            args = [flight if a == "FLIGHT" else a for a in args]
        assert main(args) == 0, f"README: flowodom {shlex.join(args)}"
        ran += 1
    out = capsys.readouterr().out
    assert "against truth.csv" in out  # the simulated run, scored as the README says
    if flight is not None:
        assert "reference jumps at 9.69 s and 14.0-14.1 s" in out
    (python,) = blocks("python")
    exec(compile(python, str(README), "exec"), {})
    assert ran >= 3
