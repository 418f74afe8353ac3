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

from . import gaps
from . import state as S
from .calibration import online
from .log import Origin
from .odometry import payload_rows, run_streams

Array = NDArray[np.float64]
# One chunk of a stream: its times (s), its payload tables (imu: gyro, accel; flow: vx vy
# height quality [+ batch scale, reference attitude]; wheels: speeds; stationary: flag), each
# (n, w) float64 C-contiguous, and the index of its first sample in the stream.
Chunk = tuple[Array, tuple[Array, ...], int]
_EMPTY_T = np.empty(0)
_EMPTY_D = np.empty((0, 1))
PASS_SAMPLES = 1 << 18  # samples per compiled call (the progress bar's step)


def merge_streams(
    chunks: Sequence[Iterable[Chunk]],
    origins: Sequence[Origin],
    st: Array,
    prm: Array,
    window_s: float,
    emit: Callable[[Array], None],
    bar: Any = None,
) -> online.Windows:
    """Run the four streams' chunks (imu, flow, wheels, stationary; an empty iterable for a
    missing stream) through `step` from state `st`: each pass's output rows (a fresh array
    `emit` may keep) to `emit`, the calibration windows' verdicts returned. `origins` name the
    streams for an error (a split refused); `bar` (tqdm) counts the samples."""
    its: list[Iterator[Chunk]] = [iter(c) for c in chunks]
    cur = [next(it, None) for it in its]
    # One chunk ahead: a stream's current chunk limits the horizon only if more follow.
    ahead = [next(it, None) if c is not None else None for it, c in zip(its, cur, strict=True)]
    cursor = np.zeros(6, dtype=np.int64)
    rows = payload_rows()
    verdicts: list[Array] = []
    while True:
        times = tuple(c[0] if c is not None else _EMPTY_T for c in cur)
        imu = cur[0][1] if cur[0] is not None else (_EMPTY_D, _EMPTY_D)
        rest = [c[1][0] if c is not None else _EMPTY_D for c in cur[1:]]
        data = (imu[0], imu[1], *rest)
        limits = [
            c[0][-1] for c, a in zip(cur, ahead, strict=True) if c is not None and a is not None
        ]
        horizon = min(limits, default=math.inf)
        left = [(t[i], t[-1]) for t, i in zip(times, cursor[:4], strict=False) if i < len(t)]
        span = max(b for _, b in left) - min(a for a, _ in left) if left else 0.0
        out = np.empty((len(times[1]) - int(cursor[1]), S.OUT_WIDTH))
        # A window closes at most once per window_s and once per sample: a stream's time
        # jump (a wheel sample 1e9 s on) must not size the buffer.
        samples = sum(len(t) - int(i) for t, i in zip(times, cursor[:4], strict=False))
        win = np.empty((min(int(span / window_s), samples) + 2, S.REC_SIZE))
        cursor[4], cursor[5] = int(st[S.NOUT]), int(st[S.ONLINE_NWIN])
        while st[S.GAP_STOP] == 0.0 and (
            n := run_streams(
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
        ):
            if bar is not None:
                bar.update(n)
        split = gaps.refused(st, prm)
        if split is not None:
            kind = S.EV_NAMES.index(split[0])
            first = cur[kind][2] if cur[kind] is not None else 0  # type: ignore[index]
            raise origins[kind].error(split[2], first + int(cursor[kind]), "t")
        if made := int(st[S.NOUT]) - int(cursor[4]):
            emit(out[:made])
        if closed := int(st[S.ONLINE_NWIN]) - int(cursor[5]):
            verdicts.append(win[: min(closed, len(win))])
        refilled = False
        for k in range(4):
            c = cur[k]
            if c is not None and ahead[k] is not None and cursor[k] == len(c[0]):
                cur[k], ahead[k] = ahead[k], next(its[k], None)
                cursor[k] = 0
                refilled = True
        if not refilled:
            break
    return online.Windows(np.concatenate(verdicts)) if verdicts else online.empty_windows()
