"""What the fleet commands write for people and for pandas: one Parquet table of task rows, and
one self-contained HTML page (figures embedded) summarising the fleet's distributions.
"""

from __future__ import annotations

import base64
import contextlib
import html
import io
import math
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import quote

import numpy as np

from ..atomic import atomic_path, write_atomic_text
from ..io.tables import arrow_array

if TYPE_CHECKING:
    from matplotlib.figure import Figure

# The per-log numbers whose distributions the batch summary shows: metrics.parquet column,
# label. (Fraction inside 3 sigma and NEES are the covariance's honesty; the rest accuracy.)
BATCH_METRICS = (
    ("distance_error_percent", "distance error (%)"),
    ("final_error_percent_of_distance", "final error (% of distance)"),
    ("final_position_error_m", "final error (m)"),
    ("ate.translation.rmse_m", "ATE RMSE (m)"),
    ("drift.distance_m_per_sqrt_h", "distance drift (m/sqrt h)"),
    ("drift.heading_deg_per_sqrt_h", "heading drift (deg/sqrt h)"),
    ("errors.east.fraction_inside_3sigma", "east inside 3 sigma (%)"),
    ("errors.north.fraction_inside_3sigma", "north inside 3 sigma (%)"),
    ("errors.nees.mean", "mean NEES"),
)


def prefetch_plotting() -> None:
    """Import matplotlib's Figure in a thread (0.4 s), for the summary the command draws
    next. For `execute`'s `on_idle`: the import then takes a core a worker has left."""

    def load() -> None:
        # The summary's own import (from the top, matplotlib.figure, as here) waits for this
        # one, and reports any error in it.
        with contextlib.suppress(Exception):
            import matplotlib.figure  # noqa: F401

    threading.Thread(target=load, name="flowodom-prefetch", daemon=True).start()


def write_rows(rows: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """One Parquet row per task; columns are the union of the rows' keys (first seen first),
    missing values null. Written atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    keys = list(dict.fromkeys(k for r in rows for k in r))
    columns = {}
    for k in keys:
        values = [r.get(k) for r in rows]
        kinds = {type(v) for v in values if v is not None}
        if kinds <= {int, float} and kinds:
            kind = pa.float64()
        elif kinds <= {bool}:
            kind = pa.bool_()
        else:
            kind = pa.string()
        columns[k] = arrow_array(values, kind)  # it converts the values to the kind
    with atomic_path(path) as tmp:
        pq.write_table(pa.table(columns) if keys else pa.table({}), tmp)
    return Path(path)


def png(fig: Figure) -> bytes:
    """The figure drawn once, as PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def png_tag(data: bytes, alt: str) -> str:
    """An <img> with PNG bytes embedded."""
    text = base64.b64encode(data).decode()
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{text}">'


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """An HTML table of already formatted (and escaped) cells."""
    head = "".join(f"<th>{h}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


STYLE = (
    "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
    "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:2px 8px;"
    "text-align:right}td:first-child,th:first-child{text-align:left}img{max-width:100%}"
)


def write_page(path: str | Path, title: str, sections: Sequence[tuple[str, str]]) -> Path:
    """A self-contained HTML page of (heading, html) sections, written atomically."""
    parts = [f"<h2>{html.escape(h)}</h2>\n{body}" for h, body in sections]
    text = (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{STYLE}</style></head><body><h1>{html.escape(title)}</h1>\n"
        + "\n".join(parts)
        + "</body></html>"
    )
    write_atomic_text(path, lambda f: print(text, file=f, end=""))
    return Path(path)


def fmt(v: Any, spec: str = "{:.3g}") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return spec.format(v) if isinstance(v, int | float) else html.escape(str(v))


def values(rows: Sequence[Mapping[str, Any]], key: str) -> np.ndarray:
    """The finite values of one column."""
    v = np.array([float(r[key]) for r in rows if isinstance(r.get(key), int | float)])
    return v[np.isfinite(v)]


def displayed(rows: Sequence[Mapping[str, Any]], key: str) -> np.ndarray:
    """A BATCH_METRICS column as the summary shows it: fractions as percentages, as
    `evaluate` prints them."""
    return values(rows, key) * (100.0 if key.endswith("fraction_inside_3sigma") else 1.0)


# The characters of variant names that fit side by side under a panel's boxes (7 pt in
# about 2.5 in); more, and the boxes are numbered and named in a key beneath.
PANEL_LABEL_CHARS = 40


def box_labels(variants: Sequence[str]) -> list[str]:
    """The names under the boxes: the variants' own, or 1, 2, ... when they would overlap
    (each box gets the width of the longest name)."""
    if len(variants) * max((len(v) for v in variants), default=0) <= PANEL_LABEL_CHARS:
        return list(variants)
    return [str(i) for i in range(1, len(variants) + 1)]


def box_key(variants: Sequence[str]) -> str:
    """The HTML key of numbered boxes ('' when they carry their names)."""
    labels = box_labels(variants)
    if labels == list(variants):
        return ""
    items = "".join(f"<li>{html.escape(v)}</li>" for v in variants)
    return f"<p>Boxes, left to right:</p><ol>{items}</ol>"


def box_plots(rows: Sequence[Mapping[str, Any]], variants: Sequence[str]) -> Figure | None:
    """One panel per BATCH_METRICS entry: a box per variant over the fleet's logs."""
    from matplotlib.figure import Figure

    from ..plots import plain_log_y

    shown = [(k, lab) for k, lab in BATCH_METRICS if len(values(rows, k))]
    if not shown:
        return None
    cols = 3
    nrows = -(-len(shown) // cols)
    height = 3.2 * nrows
    fig = Figure(figsize=(12, height))
    axes = fig.subplots(nrows, cols, squeeze=False).ravel()
    # Fixed margins for the titles above and the names below each panel: 0.3 in on top,
    # 0.6 in at the bottom, 0.9 in between rows of 2.3 in panels. Constrained layout drew the
    # same figure in twice the time (0.4 s of every batch).
    fig.subplots_adjust(
        left=0.05,
        right=0.98,
        top=1 - 0.3 / height,
        bottom=0.6 / height,
        wspace=0.25,
        hspace=0.9 / 2.3,
    )
    for ax, (key, label) in zip(axes, shown, strict=False):
        data = [displayed([r for r in rows if r["variant"] == v], key) for v in variants]
        ax.boxplot([d if len(d) else [math.nan] for d in data], showfliers=True)
        ax.set_xticks(range(1, len(variants) + 1), box_labels(variants), fontsize=7)
        # y given: matplotlib otherwise measures every tick label to place each title (0.1 s).
        ax.set_title(label, fontsize=9, y=1.0)
        if key == "errors.nees.mean":
            plain_log_y(ax)
    for ax in axes[len(shown) :]:
        ax.set_visible(False)
    return fig


def _link(row: Mapping[str, Any], out: Path, file: str) -> str:
    rel = f"{quote(str(row['log']))}/{quote(str(row['variant']))}/{file}"
    exists = (out / str(row["log"]) / str(row["variant"]) / file).is_file()
    return f'<a href="{rel}">{file}</a>' if exists else "-"


def write_batch_summary(
    rows: Sequence[Mapping[str, Any]], worst: Sequence[Mapping[str, Any]], path: str | Path
) -> Path:
    """summary.html: per-variant distributions (box plots and a table of medians and 10-90 %
    ranges), the worst logs linked to their reports, and every failure with its error."""
    out = Path(path).parent
    variants = list(dict.fromkeys(str(r["variant"]) for r in rows))
    counts = [
        [html.escape(v)]
        + [
            str(sum(1 for r in rows if r["variant"] == v and r["status"] == s))
            for s in ("ok", "failed", "skipped")
        ]
        for v in variants
    ]
    sections = [("Tasks", table(["variant", "ok", "failed", "variant does not apply"], counts))]
    fig = box_plots(rows, variants)
    if fig is not None:
        plots = png_tag(png(fig), "box plots") + box_key(variants)
        sections.append(("Distributions across the fleet", plots))
    stats = []
    for key, label in BATCH_METRICS:
        for v in variants:
            x = displayed([r for r in rows if r["variant"] == v], key)
            if len(x):
                p10, p50, p90 = np.percentile(x, [10, 50, 90])
                stats.append([label, html.escape(v), str(len(x)), fmt(p50), fmt(p10), fmt(p90)])
    if stats:
        header = ["metric", "variant", "logs", "median", "10 %", "90 %"]
        sections.append(("Medians and ranges", table(header, stats)))
    if worst:
        cells = [
            [
                html.escape(f"{r['log']} / {r['variant']}"),
                fmt(r.get("final_error_percent_of_distance"), "{:.2f}"),
                fmt(r.get("ate.translation.rmse_m")),
                fmt(r.get("errors.nees.mean")),
                _link(r, out, "report.html"),
                _link(r, out, "metrics.json"),
                _link(r, out, "traj.csv"),
            ]
            for r in worst
        ]
        header = ["log / variant", "final % dist", "ATE (m)", "NEES", "report", "metrics", "traj"]
        sections.append((f"The worst {len(worst)}", table(header, cells)))
    bad = [r for r in rows if r["status"] != "ok"]
    if bad:
        cells = [
            [html.escape(f"{r['log']} / {r['variant']}"), r["status"], fmt(r.get("error"))]
            for r in bad
        ]
        sections.append(("Not finished", table(["log / variant", "status", "error"], cells)))
    return write_page(path, f"flowodom batch: {len(rows)} tasks", sections)
