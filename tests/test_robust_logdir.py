"""Property-based robustness of the log-directory reader and `flowodom run` (docs/robustness.md).

A plausible log directory is drawn, then damaged by a few faults: odd cells (non-finite, huge,
text, empty), rows duplicated, swapped, dropped or shifted by a gap, header variants (byte-order
mark, order, spaces, extra, missing, renamed or doubled columns, CRLF, a missing last line end),
and meta.toml variants. Whatever comes out, the properties hold: exit status 2 with one line,
or 0 with a valid trajectory (no NaN, positive semi-definite covariance); never a traceback; no
output file after an error; the input files unchanged.

Examples are derandomised (the same every run); FLOWODOM_HYPOTHESIS_EXAMPLES=N runs N random
ones instead.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from cli_checks import error_line
from flowodom.cli import main
from flowodom.errors import FlowodomError
from flowodom.io import read_log_dir, read_trajectory
from flowodom.trajectory import cov_from_pairs

_EXAMPLES = int(os.environ.get("FLOWODOM_HYPOTHESIS_EXAMPLES", "0"))
SETTINGS = settings(
    max_examples=_EXAMPLES or 60,
    derandomize=not _EXAMPLES,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

CELLS = ("nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e300", "0", "-0", "", " ", "abc",
         "1e-320", "0x10", "1,5", "\u00e9", "2.5e", "+1", "1_0")  # fmt: skip
META = {
    "none": None,
    "valid": b'[site]\nlatitude_deg = 47.1\n[speed]\nscale = "none"\n',
    "binary": bytes(range(256)),
    "invalid": b"[flow\nkind = ",
    "section-string": b'flow = "metric"\n',
    "unknown-key": b"[flow]\nnot_a_key = 1\n",
    "bad-type": b'[flow]\nmin_quality = "high"\n',
    "angular": b'[flow]\nkind = "angular"\n',
    "directory": b"",
}


@dataclass
class Table:
    """A CSV file being drawn: header names and rows of cell text."""

    names: list[str]
    rows: list[list[str]]
    bom: bool = False
    crlf: bool = False
    last_newline: bool = True
    header_spaces: bool = False

    def text(self) -> bytes:
        names = [f" {n} " for n in self.names] if self.header_spaces else self.names
        end = "\r\n" if self.crlf else "\n"
        lines = [",".join(names), *(",".join(r) for r in self.rows)]
        body = end.join(lines) + (end if self.last_newline else "")
        return ("\ufeff" if self.bom else "").encode() + body.encode("utf-8")


@dataclass
class Draft:
    tables: dict[str, Table | None]
    meta: str = "none"
    sets: list[str] = field(default_factory=list)
    faults: list[str] = field(default_factory=list)

    def write(self, d: Path) -> None:
        d.mkdir()
        for name, table in self.tables.items():
            if table is not None:
                (d / f"{name}.csv").write_bytes(table.text())
        if self.meta == "directory":
            (d / "meta.toml").mkdir()
        elif (content := META[self.meta]) is not None:
            (d / "meta.toml").write_bytes(content)


def _num(x: float) -> str:
    return repr(float(x))


@st.composite
def plausible(draw: st.DrawFn) -> Draft:
    """A log directory the estimator accepts: IMU at 100 Hz, flow at 50 Hz over the same span,
    optional quality, wheels and stationary flag, values drawn within the plausible ranges."""
    n = draw(st.integers(2, 120))
    t0 = draw(st.sampled_from([0.0, 12.5, 1.7e9, -3.0]))
    ti = t0 + 0.01 * np.arange(n)
    small = st.floats(-1.0, 1.0)
    imu = Table(["t", "gx", "gy", "gz", "ax", "ay", "az"], [])
    for t in ti:
        g = [draw(small) for _ in range(3)]
        a = [draw(small), draw(small), 9.8 + draw(small)]
        imu.rows.append([_num(t), *map(_num, g), *map(_num, a)])
    m = draw(st.integers(1, max(1, n // 2)))
    tf = ti[0] + 0.005 + 0.02 * np.arange(m)
    with_quality = draw(st.booleans())
    flow = Table(["t", "vx", "vy", "height", *(["quality"] if with_quality else [])], [])
    for t in tf:
        row = [_num(t), _num(draw(st.floats(-2.0, 2.0))), _num(draw(st.floats(-0.5, 0.5)))]
        row.append(_num(draw(st.floats(0.05, 3.0))))
        if with_quality:
            row.append(_num(draw(st.floats(0.0, 1.0))))
        flow.rows.append(row)
    tables: dict[str, Table | None] = {"imu": imu, "flow": flow}
    if draw(st.booleans()):
        tables["wheels"] = Table(
            ["t", "left", "right"],
            [[_num(t), _num(v), _num(v)] for t in tf for v in [draw(st.floats(-2.0, 2.0))]],
        )
    if draw(st.booleans()):
        tables["stationary"] = Table(["t", "stationary"], [[_num(ti[0]), "1"], [_num(ti[-1]), "0"]])
    return Draft(tables)


def _cell(d: Draft, draw: st.DrawFn) -> None:
    table = _pick(d, draw)
    if table.rows:
        r = draw(st.integers(0, len(table.rows) - 1))
        c = draw(st.integers(0, len(table.names) - 1))
        if c < len(table.rows[r]):
            table.rows[r][c] = draw(st.sampled_from(CELLS))


def _pick(d: Draft, draw: st.DrawFn) -> Table:
    return draw(st.sampled_from([t for t in d.tables.values() if t is not None]))


def _rows(kind: str) -> Callable[[Draft, st.DrawFn], None]:
    def apply(d: Draft, draw: st.DrawFn) -> None:
        rows = _pick(d, draw).rows
        if not rows:
            return
        i = draw(st.integers(0, len(rows) - 1))
        if kind == "duplicate":
            rows.insert(i, list(rows[i]))
        elif kind == "swap" and i + 1 < len(rows):
            rows[i], rows[i + 1] = rows[i + 1], rows[i]
        elif kind == "drop":
            del rows[i]
        elif kind == "gap":
            gap = draw(st.sampled_from([0.5, 7.0, 600.0]))
            for row in rows[i:]:
                row[0] = _num(float(row[0]) + gap)
        elif kind == "short":
            rows[i] = rows[i][:-1]
        elif kind == "long":
            rows[i] = [*rows[i], "1.0"]

    return apply


def _header(kind: str) -> Callable[[Draft, st.DrawFn], None]:
    def apply(d: Draft, draw: st.DrawFn) -> None:
        table = _pick(d, draw)
        if not table.names:
            return
        j = draw(st.integers(0, len(table.names) - 1))
        if kind == "bom":
            table.bom = True
        elif kind == "crlf":
            table.crlf = True
        elif kind == "no-last-newline":
            table.last_newline = False
        elif kind == "spaces":
            table.header_spaces = True
        elif kind == "reorder":
            order = draw(st.permutations(range(len(table.names))))
            table.names = [table.names[k] for k in order]
            table.rows = [[r[k] for k in order if k < len(r)] for r in table.rows]
        elif kind == "extra":
            table.names.append("comment")
            table.rows = [[*r, "x"] for r in table.rows]
        elif kind == "missing":
            del table.names[j]
            table.rows = [r[:j] + r[j + 1 :] for r in table.rows]
        elif kind == "rename":
            table.names[j] = table.names[j].upper()
        elif kind == "double":
            table.names.append(table.names[j])
            table.rows = [[*r, r[j] if j < len(r) else ""] for r in table.rows]
        elif kind == "empty":
            table.names, table.rows = [], []
        elif kind == "header-only":
            table.rows = []

    return apply


def _remove(d: Draft, draw: st.DrawFn) -> None:
    d.tables[draw(st.sampled_from(sorted(d.tables)))] = None


FAULTS: dict[str, Callable[[Draft, st.DrawFn], None]] = {
    "cell": _cell,
    **{k: _rows(k) for k in ("duplicate", "swap", "drop", "gap", "short", "long")},
    **{
        k: _header(k)
        for k in ("bom", "crlf", "no-last-newline", "spaces", "reorder", "extra", "missing")
    },
    **{k: _header(k) for k in ("rename", "double", "empty", "header-only")},
    "remove": _remove,
}


@st.composite
def damaged(draw: st.DrawFn) -> Draft:
    d = draw(plausible())
    # Weighted towards few faults, so that both outcomes are common.
    for _ in range(draw(st.sampled_from([0, 0, 1, 1, 2, 3]))):
        kind = draw(st.sampled_from(sorted(FAULTS)))
        d.faults.append(kind)
        FAULTS[kind](d, draw)
    d.meta = draw(st.sampled_from(["none", "valid", *sorted(META)]))
    if draw(st.booleans()):
        d.sets.append(f"flow.min_quality={draw(st.sampled_from([0.0, 0.3, 0.99, 2.0]))}")
    return d


def _digests(d: Path) -> dict[str, str]:
    return {
        str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "/"
        for p in sorted(d.rglob("*"))
    }


def _assert_valid_trajectory(path: Path, n_flow_max: int) -> None:
    traj = read_trajectory(path)
    assert 0 < len(traj) <= n_flow_max
    for name, col in traj.columns().items():
        assert np.isfinite(col).all(), f"{name} has non-finite values"
    assert np.all(np.diff(traj.t) > 0)
    np.testing.assert_allclose(np.linalg.norm(traj.quat_wxyz, axis=1), 1.0, atol=1e-6)
    cov = cov_from_pairs(traj.cov_upper)
    eig = np.linalg.eigvalsh(cov)
    # The CSV keeps covariance to float32's 7 digits: allow that much rounding below zero.
    assert np.all(eig[:, 0] >= -1e-5 * np.maximum(eig[:, -1], 1e-12)), eig[:, 0].min()


@SETTINGS
@given(draft=damaged())
def test_run_exits_0_with_a_valid_trajectory_or_2_with_one_line(draft: Draft) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        log, out = Path(tmp) / "log", Path(tmp) / "out" / "traj.csv"
        draft.write(log)
        before = _digests(log)
        sets = [a for s in draft.sets for a in ("--set", s)]
        stderr = io.StringIO()
        with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
            code = main(["run", str(log), "-o", str(out), *sets])
        err = stderr.getvalue()
        event(f"exit {code}")
        assert _digests(log) == before
        flow = draft.tables["flow"]
        if code == 2:
            error_line(err)
            assert not out.parent.exists() or not any(out.parent.iterdir())
        else:
            assert code == 0, err
            assert flow is not None
            _assert_valid_trajectory(out, len(flow.rows))
            assert sorted(p.name for p in out.parent.iterdir()) in (
                ["traj.csv"],
                ["calibration_windows.csv", "traj.csv"],
            )


@settings(SETTINGS, max_examples=(_EXAMPLES or 60) * 2)
@given(draft=damaged())
def test_reader_gives_a_valid_log_or_one_line_error(draft: Draft) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "log"
        draft.write(log)
        try:
            got = read_log_dir(log)
        except FlowodomError as e:
            assert "\n" not in str(e) and str(e).startswith(str(log)), str(e)
            return
        for stream in (got.imu, got.flow, got.wheels, got.stationary):
            if stream is not None:
                assert len(stream.t) and np.all(np.diff(stream.t) > 0)
        for a in (got.imu.gyro, got.imu.accel, got.flow.v, got.flow.height):
            assert np.isfinite(a).all()
        q = got.flow.quality
        assert np.isnan(q).all() or ((q >= 0) & (q <= 1)).all()
