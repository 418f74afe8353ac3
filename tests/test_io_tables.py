"""Tables: the compiled '%.7g' formatter against C's, CSV/Parquet round trips in row order
across the blocks formatted in parallel, and reading only the columns asked for."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flowodom.errors import InputError
from flowodom.io.csvfloat import format_rows
from flowodom.io.tables import _numpy, arrow_array, read_table, write_table

SPECIAL = [0.0, -0.0, np.nan, np.inf, -np.inf, 1e-5, 1e-4, 9.9999e-5, 1e7, 9999999.5, 1e10]
SPECIAL += [0.1, 1 / 3, 2.0**-11, 123456789.0, 1.4e-45, 3.4e38, 1e-40, 100.0, 1.0, -2.5e-7]


def test_g7_equals_c_printf_over_the_float32_range() -> None:
    """Random magnitudes, random bit patterns (subnormals, every exponent) and edge cases."""
    rng = np.random.default_rng(7)
    n = 200_000
    v = (rng.standard_normal(n) * 10.0 ** rng.uniform(-45, 38, n)).astype(np.float32)
    patterns = rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32).view(np.float32)
    v = np.concatenate([v, patterns[np.isfinite(patterns)], np.array(SPECIAL, dtype=np.float32)])
    got = format_rows(b"", v[:, None]).decode().split("\n")[:-1]
    want = [f"{float(x):.7g}" for x in v]  # C's %.7g
    assert got == want


def test_lines_and_values_join_row_by_row() -> None:
    values = np.array([[1.5, -2.0], [np.nan, 1e-30]], dtype=np.float32)
    assert format_rows(b"0.1,a\n2,b\n", values) == b"0.1,a,1.5,-2\n2,b,nan,1e-30\n"


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_round_trip_in_row_order_across_blocks(tmp_path: Path, suffix: str) -> None:
    rng = np.random.default_rng(8)
    n = 120_001  # three formatting blocks
    t = np.cumsum(rng.uniform(0.001, 0.01, n)) + 1.7e9  # unix time: needs all 17 digits
    block = rng.standard_normal((n, 3)) * 10.0 ** rng.uniform(-20, 5, (n, 3))
    block[5, 1] = np.nan
    last = rng.standard_normal(n).astype(np.float32)
    path = tmp_path / f"table{suffix}"
    write_table(path, {"t": t, "k": np.arange(n), "last": last}, (("a", "b", "c"), [block]))
    back = read_table(path, ("t",))
    assert list(back) == ["t", "k", "last", "a", "b", "c"]
    np.testing.assert_array_equal(back["t"], t)
    np.testing.assert_array_equal(back["k"], np.arange(n))
    single = block.astype(np.float32).astype(np.float64)
    for j, name in enumerate("abc"):
        # 7 significant digits of the float32 value: within half a unit of the 7th digit.
        np.testing.assert_allclose(back[name], single[:, j], rtol=5e-7, atol=0.0)
    assert np.isnan(back["b"][5])
    np.testing.assert_allclose(back["last"], last, rtol=5e-7, atol=0.0)


def test_empty_tables_write_only_the_header(tmp_path: Path) -> None:
    path = tmp_path / "empty.csv"
    write_table(path, {"t": np.empty(0)}, (("a", "b"), [np.empty((0, 2))]))
    assert path.read_text() == "t,a,b\n"


def test_read_table_keeps_only_the_columns_asked_for(tmp_path: Path) -> None:
    p = tmp_path / "ref.csv"
    p.write_text("t,x,y,surface\n0,1,2,sand\n1,2,3,mud\n")
    c = read_table(p, ("t",), keep=("t", "x", "y"))
    assert set(c) == {"t", "x", "y"} and c["y"].tolist() == [2.0, 3.0]
    with pytest.raises(InputError, match="non-numeric value 'sand'"):
        read_table(p, ("t",))
    # A kept column still names the file, line and field of a bad value.
    p.write_text("t,x,y,surface\n0,1,2,sand\n1,2,oops,mud\n")
    with pytest.raises(InputError, match=r"ref\.csv, row 3, field 'y': non-numeric value 'oops'"):
        read_table(p, ("t",), keep=("t", "x", "y"))
    # A missing column is named with what the header has, kept or not.
    p.write_text("time,east,north\n0,1,2\n")
    with pytest.raises(InputError, match="missing column.*t .*has: time, east, north"):
        read_table(p, ("t",), keep=("t", "x"))
    p.write_text("t,x,x\n0,1,2\n")
    with pytest.raises(InputError, match="x named twice"):
        read_table(p, ("t",))
    q = tmp_path / "ref.parquet"
    pq.write_table(pa.table({"t": [0.0, 1.0], "x": [1.0, 2.0], "note": ["a", "b"]}), q)
    assert set(read_table(q, ("t",), keep=("t", "x"))) == {"t", "x"}


@given(
    chunks=st.lists(
        st.lists(st.one_of(st.none(), st.floats(allow_nan=False, width=64)), max_size=40),
        max_size=4,
    ),
    start=st.integers(0, 5),
)
@settings(max_examples=200, deadline=None)
def test_csv_columns_convert_as_arrow_s_own_to_numpy(chunks: list, start: int) -> None:
    """Chunked float columns with nulls and offsets (sliced chunks) give what Arrow's
    to_numpy gives (an empty cell is NaN), and a writable array."""
    column = pa.chunked_array([pa.array(c, pa.float64()) for c in chunks], pa.float64())
    column = column.slice(min(start, len(column)))
    got = _numpy(column)
    np.testing.assert_array_equal(got, column.to_numpy())
    assert got.dtype == np.float64 and got.flags.writeable
    names = pa.chunked_array([pa.array(["a", "", "b"]), pa.array(["c"])])
    assert list(_numpy(names)) == ["a", "", "b", "c"]


def test_reading_a_log_directory_imports_neither_pandas_nor_the_ros_reader(
    tmp_path: Path,
) -> None:
    import subprocess
    import sys

    from flowodom.sim import simulate, write_sim

    write_sim(simulate("moses-lake-night", 0, {"path.length_m": 5.0}), tmp_path / "log")
    code = (
        "import sys; from flowodom.io import read_log;"
        f"read_log({str(tmp_path / 'log')!r});"
        "print(sorted(m for m in ('pandas', 'flowodom.io.rosbag', 'rosbags') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_reading_and_writing_a_csv_does_not_import_pandas(tmp_path: Path) -> None:
    """pyarrow's to_numpy and pa.array import pandas (0.4 s of a command's start)."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np; from pathlib import Path;"
        "from flowodom.io.tables import _numpy, arrow_array, read_table, write_table;"
        f"p = Path({str(tmp_path / 't.csv')!r});"
        "write_table(p, {'t': np.arange(3.0), 'why': np.array(['a', 'b', 'c'], object),"
        "'x': np.ones(3, np.float32)});"
        "read_table(p, ('t', 'x'), ('why',)); print('pandas' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@given(
    floats=st.lists(st.one_of(st.none(), st.floats(width=64))),
    flags=st.lists(st.one_of(st.none(), st.booleans())),
    names=st.lists(st.one_of(st.none(), st.text())),
)
@settings(max_examples=200, deadline=None)
def test_arrow_arrays_from_buffers_equal_pa_array(floats: list, flags: list, names: list) -> None:
    """Nulls, NaN, empty and non-ASCII strings: what `pa.array` builds (pandas-free)."""
    for values, kind in ((floats, pa.float64()), (flags, pa.bool_()), (names, pa.string())):
        got = arrow_array(values, kind)
        got.validate(full=True)
        assert got.to_pylist() == pa.array(values, kind).to_pylist() or kind == pa.float64()
        assert got.null_count == sum(v is None for v in values)
    want = [v if v is None or v == v else "nan" for v in floats]  # NaN != NaN
    got_f = [
        v if v is None or v == v else "nan" for v in arrow_array(floats, pa.float64()).to_pylist()
    ]
    assert got_f == want
    a = np.array([1.5, np.nan, -0.0, np.inf])
    assert str(arrow_array(a).to_pylist()) == str(a.tolist())  # NaN a value, not a null


def test_arrow_arrays_of_numpy_columns_keep_their_type_and_values() -> None:
    block = np.arange(12, dtype=np.float32).reshape(4, 3)
    column = arrow_array(block[:, 1])  # a strided view
    assert column.type == pa.float32() and column.to_pylist() == [1.0, 4.0, 7.0, 10.0]
    assert arrow_array(np.arange(3)).type == pa.int64()
    for text in (np.array(["a", "", "é"]), np.array(["a", "", "é"], object)):
        assert arrow_array(text).equals(pa.array(text))
    assert arrow_array(np.array([b"a"], object)).equals(pa.array([b"a"]))  # through pa.array


def test_reading_and_writing_csv_imports_no_parquet(tmp_path: Path) -> None:
    """pyarrow.parquet (pyarrow.fs, ssl) is imported only for a Parquet file."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np; from pathlib import Path;"
        "from flowodom.io.tables import read_table, write_table;"
        f"p = Path({str(tmp_path / 'a.csv')!r});"
        "write_table(p, {'t': np.arange(3.0), 'x': np.ones(3)}); read_table(p, ('t',));"
        "print('pyarrow.parquet' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_columns_not_kept_are_never_held_as_text(tmp_path: Path) -> None:
    import subprocess
    import sys

    # A truth file's wide text columns beside the few kept: Arrow's allocator never holds a
    # column's worth of their strings (a 6 h simulated truth's took 1.3 GB while read).
    p = tmp_path / "truth.csv"
    n = 200_000
    note = "x" * 200
    p.write_text("t,x,note\n" + "".join(f"{i},{i * 0.5},{note}\n" for i in range(n)))
    code = (
        "import pyarrow as pa, sys; from pathlib import Path;"
        "from flowodom.io.tables import read_table;"
        f"c = read_table(Path(sys.argv[1]), ('t',), keep=('t', 'x')); assert len(c['x']) == {n};"
        "print(pa.default_memory_pool().max_memory())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(p)], capture_output=True, text=True, check=True
    )
    assert int(out.stdout) < n * len(note)  # less than the note column's strings (48 MB before)
