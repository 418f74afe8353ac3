"""Batch dead reckoning over a whole log (`run`): the API most callers use.

`run(log, config, sets=...)` builds the log's configuration exactly as the command line does
(defaults < the log's meta < `config` < `sets`), validates the log, merges its streams in time
order inside compiled code (`odometry.run_streams`) and returns a `RunResult`: the trajectory,
every online calibration window's verdict, the warnings (also issued through Python's
`warnings` as `FlowodomWarning`), and the batch fit with `[speed] scale = "batch"` (the log then
runs twice: online to collect the windows, then with the scale fitted from all of them).
"""

from __future__ import annotations

import math
import sys
import warnings as _warnings
from collections.abc import Callable, Collection, Iterable, Iterator, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from . import state as S
from .calibration import batch_scales, fit_batch, online
from .calibration.batch import nothing_accepted, with_slip_uncertainty
from .calibration.curves import Calibration
from .config import Config, ConfigLayer, for_log, named, needs_whole_log
from .errors import ConfigError, FlowodomWarning, InputError
from .estimator.merge import (
    PASS_SAMPLES,
    aid_tables,
    kernel_array,
    log_origins,
    log_streams,
    merge_streams,
    whole_chunks,
)
from .estimator.odometry import state_warnings
from .estimator.start import (
    StartInputs,
    feeds_reference,
    resolve_sources,
    run_calibration,
    setup,
    start_vectors,
    start_warnings,
)
from .flowlag import timed
from .log import Chunk, Log
from .quat import slerp_at
from .trajectory import COV_ALL, COV_COLUMNS, Trajectory, absent, kept_entries

Array = NDArray[np.float64]
# What the online calibration learned before initial.time_s (`start.learned_before`).
Prior = tuple[Array | None, online.Windows]
# A stream whose last time and length are this many times the other's keeps ms beside s:
# about 1000, give or take how much earlier one stream starts or later it stops.
MS_RATIO = (500.0, 2000.0)


# A Trajectory's fields as (first column, columns) of the output rows; a width of 0 is one
# column as a 1-D array. "extra" is the extras' columns, each a 1-D field (S.EXTRA_COLUMNS).
FIELDS = {
    "t": (S.OUT_T, 0),
    "position": (S.OUT_POS, 3),
    "quat_wxyz": (S.OUT_Q, 4),
    "rpy": (S.OUT_RPY, 3),
    "speed": (S.OUT_SPEED, 0),
    "cov_upper": (S.OUT_COV, 21),
    "extra": (S.OUT_EXTRA, len(S.EXTRA_COLUMNS)),
}


def _row_shape(cols: int | slice | list[int]) -> tuple[int, ...]:
    """The shape of one row of a field taken from the output rows' columns `cols`."""
    if isinstance(cols, int):
        return ()
    return (cols.stop - cols.start,) if isinstance(cols, slice) else (len(cols),)


class Collected:
    """The trajectory of output rows handed on in blocks (`merge_streams`' `emit`), each field
    copied into an array of its own (the extras one between them) sized for at most `capacity`
    rows. `fields` (names of FIELDS, or covariance entries by their COV_COLUMNS; None: all)
    are those kept: the others are NaN, read-only arrays of no memory (`trajectory.absent`),
    and of the covariance only the entries named (`trajectory.kept_entries`), so a caller that
    reads only some fields (the report's evaluation of a variant) holds only those, never the
    whole rows, and can let go of some of them later (`trajectory.keeping`)."""

    def __init__(self, capacity: int, fields: Collection[str] | None = None) -> None:
        unknown = set(fields or ()) - set(FIELDS) - set(COV_COLUMNS)
        if unknown:
            known = (*FIELDS, "cov_<a>_<b>")
            raise ValueError(f"unknown trajectory fields {sorted(unknown)}: {known}")
        self.cov_kept = kept_entries(fields)
        kept = FIELDS if fields is None else {k: v for k, v in FIELDS.items() if k in fields}
        # Each field's columns of the rows: one, a slice, or the covariance entries kept.
        self._cols: dict[str, int | slice | list[int]] = {
            k: slice(i, i + w) if w else i for k, (i, w) in kept.items()
        }
        if self.cov_kept and self.cov_kept != COV_ALL:
            self._cols["cov_upper"] = [S.OUT_COV + m for m in self.cov_kept]
        self._arrays = {k: np.empty((capacity, *_row_shape(c))) for k, c in self._cols.items()}
        self.rows = 0

    def __call__(self, block: Array) -> None:
        n, m = self.rows, len(block)
        for k, cols in self._cols.items():
            self._arrays[k][n : n + m] = block[:, cols]
        self.rows = n + m

    def trajectory(self) -> Trajectory:
        n = self.rows

        def field(name: str) -> Array:
            w = FIELDS[name][1]
            return self._arrays[name][:n] if name in self._arrays else absent((n, w) if w else (n,))

        extra = field("extra")
        return Trajectory(
            t=field("t"),
            position=field("position"),
            quat_wxyz=field("quat_wxyz"),
            rpy=field("rpy"),
            speed=field("speed"),
            cov_upper=field("cov_upper"),
            extra={name: extra[:, i] for i, name in enumerate(S.EXTRA_COLUMNS)},
            cov_kept=self.cov_kept if "cov_upper" in self._arrays else COV_ALL,
        )


@dataclass(frozen=True)
class RunResult:
    """A batch run: the trajectory, every calibration window's verdict, warnings to show the
    user once (calibration fallbacks), the configuration used, and the batch calibration when
    `scale = "batch"`."""

    trajectory: Trajectory
    windows: online.Windows
    warnings: tuple[str, ...]
    config: Config
    calibration: Calibration | None = None
    # What the run chose for itself and why (the heading's source), for the user to read.
    notes: tuple[str, ...] = ()


def run(
    log: Log,
    config: ConfigLayer | Sequence[ConfigLayer] | None = None,
    *,
    sets: Iterable[str] = (),
    calibration: Calibration | None = None,
    progress: bool | None = None,
    fields: Collection[str] | None = None,
) -> RunResult:
    """Dead-reckon a log: defaults < `log.meta` < `config` (a `Config`, a fragment, a TOML
    path, or a sequence of them) < `sets`, exactly as `flowodom run LOG --config ... --set
    ...`; the same numbers as feeding `Odometer.for_log(log, config, sets)`. `calibration`
    overrides the file named by `[speed] calibration`; `progress` shows a bar (default: when
    stderr and stdout are terminals). `fields` names the trajectory's fields kept (of
    `Trajectory`'s t, position, quat_wxyz, rpy, speed, cov_upper and "extra" for all its
    extras; default all): the others are NaN and take no memory (`odometry.Collected`)."""
    log.validate()
    cfg = for_log(log, config, sets)
    result = _run(log, cfg, calibration, progress, fields)
    for message in result.warnings:
        _warnings.warn(message, FlowodomWarning, stacklevel=2)
    return result


def fit_scale(
    log: Log,
    config: ConfigLayer | Sequence[ConfigLayer] | None = None,
    *,
    sets: Iterable[str] = (),
    calibration: Calibration | None = None,
    progress: bool | None = None,
) -> tuple[Calibration, RunResult]:
    """The batch scale fit of a log (paper Fig. 12, `flowodom calibrate batch`): the log run
    with the online calibration's trust heuristics to judge every window, then all accepted
    windows fitted at once. Returns the fit and that online run; InputError when no window
    was accepted. Configuration as for `run`."""
    log.validate()
    # The set-up `run` makes (the flow's timing, initial.time_s, the attitude's sources).
    ready = setup(log, for_log(log, config, sets), calibration, own_wheels=True)
    prior = ready.learned, ready.windows
    fit, first = _fit(ready.log, ready.config, ready.calibration, progress, prior)
    if fit is None:
        raise nothing_accepted(first.windows, log.source)
    return fit, replace(first, notes=ready.notes)


def _fit(
    log: Log,
    cfg: Config,
    calibration: Calibration | None,
    progress: bool | None,
    prior: Prior | None = None,
    fields: Collection[str] | None = None,
) -> tuple[Calibration | None, RunResult]:
    online_cfg = cfg.replace({"speed": {"scale": "online"}})
    if prior is None:
        prior = (None, online.empty_windows())
    first = _replay(log, online_cfg, calibration, progress, prior, fields=fields)
    first = replace(first, config=cfg)
    if not first.windows.accepted.any():
        return None, first
    fit = fit_batch(
        first.windows,
        cfg["speed"]["condition"],
        cfg["online"]["bandwidth_m"],
        cfg["batch"]["min_windows"],
        log_source=log.source,
    )
    wheels = calibration.wheels if calibration else None
    if wheels is not None and math.isnan(cfg["wheels"]["slip"]) and math.isfinite(wheels.std):
        # The windows were judged against the wheels corrected by the file's slip: its
        # standard error is every piece's too (left out, the slip's error on sand was about
        # the texture's and the demo's fit sat 2.9 sigma off, 2.1 with it).
        fit = with_slip_uncertainty(fit, wheels.std)
    return replace(fit, wheels=wheels), first


def _run(
    log: Log,
    cfg: Config,
    calibration: Calibration | None,
    progress: bool | None,
    fields: Collection[str] | None = None,
) -> RunResult:
    ready = setup(log, cfg, calibration, own_wheels=True)
    log, cfg, calibration = ready.log, ready.config, ready.calibration
    prior = ready.learned, ready.windows
    notes = ready.notes
    if cfg["speed"]["scale"] != "batch":
        return replace(_replay(log, cfg, calibration, progress, prior, fields=fields), notes=notes)
    # The online run gives the batch fit its heights and rates, and is the result itself only
    # when nothing could be fitted.
    seen_fields = None if fields is None else {*fields, "t", "extra"}
    fit, first = _fit(log, cfg, calibration, progress, prior, seen_fields)
    if fit is None:
        # Nothing to fit: the online run already used the fallback everywhere.
        note = "speed scale: no calibration window accepted, so no batch fit"
        return replace(first, warnings=(note, *first.warnings), notes=notes)
    # The heights the estimator used (an angular sensor's may differ from the log's column),
    # and the image rates a manual curve over rate falls back at.
    seen = first.trajectory
    heights = np.interp(log.flow.t, seen.t, seen.extra["height"])
    rates = np.interp(log.flow.t, seen.t, seen.extra["flow_rate"])
    del seen, first  # not held through the replay: a long log's trajectory is 0.13 GB an hour
    result = _replay(log, cfg, calibration, progress, prior, (fit, heights, rates), fields)
    return replace(result, calibration=fit, notes=notes)


def _with_reference_attitude(log: Log, flow: Array) -> Array:
    """The flow payload with the reference attitude slerped to each flow time in columns
    FLOW_REF_Q.. (`[reference] use_attitude`: the paper's INS-attitude runs)."""
    ref = log.reference
    if ref is None or ref.quat is None:
        raise InputError(log.source, "[reference] use_attitude needs a reference with qw..qz")
    q = slerp_at(ref.t, ref.quat, log.flow.t)
    pad = np.full((len(flow), S.FLOW_REF_Q - flow.shape[1]), np.nan)
    return np.ascontiguousarray(np.column_stack([flow, pad, q]))


def _check_spans(log: Log, imu: tuple[float, float], flow: tuple[float, float]) -> None:
    """Streams that do not overlap in time (first and last times, s) cannot be merged: a clock
    offset or wrong files. One whose end and length are about 1000 times the other's keeps
    its times in ms beside the other's in s: seen at the streams' ends, where no gap inside
    either shows it."""
    if flow[0] > imu[1] or imu[0] > flow[1]:
        raise InputError(
            log.source,
            f"the imu ({imu[0]:.6g} to {imu[1]:.6g} s) and the flow ({flow[0]:.6g} to "
            f"{flow[1]:.6g} s) do not overlap in time: different clocks or different "
            "recordings",
            field="t",
        )
    streams = (("imu", imu, log.imu.origin), ("flow", flow, log.flow.origin))
    for (name, a, origin), (other, b, _) in (streams, streams[::-1]):
        if not (b[1] > 0.0 and b[1] > b[0]):
            continue
        ends, lengths = a[1] / b[1], (a[1] - a[0]) / (b[1] - b[0])
        if MS_RATIO[0] < ends < MS_RATIO[1] and MS_RATIO[0] < lengths < MS_RATIO[1]:
            raise origin.error(
                f"{name} times run {a[0]:.6g} to {a[1]:.6g} s, {ends:.0f} times as far as the "
                f"{other}'s ({b[0]:.6g} to {b[1]:.6g} s): in ms beside s? (the log format wants "
                "s)",
                None,
                "t",
            )


def _setup(
    log: Log, cfg: Config, calibration: Calibration | None, learned: Array | None = None
) -> tuple[StartInputs, Array, Array]:
    """The start inputs, initial state and parameter vector of a log (or of its head), with
    what the online calibration `learned` before it (`learned_before`)."""
    if cfg["flow"]["kind"] != log.flow.kind:
        raise ConfigError(
            log.source,
            f"the log's flow is {log.flow.kind} but {named(cfg, 'flow.kind')} "
            f"(set it to {log.flow.kind!r})",
            key="flow.kind",
        )
    return start_vectors(cfg, log, calibration, learned)


def _run_warnings(cfg: Config, start: StartInputs, st: Array, prm: Array) -> tuple[str, ...]:
    return start_warnings(cfg, start) + state_warnings(st, prm)


def _replay(
    log: Log,
    cfg: Config,
    calibration: Calibration | None,
    progress: bool | None,
    prior: Prior,
    batch: tuple[Calibration, Array, Array] | None = None,
    fields: Collection[str] | None = None,
) -> RunResult:
    span = (log.imu.t[0], log.imu.t[-1]), (log.flow.t[0], log.flow.t[-1])
    _check_spans(log, *span)
    start, st, prm = _setup(log, cfg, calibration, prior[0])
    times, data = log_streams(log, feeds_reference(cfg))
    if batch is not None:
        fit, heights, rates = batch
        scales = batch_scales(fit, log.flow.t, heights, prm, cfg["speed"]["condition"], rates)
        flow = np.ascontiguousarray(np.column_stack([data[2][:, : S.FLOW_SCALE], *scales]))
        data = (data[0], data[1], flow, *data[3:])
    if cfg["reference"]["use_attitude"]:
        data = (data[0], data[1], _with_reference_attitude(log, data[2]), *data[3:])
    chunks = whole_chunks(times, data)
    origins = log_origins(log)
    # At most one pose per flow sample.
    rows = Collected(len(times[1]), fields)
    total = sum(len(t) for t in times)
    show = sys.stderr.isatty() and sys.stdout.isatty() if progress is None else progress
    if show and total > 4 * PASS_SAMPLES:
        from tqdm import tqdm

        with tqdm(total=total, unit="sample", unit_scale=True, leave=False) as bar:
            windows = merge_streams(chunks, origins, st, prm, rows, bar)
    else:
        windows = merge_streams(chunks, origins, st, prm, rows)
    windows = online.windows_of([prior[1].records, windows.records], prm)
    return RunResult(rows.trajectory(), windows, _run_warnings(cfg, start, st, prm), cfg)


@dataclass(frozen=True)
class ChunkedRun:
    """A run in chunks (`run_chunks`): its poses went to `emit`; how many, the first and last
    pose's times (s), every calibration window's verdict, the warnings, the configuration."""

    rows: int
    t_first: float
    t_last: float
    windows: online.Windows
    warnings: tuple[str, ...]
    config: Config
    notes: tuple[str, ...] = ()


def run_chunks(
    head: Log,
    chunks: Sequence[Iterable[Chunk]],
    emit: Callable[[Array], None],
    config: ConfigLayer | Sequence[ConfigLayer] | None = None,
    *,
    sets: Iterable[str] = (),
    calibration: Calibration | None = None,
) -> ChunkedRun:
    """`run` on a log too long to hold, with the same numbers: `head` is its start (the first
    chunks, the reference, the meta: the configuration and the start pose come from it as
    `run` takes them from the whole log), `chunks` its streams (imu, flow, wheels,
    stationary; the reference the online calibration may learn against comes from the head)
    chunk by chunk (`log.Chunk`, validated, each stream's times increasing across its
    chunks), and each block of output rows (`state.OUT_*`) goes to `emit` as it is made.
    `[speed] scale = batch`, `reference.use_attitude` and `initial.time_s` need the whole log
    first: ConfigError."""
    cfg = for_log(head, config, sets)
    whole = needs_whole_log(cfg)
    if whole is not None:
        raise cfg.error(whole.partition(" ")[0], f"{whole} needs the whole log: run() it")
    # The flow's lag is found in the head, as `run` finds it in the same first seconds.
    cfg, head, timing = timed(cfg, head)
    offset = (0.0, cfg["flow"]["time_offset_s"])  # per stream: imu, flow
    calibration = run_calibration(head, cfg, calibration, own_wheels=True)
    cfg, note = resolve_sources(cfg, head, calibration)
    start, st, prm = _setup(head, cfg, calibration)
    spans = [[math.inf, -math.inf], [math.inf, -math.inf]]
    made = [0, math.nan, math.nan]

    def spanned(k: int) -> Iterator[Chunk]:
        for chunk in chunks[k]:
            if offset[k]:
                chunk = (chunk[0] - offset[k], *chunk[1:])
            spans[k][0] = min(spans[k][0], chunk[0][0])
            spans[k][1] = chunk[0][-1]
            yield chunk

    def counted(rows: Array) -> None:
        made[0] += len(rows)
        made[1] = rows[0, S.OUT_T] if made[0] == len(rows) else made[1]
        made[2] = rows[-1, S.OUT_T]
        emit(rows)

    ref = head.reference if feeds_reference(cfg) else None
    # The reference, the magnetometer and the orientation are read whole into the head: one
    # chunk each.
    reference = [(ref.t, (np.ascontiguousarray(ref.position),), 0)] if ref is not None else []
    m_t, m_d, o_t, o_d = aid_tables(head)
    aids = [[(t, (kernel_array(d),), 0)] if len(t) else [] for t, d in ((m_t, m_d), (o_t, o_d))]
    streams = [spanned(0), spanned(1), *chunks[2:4], reference, *aids]
    origins = log_origins(head)
    windows = merge_streams(streams, origins, st, prm, counted)
    _check_spans(head, (spans[0][0], spans[0][1]), (spans[1][0], spans[1][1]))
    warned = _run_warnings(cfg, start, st, prm)
    notes = tuple(n for n in (timing, note) if n)
    return ChunkedRun(int(made[0]), made[1], made[2], windows, warned, cfg, notes)
