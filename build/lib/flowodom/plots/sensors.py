"""Raw-sensor panels of the report (as PX4 Flight Review draws them), so a bad sensor shows:
the flow against the gyro (the rotation an angular flow sensor must have removed), the range,
the accelerometer, roll and pitch, the speed against the reference, the velocity scale and its
source, and when the vehicle was stationary. Time in seconds from the log's start.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from . import REFERENCE_STYLE, TIME_LABEL, XY, Array, _figure, label_axes

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def flow_and_gyro(t: Array, flow: Array, kind: str, gyro: XY | None = None) -> Figure:
    """Flow x and y against time; for an angular sensor (rad/s) with the gyro's body x and
    y rates over it: where they track each other the rotation is what the sensor sees and
    must be removed (docs/angular-flow.md). A metric sensor's flow is in m/s."""
    fig = _figure(2, 1, size=(6.4, 4.6))
    unit = "rad/s" if kind == "angular" else "m/s"
    for i, ax in enumerate(fig.axes):
        axis = "xy"[i]
        ax.plot(t, flow[:, i], lw=0.7, label=f"flow {axis}")
        if gyro is not None:
            ax.plot(gyro[0], gyro[1][:, i], lw=0.7, color="C3", alpha=0.8, label=f"gyro {axis}")
        label_axes(
            ax,
            TIME_LABEL,
            f"{axis} ({unit})",
            f"Flow {axis}" + (" and gyro" if gyro else ""),
            "upper right",
        )
    return fig


def series(
    lines: Mapping[str, XY],
    ylabel: str,
    title: str,
    reference: XY | None = None,
    reference_label: str = "reference",
) -> Figure:
    """Named lines against time (range, accelerometer axes, speed), with a reference."""
    fig = _figure(size=(6.4, 3.4))
    ax = fig.axes[0]
    for name, (t, y) in lines.items():
        ax.plot(t, y, lw=0.8, label=name)
    # Over the lines: a noisy estimate would hide it.
    if reference is not None:
        ax.plot(reference[0], reference[1], **{**REFERENCE_STYLE, "label": reference_label})
    label_axes(ax, TIME_LABEL, ylabel, title, "upper right")
    return fig


def roll_pitch(
    t: Array,
    rpy_deg: Array,
    reference: tuple[Array, Array] | None = None,
    reference_label: str = "reference",
) -> Figure:
    """Estimated roll and pitch (deg) against time, with the reference's when it has them."""
    fig = _figure(2, 1, size=(6.4, 4.6))
    for i, ax in enumerate(fig.axes):
        name = ("roll", "pitch")[i]
        if reference is not None:
            ax.plot(
                reference[0], reference[1][:, i], **{**REFERENCE_STYLE, "label": reference_label}
            )
        ax.plot(t, rpy_deg[:, i], lw=0.8, label="estimate")
        label_axes(ax, TIME_LABEL, f"{name} (deg)", name.capitalize(), "upper right")
    return fig


def scale(t: Array, value: Array, std: Array, source: Array, names: Sequence[str]) -> Figure:
    """The velocity scale applied to each flow sample with its 1-sigma band (top), and where
    it came from (bottom: one row per source in `names`, indexed by `source`)."""
    fig = _figure(2, 1, size=(6.4, 4.6))
    top, bottom = fig.axes
    top.plot(t, value, lw=0.8, label="scale")
    top.fill_between(t, value - std, value + std, alpha=0.3, lw=0, label="+-1 sigma")
    label_axes(top, TIME_LABEL, "scale s", "Velocity scale applied", "upper right")
    used = np.unique(source[np.isfinite(source)]).astype(int)
    for k in used:
        on = source == k
        bottom.plot(t[on], np.full(int(on.sum()), k), "|", ms=8, label=names[k])
    bottom.set_yticks(list(used), [names[k] for k in used])
    label_axes(bottom, TIME_LABEL, "source", "Where the scale came from", None)
    return fig


def stationary(lines: Mapping[str, XY]) -> Figure:
    """When the vehicle was stationary (1) or moving (0), per source of that verdict."""
    fig = _figure(size=(6.4, 2.4 + 0.3 * len(lines)))
    ax = fig.axes[0]
    for i, (name, (t, on)) in enumerate(lines.items()):
        ax.fill_between(
            t, i, i + 0.8 * np.asarray(on, dtype=float), step="post", lw=0, alpha=0.7, label=name
        )
    ax.set_yticks([i + 0.4 for i in range(len(lines))], list(lines))
    label_axes(ax, TIME_LABEL, "", "Stationary (filled) and moving", "upper right")
    return fig
