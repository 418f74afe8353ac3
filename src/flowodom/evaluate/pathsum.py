"""The thresholded distance sum of `metrics.path_length`, in numpy: a step counts once it
leaves the last counted point by at least a minimum, which is sequential only while the path
stalls. Every other step is the distance to the point before it, taken for all at once.

The distances are `math.dist`'s to the last bit (`dist`), so that the sum is the one the
earlier Python loop over every point gave (metrics.json byte-identical), and the partial sums
run in the same order (`np.cumsum` adds left to right).
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

# Rows per block of `dist`: its temporaries stay a few MB on a day-long path.
BLOCK = 1 << 16
# A stall is first looked through this many points for all stalls at once (most end within a
# few), then, where the sum meets it, LOOK more one by one and the rest in numpy blocks.
SHORT = 8
LOOK = 64
_SPLIT = 134217729.0  # 2**27 + 1: Veltkamp's split of a double into two 26-bit halves


def _square(x: Array) -> tuple[Array, Array]:
    """x * x and its rounding error, exactly (Dekker's product; CPython takes it by fma, the
    same number: the error of a product is a double and both find it exactly)."""
    p = x * x
    c = _SPLIT * x
    hi = c - (c - x)
    lo = x - hi
    return p, ((hi * hi - p) + 2.0 * hi * lo) + lo * lo


def _product(x: Array, y: Array) -> tuple[Array, Array]:
    """x * y and its rounding error, exactly (Dekker)."""
    p = x * y
    cx, cy = _SPLIT * x, _SPLIT * y
    hx, hy = cx - (cx - x), cy - (cy - y)
    tx, ty = x - hx, y - hy
    return p, (((hx * hy - p) + hx * ty) + tx * hy) + tx * ty


def _norm(v: Array) -> Array:
    """CPython's `vector_norm` (math.dist, math.hypot) of each row of |differences| v (K, d):
    scaled by a power of two, squares summed with their errors from 1.0 up, one differential
    correction of the square root."""
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        out, mx = _norm_rows(v)
    out[mx == 0.0] = 0.0
    # Infinite, NaN and subnormal differences: rare, taken one by one as math.dist takes them.
    odd = ~np.isfinite(mx) | ((mx > 0.0) & (mx < 2.0**-1000))
    for i in np.flatnonzero(odd):
        out[i] = math.dist(v[i].tolist(), [0.0] * v.shape[1])
    return out


def _norm_rows(v: Array) -> tuple[Array, Array]:
    mx = v.max(axis=1)
    _, e = np.frexp(mx)
    scale = np.ldexp(1.0, -e)
    x = v * scale[:, None]
    csum = np.ones(len(v))
    frac1 = np.zeros(len(v))
    frac2 = np.zeros(len(v))
    for k in range(v.shape[1]):
        hi, lo = _square(x[:, k])
        s = csum + hi
        frac2 += (csum - s) + hi
        frac1 += lo
        csum = s
    h = np.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _product(-h, h)
    s = csum + hi
    frac2 += (csum - s) + hi
    frac1 += lo
    h = h + (s - 1.0 + (frac1 + frac2)) / (2.0 * h)
    return h / scale, mx


def dist(a: Array, b: Array) -> Array:
    """`math.dist(a[i], b[i])` of every row (or of every row of a to the one point b), in blocks
    of BLOCK rows."""
    out = np.empty(len(a))
    for i in range(0, len(a), BLOCK):
        bi = b if b.ndim == 1 else b[i : i + BLOCK]
        out[i : i + BLOCK] = _norm(np.abs(a[i : i + BLOCK] - bi))
    return out


def _leave(pts: Array, anchor: int, start: int, step_min: float) -> int:
    """The first point from `start` on at least step_min from pts[anchor] (len(pts): none):
    the next LOOK points one by one (a short stall costs less so than numpy's calls), then
    in numpy blocks that double from there."""
    n = len(pts)
    q = pts[anchor].tolist()
    stop = min(start + LOOK, n)
    for k, p in enumerate(pts[start:stop].tolist(), start):
        if math.dist(p, q) >= step_min:
            return k
    size = LOOK
    while stop < n:
        lo, stop = stop, min(stop + size, n)
        far = np.flatnonzero(dist(pts[lo:stop], pts[anchor]) >= step_min)
        if far.size:
            return lo + int(far[0])
        size = min(2 * size, BLOCK)
    return n


def _first_leaving(
    pts: Array, stalls: NDArray[np.int64], step_min: float
) -> tuple[NDArray[np.int64], int]:
    """For each stall s, the first of the J points after it at least step_min from pts[s - 1]
    (-1: none of them), for all stalls at once (most stalls of a noisy path end within a point
    or two), and J (at most SHORT)."""
    n = len(pts)
    end = np.full(len(stalls), -1)
    open_ = np.arange(len(stalls))
    j = 0
    while j < SHORT:
        j += 1
        open_ = open_[stalls[open_] + j < n]
        s = stalls[open_]
        left = dist(pts[s + j], pts[s - 1]) >= step_min
        end[open_[left]] = s[left] + j
        # Where few stalls end, most are long ones the sum passes over: the walk looks at
        # the few it meets.
        if not open_.size or 4 * np.count_nonzero(left) < len(open_):
            break
        open_ = open_[~left]
    return end, j


def counted_sum(pts: Array, step_min: float) -> Array:
    """Distance travelled at each point of `pts` (K, d), counting a point's distance from the
    last counted one once it is at least step_min (the first point is counted)."""
    n = len(pts)
    inc = np.zeros(n)
    if n < 2:
        return inc
    d = dist(pts[1:], pts[:-1])
    counted = d >= step_min
    inc[1:][counted] = d[counted]
    # While every step counts, each is the distance to the point before; a short step stalls
    # the sum at the point before it until a point leaves that one by step_min. Which stalls
    # the sum meets depends on where the one before ended: that walk is sequential, on
    # integers only.
    stalls = np.flatnonzero(~counted) + 1
    del d, counted
    first, looked = _first_leaving(pts, stalls, step_min)
    ends = first.tolist()
    stall_list = stalls.tolist()
    starts, stops = [], []
    i = 0
    while i < len(stall_list):
        s, e = stall_list[i], ends[i]
        if e < 0:
            e = _leave(pts, s - 1, s + 1 + looked, step_min)
        starts.append(s)
        stops.append(e)
        i = bisect.bisect_right(stall_list, e, i + 1)
    if starts:
        a, b = np.array(starts), np.array(stops)
        edge = np.zeros(n + 1, dtype=np.int64)
        np.add.at(edge, a, 1)
        np.add.at(edge, b, -1)
        inc[np.cumsum(edge[:n]) > 0] = 0.0
        last = b < n
        inc[b[last]] = dist(pts[b[last]], pts[a[last] - 1])
    return np.cumsum(inc)
