"""Issue 28, the last item, its open-ended classes: a wrong value of any configuration key, a
bad cell anywhere in a pose file, each named by its source and field (hypothesis); and the
rule kept over the source: no error names a key's table or a command instead of where the
value came from (docs/robustness.md; the table of classes: test_robust_messages.py)."""

from __future__ import annotations

import ast
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flowodom.config import SCHEMA, Key, build_config, read_toml
from flowodom.errors import ConfigError, InputError
from flowodom.io import read_trajectory
from flowodom.io.trajfile import POSE_FIELDS

# ---- open-ended classes: every key's bad values, every cell of a pose file ------------------

_EXAMPLES = int(os.environ.get("FLOWODOM_HYPOTHESIS_EXAMPLES", "0"))
SETTINGS = settings(
    max_examples=_EXAMPLES or 150,
    derandomize=not _EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
KEYS = sorted((s, k) for s, (_, keys) in SCHEMA.items() for k in keys)


def _bad_value(key: Key, draw: Callable[[Any], Any]) -> Any:
    """A value of the wrong type for `key`, or of its type and outside its choices or domain."""
    d = key.default
    wrong_type: list[Any] = [[1, 2]] if not isinstance(d, list) else [7]
    if isinstance(d, bool):
        wrong_type += [2, "maybe"]
    elif isinstance(d, int | float):
        wrong_type += ["fast", True]
        if key.domain and key.domain != "date":
            lo, hi = (float(x) for x in key.domain[1:-1].split(","))
            wrong_type += [x for x in (lo - 1.0, hi * 10 + 1.0) if math.isfinite(x)]
    elif isinstance(d, str):
        wrong_type += [3.5] + (["nonesuch"] if key.choices else [])
    else:
        wrong_type += ["[1, 2"]  # a list's text with a bracket missing: a string
    return draw(st.sampled_from(wrong_type))


@st.composite
def bad_settings(draw: Callable[[Any], Any]) -> tuple[str, str, Any]:
    section, name = draw(st.sampled_from(KEYS))
    return section, name, _bad_value(SCHEMA[section][1][name], draw)


@SETTINGS
@given(bad=bad_settings(), route=st.sampled_from(["--set", "--config", "meta.toml"]))
def test_a_bad_value_of_any_key_names_its_source_and_key(tmp_path, bad, route) -> None:
    """Every key of the configuration table, a value of the wrong type or outside its
    domain, through each way a key is given: one line naming where it was given and the key."""
    section, name, value = bad
    key = f"{section}.{name}"
    text = tomli_w.dumps({section: {name: value}})
    try:
        if route == "--set":
            given_as = f"{key}={text.split('=', 1)[1].strip()}"
            build_config(None, [], [given_as])
        else:
            p = tmp_path / ("meta.toml" if route == "meta.toml" else "c.toml")
            p.write_text(text)
            if route == "meta.toml":
                build_config(read_toml(p), meta_source=str(p))
            else:
                build_config(None, [p])
    except ConfigError as e:
        line = str(e)
    else:
        raise AssertionError(f"{key} = {value!r} was accepted")
    source = "--set " + key if route == "--set" else str(p)
    assert line.startswith(source) and key in line and "\n" not in line, line


@SETTINGS
@given(
    fmt=st.sampled_from(sorted(POSE_FIELDS)),
    n=st.integers(2, 6),
    where=st.tuples(st.integers(0, 5), st.integers(0, 11)),
    cell=st.sampled_from(["x", "1..2", "nan", "inf", "-inf", "1e999", "0x10", "--1"]),
    header=st.booleans(),
)
def test_a_bad_cell_of_a_pose_file_names_its_line_and_field(
    tmp_path, fmt, n, where, cell, header
) -> None:
    """TUM and KITTI files: any cell of any line made a non-number or not finite is refused
    naming the file's line (comments counted) and the column's name."""
    names = POSE_FIELDS[fmt]
    row, col = where[0] % n, where[1] % len(names)
    one = "0 0 0 0 0 0 0 1" if fmt == "tum" else "1 0 0 0 0 1 0 0 0 0 1 0"
    lines = [one.split() for _ in range(n)]
    for i, cells in enumerate(lines):
        cells[0] = str(i) if fmt == "tum" else cells[0]
    if row == 0 and col == 0:
        col = 1  # the first cell decides what the file is
    lines[row][col] = cell
    top = ["# written by hand"] if header else []
    p = tmp_path / "poses.txt"
    p.write_text("\n".join(top + [" ".join(c) for c in lines]) + "\n")
    with pytest.raises(InputError) as e:
        read_trajectory(p)
    line = str(e.value)
    assert line.startswith(f"{p}, line {row + 1 + len(top)}, field '{names[col]}': "), line


# ---- the rule kept: no error names a key's table or a command instead of its source ----------

ERRORS = {"InputError", "ConfigError", "OutputError", "SplitError"}
# Sources given as text that are not a file, a URL or an option, each for its reason.
NAMED_SOURCES = {
    "''": "the empty path itself, named as the user gave it",
    "Odometer": "the streaming API: its samples come from code, not from a file",
    "simulator": "the simulator's own guards, behind `sim._check`, which names the source",
    "[attitude]": "`tilt_filter` alone; `tilt.fill_params` names where the key was set",
    "calibration": "points a fit is handed in code (never empty from a file's runs)",
    "fleet": "an empty list of logs from code (the command line needs one)",
}


def _literal_sources() -> list[tuple[str, int, str]]:
    """Every error constructed in src/ whose source (first argument) is a string literal."""
    root = Path(__file__).resolve().parents[1] / "src" / "flowodom"
    found = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if not (isinstance(node, ast.Call) and node.args):
                continue
            f = node.func
            name = f.id if isinstance(f, ast.Name) else getattr(f, "attr", None)
            first = node.args[0]
            if name in ERRORS and isinstance(first, ast.Constant) and isinstance(first.value, str):
                found.append((path.name, node.lineno, first.value))
    return found


def test_every_error_names_a_file_an_option_or_a_named_source() -> None:
    """An error's source is a file, a URL, an option (`--seeds ...`) or where a key was set
    (`Config.set_by`): a bare key's table (`[initial] attitude`) or a command's name says
    nothing of where the value came from, and `ConfigError` cannot be made without one."""
    found = _literal_sources()
    odd = [
        f"{file}:{line}: {text!r}"
        for file, line, text in found
        if not text.startswith("-") and text not in NAMED_SOURCES
    ]
    assert not odd, odd
    assert set(NAMED_SOURCES) <= {text for _, _, text in found}  # no stale exception
