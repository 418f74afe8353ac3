"""Headings from a reference's track, for `initial.attitude = track` (`start`): the course
of its first (or last) metres as a straight line, and the rotation that best aligns a
dead-reckoned path with it. Geometry only: `start` runs the path."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def track_heading(
    t: Array, pos: Array, t0: float, metres: float, sigma_xy: float, before: bool = False
) -> tuple[float, float] | None:
    """The heading (rad, ENU yaw) of a reference's course over its first `metres` from t0 (s)
    (or its last `metres` before t0), and its 1-sigma (rad): the straight line through the
    positions (m, (N, 3)) by least squares, pointing the way travelled; its angle's sigma
    from the positions' scatter across it (at least sigma_xy) over the line's length. None
    when the course is shorter."""
    sel = t <= t0 if before else t >= t0
    tt, p = t[sel], pos[sel, :2]
    if before:
        tt, p = tt[::-1], p[::-1]
    if len(p) < 3:
        return None
    gone = np.linalg.norm(p - p[0], axis=1)
    reach = np.flatnonzero(gone >= metres)
    if not reach.size:
        return None
    seg = p[: reach[0] + 1]
    c = seg - seg.mean(axis=0)
    _, sv, vt = np.linalg.svd(c, full_matrices=False)
    d = vt[0] * (1.0 if np.dot(vt[0], seg[-1] - seg[0]) >= 0.0 else -1.0)
    if before:
        d = -d  # the course led up to t0
    n = len(seg)
    across = float(sv[1] / math.sqrt(max(n - 2, 1))) if len(sv) > 1 else 0.0
    length = float(np.linalg.norm(seg[-1] - seg[0]))
    sigma = max(across, sigma_xy) * math.sqrt(12.0 / n) / max(length, 1e-9)
    return math.atan2(d[1], d[0]), sigma


def rotation_fit(path: Array, target: Array, sigma_xy: float) -> tuple[float, float]:
    """The rotation (rad, counter-clockwise) that best turns the displacements of `path` onto
    those of `target` (both (N, 2) m at the same times, from their first points) by least
    squares with a free scale, and its 1-sigma (rad): the fit's residual scatter (at least
    `sigma_xy`, the reference's noise) over the target's extent."""
    dr = path - path[0]
    target = target - target[0]
    cross = float(np.sum(dr[:, 0] * target[:, 1] - dr[:, 1] * target[:, 0]))
    dot = float(np.sum(dr[:, 0] * target[:, 0] + dr[:, 1] * target[:, 1]))
    theta = math.atan2(cross, dot)
    c, s = math.cos(theta), math.sin(theta)
    turned = dr @ np.array([[c, s], [-s, c]])
    scale = float(np.sum(turned * target) / max(float(np.sum(turned * turned)), 1e-12))
    resid = target - scale * turned
    n = len(target)
    noise = max(float(np.sqrt(np.sum(resid**2) / max(2 * n - 3, 1))), sigma_xy)
    extent = float(np.sqrt(np.sum(target**2)))
    return theta, noise / max(extent, 1e-9)
