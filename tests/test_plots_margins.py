"""The figures' margins (plots.margins.LabelMargins): every label inside the figure and clear
of its neighbours, measured on the drawn figure (Agg's own text extents), for the kinds of
axes the report draws: long and negative tick labels, log axes in mathtext, text ticks, grids
of panels with a suptitle."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from flowodom import plots
from flowodom.plots import sensors

T = np.linspace(0.0, 40.0, 400)


def _wave() -> np.ndarray:
    return np.sin(T / 3.0)


def _tracks() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return {f"variant {i}": (np.cos(T) * 50 + i, np.sin(T) * 50) for i in range(5)}


FIGURES = {
    "big negative ticks": lambda: plots.error_with_bounds(T, -2e5 * _wave(), 1e5 + 0 * T, "east"),
    "tiny ticks": lambda: plots.error_with_bounds(T, 1e-4 * _wave(), 3e-5 + 0 * T, "up"),
    "log in mathtext": lambda: plots.jumps({"odometry": (T, 10.0 ** (-6 + 5 * abs(_wave())))}),
    "log plain": lambda: plots.nees(T, 3 + 2 * _wave(), 3, 3.1, (1.5, 4.9), (0.2, 9.3)),
    "text ticks": lambda: sensors.stationary(
        {"the estimator's verdict": (T, _wave() > 0), "the log's own": (T, _wave() < 0)}
    ),
    "overhead, equal aspect": lambda: plots.overhead(
        dict(list(_tracks().items())[:2]), (np.cos(T) * 50, np.sin(T) * 40)
    ),
    "grid with suptitle": lambda: plots.overhead_grid(_tracks(), (np.cos(T) * 50, np.sin(T) * 50)),
    "two rows": lambda: sensors.roll_pitch(
        T, np.c_[_wave(), -_wave(), 0 * T], (T, np.c_[_wave(), _wave(), 0 * T])
    ),
    "two columns": lambda: plots.drift(_drift()),
    "twin axes": lambda: _twin(),
    "colorbar": lambda: _colorbar(),
}


def _twin():  # type: ignore[no-untyped-def]
    """A second y axis on the right (not one of the report's, but a figure function's may)."""
    fig = plots._figure()
    ax = fig.axes[0]
    ax.plot(T, _wave())
    ax.set_ylabel("left (m)")
    right = ax.twinx()
    right.plot(T, 1e4 * _wave())
    right.set_ylabel("right (m/s)")
    return fig


def _colorbar():  # type: ignore[no-untyped-def]
    fig = plots._figure(1, 2)
    image = fig.axes[0].scatter(T, _wave(), c=1e3 * T)
    fig.colorbar(image, ax=fig.axes[0], label="time (ms)")
    fig.axes[1].plot(T, _wave())
    fig.axes[1].set_ylabel("y (m)")
    return fig


def _drift():
    from flowodom.evaluate.drift import Drift, DriftFit

    w = np.array([30.0, 60.0, 90.0, 120.0])
    fit = DriftFit(0.01, (0.008, 0.012), 0.05, 0.0025, w, 0.01 * np.sqrt(w), np.array([9, 8, 7, 6]))
    return Drift(fit, fit)


def _boxes(fig):
    """Each visible text's (what, bbox) in pixels, after drawing."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    out = []
    if fig._suptitle is not None:
        out.append(("suptitle", fig._suptitle.get_window_extent(renderer)))
    for i, ax in enumerate(a for a in fig.axes if a.get_visible()):
        for axis, name in ((ax.xaxis, "x"), (ax.yaxis, "y")):
            ticks = [
                t.label1.get_window_extent(renderer)
                for t in axis.get_major_ticks() + axis.get_minor_ticks()
                if t.label1.get_visible()
                and t.label1.get_text()
                and axis.get_view_interval().min() - 1e-9
                <= t.get_loc()
                <= axis.get_view_interval().max() + 1e-9
            ]
            out += [(f"axes {i} {name} tick", b) for b in ticks]
            if axis.label.get_text():
                out.append((f"axes {i} {name} label", axis.label.get_window_extent(renderer)))
        if ax.title.get_text():
            out.append((f"axes {i} title", ax.title.get_window_extent(renderer)))
    return out, fig.bbox


@pytest.mark.parametrize("what", FIGURES)
def test_every_label_is_inside_the_figure_and_clear_of_the_others(what: str) -> None:
    fig = FIGURES[what]()
    boxes, frame = _boxes(fig)
    assert boxes
    for name, b in boxes:
        assert b.x0 >= frame.x0 - 1 and b.y0 >= frame.y0 - 1, (name, b, frame)
        assert b.x1 <= frame.x1 + 1 and b.y1 <= frame.y1 + 1, (name, b, frame)
    # Labels and titles overlap nothing; tick labels may touch each other (matplotlib's own
    # ticks, as under any layout) but no label or title.
    labels = [(n, b) for n, b in boxes if not n.endswith("tick")]
    for i, (n1, b1) in enumerate(labels):
        for n2, b2 in boxes:
            if n2 != n1 and (n2.endswith("tick") or labels.index((n2, b2)) > i):
                assert not b1.overlaps(b2), (what, n1, n2, b1, b2)
    # The room left to the axes is close to what matplotlib's constrained layout (which
    # measures every drawn tick) leaves them: within 15 %.
    area = _axes_area(fig)
    fig.set_layout_engine("constrained")
    _boxes(fig)
    assert area >= 0.85 * _axes_area(fig), what


def _axes_area(fig) -> float:
    return sum(
        a.get_position().width * a.get_position().height for a in fig.axes if a.get_visible()
    )


@pytest.mark.parametrize("what", FIGURES)
def test_a_settled_figure_is_the_pixels_matplotlib_saves_in_two_passes(what: str) -> None:
    """`settle` lays a figure out before it is saved and drops its layout engine, so savefig
    draws it once: the PNG has the same pixels as savefig's own pass with the engine (which
    draws it twice), for titles pinned and not (a y offset text), equal aspect, a twin and a
    colorbar (constrained layout)."""
    import io

    from PIL import Image

    from flowodom.plots.margins import settle

    def pixels(fig) -> np.ndarray:  # type: ignore[no-untyped-def]
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100)
        return np.asarray(Image.open(buf))

    twice = pixels(FIGURES[what]())
    fig = FIGURES[what]()
    settle(fig)
    assert fig.get_layout_engine() is None
    once = pixels(fig)
    assert once.shape == twice.shape
    assert np.array_equal(once, twice), (what, int((once != twice).any(axis=-1).sum()))
