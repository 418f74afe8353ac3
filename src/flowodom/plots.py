"""The paper's figures (headless matplotlib, PNG), each from the data it shows.

Every function returns a `matplotlib.figure.Figure` built without pyplot (no global state, no
display), so tests can read back the plotted lines; `save` writes one atomically. matplotlib is
imported only here and only when a figure is drawn, so evaluation alone stays fast.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .atomic import atomic_path

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .calibration import ScaleCurve, Segment
    from .evaluate.drift import Drift
    from .evaluate.errors import ErrorSeries

Array = NDArray[np.float64]
XY = tuple[Array, Array]

REFERENCE_STYLE: dict[str, Any] = {"color": "k", "lw": 1.2, "label": "reference"}


def _figure(rows: int = 1, cols: int = 1, size: tuple[float, float] = (6.4, 4.4)) -> Figure:
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    fig.subplots(rows, cols)
    return fig


def save(fig: Figure, path: str | Path, dpi: int = 110) -> None:
    """Write a figure as PNG, atomically."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)


def overhead(
    tracks: Mapping[str, XY],
    reference: XY | None = None,
    title: str = "Overhead trajectory",
    zoom_end_m: float | None = None,
) -> Figure:
    """East against north of each track and the reference (Figs. 6, 10; with `zoom_end_m`
    the view is the square of that half-width around the reference's end, as Fig. 11)."""
    fig = _figure()
    ax = fig.axes[0]
    if reference is not None:
        ax.plot(reference[0], reference[1], **REFERENCE_STYLE)
    for name, (x, y) in tracks.items():
        ax.plot(x, y, lw=1.0, label=name)
    if zoom_end_m is not None:
        ends = [reference] if reference is not None else list(tracks.values())
        cx, cy = float(ends[0][0][-1]), float(ends[0][1][-1])
        ax.set_xlim(cx - zoom_end_m, cx + zoom_end_m)
        ax.set_ylim(cy - zoom_end_m, cy + zoom_end_m)
    ax.set_aspect("equal", adjustable="box" if zoom_end_m is not None else "datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", loc="upper left")
    return fig


def altitude(tracks: Mapping[str, XY], reference: XY | None = None) -> Figure:
    """Up (m) against time (s) of each track and the reference (Fig. 7)."""
    fig = _figure(size=(6.4, 3.6))
    ax = fig.axes[0]
    if reference is not None:
        ax.plot(reference[0], reference[1], **REFERENCE_STYLE)
    for name, (t, z) in tracks.items():
        ax.plot(t, z, lw=1.0, label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("up (m)")
    ax.set_title("Altitude")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", loc="upper left")
    return fig


def yaw(t: Array, est_yaw: Array, ref_yaw: Array) -> Figure:
    """Integrated and reference yaw (deg, unwrapped) against time (Fig. 4)."""
    fig = _figure(size=(6.4, 3.6))
    ax = fig.axes[0]
    ax.plot(t, np.degrees(np.unwrap(ref_yaw)), **REFERENCE_STYLE)
    ax.plot(t, np.degrees(np.unwrap(est_yaw)), lw=1.0, label="integrated")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("yaw (deg)")
    ax.set_title("Yaw: integrated and reference")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", loc="upper left")
    return fig


def error_with_bounds(
    t: Array, error: Array, sigma: Array, name: str, unit: str = "m", scale: float = 1.0
) -> Figure:
    """An error over time with its predicted +-3 sigma band (Figs. 5, 13-15).

    `scale` converts to the plotted unit (e.g. degrees for heading)."""
    fig = _figure(size=(6.4, 3.6))
    ax = fig.axes[0]
    ax.plot(t, error * scale, lw=1.0, label=f"{name} error")
    ax.plot(t, 3.0 * sigma * scale, "r--", lw=1.0, label="predicted +3 sigma")
    ax.plot(t, -3.0 * sigma * scale, "r--", lw=1.0, label="predicted -3 sigma")
    inside = float(np.mean(np.abs(error) <= 3.0 * sigma)) if len(t) else math.nan
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{name} error ({unit})")
    ax.set_title(f"{name.capitalize()} error and prediction ({inside:.1%} inside 3 sigma)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", loc="upper left")
    return fig


def errors(
    series: ErrorSeries, names: tuple[str, ...] = ("east", "north", "heading")
) -> dict[str, Figure]:
    """`error_with_bounds` for each named component present in an error series."""
    out = {}
    for n in names:
        if n in series.error:
            deg = n == "heading"
            out[n] = error_with_bounds(
                series.t,
                series.error[n],
                series.sigma[n],
                n,
                "deg" if deg else "m",
                math.degrees(1.0) if deg else 1.0,
            )
    return out


def drift(d: Drift) -> Figure:
    """Fig. 3: the estimate-minus-reference change over each window (dots, a sample of every
    window length), their RMS per window length, and the fitted sqrt(k^2 T + c^2)."""
    fig = _figure(1, 2, size=(9.6, 3.8))
    per_h = math.sqrt(3600.0)
    for ax, fit, unit, scale, label in (
        (fig.axes[0], d.distance, "m", 1.0, "distance travelled"),
        (fig.axes[1], d.heading, "deg", math.degrees(1.0), "heading"),
    ):
        ax.set_xlabel("window length (min)")
        ax.set_ylabel(f"{label} difference ({unit})")
        ax.grid(True, alpha=0.3)
        if fit is None:
            ax.set_title(f"{label}: no data")
            continue
        st, sd = fit.scatter
        ax.plot(st / 60.0, sd * scale, ".", ms=1.5, alpha=0.3, color="0.5", label="windows")
        ax.plot(fit.windows_s / 60.0, fit.rms * scale, "o", ms=3, label="RMS")
        ax.plot(fit.windows_s / 60.0, -fit.rms * scale, "o", ms=3, color="C0")
        t = np.linspace(0.0, float(fit.windows_s[-1]), 200)
        ax.plot(t / 60.0, fit.model(t) * scale, "r-", lw=1.2, label="fit")
        ax.plot(t / 60.0, -fit.model(t) * scale, "r-", lw=1.2)
        ax.set_title(f"{label}: {fit.rate * per_h * scale:.3g} {unit}/sqrt(h)")
        ax.legend(fontsize="small", loc="upper left")
    return fig


def jumps(tracks: Mapping[str, XY]) -> Figure:
    """Per-step jump measure (m, log scale) against time for each stream (Fig. 8's point:
    the odometry is smooth where the reference jumps)."""
    fig = _figure(size=(6.4, 3.6))
    ax = fig.axes[0]
    for name, (t, j) in tracks.items():
        ax.plot(t, np.maximum(j, 1e-6), lw=0.8, label=name)
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("per-step jump (m)")
    ax.set_title("Smoothness: per-step jumps")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", loc="upper left")
    return fig


def calibration(curves: Mapping[str, ScaleCurve], segments: Sequence[Segment] = ()) -> Figure:
    """Velocity scale against height (Fig. 9 and 12): each condition's calibration points with
    its fitted s(h) and +-1 sigma band (the curve's own uncertainty); for a batch fit each
    segment's points and curve (dotted where untrusted: fitted to refused windows), and the
    curve over all accepted points in black."""
    fig = _figure()
    ax = fig.axes[0]
    groups = [
        (
            f"segment {i + 1}" + ("" if s.trusted else ", untrusted"),
            s.curve,
            "--" if s.trusted else ":",
        )
        for i, s in enumerate(segments)
    ]
    if not segments:
        groups = [(name, c, "-") for name, c in curves.items()]
    for i, (name, c, style) in enumerate(groups):
        colour = f"C{i % 10}"
        lo, hi = c.height_range
        pad = max(0.02, 0.05 * (hi - lo))
        h = np.linspace(lo - pad, hi + pad, 100)
        s, sd = c(h), c.std(h)
        ax.plot(c.heights, c.scales, "o", ms=4, color=colour, label=f"{name} ({c.heights.size})")
        ax.plot(h, s, style, color=colour)
        ax.fill_between(h, s - sd, s + sd, color=colour, alpha=0.2, lw=0)
    if segments:
        for name, c in curves.items():
            h = np.linspace(*c.height_range, 100)
            ax.plot(h, c(h), "k-", lw=1.5, label=f"{name}: all points")
    ax.set_xlabel("sensor height h (m)")
    ax.set_ylabel("velocity scale s = flow / true speed")
    ax.set_title("Optical velocity scale calibration")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return fig
