"""A layout engine that sizes a figure's margins from the text of its labels.

matplotlib's constrained layout finds each axes' margins by laying out every tick and label
as for drawing and asking for their bounding boxes, then draws them all again: on a report's
simple grids of axes that was half of the drawing time. `LabelMargins` measures the strings
themselves instead (the tick labels the axis will show, its label, the title, the suptitle)
with the fonts they are drawn in, and sets the grid's spacing once.

`settle(fig)` lays a figure out before it is saved and leaves it without a layout engine:
`savefig` of a figure with one draws it twice, once unrendered to run the engine and once for
the pixels, and that first pass laid out every tick label again (0.1 s of each report figure).
A title whose axes has nothing above it to clear (no top ticks, no y offset text) is pinned at
the axes' top, where matplotlib's placement would leave it after measuring every y tick label.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from matplotlib import rcParams
from matplotlib.font_manager import FontProperties
from matplotlib.layout_engine import ConstrainedLayoutEngine, LayoutEngine
from matplotlib.textpath import TextToPath

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.axis import Axis
    from matplotlib.figure import Figure
    from matplotlib.gridspec import SubplotSpec
    from matplotlib.text import Text

PT = 1.0 / 72.0  # inch
PAD = 4.0 * PT  # around the figure's edge and between a label and what it labels
GAP = 8.0 * PT  # between neighbouring axes, beyond their labels
LINE = 1.25  # a line of text's height over its font size
_TEXT = TextToPath()


def _width(text: str, font: FontProperties) -> float:
    """Width of one line of text (inch)."""
    if not text:
        return 0.0
    # A log axis labels its decades in mathtext ("$\\mathdefault{10^{-2}}$"): measured as drawn.
    math = text.count("$") - text.count("\\$") >= 2
    w, _, _ = _TEXT.get_text_width_height_descent(text, font, ismath=math)
    return w * PT


def _tick_labels(axis: Axis) -> tuple[list[str], FontProperties | None, float]:
    """The tick labels the axis will draw (major and minor, inside its view), their font and
    the ticks' length plus pad (inch)."""
    lo, hi = sorted(axis.get_view_interval())
    labels: list[str] = []
    for locs, fmt in (
        (axis.get_majorticklocs(), axis.get_major_formatter()),
        (axis.get_minorticklocs(), axis.get_minor_formatter()),
    ):
        inside = [float(x) for x in locs if lo - 1e-9 * (hi - lo) <= x <= hi + 1e-9 * (hi - lo)]
        if inside:
            labels += [s for s in fmt.format_ticks(inside) if s]
    ticks = axis.get_major_ticks(1)
    if not ticks or not ticks[0].label1.get_visible():
        return [], None, 0.0
    tick = ticks[0]
    # matplotlib's stubs say get_pad returns None; it returns the label's pad (pt).
    pad: float = tick.get_pad()  # type: ignore[func-returns-value, assignment]
    return labels, tick.label1.get_fontproperties(), (tick.get_tick_padding() + pad) * PT


def _points(text: Text) -> float:
    return float(text.get_fontproperties().get_size_in_points())


@dataclass
class _Needs:
    """The room (inch) one axes' labels take beyond its left, bottom, top and right edges."""

    left: float
    bottom: float
    top: float
    right: float


def _needs(ax: Axes) -> _Needs:
    ylabels, yfont, ypad = _tick_labels(ax.yaxis)
    xlabels, xfont, xpad = _tick_labels(ax.xaxis)
    left = ypad + max((_width(s, yfont) for s in ylabels), default=0.0) if yfont else 0.0
    bottom = xpad + (LINE * xfont.get_size_in_points() * PT if xlabels and xfont else 0.0)
    # The last x tick label is centred on the axes' right edge: half of it sticks out.
    right = 0.5 * _width(xlabels[-1], xfont) if xlabels and xfont else 0.0
    ylabel, xlabel = (
        (a.labelpad + LINE * _points(a.label)) * PT if a.label.get_text() else 0.0
        for a in (ax.yaxis, ax.xaxis)
    )
    left += ylabel
    bottom += xlabel
    title = ax.title
    top = (LINE * _points(title) * PT + PAD) if title.get_text() else 0.0
    return _Needs(left, bottom, top, right)


def _pin_title(ax: Axes) -> None:
    """Keep the title at the axes' top without matplotlib measuring the tick labels to place
    it: what it finds when only the axes' own top is below the title (no top x ticks or
    label, no child axes, no y offset text; a twin is not in a grid of its own cells, so it is
    laid out by constrained layout and never here)."""
    if not ax.title.get_text() or ax.child_axes:
        return
    if ax.xaxis.get_ticks_position() in ("top", "unknown"):
        return
    if ax.xaxis.get_label_position() == "top":
        return
    fmt = ax.yaxis.get_major_formatter()
    fmt.format_ticks(list(ax.yaxis.get_majorticklocs()))
    if fmt.get_offset():
        return
    # What set_title(y=1.0) sets; calling set_title again would reset the title's own font.
    ax._autotitlepos = False  # type: ignore[attr-defined]


def settle(fig: Figure) -> None:
    """Lay out a figure of LabelMargins now, then drop the engine: it is drawn once when saved."""
    engine = fig.get_layout_engine()
    if isinstance(engine, LabelMargins):
        engine.execute(fig)
        fixed = [ax for ax in fig.axes if ax.get_aspect() != "auto"]
        if fixed:
            # An equal-aspect axes widens its limits to its box when drawn, and so changes
            # its tick labels: the margins are measured again on the labels it will show.
            limits = [(ax.get_xlim(), ax.get_ylim()) for ax in fixed]
            for ax in fixed:
                ax.apply_aspect()
            engine.execute(fig)
            # The drawing widens them again, from where they were, in the box now laid out.
            for ax, (x, y) in zip(fixed, limits, strict=True):
                ax.set_xlim(x, auto=None)
                ax.set_ylim(y, auto=None)
        fig.set_layout_engine(None)


def _one_grid(specs: list[SubplotSpec | None]) -> bool:
    """Whether the axes are each in a cell of their own of one grid (what `_figure` makes)."""
    if any(s is None for s in specs):
        return False
    grids = {id(s.get_gridspec()) for s in specs if s is not None}
    cells = {(s.rowspan, s.colspan) for s in specs if s is not None}
    return len(grids) == 1 and len(cells) == len(specs)


class LabelMargins(LayoutEngine):
    """Margins and spacing of a figure's grid of axes from its labels' text, set when drawn."""

    _adjust_compatible = True
    _colorbar_gridspec = False  # colorbars as constrained layout makes them: it lays them out

    def execute(self, fig: Figure) -> None:
        axes = [ax for ax in fig.axes if ax.get_visible()]
        specs = [ax.get_subplotspec() for ax in axes]
        if not axes:
            return
        if not _one_grid(specs):
            # A colorbar, a twin axes, a second grid: constrained layout knows those.
            ConstrainedLayoutEngine().execute(fig)
            return
        spec = specs[0]
        assert spec is not None
        rows, cols = spec.get_gridspec().get_geometry()
        width, height = fig.get_size_inches()
        left = [0.0] * cols
        right = [0.0] * cols
        top = [0.0] * rows
        bottom = [0.0] * rows
        for ax in axes:
            s = ax.get_subplotspec()
            assert s is not None
            need = _needs(ax)
            _pin_title(ax)
            c0, c1 = s.colspan.start, s.colspan.stop - 1
            r0, r1 = s.rowspan.start, s.rowspan.stop - 1
            left[c0] = max(left[c0], need.left)
            right[c1] = max(right[c1], need.right)
            top[r0] = max(top[r0], need.top)
            bottom[r1] = max(bottom[r1], need.bottom)
        if fig.get_suptitle():
            size = FontProperties(size=rcParams["figure.titlesize"]).get_size_in_points()
            top[0] += LINE * size * PT + PAD
        # One spacing between all columns and one between all rows: a gridspec has no other.
        wspace = max((right[i] + left[i + 1] for i in range(cols - 1)), default=0.0) + GAP
        hspace = max((bottom[i] + top[i + 1] for i in range(rows - 1)), default=0.0) + GAP
        lo, hi = PAD + left[0], width - PAD - max(right[-1], 2.0 * PT)
        bot, up = PAD + bottom[-1], height - PAD - top[0]
        axis_w = max((hi - lo - wspace * (cols - 1)) / cols, 0.1)
        axis_h = max((up - bot - hspace * (rows - 1)) / rows, 0.1)
        fig.subplots_adjust(
            left=lo / width,
            right=max(hi, lo + 0.1) / width,
            bottom=bot / height,
            top=max(up, bot + 0.1) / height,
            wspace=wspace / axis_w,
            hspace=hspace / axis_h,
        )
