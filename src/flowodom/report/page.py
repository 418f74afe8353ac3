"""The report's HTML page: verdict, provenance, summary tables, variants, figures (embedded
PNG), the configuration used and the metrics, in one self-contained file that fits the width
of the window (long lines wrap, images scale down)."""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping, Sequence
from typing import Any

from ..config import Config, render_toml
from ..evaluate import variants as var
from ..evaluate.metrics import json_safe
from ..evaluate.result import Metrics
from ..evaluate.summary import summary_rows
from .figures import ReportFigure

_CSS = (
    "body{font-family:sans-serif;max-width:1000px;margin:2em auto;padding:0 1em;color:#222}"
    "table{border-collapse:collapse;margin:1em 0;max-width:100%}"
    "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right;overflow-wrap:anywhere}"
    "td:first-child,th:first-child{text-align:left;white-space:nowrap}"
    ".scroll{overflow-x:auto;max-width:100%}"
    "figure{margin:2em 0}img{max-width:100%;height:auto}"
    "pre{background:#f6f6f6;padding:1em;white-space:pre-wrap;overflow-wrap:anywhere}"
    ".verdict{border-left:4px solid #444;padding:0.2em 1em;background:#f6f6f6}"
    ".verdict li.warning{color:#a40}"
    "dl.prov{display:grid;grid-template-columns:max-content 1fr;gap:2px 1em}"
    "dl.prov dd{margin:0;overflow-wrap:anywhere}"
)


def _table(rows: Sequence[Sequence[str]], header: bool = True) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in rows[0]) if header else ""
    body = rows[1:] if header else rows
    cells = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in body
    )
    return f"<div class='scroll'><table>{'<tr>' + h + '</tr>' if h else ''}{cells}</table></div>"


def _figures(figs: Sequence[ReportFigure]) -> list[str]:
    out = []
    for f in figs:
        data = base64.b64encode(f.png).decode("ascii")
        out.append(
            f"<figure id='{f.key}'><img alt='{f.key}' src='data:image/png;base64,{data}'>"
            f"<figcaption>{html.escape(f.caption)}</figcaption></figure>"
        )
    return out


def render_html(
    title: str,
    verdict: Sequence[str],
    provenance: Sequence[tuple[str, str]],
    summaries: Mapping[str, Metrics],
    variant_rows: list[dict[str, Any]],
    figs: list[ReportFigure],
    cfg: Config,
    notes: Sequence[str],
) -> str:
    """The report page: the verdict first, then where it came from, the summary tables,
    the variants, the paper's figures, the raw-sensor panels, the configuration and metrics."""
    items = "".join(
        f"<li class='{'warning' if v.startswith('Warning') else 'finding'}'>{html.escape(v)}</li>"
        for v in verdict
    )
    prov = "".join(f"<dt>{html.escape(k)}</dt><dd>{html.escape(v)}</dd>" for k, v in provenance)
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f"<h2>Verdict</h2><ul class='verdict'>{items}</ul>",
        f"<h2>Provenance</h2><dl class='prov'>{prov}</dl>",
    ]
    if summaries:
        names = list(summaries)
        rows = [summary_rows(summaries[n]) for n in names]
        grid = [["metric", *[f"against {n}" for n in names]]]
        for i, (label, _) in enumerate(rows[0]):
            grid.append([label, *[r[i][1] for r in rows]])
        parts += ["<h2>Accuracy and consistency</h2>", _table(grid)]
    if variant_rows:
        parts += ["<h2>Variants compared</h2>", _table(var.format_rows(variant_rows))]
    parts += [f"<p><em>{html.escape(n)}</em></p>" for n in notes]
    paper = [f for f in figs if f.section == "paper"]
    raw = [f for f in figs if f.section == "sensors"]
    parts += ["<h2>Figures</h2>", *_figures(paper)]
    if raw:
        parts += ["<h2>Sensors</h2>", *_figures(raw)]
    parts += [
        "<h2>Configuration used</h2>",
        f"<pre>{html.escape(render_toml(cfg))}</pre>",
    ]
    for n, m in summaries.items():
        text = json.dumps(json_safe(m.to_json()), indent=1)
        parts.append(
            f"<details><summary>metrics.json against {html.escape(n)}</summary>"
            f"<pre>{html.escape(text)}</pre></details>"
        )
    parts.append("</body></html>")
    return "\n".join(parts)
