"""A log run in chunks (`batch.run_chunks`, `merge`) gives the whole log's numbers, wherever
the chunks are cut: at equal times across streams, one sample long, inside a gap, with the
wheels' chunks far from the others'."""

from __future__ import annotations

import re
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from flowodom import run
from flowodom import state as S
from flowodom.batch import log_streams, run_chunks
from flowodom.errors import FlowodomWarning, InputError
from flowodom.log import Log, WheelStream
from synth import planar_log

SETS = ("speed.scale=online", "online.window_s=2")


@pytest.fixture(scope="module")
def log() -> Log:
    base = planar_log(duration=40.0, speed=lambda t: 0.3 + 0.1 * np.sin(0.2 * t), yaw_rate=0.03)
    tw = np.arange(0.004, 40.0, 1 / 20)
    speed = 0.3 + 0.1 * np.sin(0.2 * tw)
    wheels = WheelStream(tw, np.column_stack([speed * 1.02, speed * 0.98]), ("l", "r"))
    # A flow gap, so that a cut can fall inside it.
    keep = (base.flow.t < 20.0) | (base.flow.t > 22.0)
    f = base.flow
    flow = replace(f, t=f.t[keep], v=f.v[keep], height=f.height[keep], quality=f.quality[keep])
    return replace(base, flow=flow, wheels=wheels).validate()


def _chunks(log: Log, cuts: list[list[int]]) -> list[list[tuple]]:
    times, data = log_streams(log)
    tables = [(data[0], data[1]), (data[2],), (data[3],), (data[4],)]
    out = []
    for t, tabs, at in zip(times[:4], tables, cuts, strict=True):
        edges = [0, *sorted(set(at)), len(t)]
        out.append(
            [
                (t[a:b], tuple(np.ascontiguousarray(x[a:b]) for x in tabs), a)
                for a, b in zip(edges, edges[1:], strict=False)
                if b > a
            ]
        )
    return out


def _run_chunked(log: Log, cuts: list[list[int]], *sets: str) -> tuple[np.ndarray, object]:
    rows: list[np.ndarray] = []
    head = replace(log, imu=_head(log.imu, 2000), flow=_head(log.flow, 1000), wheels=None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        res = run_chunks(head, _chunks(log, cuts), rows.append, sets=(*SETS, *sets))
    return np.concatenate(rows), res


def _head(s, n):  # type: ignore[no-untyped-def]
    names = ("t", "gyro", "accel", "v", "height", "quality")
    return replace(s, **{k: getattr(s, k)[:n] for k in names if hasattr(s, k)})


def _awkward(log: Log) -> list[list[int]]:
    ti, tf = log.imu.t, log.flow.t
    rng = np.random.default_rng(1)
    imu_cuts = list(rng.integers(1, len(ti) - 1, 7))
    flow_cuts = list(rng.integers(1, len(tf) - 1, 7))
    # An IMU and a flow chunk ending at the same time: the IMU sample goes first either way.
    same = np.intersect1d(np.round(ti, 9), np.round(tf, 9))
    if same.size:
        imu_cuts.append(int(np.searchsorted(ti, same[0] - 1e-12)) + 1)
        flow_cuts.append(int(np.searchsorted(tf, same[0] - 1e-12)) + 1)
    # One-sample chunks, a cut inside the flow gap, and the wheels' cuts far from the rest.
    imu_cuts += [100, 101, 102]
    flow_cuts += [int(np.searchsorted(tf, 20.0)), 50, 51]
    wheel_cuts = [1, 2, 700]
    return [imu_cuts, flow_cuts, wheel_cuts, []]


def test_chunks_give_the_whole_runs_numbers(log: Log) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        whole = run(log, sets=SETS)
    rows, res = _run_chunked(log, _awkward(log))
    tr = whole.trajectory
    assert res.rows == len(tr) == len(rows)  # type: ignore[attr-defined]
    np.testing.assert_array_equal(rows[:, S.OUT_T], tr.t)
    np.testing.assert_allclose(rows[:, S.OUT_POS : S.OUT_POS + 3], tr.position, atol=1e-9)
    np.testing.assert_allclose(rows[:, S.OUT_COV : S.OUT_COV + 21], tr.cov_upper, atol=1e-12)
    assert np.count_nonzero(rows[:, S.OUT_GAP]) == 1  # the flow gap, marked once
    windows = res.windows  # type: ignore[attr-defined]
    assert len(windows) == len(whole.windows) > 5
    np.testing.assert_array_equal(windows.columns()["scale"], whole.windows.columns()["scale"])
    assert res.warnings == whole.warnings  # type: ignore[attr-defined]
    assert (res.t_first, res.t_last) == (tr.t[0], tr.t[-1])  # type: ignore[attr-defined]


def test_a_split_in_a_later_chunk_names_its_row(log: Log) -> None:
    ti = log.imu.t.copy()
    ti[5000:] += 1000.0
    jumped = replace(log, imu=replace(log.imu, t=ti))
    with pytest.raises(InputError, match="sample 5000, field 't': imu time 1025"):
        _run_chunked(jumped, [[3000, 4999], [], [], []])


def test_streams_that_do_not_overlap_are_refused_in_chunks(log: Log) -> None:
    late = replace(log, flow=replace(log.flow, t=log.flow.t + 100.0), wheels=None)
    with pytest.raises(InputError, match="do not overlap"):
        _run_chunked(late, [[3000], [500], [], []])


@pytest.mark.parametrize("source", ["flow", "wheels"])
def test_a_csv_log_read_in_chunks_gives_the_whole_runs_numbers(log: Log, tmp_path, source) -> None:  # type: ignore[no-untyped-def]
    from flowodom.io import read_log_dir, write_log_dir
    from flowodom.io.logdir import read_log_dir_chunks

    d = tmp_path / "log"
    write_log_dir(log, d)
    sets = (*SETS, f"speed.source={source}")  # wheels: the head must carry the wheels too
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        whole = run(read_log_dir(d), sets=sets)
        head, chunks = read_log_dir_chunks(d, rows=777)  # chunks end anywhere in each file
        rows: list[np.ndarray] = []
        res = run_chunks(head, chunks, rows.append, sets=sets)
    out = np.concatenate(rows)
    tr = whole.trajectory
    assert len(out) == len(tr) and len(rows) > 4
    np.testing.assert_allclose(out[:, S.OUT_POS : S.OUT_POS + 3], tr.position, atol=1e-9)
    np.testing.assert_allclose(out[:, S.OUT_COV : S.OUT_COV + 21], tr.cov_upper, atol=1e-12)
    assert res.warnings == whole.warnings and len(res.windows) == len(whole.windows)


def test_run_log_dir_writes_what_the_command_writes(log: Log, tmp_path: Path) -> None:
    """The library's one call (a path in, a trajectory file out, bounded memory) is the
    chunked run of `flowodom run`: the same file; a configuration that needs the whole log is
    refused before anything is read."""
    from flowodom.chunked import run_log_dir
    from flowodom.cli import main
    from flowodom.errors import ConfigError
    from flowodom.io import write_log_dir

    d = tmp_path / "log"
    write_log_dir(log, d)
    sets = [f"--set={s}" for s in SETS]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        assert main(["run", str(d), "-o", str(tmp_path / "cli.csv"), *sets]) == 0
        res = run_log_dir(d, tmp_path / "lib.csv", sets=SETS)
    assert (tmp_path / "lib.csv").read_bytes() == (tmp_path / "cli.csv").read_bytes()
    assert res.rows == len((tmp_path / "lib.csv").read_text().splitlines()) - 1
    with pytest.raises(ConfigError, match="initial.time_s needs the whole log"):
        run_log_dir(d, tmp_path / "no.csv", sets=[*SETS, "initial.time_s=1"])
    assert not (tmp_path / "no.csv").exists()


def test_a_bad_row_in_a_later_chunk_is_named(log: Log, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from flowodom.io import write_log_dir
    from flowodom.io.logdir import read_log_dir_chunks

    d = tmp_path / "log"
    write_log_dir(log, d)
    lines = (d / "imu.csv").read_text().splitlines()
    t_prev = lines[5001].split(",")[0]
    lines[5002] = ",".join([t_prev, *lines[5002].split(",")[1:]])  # line 5003 repeats 5002's t
    (d / "imu.csv").write_text("\n".join(lines) + "\n")
    head, chunks = read_log_dir_chunks(d, rows=1000)
    with pytest.raises(InputError, match=r"imu\.csv, row 5003, field 't': time .* is duplicated"):
        run_chunks(head, chunks, lambda rows: None, sets=SETS)
    lines[5002] = lines[5002].replace(",", ",x", 1)  # a non-numeric cell: located by the scan
    (d / "imu.csv").write_text("\n".join(lines) + "\n")
    head, chunks = read_log_dir_chunks(d, rows=1000)
    with pytest.raises(InputError, match=r"row 5003, field 'gx': non-numeric"):
        run_chunks(head, chunks, lambda rows: None, sets=SETS)


def _read_in_chunks(d: Path, rows: int = 777) -> None:
    """Read a log directory in chunks to the end (every check made), as a chunked run does."""
    from flowodom.io.logdir import read_log_dir_chunks

    _, chunks = read_log_dir_chunks(d, rows=rows)
    for stream in chunks:
        for _ in stream:
            pass


@pytest.mark.parametrize(
    ("stream", "stretch", "expect"),
    [
        # The block from row 32770 on is mostly in g: refused, whole and in chunks alike (the
        # whole log's median was fine: accepted whole, refused in chunks).
        ("imu", slice(40000, None), r"imu\.csv, row 32770, field 'ax': median accelerometer "),
        # Heights in mm from the start: refused. Above 100 m after the first block (a drone
        # cruising high) is a height, not mm: accepted.
        ("flow", slice(0, None), r"flow\.csv, row 2, field 'height': median height "),
        ("flow", slice(22000, None), None),
        # A short stretch fills a chunk but not a block: accepted both ways (it was refused in
        # chunks, accepted whole).
        ("imu", slice(20000, 21500), None),
    ],
)
def test_units_are_checked_on_the_same_samples_whole_and_in_chunks(
    tmp_path: Path, stream: str, stretch: slice, expect: str | None
) -> None:
    from flowodom.checks import UNIT_BLOCK
    from flowodom.io import read_log_dir, write_log_dir

    log = planar_log(duration=340.0)  # 68000 IMU and 34000 flow samples: 4 and 2 blocks
    assert len(log.imu.t) > 4 * UNIT_BLOCK and len(log.flow.t) > 2 * UNIT_BLOCK
    if stream == "imu":
        accel = log.imu.accel.copy()
        accel[stretch] /= 9.80665  # in g
        log = replace(log, imu=replace(log.imu, accel=accel))
    else:
        height = log.flow.height.copy()
        height[stretch] *= 1000.0  # in mm
        log = replace(log, flow=replace(log.flow, height=height))
    d = tmp_path / "log"
    write_log_dir(log, d)
    if expect is None:
        read_log_dir(d)
        _read_in_chunks(d)
        return
    with pytest.raises(InputError, match=expect) as whole:
        read_log_dir(d)
    with pytest.raises(InputError) as chunked:
        _read_in_chunks(d)
    assert str(chunked.value) == str(whole.value)


def test_a_bad_cell_late_in_a_file_is_found_in_bounded_memory(tmp_path: Path) -> None:
    import tracemalloc

    from flowodom.io.tables import read_table_chunks

    n = 100_000  # 5 MB of CSV; its cells as Python floats in lists would be 22 MB
    p = tmp_path / "imu.csv"
    body = "".join(f"{0.005 * i:.3f},0.125,0.125,0.125,0.125,0.125,9.8\n" for i in range(n - 1))
    p.write_text(f"t,gx,gy,gz,ax,ay,az\n{body}{0.005 * n:.3f},0.1,0.1,x,0.1,0.1,9.8\n")
    tracemalloc.start()
    try:
        with pytest.raises(InputError, match=rf"imu\.csv, row {n + 1}, field 'gz': non-numeric"):
            for _ in read_table_chunks(p, ("t",), rows=1000):
                pass
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 4e6, peak  # a block's rows, not the file's


@pytest.mark.parametrize("cell", ["1_0", "\uff11", "0x10"])
def test_a_cell_python_reads_but_csv_does_not_is_refused_whole_and_in_chunks(
    tmp_path: Path, cell: str
) -> None:
    # float() reads '1_0' as 10 and a full-width digit as 1: accepted whole (by the slow
    # reader), refused in chunks ('not a readable CSV table').
    from flowodom.io.tables import read_table, read_table_chunks

    p = tmp_path / "flow.csv"
    lines = [f"{0.01 * i:.2f},0.3,0.0,0.4" for i in range(20000)]
    lines[15000] = f"150.00,0.3,{cell},0.4"
    p.write_text("t,vx,vy,height\n" + "\n".join(lines) + "\n", encoding="utf-8")
    expect = f"flow.csv, row 15002, field 'vy': non-numeric value {cell!r}"
    with pytest.raises(InputError, match=re.escape(expect)):
        read_table(p, ("t",))
    with pytest.raises(InputError, match=re.escape(expect)):
        for _ in read_table_chunks(p, ("t",), rows=300):
            pass


def test_a_stream_far_from_the_others_does_not_size_the_window_buffer(log: Log) -> None:
    # One stationary sample 1e9 s on: the verdict buffer was sized by the span (240 GB).
    from flowodom.log import StationaryStream

    far = StationaryStream(np.array([0.0, 1e9]), np.array([False, False]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        got = run(replace(log, stationary=far), sets=SETS).trajectory
        want = run(replace(log, stationary=None), sets=SETS).trajectory
    np.testing.assert_array_equal(got.position, want.position)


def test_a_run_that_needs_the_whole_log_does_not_read_it_in_chunks_first(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # It read every stream's first chunks, and left a thread per stream reading ahead.
    import flowodom.chunked as chunked
    from flowodom.cli import main
    from flowodom.io import write_log_dir

    d = tmp_path / "log"
    write_log_dir(planar_log(duration=3.0), d)

    def refused(*args: object, **kwargs: object) -> None:
        raise AssertionError("read in chunks")

    monkeypatch.setattr(chunked, "read_log_dir_chunks", refused)
    assert main(["run", str(d), "-o", str(tmp_path / "t.csv"), "--set", "initial.time_s=1"]) == 0


def test_a_reader_thread_ends_when_its_chunks_are_dropped() -> None:
    import threading

    from flowodom.io.logdir import _ahead

    before = set(threading.enumerate())
    it = _ahead(iter(range(10)))
    assert next(it) == 0
    (reader,) = set(threading.enumerate()) - before
    it.close()  # as when another stream's error ends the run
    reader.join(5.0)
    assert not reader.is_alive()
