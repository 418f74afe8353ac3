"""The compiled walk over a DataFlash log's records (`dataflash.DataFlash`): each record's
length depends on its type, defined by FMT records met on the way, so the walk is sequential.
A module of its own: numba's cache is dropped whenever a kernel module changes (`_kernel`),
and the reader around the walk changes more often than the walk does.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .._kernel import kernel

FMT_TYPE = 0x80
FMT_LENGTH = 89


@kernel(nogil=True)
def walk(
    data: NDArray[np.uint8], lengths: NDArray[np.int64], offsets: NDArray[np.int64], fill: bool
) -> tuple[int, int, int]:
    """Walk the records from byte 0: (records, end of the last complete one, problem code:
    0 none, 1 truncated, 2 no header, 3 undefined type, 4 FMT shorter than a header).
    `lengths` (256, -1 for undefined types but FMT's) is filled in as FMT records come. With
    `fill`, each record's offset goes to `offsets` (sized by a first walk without it)."""
    size = len(data)
    pos = 0
    n = 0
    while pos < size:
        if pos + 3 > size:
            return n, pos, 1
        if data[pos] != 0xA3 or data[pos + 1] != 0x95:
            return n, pos, 2
        kind = data[pos + 2]
        length = lengths[kind]
        if length < 0:
            return n, pos, 3
        if pos + length > size:
            return n, pos, 1
        if kind == FMT_TYPE:
            if data[pos + 4] < 3:  # shorter than the header: the walk would stand still
                return n, pos, 4
            lengths[data[pos + 3]] = data[pos + 4]
        if fill:
            offsets[n] = pos
        n += 1
        pos += length
    return n, pos, 0


def lengths() -> NDArray[np.int64]:
    """The record lengths known before the first FMT: FMT's own, -1 for every other type."""
    out = np.full(256, -1, dtype=np.int64)
    out[FMT_TYPE] = FMT_LENGTH
    return out
