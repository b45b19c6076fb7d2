"""``study_report.html`` of ``offroad-mpc report``: a stored study (the sweep's rows) in one
self-contained page (:mod:`offroad_mpc.report.html`): an overview table, energy against horizon with
its band, the energy surfaces per scheme and horizon (rotatable, data points and fitted quintic),
the failure maps as heat maps and Table 5-1.

The page is a list of :class:`~offroad_mpc.report.html.Section`: another study kind adds its own
(a robustness campaign's distributions, say) through ``extra_sections`` of :func:`study_page`.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from offroad_mpc.core.io import atomic_write_text
from offroad_mpc.report import html as page
from offroad_mpc.report.palette import BLACK, NO, YES, look
from offroad_mpc.report.study_report import horizon_curves, label_of
from offroad_mpc.studies.fit import TERMS, SurfaceFit, fits_from_rows

CROSSED, FAILED, ERROR = 0, 1, 2
"""Cell states of a failure map."""


def _status(row: dict[str, Any]) -> int:
    if row["error"] or not row["summary"]:
        return ERROR
    return CROSSED if row["summary"].get("crossed") else FAILED


def _grid(members: list[dict[str, Any]]) -> tuple[list[float], list[float], dict[tuple[float, float], dict[str, Any]]]:
    downs = sorted({r["downhill_deg"] for r in members})
    ups = sorted({r["uphill_deg"] for r in members})
    return downs, ups, {(r["downhill_deg"], r["uphill_deg"]): r for r in members}


def overview_table(groups: dict[str, list[dict[str, Any]]], fits: dict[str, SurfaceFit], metric: str) -> str:
    """Per scheme and horizon: runs, crossings, failures, errors and the fit's statistics."""
    records = []
    for label, members in groups.items():
        fit = fits.get(label)
        crossed = [r["summary"][metric] for r in members if _status(r) == CROSSED and r["summary"].get(metric) is not None]
        records.append({
            "label": label, "runs": len(members), "crossed": sum(_status(r) == CROSSED for r in members),
            "failed": sum(_status(r) == FAILED for r in members), "errors": sum(_status(r) == ERROR for r in members),
            "median": float(np.median(crossed)) if crossed else None,
            "r_squared": fit.r_squared if fit else None, "rmse": fit.rmse if fit else None,
        })
    count = page.general(6)
    columns = [
        page.Column("label", "scheme, horizon", page.text),
        page.Column("runs", "runs", count), page.Column("crossed", "crossed", count),
        page.Column("failed", "did not cross", count), page.Column("errors", "errors", count),
        page.Column("median", f"median {metric} of the crossings [J]", page.general(4)),
        page.Column("r_squared", "quintic R² [–]", page.number(4)), page.Column("rmse", "quintic RMSE [J]", page.general(3)),
    ]
    return page.table(columns, records, "Every scheme and horizon of the study (a header button sorts)", "overview-table", "label")


def horizon_figure(rows: list[dict[str, Any]], metric: str) -> go.Figure | None:
    """``metric`` against prediction horizon per scheme: mean over the common crossings, 10-90 % band."""
    curves = horizon_curves(rows, metric)
    if not curves:
        return None
    fig = go.Figure()
    for curve in curves:
        style = look(curve.scheme)
        band = f"{curve.scheme}: 10-90 % of the grid"
        fig.add_trace(go.Scatter(x=curve.horizons_s, y=curve.low, mode="lines", line={"width": 0}, showlegend=False,
                                 legendgroup=band, hoverinfo="skip"))
        fig.add_trace(go.Scatter(x=curve.horizons_s, y=curve.high, mode="lines", line={"width": 0}, fill="tonexty",
                                 fillcolor=_transparent(style.colour), name=band, legendgroup=band,
                                 hovertemplate="%{x:g} s: 90th percentile %{y:.4g} J<extra></extra>"))
        fig.add_trace(go.Scatter(
            x=curve.horizons_s, y=curve.mean, mode="lines+markers+text", name=f"{curve.scheme}: mean over {curve.common} common crossings",
            line={"color": style.colour, "dash": style.dash}, text=[f"{n} crossed" for n in curve.crossed], textposition="top center",
            hovertemplate="%{x:g} s: mean %{y:.4g} J, %{text}<extra></extra>"))
    fig.update_layout(page.layout(title={"text": f"{metric} against prediction horizon over the study grid"},
                                  xaxis=page.axis("prediction horizon [s]"), yaxis=page.axis(f"{metric.removesuffix('_J')} [J]")))
    return fig


def _transparent(colour: str, alpha: float = 0.18) -> str:
    red, green, blue = (int(colour[i:i + 2], 16) for i in (1, 3, 5))
    return f"rgba({red},{green},{blue},{alpha})"


def surface_figure(groups: dict[str, list[dict[str, Any]]], fits: dict[str, SurfaceFit], metric: str) -> go.Figure | None:
    """The fitted quintic and the data points of every fitted scheme and horizon, one at a time
    (a menu chooses which): the surface drawn on the study grid where the scheme crossed."""
    labels = [label for label in groups if label in fits]
    if not labels:
        return None
    fig = go.Figure()
    for index, label in enumerate(labels):
        downs, ups, cells = _grid(groups[label])
        fit = fits[label]
        U, D = np.meshgrid(ups, downs)
        crossed = np.array([[_status(cells[(d, u)]) == CROSSED if (d, u) in cells else False for u in ups] for d in downs])
        z = np.where(crossed, fit.evaluate(U, D), np.nan)
        ok = [r for r in groups[label] if _status(r) == CROSSED and r["summary"].get(metric) is not None]
        fig.add_trace(go.Surface(x=ups, y=downs, z=z, colorscale="Viridis", opacity=0.85, name=f"{label}: fitted quintic",
                                 showscale=True, showlegend=True, colorbar={"title": {"text": "fit [J]"}}, visible=index == 0,
                                 hovertemplate="up %{x:g}°, down %{y:g}°: fit %{z:.4g} J<extra></extra>"))
        fig.add_trace(go.Scatter3d(x=[r["uphill_deg"] for r in ok], y=[r["downhill_deg"] for r in ok],
                                   z=[r["summary"][metric] for r in ok], mode="markers", name=f"{label}: runs that crossed",
                                   marker={"size": 2.5, "color": BLACK}, visible=index == 0,
                                   hovertemplate="up %{x:g}°, down %{y:g}°: %{z:.4g} J<extra></extra>"))
    buttons = []
    for index, label in enumerate(labels):
        visible = [i // 2 == index for i in range(2 * len(labels))]
        fit = fits[label]
        title = f"{label}: {metric} and its quintic fit (R² {fit.r_squared:.4f}, RMSE {fit.rmse:.3g} J, {fit.points} points)"
        buttons.append({"label": label, "method": "update", "args": [{"visible": visible}, {"title.text": title}]})
    fig.update_layout(page.layout(
        title={"text": buttons[0]["args"][1]["title.text"]}, showlegend=True, legend={"x": 0, "y": 1},
        updatemenus=[{"buttons": buttons, "direction": "down", "x": 1.0, "xanchor": "right", "y": 1.12, "yanchor": "top",
                      "showactive": True}],
        scene={"xaxis": {"title": {"text": "uphill [deg]"}}, "yaxis": {"title": {"text": "downhill [deg]"}},
               "zaxis": {"title": {"text": f"{metric} [J]"}}, "camera": {"eye": {"x": 1.6, "y": -1.6, "z": 0.9}}}))
    return fig


def failure_figure(groups: dict[str, list[dict[str, Any]]], metric: str) -> go.Figure:
    """Where each scheme and horizon crossed, did not cross or raised, as heat maps over the angles."""
    labels = list(groups)
    columns = min(4, len(labels))
    rows = -(-len(labels) // columns)
    fig = make_subplots(rows=rows, cols=columns, subplot_titles=labels, horizontal_spacing=0.05, vertical_spacing=0.12,
                        shared_xaxes=True, shared_yaxes=True)
    scale = [[0.0, YES], [1 / 3, YES], [1 / 3, NO], [2 / 3, NO], [2 / 3, BLACK], [1.0, BLACK]]
    names = {CROSSED: "crossed", FAILED: "did not cross", ERROR: "error"}
    for index, label in enumerate(labels):
        downs, ups, cells = _grid(groups[label])
        z = [[_status(cells[(d, u)]) if (d, u) in cells else None for u in ups] for d in downs]
        hover = [[_cell_text(cells.get((d, u)), metric, names) for u in ups] for d in downs]
        fig.add_trace(go.Heatmap(x=ups, y=downs, z=z, zmin=-0.5, zmax=2.5, colorscale=scale, text=hover,
                                 showscale=index == 0, name=label,
                                 colorbar={"tickvals": [0, 1, 2], "ticktext": ["crossed", "did not cross", "error"], "len": 0.5},
                                 hovertemplate=f"{html.escape(label)}<br>up %{{x:g}}°, down %{{y:g}}°: %{{text}}<extra></extra>"),
                      row=index // columns + 1, col=index % columns + 1)
        row, col = index // columns + 1, index % columns + 1
        fig.update_xaxes(title={"text": "uphill [deg]" if row == rows else ""}, row=row, col=col)
        fig.update_yaxes(title={"text": "downhill [deg]" if col == 1 else ""}, row=row, col=col)
    fig.update_layout(page.layout(title={"text": "Where each scheme crosses: blue crossed, orange did not cross, black error"}))
    return fig


def _cell_text(row: dict[str, Any] | None, metric: str, names: dict[int, str]) -> str:
    if row is None:
        return "not run"
    status = _status(row)
    if status == ERROR:
        return "error: " + html.escape((row["error"] or "no summary").splitlines()[0][:80])
    value = row["summary"].get(metric)
    return names[status] + ("" if value is None else f", {metric} {value:.4g} J")


def table_5_1(fits: dict[str, SurfaceFit]) -> str:
    """Table 5-1 of the study: coefficients a_ij and statistics, one column per scheme and horizon."""
    labels = list(fits)
    records = [{"name": f"a_{i},{j}", **{label: fits[label].coefficients[(i, j)] for label in labels}} for i, j in TERMS]
    for name, attribute in (("SSE", "sse"), ("R²", "r_squared"), ("adjusted R²", "adjusted_r_squared"), ("RMSE [J]", "rmse"),
                            ("points", "points")):
        records.append({"name": name, **{label: getattr(fits[label], attribute) for label in labels}})
    columns = [page.Column("name", "coefficient", page.text)] + [page.Column(label, label, page.general(4)) for label in labels]
    return page.table(columns, records, "Table 5-1: E(β, γ) = Σ a_ij β^i γ^j (β uphill, γ downhill, degrees; E in J)",
                      "table-5-1", "name")


def study_page(rows: list[dict[str, Any]], metric: str = "energy_J",
               extra_sections: Sequence[page.Section] = ()) -> tuple[str, list[go.Figure]]:
    """The HTML of the study report and its figures.

    Parameters
    ----------
    rows : list of dict
        The study's stored runs (:meth:`offroad_mpc.studies.store.ResultStore.rows`).
    metric : str
        The summary metric shown and fitted (``energy_J`` as the thesis).
    extra_sections : sequence of Section
        Sections appended after the study's own (a robustness campaign's distributions).

    Returns
    -------
    (str, list of plotly.graph_objects.Figure)
        The page and the figures it embeds.
    """
    groups: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(label_of(row), []).append(row)
    groups = dict(sorted(groups.items(), key=lambda item: (item[1][0]["scheme"], item[1][0]["horizon_s"] or -1.0)))
    fits, failures = fits_from_rows(rows, metric)
    fits = {label: fits[label] for label in groups if label in fits}
    sections = [page.Section("overview", "Overview", overview_table(groups, fits, metric))]
    figures = []
    curve = horizon_figure(rows, metric)
    if curve is not None:
        figures.append(curve)
        sections.append(page.Section("horizon", "Energy against horizon", page.figure(
            curve, "plot-horizon", f"Mean {metric} over the grid cells that every horizon crossed, with the 10-90 % band "
            "across those cells; the labels count the crossings at each horizon.", 520)))
    surfaces = surface_figure(groups, fits, metric)
    if surfaces is not None:
        figures.append(surfaces)
        unfitted = failures["not_fitted"]
        note = "".join(f"<li>{html.escape(k)}: {html.escape(v)}</li>" for k, v in unfitted.items())
        sections.append(page.Section("surfaces", "Energy surfaces", page.figure(
            surfaces, "plot-surfaces", f"The quintic fitted to {metric} of the runs that crossed (points), drawn on the study "
            "grid where the scheme crossed; the menu at the top right chooses the scheme and horizon; drag to rotate, "
            "scroll to zoom.", 720) + (f'<p class="note">Not fitted:</p><ul class="note">{note}</ul>' if note else "")))
    maps = failure_figure(groups, metric)
    figures.append(maps)
    rows_of_maps = -(-len(groups) // 4)
    sections.append(page.Section("failures", "Failure maps", page.figure(
        maps, "plot-failures", "For each scheme and horizon, which ditches (uphill across, downhill up) were crossed "
        "(blue), not crossed (orange) or raised an error (black); hover for the energy.", 330 * rows_of_maps + 120)))
    if fits:
        sections.append(page.Section("table-5-1", "Table 5-1", table_5_1(fits)))
    sections.extend(extra_sections)
    intro = (f"<p>{len(rows)} stored runs in {len(groups)} groups (scheme and horizon); metric <code>{html.escape(metric)}</code>; "
             f"{len(fits)} quintic surfaces fitted on the crossings.</p>")
    return page.page("offroad-mpc study report", intro, sections, full_library=True), figures


def write_study_html(rows: list[dict[str, Any]], path: Path, metric: str = "energy_J") -> Path:
    """Write the study report page (:func:`study_page`) to ``path``; return ``path``."""
    text, _ = study_page(rows, metric)
    atomic_write_text(path, text)
    return path
