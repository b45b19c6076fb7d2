"""Per-scheme distributions of a campaign (a robustness study's Monte Carlo draws, say) from a plain
table, as sections of a self-contained page (:mod:`offroad_mpc.report.html`): a summary table (runs,
crossing rate with its 95 % interval, quantiles of the value), the value's histograms and box plots
per group, and the crossing rate against each swept parameter.

The table is either a list of records (``[{"scheme": ..., "energy_ratio": ..., ...}, ...]``) or a
dict of equal-length columns (``{"scheme": [...], "energy_ratio": [...]}``); no pandas. A missing
value (``None`` or NaN, a run that did not cross) is left out of the value's distribution and
counted. Use :func:`distribution_sections` to add the sections to another page (for example
:func:`offroad_mpc.report.study_html.study_page`'s ``extra_sections``) or :func:`campaign_page` /
:func:`write_campaign_html` for a page of their own.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from offroad_mpc.core.errors import InputError
from offroad_mpc.core.io import atomic_write_text
from offroad_mpc.report import html as page
from offroad_mpc.report.palette import BLACK, look

Table = Sequence[Mapping[str, Any]] | Mapping[str, Sequence[Any]]
"""A list of records or a dict of equal-length columns."""

Z_95 = 1.959963984540054
"""The standard normal's 97.5 % quantile (scipy.stats.norm.ppf(0.975)): two-sided 95 % intervals."""

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
"""Quantiles of the value in the summary table (numpy's default, linear interpolation)."""

MAX_LEVELS = 12
"""A swept parameter with at most this many distinct values is shown per value; more are binned."""

RATE_BINS = 8
"""Bins of equal count for a parameter with more distinct values than :data:`MAX_LEVELS`."""


@dataclass(frozen=True)
class Parameter:
    """A swept parameter of the table: its column, a name for people and its unit (``–`` if none)."""

    key: str
    label: str
    unit: str = "–"

    @property
    def title(self) -> str:
        """Axis title with the unit."""
        return f"{self.label} [{self.unit}]"


def as_columns(table: Table) -> dict[str, list[Any]]:
    """The table as a dict of columns (records' missing keys become ``None``).

    Raises
    ------
    InputError
        Columns of different lengths, or a table that is neither records nor columns.
    """
    if isinstance(table, Mapping):
        columns = {str(key): list(values) for key, values in table.items()}
        lengths = {key: len(values) for key, values in columns.items()}
        if len(set(lengths.values())) > 1:
            first = next(iter(lengths))
            odd = next(key for key, n in lengths.items() if n != lengths[first])
            raise InputError(f"table: column {odd!r} has {lengths[odd]} values, column {first!r} {lengths[first]}; "
                             "all columns must have the same length")
        return columns
    records = list(table)
    if not all(isinstance(record, Mapping) for record in records):
        raise InputError("table: expected a list of records (dicts) or a dict of columns")
    keys = list(dict.fromkeys(key for record in records for key in record))
    return {key: [record.get(key) for record in records] for key in keys}


def _require(columns: Mapping[str, list[Any]], *keys: str) -> None:
    for key in keys:
        if key not in columns:
            raise InputError(f"table: no column {key!r} (columns: {', '.join(columns) or 'none'})")


def _number(value: Any) -> float:
    """A value as a float, NaN for a missing one (``None``, NaN, a non-number)."""
    if value is None or isinstance(value, bool):
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def group_labels(columns: Mapping[str, list[Any]], group: str | Sequence[str]) -> list[str]:
    """Each row's group label: the value of ``group``, or the values of several columns joined
    (``"economic_mpc, level 2"``: a scheme and an uncertainty level)."""
    keys = [group] if isinstance(group, str) else list(group)
    _require(columns, *keys)
    rows = len(next(iter(columns.values()))) if columns else 0
    return [", ".join(str(columns[key][i]) for key in keys) for i in range(rows)]


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (E. B. Wilson, "Probable inference, the law
    of succession, and statistical inference", J. Am. Stat. Assoc. 22, 209-212, 1927): better than
    the normal approximation near 0 and 1, where crossing rates live. ``(nan, nan)`` for no trials."""
    if trials <= 0:
        return math.nan, math.nan
    p = successes / trials
    denominator = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


def group_summary(table: Table, value: str, group: str | Sequence[str] = "scheme",
                  outcome: str | None = "crossed") -> list[dict[str, Any]]:
    """Per group: runs, successes of ``outcome`` with the rate and its Wilson 95 % interval, the
    values present and their mean and :data:`QUANTILES` (``None`` where no value is present).

    Parameters
    ----------
    table : Table
        The campaign's rows.
    value : str
        The column whose distribution is summarised (an energy ratio, say).
    group : str or sequence of str
        The column(s) naming a group (a scheme; a scheme and a level).
    outcome : str, optional
        A column of truth values (crossed); ``None`` for no rate.
    """
    columns = as_columns(table)
    _require(columns, value, *([outcome] if outcome else []))
    labels = group_labels(columns, group)
    values = np.array([_number(v) for v in columns[value]], dtype=float)
    summary = []
    for label in dict.fromkeys(labels):
        mine = np.array([lab == label for lab in labels])
        present = values[mine & np.isfinite(values)]
        record: dict[str, Any] = {"group": label, "runs": int(mine.sum()), "values": int(present.size)}
        if outcome:
            successes = sum(bool(columns[outcome][i]) for i in np.flatnonzero(mine))
            low, high = wilson_interval(successes, int(mine.sum()))
            record.update(successes=successes, rate=successes / int(mine.sum()), rate_low=low, rate_high=high)
        record["mean"] = float(present.mean()) if present.size else None
        for q in QUANTILES:
            record[f"q{round(100 * q):02d}"] = float(np.quantile(present, q)) if present.size else None
        summary.append(record)
    return summary


def summary_table(summary: Sequence[dict[str, Any]], value_title: str, outcome: str | None, table_id: str) -> str:
    """The group summary as a sortable table (the text alternative of the plots that follow)."""
    count, ratio = page.general(6), page.number(3)
    columns = [page.Column("group", "group", page.text), page.Column("runs", "runs", count)]
    if outcome:
        columns += [page.Column("successes", outcome, count), page.Column("rate", f"{outcome} rate [–]", ratio),
                    page.Column("rate_low", "rate, 95 % low [–]", ratio, description="Wilson score interval"),
                    page.Column("rate_high", "rate, 95 % high [–]", ratio, description="Wilson score interval")]
    columns += [page.Column("values", "values", count, description=f"runs with a value of {value_title}"),
                page.Column("mean", "mean", page.general(4))]
    columns += [page.Column(f"q{round(100 * q):02d}", f"{'median' if q == 0.5 else f'{100 * q:g} %'}", page.general(4))
                for q in QUANTILES]
    return page.table(columns, summary, f"Per group: {html.escape(value_title)} (quantiles of the runs with a value)",
                      table_id, "group")


def distribution_figure(table: Table, value: str, value_title: str, group: str | Sequence[str] = "scheme",
                        reference: float | None = 1.0, bins: int = 40) -> go.Figure:
    """Histograms (left, share of each group's values per bin, overlaid) and box plots (right) of
    ``value`` per group; ``reference`` drawn as a line (1 for a ratio to the optimum)."""
    columns = as_columns(table)
    _require(columns, value)
    labels = group_labels(columns, group)
    values = np.array([_number(v) for v in columns[value]], dtype=float)
    finite = values[np.isfinite(values)]
    fig = make_subplots(rows=1, cols=2, column_widths=[0.58, 0.42], horizontal_spacing=0.1,
                        subplot_titles=["histogram (share of the group's values per bin)", "box plot (quartiles, 1.5 IQR whiskers)"])
    edges = np.histogram_bin_edges(finite, bins=bins) if finite.size else np.array([0.0, 1.0])
    for label in dict.fromkeys(labels):
        mine = np.array([v for v, lab in zip(values, labels) if lab == label and math.isfinite(v)], dtype=float)
        style = look(label)
        counts, _ = np.histogram(mine, bins=edges)
        share = counts / max(mine.size, 1)
        fig.add_trace(go.Bar(x=0.5 * (edges[1:] + edges[:-1]), y=share, width=np.diff(edges), name=label, legendgroup=label,
                             marker={"color": style.colour, "line": {"color": style.colour, "width": 1}}, opacity=0.55,
                             customdata=np.column_stack([edges[:-1], edges[1:], counts]),
                             hovertemplate=f"{html.escape(label)}<br>%{{customdata[0]:.4g}} .. %{{customdata[1]:.4g}}: "
                                           "%{customdata[2]:d} runs (%{y:.1%})<extra></extra>"), row=1, col=1)
        fig.add_trace(go.Box(x=mine, name=label, legendgroup=label, showlegend=False, marker={"color": style.colour, "size": 3},
                             line={"color": style.colour}, boxpoints="outliers", boxmean=True, orientation="h",
                             hoverinfo="x"), row=1, col=2)
    if reference is not None:
        for col in (1, 2):
            fig.add_vline(x=reference, line={"color": BLACK, "dash": "dash", "width": 1}, row=1, col=col)
    fig.update_xaxes(page.axis(value_title), row=1, col=1)
    fig.update_xaxes(page.axis(value_title), row=1, col=2)
    fig.update_yaxes(page.axis("share of the group's runs [–]", tickformat=".0%"), row=1, col=1)
    fig.update_yaxes(page.axis("group", automargin=True), row=1, col=2)
    fig.update_layout(page.layout(barmode="overlay", legend={"title": {"text": "group"}},
                                  title={"text": f"Distribution of {html.escape(value_title)} per group"}))
    return fig


def rate_points(parameter_values: Sequence[float], outcomes: Sequence[bool]) -> list[dict[str, float]]:
    """The success rate against one parameter: per distinct value (at most :data:`MAX_LEVELS`), else
    per bin of equal count (:data:`RATE_BINS`); each point its parameter value (the bin's median),
    range, runs, successes, rate and Wilson 95 % interval. Rows without a parameter value are left out."""
    x = np.array([_number(v) for v in parameter_values], dtype=float)
    ok = np.array([bool(o) for o in outcomes])
    keep = np.isfinite(x)
    x, ok = x[keep], ok[keep]
    if x.size == 0:
        return []
    levels = np.unique(x)
    if levels.size <= MAX_LEVELS:
        bins = [x == level for level in levels]
    else:
        edges = np.quantile(x, np.linspace(0.0, 1.0, RATE_BINS + 1))
        index = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, RATE_BINS - 1)
        bins = [index == i for i in range(RATE_BINS)]
    points = []
    for members in bins:
        if not members.any():
            continue
        runs, successes = int(members.sum()), int(ok[members].sum())
        low, high = wilson_interval(successes, runs)
        points.append({"x": float(np.median(x[members])), "low_x": float(x[members].min()), "high_x": float(x[members].max()),
                       "runs": runs, "successes": successes, "rate": successes / runs, "rate_low": low, "rate_high": high})
    return points


def rate_figure(table: Table, parameter: Parameter, group: str | Sequence[str] = "scheme",
                outcome: str = "crossed") -> go.Figure:
    """The rate of ``outcome`` per group against a swept parameter, with Wilson 95 % intervals."""
    columns = as_columns(table)
    _require(columns, parameter.key, outcome)
    labels = group_labels(columns, group)
    fig = go.Figure()
    for label in dict.fromkeys(labels):
        rows = [i for i, lab in enumerate(labels) if lab == label]
        points = rate_points([columns[parameter.key][i] for i in rows], [columns[outcome][i] for i in rows])
        if not points:
            continue
        style = look(label)
        rate = np.array([p["rate"] for p in points])
        fig.add_trace(go.Scatter(
            x=[p["x"] for p in points], y=rate, mode="lines+markers", name=label,
            line={"color": style.colour, "dash": style.dash, "width": style.width},
            error_y={"type": "data", "symmetric": False, "array": [p["rate_high"] - p["rate"] for p in points],
                     "arrayminus": [p["rate"] - p["rate_low"] for p in points], "thickness": 1},
            customdata=[[p["low_x"], p["high_x"], p["successes"], p["runs"], p["rate_low"], p["rate_high"]] for p in points],
            hovertemplate=(f"{html.escape(label)}<br>{html.escape(parameter.label)} %{{customdata[0]:.4g}} .. %{{customdata[1]:.4g}} "
                           f"{html.escape(parameter.unit)}: %{{customdata[2]}} of %{{customdata[3]}} (%{{y:.1%}})"
                           "<br>95 %: %{customdata[4]:.1%} .. %{customdata[5]:.1%}<extra></extra>")))
    fig.update_layout(page.layout(
        title={"text": f"{html.escape(outcome)} rate against {html.escape(parameter.label)} (bars: Wilson 95 % interval)"},
        xaxis=page.axis(parameter.title), yaxis=page.axis(f"{outcome} rate [–]", range=[-0.03, 1.03], tickformat=".0%"),
        legend={"title": {"text": "group"}}))
    return fig


def distribution_sections(table: Table, value: str = "energy_ratio",
                          value_title: str = "energy drawn to cross / optimum [–]",
                          group: str | Sequence[str] = "scheme", outcome: str | None = "crossed",
                          parameters: Sequence[Parameter] = (), reference: float | None = 1.0,
                          anchor: str = "distributions") -> tuple[list[page.Section], list[go.Figure]]:
    """Sections of a page showing a campaign's distributions per group.

    Parameters
    ----------
    table : Table
        The rows (records or columns).
    value, value_title : str
        The column whose distribution is drawn and its axis title with the unit.
    group : str or sequence of str
        The column(s) naming a group.
    outcome : str, optional
        A truth-valued column whose rate is tabulated and drawn against each parameter.
    parameters : sequence of Parameter
        The swept parameters (sensor range, parameter spread ...): one rate figure each.
    reference : float, optional
        A value marked on the distributions (1: the optimum's energy).
    anchor : str
        Prefix of the sections' anchors and element ids (two campaigns on one page differ in it).

    Returns
    -------
    (list of Section, list of plotly.graph_objects.Figure)
        The summary table first (the text alternative), then the figures; the figures they embed.
    """
    summary = group_summary(table, value, group, outcome)
    sections = [page.Section(f"{anchor}-summary", "Distributions: summary",
                             summary_table(summary, value_title, outcome, f"{anchor}-table"))]
    figures = []
    if any(record["values"] for record in summary):
        histogram = distribution_figure(table, value, value_title, group, reference)
        figures.append(histogram)
        groups = len(summary)
        sections.append(page.Section(f"{anchor}-values", "Distributions of the value", page.figure(
            histogram, f"{anchor}-plot-values", f"{value_title} of each group's runs with a value: the share of them in each "
            "bin (left) and box plots (right: median line, mean dashed, box the quartiles, whiskers 1.5 interquartile "
            "ranges, points beyond them)" + (f"; the dashed line marks {reference:g}" if reference is not None else "")
            + ". The table above gives the quantiles.", max(480, 160 + 42 * groups))))
    for parameter in parameters if outcome else ():
        rate = rate_figure(table, parameter, group, outcome)
        figures.append(rate)
        sections.append(page.Section(f"{anchor}-rate-{parameter.key}", f"{outcome} rate against {parameter.label}", page.figure(
            rate, f"{anchor}-plot-rate-{parameter.key}", f"The share of each group's runs that {outcome}, against "
            f"{parameter.label} ({parameter.unit}); per value, or per bin of equal count when it takes more than "
            f"{MAX_LEVELS} values (points at the bin's median); bars: Wilson 95 % score intervals.", 480)))
    return sections, figures


def campaign_page(table: Table, title: str = "offroad-mpc robustness campaign", intro: str = "",
                  **options: Any) -> tuple[str, list[go.Figure]]:
    """A page of its own for a campaign: :func:`distribution_sections` with ``options``; returns the
    HTML and its figures."""
    sections, figures = distribution_sections(table, **options)
    rows = len(next(iter(as_columns(table).values()), []))
    text = f"<p>{rows} runs.</p>" + (f"<p>{html.escape(intro)}</p>" if intro else "")
    return page.page(title, text, sections, full_library=True), figures


def write_campaign_html(path: Path, table: Table, **options: Any) -> Path:
    """Write :func:`campaign_page` to ``path`` (atomically); return ``path``."""
    text, _ = campaign_page(table, **options)
    atomic_write_text(Path(path), text)
    return Path(path)
