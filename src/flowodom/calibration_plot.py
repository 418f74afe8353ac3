"""Figures of the velocity scale calibration: points and fitted s(h) (paper Fig. 9 and 12)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .calibration import ScaleCurve, Segment
from .io.tables import atomic_path


def plot_calibration(
    curves: Mapping[str, ScaleCurve], path: str | Path, segments: Sequence[Segment] = ()
) -> None:
    """Scale against height: each condition's points with its fit and +-1 sigma band (the
    curve's own uncertainty), and each batch segment's points and fit; written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    groups: list[tuple[str, ScaleCurve, str]] = [
        (f"segment {i + 1}", s.curve, "--") for i, s in enumerate(segments)
    ]
    if not segments:
        groups = [(name, c, "-") for name, c in curves.items()]
    for i, (name, c, style) in enumerate(groups):
        colour = colours[i % len(colours)]
        lo, hi = c.height_range
        pad = max(0.02, 0.05 * (hi - lo))
        h = np.linspace(lo - pad, hi + pad, 100)
        s, sd = c(h), c.std(h)
        ax.plot(c.heights, c.scales, "o", ms=4, color=colour, label=f"{name} ({c.heights.size})")
        ax.plot(h, s, style, color=colour)
        ax.fill_between(h, s - sd, s + sd, color=colour, alpha=0.2, lw=0)
    if segments:
        for name, c in curves.items():
            lo, hi = c.height_range
            h = np.linspace(lo, hi, 100)
            ax.plot(h, c(h), "k-", lw=1.5, label=f"{name}: all points")
    ax.set_xlabel("sensor height h (m)")
    ax.set_ylabel("velocity scale s = flow / true speed")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    target = Path(path)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, format=target.suffix.lstrip(".") or "png", dpi=120)
    plt.close(fig)
