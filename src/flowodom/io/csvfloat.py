"""Fast CSV text for float32 columns: each value as C's '%.7g' (float32's 7 significant
digits), formatted in compiled code without the GIL.

A one-hour trajectory is 15 million numbers; pyarrow's shortest-representation formatter
spends ~95 ns on each, most of `flowodom run`'s time. These functions spend a fraction of
that, on every core. Columns of other types keep pyarrow's formatting (`tables.write_table`).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .._kernel import kernel

DIGITS = 7
FIELD_MAX = 14  # ",-1.234567e-45"
# 10^k for k = -POW_OFFSET.. as correctly rounded doubles (float32 spans 1.4e-45 to 3.4e38).
POW_OFFSET = 60
POW10 = np.array([float(f"1e{k}") for k in range(-POW_OFFSET, POW_OFFSET + 1)])
_NAN = np.frombuffer(b"nan", dtype=np.uint8)
_INF = np.frombuffer(b"inf", dtype=np.uint8)


@kernel()
def _mantissa(a: float, x: int, pow10: NDArray[np.float64]) -> int:
    """a / 10^(x - 6) rounded half to even, as an integer."""
    s = DIGITS - 1 - x
    r = a * pow10[s + POW_OFFSET] if s >= 0 else a / pow10[-s + POW_OFFSET]
    m = math.floor(r)
    f = r - m
    # Half to even without a branch: the fraction is as often above a half as below.
    return int(m) + int((f > 0.5) | ((f == 0.5) & (m & 1 == 1)))


_PAIRS = np.frombuffer("".join(f"{i:02d}" for i in range(100)).encode(), dtype=np.uint8)


@kernel()
def _put_digits(buf: NDArray[np.uint8], p: int, m: int, n: int, k: int) -> int:
    """The n decimal digits of m at buf[p:], with a '.' after the first k when k < n, written
    right to left, two at a time from a table of the pairs 00..99; returns the position
    after them."""
    dot = 1 if k < n else 0
    end = p + n + dot
    i = n - 1  # the digit written next, counted from the left
    while i >= 1:
        r = m % 100
        m //= 100
        q = p + i + (dot if i >= k else 0)
        buf[q] = _PAIRS[2 * r + 1]
        q = p + i - 1 + (dot if i - 1 >= k else 0)
        buf[q] = _PAIRS[2 * r]
        i -= 2
    if i == 0:
        buf[p] = 48 + m
    if dot:
        buf[p + k] = 46  # '.'
    return end


@kernel()
def put_g7(v: float, e2: int, buf: NDArray[np.uint8], p: int, pow10: NDArray[np.float64]) -> int:
    """Write '%.7g' % v at buf[p:]; returns the position after it. e2 is v's binary exponent
    as frexp gives it (from the float32 bit pattern; below -125, frexp is asked)."""
    if math.isnan(v):
        for i in range(3):
            buf[p + i] = _NAN[i]
        return p + 3
    if v < 0.0 or (v == 0.0 and math.copysign(1.0, v) < 0.0):
        buf[p] = 45  # '-'
        p += 1
        v = -v
    if math.isinf(v):
        for i in range(3):
            buf[p + i] = _INF[i]
        return p + 3
    if v == 0.0:
        buf[p] = 48
        return p + 1
    # Decimal exponent: from the binary one, then corrected by the rounded mantissa's length.
    if e2 < -125:  # subnormal: the bit pattern's exponent field says nothing
        e2 = math.frexp(v)[1]
    x = int(math.floor((e2 - 1) * 0.30102999566398120))
    if v >= pow10[x + 1 + POW_OFFSET]:
        x += 1
    m = _mantissa(v, x, pow10)
    if m >= 10**DIGITS:
        x += 1
        m = _mantissa(v, x, pow10)
    elif m < 10 ** (DIGITS - 1):
        x -= 1
        m = _mantissa(v, x, pow10)
    n = DIGITS
    while m % 10 == 0:  # %g drops trailing zeros
        m //= 10
        n -= 1
    if -4 <= x < DIGITS:
        if x < 0:
            buf[p] = 48
            buf[p + 1] = 46  # '.'
            for i in range(-x - 1):
                buf[p + 2 + i] = 48
            return _put_digits(buf, p + 1 - x, m, n, n)
        p = _put_digits(buf, p, m, n, x + 1)
        for _ in range(n, x + 1):  # an integer: zeros up to the units
            buf[p] = 48
            p += 1
        return p
    p = _put_digits(buf, p, m, n, 1)
    buf[p] = 101  # 'e'
    buf[p + 1] = 45 if x < 0 else 43
    ax = abs(x)
    return _put_digits(buf, p + 2, ax, 2 if ax < 100 else 3, 3)


@kernel(nogil=True)
def append_fields(
    lines: NDArray[np.uint8],
    values: NDArray[np.float32],
    bits: NDArray[np.uint32],
    buf: NDArray[np.uint8],
    pow10: NDArray[np.float64],
) -> int:
    """CSV rows: each of `lines` (one text line per row, '\\n'-terminated; may be empty,
    then the rows start with the values) extended by its row of `values` as ',%.7g' fields;
    `bits` is `values` viewed as uint32.
    Writes into buf (len(lines) + rows * (FIELD_MAX * columns + 1) bytes suffice) and
    returns the number of bytes written."""
    rows, cols = values.shape
    q = 0
    p = 0
    for i in range(rows):
        if len(lines):
            while lines[q] != 10:
                buf[p] = lines[q]
                p += 1
                q += 1
            q += 1
        for j in range(cols):
            if j > 0 or len(lines):
                buf[p] = 44  # ','
                p += 1
            e2 = int((bits[i, j] >> 23) & 0xFF) - 126
            p = put_g7(float(values[i, j]), e2, buf, p, pow10)
        buf[p] = 10
        p += 1
    return p


def format_rows(lines: bytes, values: NDArray[np.float32]) -> bytes:
    """`append_fields` on a block of rows: the CSV text of `lines` with `values` appended."""
    text = np.frombuffer(lines, dtype=np.uint8)
    rows, cols = values.shape
    buf = np.empty(len(text) + rows * (FIELD_MAX * cols + 1), dtype=np.uint8)
    # float32 always: wider values would overrun the power table and the field bound.
    single = np.ascontiguousarray(values, dtype=np.float32)
    n = append_fields(text, single, single.view(np.uint32), buf, POW10)
    return buf[:n].tobytes()


def preload() -> None:
    """Load (or compile) the formatter now, e.g. in a thread while a log is processed."""
    format_rows(b"", np.empty((0, 1), dtype=np.float32))
