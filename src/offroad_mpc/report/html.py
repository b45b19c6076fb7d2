"""Self-contained HTML pages of plotly figures: opened by double-click, no server, no network.

Why plotly: it draws every figure the reports need in one library (linked zoom over shared axes,
legends that toggle and isolate a scheme, hover read-outs, stacked bars, heat maps and rotatable 3D
surfaces, which bokeh lacks), and a figure is plain JSON rendered by one JavaScript file that can be
embedded in the page. Pages embed the library, never link it: the run report carries plotly.js's
official *basic* bundle (scatter, bar and pie, 1.2 MB, shipped in ``report/assets`` at the version
the installed plotly package was built for), the study report the full bundle the plotly package
ships (4.8 MB: surfaces and heat maps).

A page is a title, a text part (tables before the plots: the text alternative) and figures; tables
are sortable by a small script of the page's own. Each table cell keeps the exact value it shows in
``data-value`` (what the sort uses, and what the tests compare with the results).
"""

from __future__ import annotations

import html
import json
import math
import numbers
from dataclasses import dataclass
from importlib import resources
from typing import Any, Callable, Sequence

import plotly.graph_objects as go
import plotly.io as pio
from plotly.offline import get_plotlyjs

from offroad_mpc import __version__

BASIC_BUNDLE = "plotly-basic.min.js"
"""plotly.js's basic bundle (trace types scatter, bar, pie), in ``report/assets``."""
BASIC_TRACES = frozenset({"scatter", "bar", "pie"})
"""Trace types the basic bundle can draw."""

CONFIG = {"displaylogo": False, "responsive": True, "toImageButtonOptions": {"format": "png", "scale": 2}}
"""plotly's options for every figure: the mode bar without the logo, PNG download at twice the size."""

FONT = {"family": "system-ui, -apple-system, 'Segoe UI', Roboto, sans-serif", "size": 13, "color": "#222"}


def library(full: bool) -> str:
    """The JavaScript of plotly.js: the basic bundle (``full=False``) or the full one."""
    if full:
        return get_plotlyjs()
    return resources.files("offroad_mpc.report").joinpath("assets", BASIC_BUNDLE).read_text(encoding="utf-8")


def bundle_version(script: str) -> str:
    """The plotly.js version in a bundle's header comment (``v4.1.1`` gives ``4.1.1``)."""
    head = script[:300]
    start = head.index(" v") + 2
    return head[start:].split()[0]


def layout(**changes: Any) -> dict[str, Any]:
    """The shared plotly layout (no template: plotly.js's own defaults, the page's font) with ``changes``."""
    base = {"template": "none", "font": FONT, "paper_bgcolor": "white", "plot_bgcolor": "white",
            "margin": {"l": 70, "r": 30, "t": 60, "b": 60}, "hoverlabel": {"namelength": -1}}
    base.update(changes)
    return base


def axis(title: str, **changes: Any) -> dict[str, Any]:
    """An axis with ``title`` (which carries the unit), grid lines and ticks."""
    return {"title": {"text": title}, "showgrid": True, "gridcolor": "#e5e5e5", "zeroline": False, "showline": True,
            "linecolor": "#888", "ticks": "outside", **changes}


@dataclass(frozen=True)
class Column:
    """A table column: the record key, the header (with the unit) and how a value is shown."""

    key: str
    header: str
    show: Callable[[Any], str]
    flag: bool = False
    """Colour the cell by its truth value (the text says it too)."""
    description: str = ""
    """What the column means (the header's tooltip)."""


def number(digits: int = 2) -> Callable[[Any], str]:
    """A formatter with ``digits`` decimals; ``None`` (and non-finite values) shown as an en dash."""
    def show(value: Any) -> str:
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            return "–"
        return f"{value:.{digits}f}"
    return show


def general(digits: int = 4) -> Callable[[Any], str]:
    """A formatter with ``digits`` significant digits."""
    def show(value: Any) -> str:
        return "–" if value is None else f"{value:.{digits}g}"
    return show


def text(value: Any) -> str:
    """A value as text (booleans as yes / no)."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return str(value)


def cell_value(value: Any) -> str:
    """The exact value behind a cell, as ``data-value``: the shortest repr of a float (it reads back to
    the same float), 1 / 0 for booleans, the empty string for ``None``."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))
    return str(value)


def table(columns: Sequence[Column], records: Sequence[dict[str, Any]], caption: str, table_id: str,
          row_key: str | None = None) -> str:
    """A sortable HTML table of ``records``: a button in each header sorts by that column (numbers as
    numbers, a second press reverses); flagged columns colour yes and no and write them out."""
    head = "".join(
        f'<th scope="col" aria-sort="none" title="{html.escape(c.description or c.header)}">'
        f'<button type="button" data-column="{i}">{html.escape(c.header)}</button></th>'
        for i, c in enumerate(columns)
    )
    body = []
    for record in records:
        cells = []
        for column in columns:
            value = record.get(column.key)
            shown = html.escape(column.show(value))
            attributes = f'data-key="{html.escape(column.key)}" data-value="{html.escape(cell_value(value))}"'
            if column.flag and isinstance(value, bool):
                mark = "✓" if value else "✗"
                cells.append(f'<td {attributes} class="flag {"yes" if value else "no"}"><span aria-hidden="true">{mark}</span> {shown}</td>')
            else:
                cells.append(f"<td {attributes}>{shown}</td>")
        row = f' data-row="{html.escape(str(record.get(row_key)))}"' if row_key else ""
        body.append(f"<tr{row}>{''.join(cells)}</tr>")
    return (f'<div class="scroll"><table class="sortable" id="{table_id}"><caption>{caption}</caption>'
            f"<thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table></div>")


def key_values(record: dict[str, Any], caption: str) -> str:
    """A two-column table of a (nested) record, nested tables for nested records and lists of records."""
    rows = []
    for key, value in record.items():
        if isinstance(value, dict) and value:
            shown = key_values(value, "")
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            names = list(dict.fromkeys(k for v in value for k in v))
            head = "".join(f'<th scope="col">{html.escape(n)}</th>' for n in names)
            lines = "".join("<tr>" + "".join(f"<td>{html.escape(text(v.get(n)))}</td>" for n in names) + "</tr>" for v in value)
            shown = f'<table class="inner"><thead><tr>{head}</tr></thead><tbody>{lines}</tbody></table>'
        else:
            shown = html.escape(json.dumps(value) if isinstance(value, (dict, list)) else text(value))
        rows.append(f'<tr><th scope="row">{html.escape(str(key))}</th><td>{shown}</td></tr>')
    title = f"<caption>{html.escape(caption)}</caption>" if caption else ""
    return f'<table class="record">{title}<tbody>{"".join(rows)}</tbody></table>'


def figure(fig: go.Figure, div_id: str, description: str, height: int) -> str:
    """A plotly figure as an HTML ``<figure>``: its div, the call that draws it and a caption.

    The div is labelled for screen readers with ``description``; the figure's JSON uses plotly's
    typed arrays (base64 of the numbers' bytes), the smallest exact form plotly.js reads.
    """
    fig.update_layout(height=height)
    div = pio.to_html(fig, include_plotlyjs=False, full_html=False, div_id=div_id, config=CONFIG,
                      default_height=f"{height}px", default_width="100%", validate=False)
    return (f'<figure class="plot" role="group" aria-label="{html.escape(description)}">{div}'
            f"<figcaption>{html.escape(description)}</figcaption></figure>")


def trace_types(figures: Sequence[go.Figure]) -> set[str]:
    """The trace types the figures use (the basic bundle draws only :data:`BASIC_TRACES`)."""
    return {trace.type for fig in figures for trace in fig.data}


@dataclass(frozen=True)
class Section:
    """A part of a page: its anchor, heading and HTML body."""

    anchor: str
    title: str
    body: str


STYLE = """
body { font-family: system-ui, -apple-system, 'Segoe UI', Roboto, sans-serif; margin: 0 auto; max-width: 1400px;
       padding: 0 1.5rem 3rem; color: #222; line-height: 1.45; }
header { border-bottom: 1px solid #ccc; margin-bottom: 1rem; }
h1 { font-size: 1.5rem; margin: 1.2rem 0 0.3rem; }
h2 { font-size: 1.2rem; margin-top: 2.2rem; border-bottom: 1px solid #eee; }
nav ul { list-style: none; padding: 0; display: flex; flex-wrap: wrap; gap: 0.3rem 1.2rem; }
.note, figcaption { color: #444; font-size: 0.92rem; }
.scroll { overflow-x: auto; }
table { border-collapse: collapse; font-size: 0.9rem; margin: 0.6rem 0; }
caption { text-align: left; font-weight: 600; padding: 0.3rem 0; }
th, td { border: 1px solid #ddd; padding: 0.25rem 0.5rem; text-align: right; vertical-align: top; }
th[scope=row], td:first-child { text-align: left; }
table.record td, table.inner td { text-align: left; }
thead th { background: #f3f3f3; }
th button { font: inherit; font-weight: 600; background: none; border: 0; padding: 0; cursor: pointer; text-align: inherit; }
th button::after { content: " \\2195"; color: #999; }
th[aria-sort=ascending] button::after { content: " \\2191"; color: #222; }
th[aria-sort=descending] button::after { content: " \\2193"; color: #222; }
td.flag { font-weight: 600; }
td.yes { background: #d6e9f5; color: #003d66; }
td.no { background: #f9dccb; color: #7a2e00; }
figure.plot { margin: 1rem 0 2rem; }
details { margin: 0.8rem 0; }
summary { cursor: pointer; font-weight: 600; }
"""

SORT_SCRIPT = """
document.querySelectorAll("table.sortable").forEach(function (table) {
  table.querySelectorAll("th button").forEach(function (button) {
    button.addEventListener("click", function () {
      var column = Number(button.dataset.column), th = button.parentElement;
      var ascending = th.getAttribute("aria-sort") !== "ascending";
      table.querySelectorAll("th").forEach(function (h) { h.setAttribute("aria-sort", "none"); });
      th.setAttribute("aria-sort", ascending ? "ascending" : "descending");
      var body = table.tBodies[0], rows = Array.from(body.rows);
      function key(row) { var v = row.cells[column].dataset.value; return v === "" ? null : v; }
      rows.sort(function (a, b) {
        var x = key(a), y = key(b);
        if (x === null || y === null) { return (x === null) - (y === null); }
        var nx = Number(x), ny = Number(y);
        var order = (!isNaN(nx) && !isNaN(ny)) ? nx - ny : x.localeCompare(y);
        return ascending ? order : -order;
      });
      rows.forEach(function (row) { body.appendChild(row); });
    });
  });
});
"""


def page(title: str, intro: str, sections: Sequence[Section], full_library: bool) -> str:
    """The whole HTML document: plotly.js embedded in the head, a contents list, the sections."""
    contents = "".join(f'<li><a href="#{s.anchor}">{html.escape(s.title)}</a></li>' for s in sections)
    parts = "".join(f'<section id="{s.anchor}"><h2>{html.escape(s.title)}</h2>{s.body}</section>' for s in sections)
    return (
        "<!DOCTYPE html>\n"
        f'<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">'
        f'<meta name="generator" content="offroad-mpc {html.escape(__version__)}">'
        f"<title>{html.escape(title)}</title><style>{STYLE}</style>"
        f"<script>{library(full_library)}</script></head><body>"
        f"<header><h1>{html.escape(title)}</h1>{intro}<nav aria-label=\"contents\"><ul>{contents}</ul></nav></header>"
        f"<main>{parts}</main><script>{SORT_SCRIPT}</script></body></html>\n"
    )
