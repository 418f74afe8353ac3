"""Numeric tables (CSV or Parquet): fast reads with exact error locations, atomic writes."""

from __future__ import annotations

import csv
import io
import itertools
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
from numpy.typing import NDArray

from ..atomic import atomic_path, special_kind
from ..errors import InputError

Columns = dict[str, np.ndarray]


def read_table(
    path: Path,
    required: tuple[str, ...],
    text_columns: tuple[str, ...] = (),
    keep: tuple[str, ...] | None = None,
) -> Columns:
    """Read every column of a CSV or Parquet file as float64 (text_columns stay strings);
    with `keep`, only those columns (the others, whatever they hold, are dropped).

    Raises InputError naming the file, the CSV line and the column for a missing column,
    a non-numeric cell or an empty table.
    """
    _check_readable(path)
    if path.suffix == ".parquet":
        # pyarrow.parquet is imported where a Parquet file is read or written: its import
        # (pyarrow.fs, ssl: 0.06-0.09 s) slowed every command that reads only CSV.
        import pyarrow.parquet as pq

        try:
            table = pq.read_table(path)
        except (pa.ArrowException, OSError) as e:
            raise InputError(str(path), f"not a readable Parquet file: {e}") from None
        cols = {
            name: _numpy(table.column(name))
            for name in table.column_names
            if keep is None or name in keep
        }
        first = 0
    else:
        cols = _read_csv(path, text_columns, keep)
        first = 2
    missing = [c for c in required if c not in cols]
    if missing:
        names = column_names(path)
        raise InputError(
            str(path), f"missing column(s) {', '.join(missing)} (has: {', '.join(names) or 'none'})"
        )
    out: Columns = {}
    for name, values in cols.items():
        if name in text_columns:
            out[name] = np.asarray(values, dtype=object)
            continue
        try:
            out[name] = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            bad = next(i for i, v in enumerate(values) if not _is_number(v))
            raise InputError(
                str(path), f"non-numeric value {str(values[bad])!r}", row=first + bad, field=name
            ) from None
    if not out or len(next(iter(out.values()))) == 0:
        raise InputError(str(path), "table has no data rows")
    return out


def _is_number(v: Any) -> bool:
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return v is not None


def _read_csv(
    path: Path, text_columns: tuple[str, ...], keep: tuple[str, ...] | None
) -> dict[str, Any]:
    names = _header(path)
    _check_complete_last_line(path)
    if keep is not None:
        # Columns not kept are read as text, so that whatever they hold is no error.
        text_columns = (*text_columns, *(n for n in names if n not in keep))
    types = {n: (pa.string() if n in text_columns else pa.float64()) for n in names}
    # Columns not kept are not converted at all: as text, a simulated truth's 15 unused
    # columns held 1.3 GB of a 6 h log's strings while it was read.
    wanted = [n for n in names if keep is None or n in keep]
    try:
        table = pacsv.read_csv(
            path,
            read_options=pacsv.ReadOptions(column_names=names, skip_rows=1),
            convert_options=pacsv.ConvertOptions(
                column_types=types, strings_can_be_null=False, include_columns=wanted
            ),
        )
        cols = {n: _numpy(table.column(n)) for n in wanted}
        del table
        # What Arrow's allocator freed goes back to the system, not kept for a next table.
        pa.default_memory_pool().release_unused()
    except pa.ArrowInvalid:
        # The fast reader failed; scan slowly to say exactly which line and field is wrong.
        with _open_text(path) as f:
            f.readline()  # the header
            cols = _joined(names, _scan_csv(path, names, text_columns, f, 2))
    return cols if keep is None else {n: v for n, v in cols.items() if n in keep}


def _numpy(column: pa.ChunkedArray) -> np.ndarray:
    """A table's column as numpy: float64 (a null is NaN), an object array of str, or (other
    types, from a Parquet file) Arrow's own `to_numpy`, which imports pandas: 0.4 s of every
    command's start and of every fleet worker's first task, which floats and names do not
    need."""
    if column.type == pa.string():
        return np.array(column.to_pylist(), dtype=object)
    if column.type != pa.float64():
        return column.to_numpy()
    out = np.empty(len(column))
    at = 0
    for chunk in column.chunks:
        n = len(chunk)
        validity, data = chunk.buffers()
        part = out[at : at + n]
        part[:] = np.frombuffer(data, dtype=np.float64, count=n, offset=8 * chunk.offset)
        if chunk.null_count:
            bits = np.unpackbits(np.frombuffer(validity, dtype=np.uint8), bitorder="little")
            part[bits[chunk.offset : chunk.offset + n] == 0] = np.nan
        at += n
    return out


def arrow_array(values: Sequence[Any] | np.ndarray, kind: pa.DataType | None = None) -> pa.Array:
    """An Arrow array of a 1-D numeric numpy array (its own type), or of a list of float, bool
    or string values (None: null) of type `kind`, built from buffers: `pa.array` imports
    pandas (0.3-0.4 s) to ask whether the values are pandas objects. Other values go through
    `pa.array`."""
    if isinstance(values, np.ndarray):
        is_text = values.dtype.kind == "U" or (
            values.dtype.kind == "O"
            and values.size > 0
            and all(isinstance(v, str) for v in values.flat)
        )
        if values.ndim == 1 and is_text and kind in (None, pa.string()):
            # Names and reasons (a run's calibration windows): from buffers as lists are.
            return arrow_array(values.tolist(), pa.string())
        numeric = values.ndim == 1 and values.dtype.kind in "fiu" and values.dtype.isnative
        if not numeric or kind is not None:
            return pa.array(values, kind)
        v = np.ascontiguousarray(values)
        return pa.Array.from_buffers(pa.from_numpy_dtype(v.dtype), len(v), [None, pa.py_buffer(v)])
    if kind not in (pa.float64(), pa.bool_(), pa.string()):
        return pa.array(values, kind)
    n = len(values)
    null = np.array([v is None for v in values], bool)
    validity = pa.py_buffer(np.packbits(~null, bitorder="little")) if null.any() else None
    if kind == pa.string():
        text = [b"" if v is None else str(v).encode() for v in values]
        ends = np.cumsum([len(b) for b in text], dtype=np.int64)
        if n and ends[-1] >= 2**31:  # past int32 offsets: Arrow's large strings
            return pa.array(values, kind)
        offsets = np.concatenate([[0], ends]).astype(np.int32)
        data = [pa.py_buffer(offsets), pa.py_buffer(b"".join(text))]
        return pa.Array.from_buffers(kind, n, [validity, *data])
    if kind == pa.bool_():
        bits = np.packbits(np.array([bool(v) for v in values], bool), bitorder="little")
        return pa.Array.from_buffers(kind, n, [validity, pa.py_buffer(bits)])
    floats = np.array([np.nan if v is None else v for v in values], np.float64)
    return pa.Array.from_buffers(kind, n, [validity, pa.py_buffer(floats)])


def _check_readable(path: Path) -> None:
    """An InputError for a table that is missing, or a pipe, device, socket or directory."""
    if not path.exists():
        raise InputError(str(path), "file not found")
    kind = special_kind(path)
    if kind is not None:
        raise InputError(str(path), f"is {kind}, not a table file")


def read_table_chunks(
    path: Path, required: tuple[str, ...], rows: int
) -> Iterator[tuple[int, Columns]]:
    """A CSV file's numeric columns in chunks of roughly `rows` rows (at least one chunk),
    each with the index of its first row: for files too long to hold. Errors as
    `read_table`'s."""
    _check_readable(path)
    names = _header(path)
    missing = [c for c in required if c not in names]
    if missing:
        raise InputError(
            str(path), f"missing column(s) {', '.join(missing)} (has: {', '.join(names)})"
        )
    _check_complete_last_line(path)
    read = pacsv.ReadOptions(column_names=names)
    convert = pacsv.ConvertOptions(
        column_types={n: pa.float64() for n in names}, strings_can_be_null=False
    )
    # Blocks of whole lines, each parsed as one table on every core: pyarrow's own streaming
    # reader parses far ahead of what is taken (half a file held before the first chunk).
    block = max(rows * 100, 1 << 14)  # bytes: a sensor row is some 100 characters
    first = 0
    with path.open("rb") as f:
        offset = len(f.readline())  # of the block in the file (bytes)
        rest = b""
        while data := f.read(block):
            buf = rest + data
            cut = buf.rfind(b"\n") + 1
            buf, rest = buf[:cut], buf[cut:]
            if buf:
                cols = _parse_block(path, names, buf, offset, read, convert)
                yield first, cols
                first += len(cols[names[0]])
                offset += len(buf)
    if first == 0:
        raise InputError(str(path), "table has no data rows")


def _parse_block(
    path: Path,
    names: list[str],
    buf: bytes,
    offset: int,
    read: pacsv.ReadOptions,
    convert: pacsv.ConvertOptions,
) -> Columns:
    """One block of whole lines of `path`, from byte `offset` on, as columns."""
    try:
        table = pacsv.read_csv(pa.py_buffer(buf), read_options=read, convert_options=convert)
    except pa.ArrowInvalid:
        # The fast reader failed: scan this block slowly, as `read_table` scans the file, to
        # say which line and field is wrong (or read what only the slow reader reads, such
        # as spaces around numbers). Its first line's number costs a pass over the bytes
        # before it, made only here.
        line = _lines_before(path, offset) + 1
        text = io.StringIO(buf.decode("utf-8", errors="replace"), newline="")
        return _joined(names, _scan_csv(path, names, (), text, line))
    return {n: _numpy(table.column(n)) for n in names}


def _lines_before(path: Path, offset: int) -> int:
    """How many lines of `path` end before byte `offset` (read a megabyte at a time)."""
    lines = 0
    with path.open("rb") as f:
        while offset > 0 and (data := f.read(min(offset, 1 << 20))):
            lines += data.count(b"\n")
            offset -= len(data)
    return lines


def _open_text(path: Path) -> TextIO:
    # Bytes that are not UTF-8 become U+FFFD: the cell is then named as non-numeric.
    return path.open("r", newline="", encoding="utf-8-sig", errors="replace")


def column_names(path: Path) -> list[str]:
    """A CSV or Parquet table's column names, without reading its rows."""
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        try:
            return list(pq.read_schema(path).names)
        except (pa.ArrowException, OSError) as e:
            raise InputError(str(path), f"not a readable Parquet file: {e}") from None
    return _header(path)


def _header(path: Path) -> list[str]:
    """The column names of a CSV file's header line, each once (after a UTF-8 byte-order
    mark, which spreadsheet programs write)."""
    try:
        with path.open("r", newline="", encoding="utf-8-sig") as f:
            header = f.readline()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(str(path), f"cannot read: {e}") from None
    if not header.strip():
        raise InputError(str(path), "file is empty (no header line)")
    try:
        names = [h.strip() for h in next(csv.reader([header]), [])]
    except csv.Error as e:
        raise InputError(str(path), f"not a CSV table: {e}", row=1) from None
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InputError(str(path), f"column(s) {', '.join(twice)} named twice", row=1)
    return names


def _check_complete_last_line(path: Path) -> None:
    # A logger cut off by a power loss leaves a last line without its line end, which may
    # still parse as numbers (a value cut short): refuse it rather than read a wrong value.
    with path.open("rb") as f:
        f.seek(0, 2)
        size = f.tell()
        f.seek(max(0, size - 1))
        if size and f.read(1) not in (b"\n", b"\r"):
            f.seek(0)
            rows = sum(1 for _ in f)
            raise InputError(
                str(path),
                "last line has no line end: the file looks truncated (if that line is "
                "complete, end it with a newline)",
                row=rows,
            )


SCAN_ROWS = 1 << 14  # rows the slow reader holds as Python objects at a time


def _scan_csv(
    path: Path,
    names: list[str],
    text_columns: tuple[str, ...],
    text: TextIO,
    first_line: int,
    rows: int = SCAN_ROWS,
) -> Iterator[Columns]:
    """The CSV lines of `text` (line `first_line` of `path` on) as columns, `rows` rows at
    a time, each cell checked: the slow reader, which names the line and field that is
    wrong, in memory bounded by `rows` whatever the file's length."""
    reader = csv.reader(text)
    while True:
        cols: dict[str, list[Any]] = {n: [] for n in names}
        for row in _csv_rows(path, reader, first_line, rows):
            line = first_line + reader.line_num - 1
            if not row or all(not c.strip() for c in row):
                raise InputError(str(path), "empty line", row=line)
            if len(row) != len(names):
                raise InputError(
                    str(path),
                    f"has {len(row)} fields, the header has {len(names)} (truncated line?)",
                    row=line,
                )
            for n, cell in zip(names, row, strict=True):
                if n in text_columns:
                    cols[n].append(cell.strip())
                    continue
                try:
                    # Python's float() reads more than a CSV number: '1_0', non-ASCII digits.
                    if "_" in cell or not cell.isascii():
                        raise ValueError(cell)
                    cols[n].append(float(cell))
                except ValueError:
                    shown = (
                        repr(cell)
                        if len(cell) <= 40
                        else f"{cell[:40]!r}... ({len(cell)} characters)"
                    )
                    raise InputError(
                        str(path), f"non-numeric value {shown}", row=line, field=n
                    ) from None
        got = len(cols[names[0]])
        if got:
            yield {
                n: np.array(v, dtype=object if n in text_columns else np.float64)
                for n, v in cols.items()
            }
        if got < rows:
            return


def _csv_rows(path: Path, reader: Any, first_line: int, rows: int) -> Iterator[list[str]]:
    """Up to `rows` rows of `reader` (a csv.reader), its own errors (a cell longer than its
    field limit, 131072 characters) one line naming the line."""
    try:
        yield from itertools.islice(reader, rows)
    except csv.Error as e:
        raise InputError(
            str(path), f"not a CSV table: {e}", row=first_line + reader.line_num - 1
        ) from None


def _joined(names: list[str], parts: Iterable[Columns]) -> Columns:
    """The columns of consecutive blocks of rows as one table."""
    blocks = list(parts)
    if not blocks:
        return {n: np.empty(0) for n in names}
    return {n: np.concatenate([b[n] for b in blocks]) for n in names}


def write_table(
    path: str | Path,
    columns: Mapping[str, np.ndarray],
    block: tuple[Sequence[str], Sequence[np.ndarray]] | None = None,
) -> None:
    """Write columns as CSV (or Parquet when the name ends in .parquet), atomically.

    `block` (names, arrays of shape (N,) or (N, m)) adds the arrays' columns after them,
    rounded to float32 and in CSV written as '%.7g' (their 7 significant digits); trailing
    float32 columns are written so too.
    """
    names = list(columns)
    k = len(names)
    while k and np.asarray(columns[names[k - 1]]).dtype == np.float32:
        k -= 1
    lead = {n: columns[n] for n in names[:k]}
    tail_names = names[k:]
    parts = [np.asarray(columns[n])[:, None] for n in tail_names]
    if block is not None:
        tail_names += list(block[0])
        parts += [a[:, None] if a.ndim == 1 else a for a in map(np.asarray, block[1])]
    n_rows = len(next(iter(columns.values()))) if columns else len(parts[0]) if parts else 0
    tail = np.empty((n_rows, len(tail_names)), dtype=np.float32)
    if parts:
        np.concatenate(parts, axis=1, out=tail, casting="same_kind")
    with atomic_path(path) as tmp:
        if str(path).endswith(".parquet"):
            import pyarrow.parquet as pq

            cols = {n: arrow_array(np.asarray(v)) for n, v in lead.items()}
            cols.update({n: arrow_array(tail[:, j]) for j, n in enumerate(tail_names)})
            pq.write_table(pa.table(cols), tmp)
        else:
            # A plain header line (pyarrow would quote the names).
            with tmp.open("wb") as f:
                f.write((",".join([*lead, *tail_names]) + "\n").encode())
                for part in _csv_parts(lead, tail):
                    f.write(part)


def _csv_parts(
    lead: Mapping[str, np.ndarray], tail: NDArray[np.float32], rows: int = 50_000
) -> Iterator[bytes]:
    """CSV text in row blocks, in order, formatted on every core: formatting numbers is most
    of the time a long trajectory takes to write. pyarrow formats the `lead` columns and
    `csvfloat` the float32 `tail` (N, k), both without the GIL."""
    from . import csvfloat  # here: it compiles with numba, which reading a log never needs

    head = pa.table({n: arrow_array(v) for n, v in lead.items()}) if lead else None

    def text(i: int) -> bytes:
        lines = b"" if head is None else _format_csv(head.slice(i, rows)).to_pybytes()
        return csvfloat.format_rows(lines, tail[i : i + rows]) if tail.shape[1] else lines

    starts = range(0, max(len(tail), 1), rows)
    with ThreadPoolExecutor(min(threads(), len(starts))) as pool:
        yield from pool.map(text, starts)


def threads() -> int:
    """Threads to format or parse on: OMP_NUM_THREADS when set, as pyarrow's own pool
    honours it (Dask sets 1 in each worker, whose siblings have the other cores), else every
    core this process may use."""
    given = os.environ.get("OMP_NUM_THREADS", "")
    if given.isdigit() and int(given) > 0:
        return int(given)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(cores or 1, 1)


def csv_rows(lead: Mapping[str, np.ndarray], tail: NDArray[np.float32]) -> bytes:
    """The CSV lines (no header) of one block of rows, as `write_table` writes them: the
    `lead` columns at full precision, then `tail`'s columns as float32 ('%.7g')."""
    return b"".join(_csv_parts(lead, tail))


def _format_csv(table: pa.Table) -> pa.Buffer:
    sink = pa.BufferOutputStream()
    options = pacsv.WriteOptions(include_header=False, quoting_style="none")
    pacsv.write_csv(table, sink, write_options=options)
    return sink.getvalue()
