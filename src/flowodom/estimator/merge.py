"""A log's streams merged in time order through the compiled step, chunk by chunk (`merge_streams`).

Each stream comes as chunks of consecutive samples (a whole in-memory stream is one chunk; a
day-long file is read a block at a time). `odometry.run_streams` merges what is loaded up to
the horizon, the earliest last time among the streams that have more chunks to come: every
sample at or before it is loaded (a stream's later samples are later than its last loaded),
so the merge order, ties included, is that of the whole log and so are the numbers. The
streams that reached the horizon are then refilled. The output rows of each pass go to
`emit` as they are made, so the memory a run needs is that of a few chunks, not of the log.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import parameters as P
from .. import state as S
from ..calibration import online
from ..checks import Origin
from ..log import Chunk, Log
from . import gaps
from .odometry import Payloads, Streams, payload_rows, run_streams

Array = NDArray[np.float64]
_EMPTY_T = np.empty(0)
_EMPTY_D = np.empty((0, 1))
PASS_SAMPLES = 1 << 18  # samples per compiled call (the progress bar's step)


def merge_streams(
    chunks: Sequence[Iterable[Chunk]],
    origins: Sequence[Origin],
    st: Array,
    prm: Array,
    emit: Callable[[Array], None],
    bar: Any = None,
) -> online.Windows:
    """Run the seven streams' chunks (imu, flow, wheels, stationary, reference, mag,
    orientation: `state.EV_NAMES`; an empty iterable for a missing stream) through `step`
    from state `st`: each pass's output rows (a fresh array `emit` may keep) to `emit`, the
    calibration windows' verdicts returned. `origins` name the streams for an error (a split
    refused); `bar` (tqdm) counts the samples."""
    its: list[Iterator[Chunk]] = [iter(c) for c in chunks]
    cur = [next(it, None) for it in its]
    # One chunk ahead: a stream's current chunk limits the horizon only if more follow.
    ahead = [next(it, None) if c is not None else None for it, c in zip(its, cur, strict=True)]
    ns = S.N_STREAMS
    cursor = np.zeros(ns + 2, dtype=np.int64)  # each stream's next sample, then out, win
    rows = payload_rows()
    verdicts: list[Array] = []
    while True:
        times = tuple(kernel_array(c[0]) if c is not None else _EMPTY_T for c in cur)
        imu = cur[0][1] if cur[0] is not None else (_EMPTY_D, _EMPTY_D)
        rest = [c[1][0] if c is not None else _EMPTY_D for c in cur[1:]]
        data = tuple(kernel_array(d) for d in (imu[0], imu[1], *rest))
        limits = [
            c[0][-1] for c, a in zip(cur, ahead, strict=True) if c is not None and a is not None
        ]
        horizon = min(limits, default=math.inf)
        left = [(t[i], t[-1]) for t, i in zip(times, cursor[:ns], strict=False) if i < len(t)]
        span = max(b for _, b in left) - min(a for a, _ in left) if left else 0.0
        flows = len(times[1]) - int(cursor[1])
        # A window closes at most once per window length (P.ONLINE_WINDOW, the shortest when
        # windows grow) and once per sample: a stream's time jump (a wheel sample 1e9 s on)
        # must not size the buffer.
        samples = sum(len(t) - int(i) for t, i in zip(times, cursor[:ns], strict=False))
        win = np.empty((min(int(span / prm[P.ONLINE_WINDOW]), samples) + 2, S.REC_SIZE))
        cursor[ns + 1] = int(st[S.ONLINE_NWIN])
        while st[S.GAP_STOP] == 0.0:
            # Each pass's rows in a buffer of their own (a pass writes at most one row per
            # sample it takes), handed on before the next: a whole log's rows never sit in
            # one buffer beside what `emit` keeps of them (a 6 h log's are 0.76 GB).
            out = np.empty((min(flows, PASS_SAMPLES), S.OUT_WIDTH))
            cursor[ns] = int(st[S.NOUT])
            n = run_streams(
                times,  # type: ignore[arg-type]
                data,  # type: ignore[arg-type]
                cursor,
                PASS_SAMPLES,
                horizon,
                st,
                prm,
                out,
                win,
                rows,
            )
            if made := int(st[S.NOUT]) - int(cursor[ns]):
                flows -= made
                emit(out[:made])
            del out  # before the next pass's buffer is made
            if n == 0:
                break
            if bar is not None:
                bar.update(n)
        split = gaps.refused(st, prm)
        if split is not None:
            kind = S.EV_NAMES.index(split[0])
            first = cur[kind][2] if cur[kind] is not None else 0  # type: ignore[index]
            raise origins[kind].error(split[2], first + int(cursor[kind]), "t")
        if closed := int(st[S.ONLINE_NWIN]) - int(cursor[ns + 1]):
            verdicts.append(win[: min(closed, len(win))])
        refilled = False
        for k in range(ns):
            c = cur[k]
            if c is not None and ahead[k] is not None and cursor[k] == len(c[0]):
                cur[k], ahead[k] = ahead[k], next(its[k], None)
                cursor[k] = 0
                refilled = True
        if not refilled:
            break
    return online.windows_of(verdicts, prm)


def kernel_array(x: Array) -> Array:
    """`x` as the one array type `run_streams` is compiled for (numba compiles a homogeneous
    tuple; a read-only table, as pyarrow gives, would compile it again): float64, contiguous,
    writeable; no copy of an array that already is."""
    return np.require(x, dtype=np.float64, requirements=["C", "W"])


def log_streams(log: Log, reference: bool = False) -> tuple[Streams, Payloads]:
    """A Log's streams as the (times, payloads) tuples `run_streams` merges (kind order); the
    reference's positions only with `reference` (the online calibration learns against it).
    The orientation's payload has its 1-sigmas with 0 for NaN (not reported), as a sample fed
    to `Odometer.add_orientation` has."""
    f = log.flow
    empty_t, empty_d = np.empty(0), np.empty((0, 1))
    w_t, w_d = (log.wheels.t, log.wheels.speed) if log.wheels is not None else (empty_t, empty_d)
    s = log.stationary
    s_t, s_d = (
        (s.t, s.stationary.astype(np.float64)[:, None]) if s is not None else (empty_t, empty_d)
    )

    c = kernel_array
    r = log.reference if reference else None
    r_t, r_d = (r.t, r.position) if r is not None else (empty_t, empty_d)
    flow = np.column_stack([f.v, f.height, f.quality])
    m_t, m_d, o_t, o_d = aid_tables(log)
    times = (c(log.imu.t), c(f.t), c(w_t), c(s_t), c(r_t), c(m_t), c(o_t))
    data = (c(log.imu.gyro), c(log.imu.accel), c(flow), c(w_d), c(s_d), c(r_d), c(m_d), c(o_d))
    return times, data


def aid_tables(log: Log) -> tuple[Array, Array, Array, Array]:
    """The magnetometer's and the orientation's times and payloads (empty when absent)."""
    empty_t, empty_d = np.empty(0), np.empty((0, 1))
    m, o = log.mag, log.orientation
    m_t, m_d = (m.t, m.b) if m is not None else (empty_t, empty_d)
    if o is None:
        return m_t, m_d, empty_t, empty_d
    return m_t, m_d, o.t, np.column_stack([o.quat, np.nan_to_num(o.sigma, nan=0.0)])


def by_stream(times: Streams, data: Payloads) -> list[tuple[Array, tuple[Array, ...]]]:
    """`log_streams`' tuples regrouped per stream: (times, payload tables), in kind order."""
    gyro, accel, flow, wheels, flag, ref, mag, ori = data
    tables = ((gyro, accel), (flow,), (wheels,), (flag,), (ref,), (mag,), (ori,))
    return list(zip(times, tables, strict=True))


def whole_chunks(times: Streams, data: Payloads) -> list[list[Chunk]]:
    """An in-memory log's streams (`log_streams`) for `merge_streams`: each one chunk."""
    return [[(t, tables, 0)] if len(t) else [] for t, tables in by_stream(times, data)]


def log_origins(log: Log) -> list[Origin]:
    """What `merge_streams` names a log's streams by (a missing one by the IMU's)."""
    optional = (log.wheels, log.stationary, log.reference, log.mag, log.orientation)
    return [log.imu.origin, log.flow.origin, *(s.origin if s else log.imu.origin for s in optional)]
