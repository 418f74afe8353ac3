"""Helpers shared by the robustness tests (test_robust_*.py): a small valid log directory,
and the one-line, exit-2 verdict every bad input must get."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from flowodom.cli import main
from flowodom.io import write_log_dir
from synth import planar_log


@pytest.fixture()
def logdir(tmp_path: Path) -> Path:
    d = tmp_path / "log"
    write_log_dir(planar_log(duration=3.0, speed=0.3, yaw_rate=0.02), d)
    return d


# A finished step's line (cli.progress.Steps off a terminal): "flowodom: reading LOG: 0.1 s".
STEP_LINE = re.compile(r"flowodom: .+: \d+\.\d s")


def error_line(err: str) -> str:
    """The one error line that must end `err`, after notes and finished steps only."""
    *before, last = err.splitlines() or [""]
    assert last.startswith("flowodom: error: ") and err.endswith("\n"), err
    assert all(x.startswith("flowodom: note: ") or STEP_LINE.fullmatch(x) for x in before), err
    return last + "\n"


def fails(capsys: pytest.CaptureFixture[str], *argv: str | Path) -> str:
    """Run the command; it must exit 2 with one error line (after any notes). Returns it."""
    capsys.readouterr()  # what an earlier command in the test printed
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    return error_line(err)


def digests(d: Path) -> dict[str, bytes]:
    """The files directly in `d`, by name."""
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


def set_column(path: Path, field: str, values: list[str] | str, line: int | None = None) -> None:
    """Set column `field` of a CSV (adding it, 0.5, if absent): every row, or CSV line `line`."""
    lines = path.read_text().splitlines()
    names = lines[0].split(",")
    if field not in names:
        lines = [f"{lines[0]},{field}"] + [f"{x},0.5" for x in lines[1:]]
        names.append(field)
    k = names.index(field)
    for i in range(1, len(lines)):
        if line is None or i == line - 1:
            cells = lines[i].split(",")
            cells[k] = values if isinstance(values, str) else values[i - 1]
            lines[i] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
