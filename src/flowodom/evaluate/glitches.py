"""Reference glitches: samples of a reference that jump beyond what its own noise and the
vehicle's motion allow (a motion-capture marker swap, a GPS multipath fix, an attitude that
flips by 170 degrees for a few samples), found so that the estimator is not blamed for them.

Each sample is compared with its neighbours k = 1..h samples either side: its offset from the
line (positions) or the slerp (attitudes) between sample i-k and i+k at its time. A smooth
motion leaves offsets of its acceleration times (k dt)^2, noise of sigma about 1.2 sigma; a
sample inside a glitch of up to h/2 samples is off by the jump in most of its pairs, so the
median over k is the jump for it and the noise for every other sample, however close to the
glitch. A sample is a glitch when that median exceeds GLITCH_FACTOR times the median over all
samples (the noise and motion of this reference), the reference's declared noise times
GLITCH_FACTOR, and an absolute floor (numerical noise of an exact path is no glitch).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..log import ReferenceStream
from ..numfmt import sig

Array = NDArray[np.float64]

# A glitch is this many times the reference's typical offset from its neighbours (noise and
# motion together): on the 14 shared motion-capture flights the worst clean sample reaches 32
# times it (timestamp jitter, fast turns), 0425-traj9's jump 130 times and its flip 240 times.
GLITCH_FACTOR = 50.0
GLITCH_FLOOR_M = 0.01  # no position glitch below 1 cm
GLITCH_FLOOR_RAD = math.radians(2.0)  # no attitude glitch below 2 degrees
GLITCH_SPAN_S = 0.15  # neighbours compared up to this far either side (s) ...
MIN_PAIRS, MAX_PAIRS = 3, 32  # ... and at least / at most this many samples
MERGE_S = 0.1  # flagged samples closer than this make one span


@dataclass(frozen=True)
class Glitch:
    """One span of glitched reference samples: first and last time (s), how many samples,
    what jumped ('position', 'attitude' or both) and by how much at most (m, deg)."""

    t0: float
    t1: float
    samples: int
    kinds: tuple[str, ...]
    position_m: float
    attitude_deg: float

    def when(self, t_start: float) -> str:
        """'9.69 s' or '14.0-14.1 s', from t_start."""
        a, b = self.t0 - t_start, self.t1 - t_start
        if b - a < 0.01:
            return f"{sig(a, 3)} s"
        return f"{sig(a, 3)}-{sig(b, 3)} s"


@dataclass(frozen=True)
class Glitches:
    """What `find_glitches` found: the spans, the mask of glitched samples and the reference's
    typical offsets (m, rad) the thresholds came from."""

    spans: tuple[Glitch, ...]
    mask: NDArray[np.bool_]
    typical_m: float
    typical_rad: float | None

    def text(self, t_start: float) -> str | None:
        """'reference jumps at 9.69 s and 14.0-14.1 s (14 of 7974 samples, up to 0.23 m and
        177 deg, ...): excluded from the statistics', times from t_start (s); None without
        glitches."""
        if not self.spans:
            return None
        whens = [g.when(t_start) for g in self.spans]
        listed = whens[0] if len(whens) == 1 else ", ".join(whens[:-1]) + " and " + whens[-1]
        sizes = []
        pos = max(g.position_m for g in self.spans)
        att = max(g.attitude_deg for g in self.spans)
        if pos > 0:
            sizes.append(f"{sig(pos, 2)} m")
        if att > 0:
            sizes.append(f"{sig(att, 3)} deg")
        return (
            f"reference jumps at {listed} ({int(self.mask.sum())} of {len(self.mask)} samples, "
            f"up to {' and '.join(sizes)}, beyond its own noise and the motion): excluded from "
            "the statistics"
        )

    def summary(self) -> dict[str, Any]:
        """The metrics.json entry: spans in the reference's times (s), sizes, thresholds."""
        return {
            "samples": int(self.mask.sum()),
            "of": int(len(self.mask)),
            "typical_offset_m": self.typical_m,
            "typical_offset_deg": None
            if self.typical_rad is None
            else math.degrees(self.typical_rad),
            "spans": [
                {
                    "t0_s": g.t0,
                    "t1_s": g.t1,
                    "samples": g.samples,
                    "kinds": list(g.kinds),
                    "position_m": g.position_m,
                    "attitude_deg": g.attitude_deg,
                }
                for g in self.spans
            ],
        }


def _pairs(t: Array) -> int:
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    return int(np.clip(round(GLITCH_SPAN_S / max(dt, 1e-9)), MIN_PAIRS, MAX_PAIRS))


# Samples per block of the neighbour offsets: their (rows, pairs) tables and the per-pair
# interpolations stay a few MB, where a 6 h truth's whole ones (50 Hz, 8 pairs) took 0.35 GB.
ROWS = 1 << 15


def _median_rows(x: Array, first: int, n: int, h: int) -> Array:
    """Median of each row of x (rows first.. of n, h pairs each) over its finite entries: only
    the first and last h rows of the n lack pairs, so the rest take the fast path."""
    rows = np.arange(first, first + len(x))
    inner = (rows >= h) & (rows < n - h) if n > 2 * h else np.zeros(len(x), dtype=bool)
    out = np.full(len(x), np.nan)
    if inner.all():
        return np.median(x, axis=1)
    if inner.any():
        out[inner] = np.median(x[inner], axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the first and last row: no pair
        out[~inner] = np.nanmedian(x[~inner], axis=1)
    return out


def neighbour_offsets(t: Array, pos: Array, q: Array | None) -> tuple[Array, Array | None]:
    """Per sample, the median over k of its offset from the line (m) and from the slerp (rad,
    nlerp: the offsets that matter are far beyond its error) between samples i-k and i+k;
    NaN where it has no pair (the first and last sample). Block by block of ROWS samples:
    the same numbers, row for row."""
    n = len(t)
    h = min(_pairs(t), (n - 1) // 2)
    med_p = np.empty(n)
    med_q = None if q is None else np.empty(n)
    for r0 in range(0, n, ROWS):
        r1 = min(r0 + ROWS, n)
        off_p = np.full((r1 - r0, h), np.nan)
        off_q = None if q is None else np.full((r1 - r0, h), np.nan)
        # The block's quaternions and their neighbours', normalised (rows e0.. of the stream).
        span = slice(max(r0 - h, 0), min(r1 + h, n))
        qn = None if q is None else q[span] / np.linalg.norm(q[span], axis=1, keepdims=True)
        e0 = span.start
        for k in range(1, h + 1):
            # The rows i of the block with both neighbours i - k and i + k.
            a0, a1 = max(r0, k), min(r1, n - k)
            if a1 <= a0:
                continue
            lo, mid, hi = slice(a0 - k, a1 - k), slice(a0, a1), slice(a0 + k, a1 + k)
            w = ((t[mid] - t[lo]) / np.maximum(t[hi] - t[lo], 1e-12))[:, None]
            d = pos[mid] - ((1.0 - w) * pos[lo] + w * pos[hi])
            rows = slice(a0 - r0, a1 - r0)
            off_p[rows, k - 1] = np.sqrt(np.einsum("ij,ij->i", d, d))
            if qn is not None and off_q is not None:
                a, b, qm = (qn[x.start - e0 : x.stop - e0] for x in (lo, hi, mid))
                b = b * np.sign(np.einsum("ij,ij->i", a, b) + 1e-300)[:, None]
                m = (1.0 - w) * a + w * b
                c = np.abs(np.einsum("ij,ij->i", m, qm))
                c /= np.maximum(np.sqrt(np.einsum("ij,ij->i", m, m)), 1e-12)
                off_q[rows, k - 1] = 2.0 * np.arccos(np.minimum(c, 1.0))
        med_p[r0:r1] = _median_rows(off_p, r0, n, h)
        if med_q is not None and off_q is not None:
            med_q[r0:r1] = _median_rows(off_q, r0, n, h)
    return med_p, med_q


def find_glitches(ref: ReferenceStream, sigma_m: float = 0.0, sigma_rad: float = 0.0) -> Glitches:
    """The reference's glitched samples and their spans (module docstring). `sigma_m`,
    `sigma_rad`: the reference's declared 1-sigma noise (`[reference] sigma_*`), below
    GLITCH_FACTOR times which nothing is a glitch."""
    t = ref.t
    n = len(t)
    none = np.zeros(n, dtype=bool)
    if n < 2 * MIN_PAIRS + 1:
        return Glitches((), none, 0.0, None)
    mp, mq = neighbour_offsets(t, ref.position, ref.quat)
    typ_p = float(np.nanmedian(mp))
    bad_p = mp > max(GLITCH_FACTOR * typ_p, GLITCH_FACTOR * sigma_m, GLITCH_FLOOR_M)
    bad = np.nan_to_num(bad_p).astype(bool)
    typ_q = None
    bad_q = none
    if mq is not None:
        typ_q = float(np.nanmedian(mq))
        thr = max(GLITCH_FACTOR * typ_q, GLITCH_FACTOR * sigma_rad, GLITCH_FLOOR_RAD)
        bad_q = np.nan_to_num(mq > thr).astype(bool)
        bad = bad | bad_q
    spans: list[Glitch] = []
    idx = np.flatnonzero(bad)
    if len(idx):
        cut = np.flatnonzero(np.diff(t[idx]) > MERGE_S) + 1
        for g in np.split(idx, cut):
            kinds = tuple(
                k for k, m in (("position", bad_p), ("attitude", bad_q)) if bool(m[g].any())
            )
            spans.append(
                Glitch(
                    float(t[g[0]]),
                    float(t[g[-1]]),
                    len(g),
                    kinds,
                    float(np.nanmax(np.where(bad_p[g], mp[g], 0.0))),
                    0.0
                    if mq is None
                    else math.degrees(float(np.nanmax(np.where(bad_q[g], mq[g], 0.0)))),
                )
            )
    return Glitches(tuple(spans), bad, typ_p, typ_q)


def without(ref: ReferenceStream, g: Glitches) -> ReferenceStream:
    """The reference without its glitched samples (association interpolates over the short
    holes they leave; one longer than `[evaluate] max_gap_s` leaves its poses out)."""
    if not g.mask.any():
        return ref
    keep = ~g.mask
    return replace(
        ref,
        t=ref.t[keep],
        position=ref.position[keep],
        quat=None if ref.quat is None else ref.quat[keep],
    )
