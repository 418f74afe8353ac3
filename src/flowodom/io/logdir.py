"""The log directory format (docs/log-format.md): one table per stream, plus meta.toml."""

from __future__ import annotations

import itertools
import queue
import threading
from collections.abc import Iterator
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from ..atomic import reported, write_atomic_text
from ..checks import Origin, accel_check, height_check
from ..config import build_config, read_toml
from ..errors import InputError
from ..log import (
    Chunk,
    FlowStream,
    ImuStream,
    Log,
    MagStream,
    OrientationStream,
    ReferenceStream,
    StationaryStream,
    WheelStream,
)
from .recording import Recording
from .tables import Columns, column_names, read_table, read_table_chunks, write_table

STREAMS = ("imu", "flow", "wheels", "stationary", "reference", "mag", "orientation")
TABLE_EXTENSIONS = (".csv", ".parquet")
LOG_FILES = (*(f"{stem}.csv" for stem in STREAMS), "meta.toml")  # what write_log_dir writes


def log_dir_files(d: Path) -> list[Path]:
    """Every file reading log directory `d` may read (existing or not), truth.csv included."""
    tables = [d / f"{stem}{ext}" for stem in STREAMS for ext in TABLE_EXTENSIONS]
    return [*tables, d / "meta.toml", d / "truth.csv"]


def _find(d: Path, stem: str) -> Path | None:
    for ext in TABLE_EXTENSIONS:
        p = d / f"{stem}{ext}"
        if p.exists():
            return p
    return None


def _origin(p: Path) -> Origin:
    return Origin(str(p), "row", 0 if p.suffix == ".parquet" else 2)


def _stack(c: Columns, names: tuple[str, ...]) -> np.ndarray:
    return np.column_stack([c[n] for n in names]).astype(np.float64)


IMU_COLUMNS = ("t", "gx", "gy", "gz", "ax", "ay", "az")


def _flow_columns(kind: str) -> tuple[str, ...]:
    return ("t", "vx", "vy", "height") if kind == "metric" else ("t", "wx", "wy", "height")


def _imu_stream(c: Columns, o: Origin) -> ImuStream:
    return ImuStream(c["t"], _stack(c, ("gx", "gy", "gz")), _stack(c, ("ax", "ay", "az")), o)


def _flow_stream(c: Columns, o: Origin, kind: str) -> FlowStream:
    if "quality" in c:
        quality = c["quality"]
        # A quality column needs every cell: NaN means "not reported" for the whole stream.
        empty = np.flatnonzero(np.isnan(quality))
        if empty.size:
            raise o.error(
                "quality is empty or NaN (give every row a quality, or leave the column out)",
                int(empty[0]),
                "quality",
            )
    else:
        quality = np.full(len(c["t"]), np.nan)
    v = _stack(c, _flow_columns(kind)[1:3])
    return FlowStream(c["t"], v, c["height"], quality, kind=kind, origin=o)


def _wheel_stream(c: Columns, o: Origin) -> WheelStream:
    names = tuple(n for n in c if n != "t")
    speed = _stack(c, names) if names else np.zeros((len(c["t"]), 0))
    return WheelStream(c["t"], speed, names, o)


def _stationary_stream(c: Columns, o: Origin) -> StationaryStream:
    flags = c["stationary"]
    bad = np.flatnonzero((flags != 0) & (flags != 1))
    if bad.size:
        raise o.error(f"must be 0 or 1, got {flags[bad[0]]:g}", int(bad[0]), "stationary")
    return StationaryStream(c["t"], flags.astype(bool), o)


def _meta(d: Path) -> dict[str, Any]:
    """The directory's meta.toml (empty without one), checked key by key (ConfigError naming
    the file); precedence over other settings is build_config's when a run starts."""
    meta_p = d / "meta.toml"
    meta = read_toml(meta_p) if meta_p.exists() else {}
    build_config(meta, meta_source=str(meta_p))
    return meta


def _flow_kind(meta: dict[str, Any], flow_p: Path, given: str) -> str:
    """The flow's kind: the configuration's (`given`, from --config or --set), else
    meta.toml's, else what the columns suggest (wx, wy without vx, vy: angular)."""
    if given:
        return given
    declared = meta.get("flow", {}).get("kind")
    if declared:
        return str(declared)
    names = set(column_names(flow_p)) if flow_p.exists() else set()
    return "angular" if {"wx", "wy"} <= names and not {"vx", "vy"} & names else "metric"


def _check_flow_columns(flow_p: Path, kind: str) -> None:
    """An InputError naming `[flow] kind` when the flow table lacks `kind`'s columns."""
    want = _flow_columns(kind)
    if flow_p.exists():
        names = column_names(flow_p)
        if missing := [c for c in want if c not in names]:
            other = "angular" if kind == "metric" else "metric"
            raise InputError(
                str(flow_p),
                f"missing column(s) {', '.join(missing)} (has: {', '.join(names)}): "
                f"[flow] kind = '{kind}' reads {', '.join(want[1:3])}; a sensor that logs "
                f"{', '.join(_flow_columns(other)[1:3])} is [flow] kind = '{other}' (meta.toml, "
                f"--config or --set flow.kind={other})",
                row=1,
            )


def log_dir_meta(path: str | Path) -> dict[str, Any]:
    """A log directory's meta.toml as a configuration fragment (empty without one), checked."""
    return _meta(Path(path))


def read_log_dir(path: str | Path, flow_kind: str = "") -> Log:
    """Read and validate a log directory; raise InputError naming file, row and field
    (ConfigError for a meta.toml that is not a valid configuration fragment). `flow_kind`:
    the configuration's `[flow] kind` when given, which decides over meta.toml's and over
    what the columns suggest."""
    d = Path(path)
    if not d.is_dir():
        raise InputError(str(d), "not a log directory (expected imu.csv, flow.csv, ...)")
    imu_p = _find(d, "imu") or d / "imu.csv"
    imu = _imu_stream(read_table(imu_p, IMU_COLUMNS), _origin(imu_p))
    meta = _meta(d)
    flow_p = _find(d, "flow") or d / "flow.csv"
    kind = _flow_kind(meta, flow_p, flow_kind)
    _check_flow_columns(flow_p, kind)
    flow = _flow_stream(read_table(flow_p, _flow_columns(kind)), _origin(flow_p), kind)
    wheels = None
    if p := _find(d, "wheels"):
        wheels = _wheel_stream(read_table(p, ("t",)), _origin(p))
    stationary = None
    if p := _find(d, "stationary"):
        stationary = _stationary_stream(read_table(p, ("t", "stationary")), _origin(p))

    reference = None
    if p := _find(d, "reference"):
        reference = read_reference_table(p)
    orientation, mag = _attitude_streams(d)
    log = Log(
        imu,
        flow,
        wheels,
        stationary,
        reference,
        meta,
        source=str(d),
        orientation=orientation,
        mag=mag,
    )
    return log.validate()


MAG_COLUMNS = ("t", "mx", "my", "mz")
ORIENTATION_COLUMNS = ("t", "qw", "qx", "qy", "qz")
ORIENTATION_SIGMAS = ("sigma_roll_deg", "sigma_pitch_deg", "sigma_yaw_deg")


def _attitude_streams(d: Path) -> tuple[OrientationStream | None, MagStream | None]:
    """`orientation` (`t, qw, qx, qy, qz` [, `sigma_roll_deg, sigma_pitch_deg,
    sigma_yaw_deg`]) and `mag` (`t, mx, my, mz`, uT) of directory d, None where absent. Both
    are small next to the IMU and are read whole, also by the chunked reader."""
    orientation = mag = None
    if p := _find(d, "orientation"):
        c = read_table(p, ORIENTATION_COLUMNS, keep=(*ORIENTATION_COLUMNS, *ORIENTATION_SIGMAS))
        o = _origin(p)
        sigma = np.full((len(c["t"]), 3), np.nan)
        for i, name in enumerate(ORIENTATION_SIGMAS):
            if name in c:
                s = c[name]
                bad = np.flatnonzero(~(s > 0.0) & ~np.isnan(s))
                if bad.size:
                    raise o.error(f"must be > 0 deg, got {s[bad[0]]:g}", int(bad[0]), name)
                sigma[:, i] = np.radians(s)
        orientation = OrientationStream(c["t"], _stack(c, ORIENTATION_COLUMNS[1:]), sigma, o)
    if p := _find(d, "mag"):
        c = read_table(p, MAG_COLUMNS)
        mag = MagStream(c["t"], _stack(c, MAG_COLUMNS[1:]), _origin(p))
    return orientation, mag


REFERENCE_COLUMNS = ("t", "x", "y", "z", "lat", "lon", "alt", "qw", "qx", "qy", "qz")


def read_reference_table(p: Path) -> ReferenceStream:
    """`t, x, y, z` (ENU m) or `t, lat, lon, alt` (deg, deg, m; to ENU about the first fix),
    optional `qw, qx, qy, qz`; other columns are ignored."""
    # Only these: a reference may carry more (the simulator's truth.csv: surface names).
    c = read_table(p, ("t",), keep=REFERENCE_COLUMNS)
    o = _origin(p)
    geodetic = None
    if all(k in c for k in ("x", "y", "z")):
        pos = _stack(c, ("x", "y", "z"))
    elif all(k in c for k in ("lat", "lon", "alt")):
        import pymap3d

        lla = _stack(c, ("lat", "lon", "alt"))
        if not np.isfinite(lla).all():
            i, j = np.argwhere(~np.isfinite(lla))[0]
            raise o.error("value is not finite", int(i), ("lat", "lon", "alt")[j])
        bad = np.flatnonzero((np.abs(lla[:, 0]) > 90) | (np.abs(lla[:, 1]) > 180))
        if bad.size:
            raise o.error("latitude/longitude out of range (degrees expected)", int(bad[0]), "lat")
        geodetic = (float(lla[0, 0]), float(lla[0, 1]), float(lla[0, 2]))
        e, n, u = pymap3d.geodetic2enu(lla[:, 0], lla[:, 1], lla[:, 2], *geodetic)
        pos = np.column_stack([e, n, u])
    else:
        raise InputError(str(p), "needs columns x, y, z (ENU m) or lat, lon, alt")
    quat = (
        _stack(c, ("qw", "qx", "qy", "qz"))
        if all(k in c for k in ("qw", "qx", "qy", "qz"))
        else None
    )
    return ReferenceStream(c["t"], pos, quat, geodetic, o)


def write_log_dir(log: Log | Recording, path: str | Path) -> None:
    """Write a Log (or the streams a Recording holds) in the directory format, each file
    atomically; a stream that is missing has no file. Afterwards every other file a reader
    would take from `path` (an earlier log's reference.csv, a .parquet twin, truth.csv) is
    removed: left, it would be read as this log's."""
    d = Path(path)
    kept = {d / f"{n}.csv" for n in STREAMS if getattr(log, n, None) is not None}
    kept |= {d / "meta.toml"} if log.meta else set()
    with reported(d):
        d.mkdir(parents=True, exist_ok=True)
    if log.imu is not None:
        g, a = log.imu.gyro, log.imu.accel
        write_table(
            d / "imu.csv",
            {
                "t": log.imu.t,
                "gx": g[:, 0],
                "gy": g[:, 1],
                "gz": g[:, 2],
                "ax": a[:, 0],
                "ay": a[:, 1],
                "az": a[:, 2],
            },
        )
    if (f := log.flow) is not None:
        names = ("vx", "vy") if f.kind == "metric" else ("wx", "wy")
        cols = {"t": f.t, names[0]: f.v[:, 0], names[1]: f.v[:, 1], "height": f.height}
        if not np.isnan(f.quality).all():
            cols["quality"] = f.quality
        write_table(d / "flow.csv", cols)
    if log.wheels is not None:
        w = log.wheels
        write_table(
            d / "wheels.csv", {"t": w.t, **{n: w.speed[:, i] for i, n in enumerate(w.names)}}
        )
    if log.stationary is not None:
        s = log.stationary
        write_table(d / "stationary.csv", {"t": s.t, "stationary": s.stationary.astype(np.int8)})
    if log.reference is not None:
        r = log.reference
        cols = {"t": r.t, "x": r.position[:, 0], "y": r.position[:, 1], "z": r.position[:, 2]}
        if r.quat is not None:
            cols.update({k: r.quat[:, i] for i, k in enumerate(("qw", "qx", "qy", "qz"))})
        write_table(d / "reference.csv", cols)
    if (o := log.orientation) is not None:
        cols = {"t": o.t, **{k: o.quat[:, i] for i, k in enumerate(ORIENTATION_COLUMNS[1:])}}
        for i, name in enumerate(ORIENTATION_SIGMAS):
            if not np.isnan(o.sigma[:, i]).all():
                cols[name] = np.degrees(o.sigma[:, i])
        write_table(d / "orientation.csv", cols)
    if (m := log.mag) is not None:
        write_table(
            d / "mag.csv", {"t": m.t, **{k: m.b[:, i] for i, k in enumerate(MAG_COLUMNS[1:])}}
        )
    if log.meta:
        text = tomli_w.dumps(log.meta)
        write_atomic_text(d / "meta.toml", lambda fh: print(text, end="", file=fh))
    with reported(d):
        for p in log_dir_files(d):
            if p not in kept and p.is_file():
                p.unlink()


CHUNK_ROWS = 1 << 14  # rows per chunk: a few MB of samples per stream, whatever the length
# Chunks each stream's reader parses ahead of the run: while `flowodom run` imports and loads
# the estimator (a second of work holding the GIL) the parse (without it) has the other core;
# one chunk ahead left it idle. A bound: memory stays some 10 MB a stream, whatever the length.
AHEAD = 8


def chunkable(path: str | Path) -> bool:
    """Whether `read_log_dir_chunks` reads this input: a directory of CSV tables."""
    d = Path(path)
    return (
        d.is_dir()
        and (d / "imu.csv").is_file()
        and (d / "flow.csv").is_file()
        and not any((d / f"{s}.parquet").exists() for s in _STREAMS)
    )


_STREAMS = ("imu", "flow", "wheels", "stationary", "reference", "mag", "orientation")


def read_log_dir_chunks(
    path: str | Path, rows: int = CHUNK_ROWS, flow_kind: str = "", head_s: float = 0.0
) -> tuple[Log, list[Iterator[Chunk]]]:
    """A CSV log directory read in chunks of about `rows` rows, for a log too long to hold:
    the log's head (the first chunk of each stream, and of the IMU and the flow as many as
    reach `head_s` seconds after the flow's first sample; the whole reference, meta.toml)
    and each stream's chunks (imu, flow, wheels, stationary; `batch.run_chunks`), read as
    they are taken. Every chunk is validated as `read_log_dir` validates the whole stream
    (the unit checks on medians over the same blocks of samples), and each stream's time
    must increase across them."""
    d = Path(path)
    meta = _meta(d)
    kind = _flow_kind(meta, d / "flow.csv", flow_kind)
    _check_flow_columns(d / "flow.csv", kind)

    def imu(c: Columns, o: Origin) -> tuple[ImuStream, tuple[np.ndarray, ...]]:
        s = _imu_stream(c, o)
        return s, (s.gyro, s.accel)

    def flow(c: Columns, o: Origin) -> tuple[FlowStream, tuple[np.ndarray, ...]]:
        s = _flow_stream(c, o, kind)
        return s, (np.column_stack([s.v, s.height, s.quality]),)

    def wheels(c: Columns, o: Origin) -> tuple[WheelStream, tuple[np.ndarray, ...]]:
        s = _wheel_stream(c, o)
        return s, (s.speed,)

    def flags(c: Columns, o: Origin) -> tuple[StationaryStream, tuple[np.ndarray, ...]]:
        s = _stationary_stream(c, o)
        return s, (np.ascontiguousarray(s.stationary.astype(np.float64)[:, None]),)

    # The unit checks over the whole stream (its blocks, as `read_log_dir` makes them), with
    # what each takes of a chunk.
    def norms(s: ImuStream) -> np.ndarray:
        return np.linalg.norm(s.accel, axis=1)

    def heights(s: FlowStream) -> np.ndarray:
        return s.height

    specs = (
        ("imu", IMU_COLUMNS, imu, (accel_check, norms)),
        ("flow", _flow_columns(kind), flow, (height_check, heights)),
        ("wheels", ("t",), wheels, None),
        ("stationary", ("t", "stationary"), flags, None),
    )
    taken: list[list[Any]] = []
    its: list[Iterator[Any]] = []
    for stem, required, make, units in specs:
        p = d / f"{stem}.csv"
        if not p.exists():  # a pipe or a directory by that name is refused, not skipped
            taken.append([])
            its.append(iter(()))
            continue
        its.append(_ahead(_stream_chunks(p, required, make, rows, units)))
        taken.append([next(its[-1])])
    if taken[1]:
        until = float(taken[1][0][0].t[0]) + head_s
        for k in (0, 1):  # the IMU and the flow
            while taken[k] and taken[k][-1][0].t[-1] < until:
                more = next(its[k], None)
                if more is None:
                    break
                taken[k].append(more)
    heads: list[Any] = [_joined([s for s, _ in got]) if got else None for got in taken]
    chunks: list[Iterator[Chunk]] = [
        itertools.chain([c for _, c in got], (c for _, c in it))
        for got, it in zip(taken, its, strict=True)
    ]
    reference = (
        read_reference_table(d / "reference.csv") if (d / "reference.csv").exists() else None
    )
    orientation, mag = _attitude_streams(d)
    head = Log(
        heads[0],
        heads[1],
        heads[2],
        heads[3],
        reference,
        meta,
        source=str(d),
        orientation=orientation,
        mag=mag,
    )
    return head.validate(units=False), chunks


def _joined(streams: list[Any]) -> Any:
    """Consecutive chunks' streams as one (their arrays joined; the first's origin)."""
    if len(streams) == 1:
        return streams[0]
    first = streams[0]
    arrays = {
        f.name: np.concatenate([getattr(s, f.name) for s in streams])
        for f in fields(first)
        if isinstance(getattr(first, f.name), np.ndarray)
    }
    return replace(first, **arrays)


def _ahead(chunks: Iterator[Any]) -> Iterator[Any]:
    """`chunks` read up to AHEAD ahead in a thread, so that parsing the next chunks (pyarrow,
    without the GIL) overlaps dead-reckoning the last; an error is raised where it would have
    been. The thread ends when the consumer stops early too (another stream's error)."""
    q: queue.Queue[tuple[bool, Any]] = queue.Queue(maxsize=AHEAD)
    stop = threading.Event()

    def put(item: tuple[bool, Any]) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                pass
        return False

    def fill() -> None:
        try:
            for chunk in chunks:
                if not put((True, chunk)):
                    return
            put((False, None))
        except BaseException as e:  # handed to the consumer
            put((False, e))

    threading.Thread(target=fill, name="flowodom-read", daemon=True).start()
    try:
        while True:
            ok, item = q.get()
            if not ok:
                if item is not None:
                    raise item
                return
            yield item
    finally:
        stop.set()


def _stream_chunks(
    path: Path, required: tuple[str, ...], make: Any, rows: int, units: Any
) -> Iterator[tuple[Any, Chunk]]:
    """The validated chunks of one stream's CSV file, with the stream object of each;
    `units` (a `checks.UnitCheck` maker and what it takes of a chunk's stream, or None) checks
    the units over the whole stream."""
    last = -np.inf
    check = None if units is None else units[0](_origin(path))
    for first, cols in read_table_chunks(path, required, rows):
        stream, tables = make(cols, Origin(str(path), "row", 2 + first))
        if check is None:
            stream.validate()
        else:
            stream.validate(units=False)
            check.add(units[1](stream))
        t = stream.t
        if not t[0] > last:
            t0 = float(t[0])
            what = "duplicated" if t0 == last else "decreasing"
            raise stream.origin.error(
                f"time {t0!r} s is {what} (previous {last!r} s): time must strictly increase",
                0,
                "t",
            )
        last = float(t[-1])
        # Writeable, C-ordered: the one array type the compiled merge is specialised for.
        t = np.require(t, np.float64, ["C", "W"])
        yield stream, (t, tuple(np.require(x, np.float64, ["C", "W"]) for x in tables), first)
    if check is not None:
        check.finish()
