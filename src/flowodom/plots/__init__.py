"""The paper's figures (headless matplotlib, PNG), each from the data it shows; the raw
sensor panels of the report are in `plots.sensors`.

Every function returns a `matplotlib.figure.Figure` built without pyplot (no global state, no
display), so tests can read back the plotted lines; `save` writes one atomically. matplotlib is
imported only here and only when a figure is drawn, so evaluation alone stays fast.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from ..atomic import atomic_path

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from ..calibrate.maglog import LogIron
    from ..calibration import ScaleCurve, Segment
    from ..evaluate.drift import Drift

Array = NDArray[np.float64]
XY = tuple[Array, Array]

REFERENCE_STYLE: dict[str, Any] = {"color": "k", "lw": 1.2, "label": "reference"}
# Start and end of a path: a hollow circle and a filled square.
START_STYLE: dict[str, Any] = {"marker": "o", "ms": 7, "mfc": "none", "mew": 1.5, "ls": "none"}
END_STYLE: dict[str, Any] = {"marker": "s", "ms": 6, "ls": "none"}
TIME_LABEL = "time since start (s)"


def _figure(rows: int = 1, cols: int = 1, size: tuple[float, float] = (6.4, 4.4)) -> Figure:
    from matplotlib.figure import Figure

    from .margins import LabelMargins

    fig = Figure(figsize=size, layout=LabelMargins())
    fig.subplots(rows, cols)
    return fig


def save(fig: Figure, path: str | Path, dpi: int = 110) -> None:
    """Write a figure as PNG, atomically."""
    from .margins import settle

    settle(fig)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)


Corner = Literal["best", "upper left", "upper right"]


def plain_log_y(ax: Axes) -> None:
    """A log y axis whose labelled ticks are matplotlib's default choice, written as plain
    numbers ('2', '0.1', '1e6') instead of mathtext's 2 x 10^0: for ratios near 1, such as
    NEES (drawing mathtext also loads its parser)."""
    from matplotlib.ticker import LogFormatter

    class PlainLog(LogFormatter):
        def __call__(self, x: float, pos: int | None = None) -> str:
            if not super().__call__(x, pos):
                return ""
            mantissa, _, exponent = f"{x:g}".partition("e")  # 1e+06 as 1e6
            return f"{mantissa}e{int(exponent)}" if exponent else mantissa

    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(PlainLog())
    ax.yaxis.set_minor_formatter(PlainLog(labelOnlyBase=False))


def label_axes(
    ax: Axes, xlabel: str, ylabel: str, title: str, legend: Corner | None = "upper left"
) -> None:
    """Axis labels, title, a light grid and (unless `legend` is None) a legend there."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    if legend is not None:
        ax.legend(fontsize="small", loc=legend)


def _ends(ax: Any, x: Array, y: Array, colour: str, legend: bool) -> None:
    """Start and end markers of one path (labelled once per axes when `legend`)."""
    ax.plot(x[:1], y[:1], color=colour, label="start" if legend else "_start", **START_STYLE)
    ax.plot(x[-1:], y[-1:], color=colour, label="end" if legend else "_end", **END_STYLE)


def _reference(ax: Any, reference: XY | None, label: str) -> None:
    if reference is not None:
        ax.plot(reference[0], reference[1], **{**REFERENCE_STYLE, "label": label})


def overhead(
    tracks: Mapping[str, XY],
    reference: XY | None = None,
    title: str = "Overhead trajectory",
    zoom_end_m: float | None = None,
    reference_label: str = "reference",
) -> Figure:
    """East against north of a few tracks (distinct colours, start and end marked) and the
    reference labelled `reference_label` (Figs. 6, 10; with `zoom_end_m` the view is the
    square of that half-width around the reference's end, as Fig. 11). Equal aspect."""
    fig = _figure()
    ax = fig.axes[0]
    _reference(ax, reference, reference_label)
    for i, (name, (x, y)) in enumerate(tracks.items()):
        ax.plot(x, y, lw=1.0, color=f"C{i % 10}", label=name)
    # Markers after every line, so the legend lists the tracks first.
    for i, (x, y) in enumerate(tracks.values()):
        if len(x):
            _ends(ax, x, y, f"C{i % 10}", legend=i == 0)
    if zoom_end_m is not None:
        ends = [reference] if reference is not None else list(tracks.values())
        cx, cy = float(ends[0][0][-1]), float(ends[0][1][-1])
        ax.set_xlim(cx - zoom_end_m, cx + zoom_end_m)
        ax.set_ylim(cy - zoom_end_m, cy + zoom_end_m)
    ax.set_aspect("equal", adjustable="box" if zoom_end_m is not None else "datalim")
    label_axes(ax, "east (m)", "north (m)", title, "best")
    return fig


def overhead_grid(
    tracks: Mapping[str, XY],
    reference: XY | None = None,
    title: str = "Overhead trajectories",
    reference_label: str = "reference",
    cols: int = 3,
) -> Figure:
    """Small multiples: one panel per track with the reference, all on the same equal-aspect
    axes limits, start and end marked (for more tracks than one overlay keeps readable)."""
    n = max(len(tracks), 1)
    cols = min(cols, n)
    rows = -(-n // cols)
    fig = _figure(rows, cols, size=(3.4 * cols + 0.4, 3.2 * rows + 0.6))
    xs = [float(a) for x, _ in tracks.values() for a in (np.min(x), np.max(x)) if len(x)]
    ys = [float(a) for _, y in tracks.values() for a in (np.min(y), np.max(y)) if len(y)]
    if reference is not None and len(reference[0]):
        xs += [float(np.min(reference[0])), float(np.max(reference[0]))]
        ys += [float(np.min(reference[1])), float(np.max(reference[1]))]
    cx = 0.5 * (min(xs, default=0.0) + max(xs, default=1.0))
    cy = 0.5 * (min(ys, default=0.0) + max(ys, default=1.0))
    half = 0.55 * max(np.ptp(xs) if xs else 1.0, np.ptp(ys) if ys else 1.0, 1e-3)
    for i, ax in enumerate(fig.axes):
        if i >= len(tracks):
            ax.set_visible(False)
            continue
        name, (x, y) = list(tracks.items())[i]
        _reference(ax, reference, reference_label)
        ax.plot(x, y, lw=1.0, color="C0", label=name)
        if len(x):
            _ends(ax, x, y, "C0", legend=i == 0)
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(name, fontsize="medium")
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize="small")
        if i % cols == 0:
            ax.set_ylabel("north (m)")
        if i >= (rows - 1) * cols or i + cols >= len(tracks):
            ax.set_xlabel("east (m)")
    fig.suptitle(title)
    if tracks:
        fig.axes[0].legend(fontsize="x-small", loc="best")
    return fig


def altitude(
    tracks: Mapping[str, XY], reference: XY | None = None, reference_label: str = "reference"
) -> Figure:
    """Up (m) against time (s) of each track and the reference (Fig. 7)."""
    fig = _figure(size=(6.4, 3.6))
    ax = fig.axes[0]
    _reference(ax, reference, reference_label)
    for name, (t, z) in tracks.items():
        ax.plot(t, z, lw=1.0, label=name)
    # A flight climbs at the left: the legend goes where the lines are not.
    label_axes(ax, TIME_LABEL, "up (m)", "Altitude", "best")
    return fig


def yaw(t: Array, est_yaw: Array, ref_yaw: Array, reference_label: str = "reference") -> Figure:
    """Integrated and reference yaw (deg, unwrapped) against time (Fig. 4)."""
    fig = _figure(size=(6.4, 3.6))
    ax = fig.axes[0]
    ax.plot(t, np.degrees(np.unwrap(ref_yaw)), **{**REFERENCE_STYLE, "label": reference_label})
    ax.plot(t, np.degrees(np.unwrap(est_yaw)), lw=1.0, label="integrated")
    label_axes(ax, TIME_LABEL, "yaw (deg)", f"Yaw: integrated and {reference_label}", "upper left")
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
    label_axes(
        ax,
        TIME_LABEL,
        f"{name} error ({unit})",
        f"{name.capitalize()} error and prediction ({inside:.1%} inside 3 sigma)",
        "upper left",
    )
    return fig


def nees(
    t: Array,
    values: Array,
    dof: int,
    mean: float,
    mean_bounds: Sequence[float],
    sample_bounds: Sequence[float],
) -> Figure:
    """NEES over time (log scale) with the per-sample 95 % chi-square interval (dashed) and
    the mean NEES with its 95 % bounds (band): inside them the covariance is consistent."""
    fig = _figure(size=(6.4, 3.6))
    ax = fig.axes[0]
    ax.plot(t, np.maximum(values, 1e-6), lw=0.6, color="0.45", label="NEES per sample")
    for b in sample_bounds:
        ax.axhline(b, color="r", ls="--", lw=1.0)
    ax.lines[-1].set_label("per-sample 95 % interval")
    ax.axhspan(mean_bounds[0], mean_bounds[1], color="C2", alpha=0.3, label="mean's 95 % bounds")
    ax.axhline(mean, color="C0", lw=1.5, label=f"mean {mean:.3g}")
    plain_log_y(ax)
    label_axes(
        ax, TIME_LABEL, f"NEES (dof {dof})", "Covariance consistency: NEES over time", "best"
    )
    return fig


def drift(d: Drift) -> Figure:
    """Fig. 3: the estimate-minus-reference change over each window (dots, a sample of every
    window length), their RMS per window length, and the fitted sqrt(k^2 T + c^2)."""
    fig = _figure(1, 2, size=(9.6, 3.8))
    per_h = math.sqrt(3600.0)
    longest = max(
        (float(f.windows_s[-1]) for f in (d.distance, d.heading) if f is not None), default=0.0
    )
    # Minutes for the paper's long drives; seconds for a flight of a minute or two.
    tu, tname = (60.0, "min") if longest >= 180.0 else (1.0, "s")
    for ax, fit, unit, scale, label in (
        (fig.axes[0], d.distance, "m", 1.0, "distance travelled"),
        (fig.axes[1], d.heading, "deg", math.degrees(1.0), "heading"),
    ):
        ax.set_xlabel(f"window length ({tname})")
        ax.set_ylabel(f"{label} difference ({unit})")
        ax.grid(True, alpha=0.3)
        if fit is None:
            ax.set_title(f"{label}: no data")
            continue
        st, sd = fit.scatter
        ax.plot(st / tu, sd * scale, ".", ms=1.5, alpha=0.3, color="0.5", label="windows")
        ax.plot(fit.windows_s / tu, fit.rms * scale, "o", ms=3, label="RMS")
        ax.plot(fit.windows_s / tu, -fit.rms * scale, "o", ms=3, color="C0")
        t = np.linspace(0.0, float(fit.windows_s[-1]), 200)
        ax.plot(t / tu, fit.model(t) * scale, "r-", lw=1.2, label="fit")
        ax.plot(t / tu, -fit.model(t) * scale, "r-", lw=1.2)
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
    label_axes(ax, TIME_LABEL, "per-step jump (m)", "Smoothness: per-step jumps", "upper left")
    return fig


def calibration(curves: Mapping[str, ScaleCurve], segments: Sequence[Segment] = ()) -> Figure:
    """Velocity scale against height, or image rate for an angular sensor's curves (Fig. 9 and
    12): each condition's calibration points with its fitted curve and +-1 sigma band (the
    curve's own uncertainty); for a batch fit each segment's points and curve (dotted where
    untrusted: fitted to refused windows), and the curve over all accepted points in black."""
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
    rate = any(c.variable == "rate" for _, c, _ in groups)
    label_axes(
        ax,
        "image-motion rate r (rad/s)" if rate else "sensor height h (m)",
        "velocity scale s = flow / true speed",
        "Optical velocity scale calibration",
        "best",
    )
    return fig


def iron(got: LogIron) -> Figure:
    """The magnetometer's iron fit: the levelled horizontal field of each sample, raw and
    corrected (a circle of the site's horizontal strength when the fit is right), and the
    corrected magnitude against time with the strength it was scaled to."""
    fig = _figure(1, 2, (10.0, 4.4))
    ax, mag = fig.axes
    fit = got.fit
    t0 = min(float(s.t[0]) for s in got.samples)
    for i, s in enumerate(got.samples):
        raw = np.einsum("nij,nj->ni", s.tilt, s.b)
        cor = np.einsum("nij,nj->ni", s.tilt, fit.correct(s.b))
        ax.plot(raw[:, 0], raw[:, 1], ".", ms=1.5, color="0.6", label="raw" if i == 0 else None)
        ax.plot(
            cor[:, 0], cor[:, 1], ".", ms=1.5, color=f"C{i % 10}", label=f"corrected {s.source}"
        )
        mag.plot(
            s.t - t0, np.linalg.norm(fit.correct(s.b), axis=1), ".", ms=1.5, color=f"C{i % 10}"
        )
    mag.axhline(fit.field_uT, color="k", lw=1.2, label=f"scaled to {fit.field_uT:.1f} uT")
    ax.set_aspect("equal", adjustable="datalim")
    label_axes(ax, "levelled x (uT)", "levelled y (uT)", f"Magnetometer, {fit.method} fit", "best")
    label_axes(mag, TIME_LABEL, "corrected |b| (uT)", f"residual {fit.residual_uT:.2f} uT", "best")
    return fig
