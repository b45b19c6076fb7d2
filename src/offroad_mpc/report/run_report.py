"""``report.html`` of ``offroad-mpc run``: the summary table, the road with each scheme's speed and
power, the thesis's ten panels (a)-(j) of every scheme with linked zoom, the energy ledger and the
scenario as it was run, in one self-contained page (:mod:`offroad_mpc.report.html`).

Every number comes from ``summary.json`` (read back from the file the run wrote) or from the runs'
own signals; the time series are decimated for display (:func:`~offroad_mpc.report.decimate.display_indices`),
the CSVs on disk keep every sample.
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from offroad_mpc.control.planning.spatial_dp import OptimalCrossing
from offroad_mpc.core.io import atomic_write_text
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.report import html as page
from offroad_mpc.report.decimate import display_indices
from offroad_mpc.report.figures import PANEL_SHORT, PANELS
from offroad_mpc.report.palette import (
    BLACK,
    BLUE,
    BLUISH_GREEN,
    GREY,
    GROUND,
    ORANGE,
    REDDISH_PURPLE,
    SKY_BLUE,
    VERMILLION,
    YELLOW,
    look,
)
from offroad_mpc.report.render import OPTIMUM_PLAN, optimum_signals
from offroad_mpc.sim.runner import RunResult

BUCKETS = 700
"""Min-max buckets per displayed time series (at most about 1400 points a trace, two a control period)."""

OPTIMUM_PANELS = ("armature_voltage_V", "armature_current_A", "input_power_per_motor_W")
"""The panels the optimum's plan has values for (its voltage and current per position step)."""

LEDGER_USES: tuple[tuple[str, str, str], ...] = (
    ("copper_loss_J", "copper loss (R I²)", VERMILLION),
    ("brush_loss_J", "brush loss", ORANGE),
    ("damping_loss_J", "motor damping (b ω²)", YELLOW),
    ("gearbox_loss_J", "gearbox loss", REDDISH_PURPLE),
    ("rolling_loss_J", "rolling resistance", SKY_BLUE),
    ("slip_loss_J", "wheel slip", GREY),
)
"""Losses of the ledger in ``energy_balance_J`` (a term the plant does not model, such as slip, is
absent from the record and so from the report)."""

LEDGER_STORES: tuple[tuple[str, str, str], ...] = (
    ("kinetic_energy_change_J", "kinetic energy", BLUISH_GREEN),
    ("potential_energy_change_J", "potential energy", BLUE),
    ("magnetic_energy_change_J", "magnetic energy", GREY),
)
"""Stored-energy changes: a gain is a use of energy, a release a source."""


def _float32(values: np.ndarray) -> np.ndarray:
    return np.asarray(values, dtype=np.float32)


def _line(scheme: str, x: np.ndarray, y: np.ndarray, hover: str, shape: str = "linear", **extra: Any) -> go.Scatter:
    style = look(scheme)
    return go.Scatter(x=_float32(x), y=_float32(y), mode="lines", name=scheme, legendgroup=scheme,
                      line={"color": style.colour, "dash": style.dash, "width": style.width, "shape": shape},
                      hovertemplate=f"{html.escape(scheme)}<br>{hover}<extra></extra>", **extra)


def summary_columns(window_s: float | None) -> list[page.Column]:
    """The summary table's columns: short headers with units, the meaning in each header's tooltip
    (and in the note below the table)."""
    window = f"{window_s:g} s" if window_s is not None else "window"
    two = page.number(2)
    return [
        page.Column("scheme", "scheme", page.text),
        page.Column("manipulated_variable", "MV", page.text, description="manipulated variable: voltage or current"),
        page.Column("crossed", "crossed", page.text, flag=True, description="reached the finish line within the window"),
        page.Column("practicable", "practicable", page.text, flag=True,
                    description="crossed without a stall and never above the speed limit"),
        page.Column("crossing_time_s", "t cross [s]", two, description="time at the finish line"),
        page.Column("energy_drawn_to_cross_J", "drawn to cross [J]", two,
                    description="electrical energy drawn by both motors from the start to the finish line"),
        page.Column("energy_drawn_to_cross_over_optimum", "/ optimum [–]", two,
                    description="energy drawn to cross over the optimum's"),
        page.Column("energy_drawn_J", f"drawn, {window} [J]", two, description="energy drawn in the window (no credit for regeneration)"),
        page.Column("energy_J", f"net, {window} [J]", two, description="net electrical energy in the window (regeneration credited)"),
        page.Column("peak_power_W", "peak P [W]", two, description="peak electrical input power of both motors"),
        page.Column("saturation_time_s", "at limit [s]", two, description="time at the voltage or current limit"),
        page.Column("max_speed_mps", "v max [m/s]", two, description="maximum speed in the window"),
        page.Column("final_position_m", "x end [m]", two, description="position at the end of the window"),
        page.Column("stalled", "stalled", page.text),
        page.Column("slip_warning", "slip warning", page.text, description="the wheels would slip (not modelled)"),
    ]


def profile_figure(runs: Sequence[tuple[str, Mapping[str, np.ndarray]]], road: Terrain, scenario: dict[str, Any],
                   position_indexed: bool) -> go.Figure:
    """The road's elevation, each scheme's speed and the electrical power of both motors, against
    position (schemes toggle together in all three rows)."""
    motors = scenario["robot"]["motor_count"]
    finish = scenario["terrain"]["finish_m"]
    limit = scenario["simulation"]["speed_limit_mps"]
    rows = 3 if position_indexed else 2
    titles = (["road profile", "speed", "electrical input power, both motors"] if position_indexed
              else ["speed", "electrical input power, both motors"])
    fig = make_subplots(rows=rows, cols=1, shared_xaxes=True, vertical_spacing=0.07, subplot_titles=titles)
    if position_indexed:
        x = np.linspace(0.0, finish * 1.1, 600)
        z = np.asarray(road.elevation_at(x))
        bottom = float(z.min()) - 0.1
        fig.add_trace(go.Scatter(x=x, y=np.full(len(x), bottom), mode="lines", line={"width": 0}, showlegend=False,
                                 hoverinfo="skip", legendgroup="road"), row=1, col=1)
        fig.add_trace(go.Scatter(x=x, y=z, mode="lines", name="road elevation", fill="tonexty", fillcolor=GROUND,
                                 line={"color": "#8c6d31", "width": 1}, legendgroup="road",
                                 hovertemplate="%{x:.3f} m: elevation %{y:.3f} m<extra></extra>"), row=1, col=1)
        start = 0.0
        for segment in scenario["terrain"].get("segments", []):
            middle = start + 0.5 * segment["length_m"]
            fig.add_annotation(x=middle, y=float(road.elevation_at(np.array([middle]))[0]), text=f"{segment['slope_deg']:g}°",
                               showarrow=False, yshift=14, row=1, col=1)
            start += segment["length_m"]
        fig.update_yaxes(page.axis("elevation [m]", range=[bottom, float(z.max()) + 0.15]), row=1, col=1)
    speed_row, power_row = rows - 1, rows
    for name, signal in runs:
        cut = display_indices(signal["speed_mps"], BUCKETS)
        fig.add_trace(_line(name, signal["position_m"][cut], signal["speed_mps"][cut], "%{x:.3f} m: %{y:.3f} m/s"),
                      row=speed_row, col=1)
        power = motors * (signal["input_power_per_motor_W"] if "input_power_per_motor_W" in signal
                          else signal["armature_voltage_V"] * signal["armature_current_A"])
        cut = display_indices(power, BUCKETS)
        shape = "hv" if name == OPTIMUM_PLAN else "linear"
        fig.add_trace(_line(name, signal["position_m"][cut], power[cut], "%{x:.3f} m: %{y:.3f} W", shape, showlegend=False),
                      row=power_row, col=1)
    fig.add_trace(go.Scatter(x=[0.0, finish * 1.1], y=[limit, limit], mode="lines", name=f"speed limit {limit:g} m/s",
                             line={"color": VERMILLION, "dash": "dot", "width": 1}, hoverinfo="skip"), row=speed_row, col=1)
    for row in range(1, rows + 1):
        fig.add_vline(x=finish, line={"color": BLACK, "dash": "dash", "width": 1}, row=row, col=1)
    fig.add_annotation(x=finish, y=1.0, yref="paper", text=f"finish {finish:g} m", showarrow=False, xanchor="left",
                       yanchor="bottom")
    fig.update_xaxes(page.axis("position [m]", range=[0.0, finish * 1.1]), row=rows, col=1)
    fig.update_xaxes(showgrid=True, gridcolor="#e5e5e5")
    fig.update_yaxes(page.axis("speed [m/s]"), row=speed_row, col=1)
    fig.update_yaxes(page.axis("power [W]"), row=power_row, col=1)
    fig.update_layout(page.layout(hovermode="x unified", legend={"title": {"text": "schemes"}},
                                  title={"text": "Along the road: speed and electrical power of every scheme"}))
    return fig


def panel_figure(runs: Sequence[tuple[str, Mapping[str, np.ndarray]]]) -> go.Figure:
    """The ten panels (a)-(j) of every run over time, zoom linked on the time axis of all panels;
    the optimum's plan in the panels it has values for."""
    fig = make_subplots(rows=5, cols=2, shared_xaxes="all", vertical_spacing=0.055, horizontal_spacing=0.08,
                        subplot_titles=[label for _, label, _ in PANELS])
    for name, signal in runs:
        shown = True
        for index, (key, _, unit) in enumerate(PANELS):
            if key not in signal:
                continue
            values = signal[key]
            cut = display_indices(values, BUCKETS)
            shape = "hv" if name == OPTIMUM_PLAN else "linear"
            hover = f"%{{x:.3f}} s<br>{PANEL_SHORT[key]} %{{y:.4g}} {unit}"
            fig.add_trace(_line(name, signal["time_s"][cut], values[cut], hover, shape, showlegend=shown),
                          row=index // 2 + 1, col=index % 2 + 1)
            shown = False
    for index, (key, _, unit) in enumerate(PANELS):
        row, col = index // 2 + 1, index % 2 + 1
        fig.update_yaxes(page.axis(f"{PANEL_SHORT[key]} [{unit}]"), row=row, col=col)
        fig.update_xaxes(page.axis("time [s]" if row == 5 else ""), row=row, col=col)
    fig.update_layout(page.layout(hovermode="x unified", legend={"title": {"text": "schemes"}},
                                  title={"text": "The thesis's panels (a)-(j) of every scheme: zoom on one, all follow"}))
    return fig


def regenerated_J(record: dict[str, Any], signal: Mapping[str, np.ndarray]) -> float:
    """Energy returned to the battery over the ledger's span (the whole run): drawn minus net input."""
    return float(signal["energy_drawn_J"][-1] - record["energy_balance_J"]["electrical_input_J"])


def ledger(record: dict[str, Any], signal: Mapping[str, np.ndarray]) -> tuple[dict[str, float], dict[str, float]]:
    """Sources and uses of one run's energy (J, all motors, over the whole run): sources are the
    energy drawn from the battery and the stored energy released; uses the losses, the energy
    returned to the battery and the stored energy gained. Both sides sum to the same (up to the
    ledger's residual)."""
    terms = record["energy_balance_J"]
    sources = {"drawn from the battery": float(signal["energy_drawn_J"][-1])}
    uses = {label: terms[key] for key, label, _ in LEDGER_USES if key in terms}
    uses["returned to the battery (regenerated)"] = regenerated_J(record, signal)
    for key, label, _ in LEDGER_STORES:
        value = terms.get(key, 0.0)
        if value >= 0:
            uses[f"{label} gained"] = value
        else:
            sources[f"{label} released"] = -value
    return sources, uses


def ledger_figure(records: Sequence[dict[str, Any]], signals: Mapping[str, Mapping[str, np.ndarray]]) -> go.Figure:
    """Per scheme (one panel each, its own energy scale: a stalled run spends a hundred times what the
    terrain-aware schemes spend), where the energy came from stacked beside where it went."""
    colours = {label: colour for _, label, colour in LEDGER_USES}
    colours["drawn from the battery"] = BLACK
    colours["returned to the battery (regenerated)"] = "#555555"
    for _, label, colour in LEDGER_STORES:
        colours[f"{label} gained"] = colour
        colours[f"{label} released"] = colour
    patterns = {"released": "/", "gained": ".", "regenerated": "x"}
    columns = min(4, len(records))
    rows = -(-len(records) // columns)
    fig = make_subplots(rows=rows, cols=columns, subplot_titles=[r["scheme"] for r in records], vertical_spacing=0.16,
                        horizontal_spacing=0.06)
    shown: set[str] = set()
    for index, record in enumerate(records):
        row, col = index // columns + 1, index % columns + 1
        sources, uses = ledger(record, signals[record["scheme"]])
        for side, part in (("sources", sources), ("uses", uses)):
            for label, value in part.items():
                pattern = next((shape for word, shape in patterns.items() if word in label), "")
                fig.add_trace(go.Bar(
                    x=[side], y=[value], name=label, legendgroup=label, showlegend=label not in shown,
                    marker={"color": colours[label], "line": {"color": "white", "width": 0.5},
                            "pattern": {"shape": pattern, "fillmode": "overlay", "fgcolor": "white", "size": 6}},
                    hovertemplate=f"{html.escape(record['scheme'])}<br>{html.escape(label)}: %{{y:.4g}} J<extra></extra>"),
                    row=row, col=col)
                shown.add(label)
        fig.update_yaxes(page.axis("energy [J]" if col == 1 else ""), row=row, col=col)
        fig.update_xaxes(categoryorder="array", categoryarray=["sources", "uses"], row=row, col=col)
    fig.update_layout(page.layout(barmode="stack", title={"text": "Energy ledger per scheme over the whole run, both motors [J]"},
                                  legend={"title": {"text": "terms"}}, bargap=0.25))
    return fig


def ledger_table(records: Sequence[dict[str, Any]], signals: Mapping[str, Mapping[str, np.ndarray]]) -> str:
    """The ledger in numbers: every term of ``energy_balance_J`` and the energy returned to the battery."""
    keys = list(dict.fromkeys(k for r in records for k in r["energy_balance_J"]))
    columns = [page.Column("scheme", "scheme", page.text)]
    columns += [page.Column(k, f"{k.removesuffix('_J').replace('_', ' ')} [J]", page.general(5)) for k in keys]
    columns.append(page.Column("regenerated_J", "returned to the battery [J]", page.general(5)))
    rows = [{"scheme": r["scheme"], **r["energy_balance_J"], "regenerated_J": regenerated_J(r, signals[r["scheme"]])} for r in records]
    return page.table(columns, rows, "Energy ledger of each run over the whole run, both motors (summary.json "
                      "energy_balance_J)", "ledger-table", "scheme")


def _intro(document: dict[str, Any], road: Terrain) -> str:
    scenario = document["scenario"]
    simulation = scenario["simulation"]
    generated = document.get("generated", {})
    crossed = [r["scheme"] for r in document["runs"] if r["crossed"]]
    return (f'<p>{html.escape(road.describe())}; {html.escape(simulation["road_indexing"])}-indexed road, '
            f'{simulation["duration_s"]:g} s simulated, {simulation["window_s"]:g} s window, speed limit '
            f'{simulation["speed_limit_mps"]:g} m/s. {len(document["runs"])} results, {len(crossed)} crossed. Made by '
            f'{html.escape(generated.get("tool", "offroad-mpc"))} {html.escape(str(generated.get("version", "")))} at '
            f'{html.escape(str(generated.get("utc", "")))} from <code>summary.json</code> beside this file.</p>')


def run_report(document: dict[str, Any], results: Sequence[RunResult], road: Terrain,
               optimum: OptimalCrossing | None = None) -> tuple[str, list[go.Figure]]:
    """The HTML of the run report and its figures.

    Parameters
    ----------
    document : dict
        ``summary.json`` as written (``scenario``, ``runs``, ``generated``).
    results : sequence of RunResult
        The simulated runs whose signals are drawn (the order of the summary's runs).
    road : Terrain
        The road of the runs.
    optimum : OptimalCrossing, optional
        The dynamic program's plan, drawn as "optimum (DP plan)" (the table shows the certified
        optimum of ``summary.json``).

    Returns
    -------
    (str, list of plotly.graph_objects.Figure)
        The page and the figures it embeds.
    """
    scenario = document["scenario"]
    records = document["runs"]
    position_indexed = scenario["simulation"]["road_indexing"] == "position"
    runs = [(r.scheme, r.signals) for r in results]
    signals = dict(runs)
    if optimum is not None and optimum.feasible:
        runs.append((OPTIMUM_PLAN, optimum_signals(optimum, scenario["robot"]["motor_count"])))
    panel_runs = list(runs)
    if optimum is not None and optimum.feasible:
        plan = runs[-1][1]
        power = {"input_power_per_motor_W": plan["armature_voltage_V"] * plan["armature_current_A"]}
        panel_runs[-1] = (OPTIMUM_PLAN, {k: v for k, v in {**plan, **power}.items() if k in (*OPTIMUM_PANELS, "time_s")})
    profile = profile_figure(runs, road, scenario, position_indexed)
    panels = panel_figure(panel_runs)
    with_ledger = [r for r in records if r["energy_balance_J"] and r["scheme"] in signals]
    figures = [profile, panels]
    window = scenario["simulation"]["window_s"]
    optimum_record = next((r for r in records if r["scheme"] == "optimum"), None)
    ratio_note = (f"the optimum ({optimum_record['optimum']['reported']}, certified: "
                  f"{page.text(optimum_record['optimum'].get('certified'))}) draws "
                  f"{optimum_record['energy_drawn_to_cross_J']:.3f} J to cross" if optimum_record and optimum_record["crossed"]
                  else "no optimum in this run")
    sections = [page.Section("summary", "Summary", (
        page.table(summary_columns(window), records, "Every scheme's result (summary.json; a header button sorts)",
                   "summary-table", "scheme")
        + f'<p class="note">Energies of both motors. MV: the manipulated variable. Practicable: crossed, no stall and '
          f'never above {scenario["simulation"]["speed_limit_mps"]:g} m/s. t cross: time at the finish line. Drawn to '
          f'cross: energy drawn from the start to the finish line; "/ optimum": that over the optimum\'s '
          f'({html.escape(ratio_note)}). Drawn and net: over the {window:g} s window, without and with credit for '
          f"regeneration. Peak P: peak input power. At limit: time at the voltage or current limit. ✓ and ✗ mark yes "
          f"and no as well as the colours.</p>"))]
    sections.append(page.Section("road", "Along the road", page.figure(
        profile, "plot-profile", "Road profile, each scheme's speed and the electrical input power of both motors against "
        "position. The optimum is the dynamic program's plan. Legend: click hides or shows a scheme in every row, "
        "double-click shows it alone; drag to zoom, double-click the plot to reset.", 950 if position_indexed else 700)))
    sections.append(page.Section("panels", "Panels (a)-(j)", page.figure(
        panels, "plot-panels", "The ten panels of the thesis's run figure for every scheme against time, zoom linked on the "
        "time axis. The optimum's plan appears in (f), (g) and (i), where it has values (voltage and current per "
        "position step). Per-motor quantities are per motor.", 1500)))
    if with_ledger:
        ledger_fig = ledger_figure(with_ledger, signals)
        figures.append(ledger_fig)
        missing = [r["scheme"] for r in records if r not in with_ledger]
        note = (f'<p class="note">No ledger for {", ".join(missing)}: a plan, not a simulated run.</p>' if missing else "")
        sections.append(page.Section("ledger", "Energy ledger", page.figure(
            ledger_fig, "plot-ledger", "Where each run's electrical energy went, beside where it came from: the energy drawn "
            "from the battery plus the stored energy released equals the losses, the energy returned to the battery "
            "and the stored energy gained. Slip is not modelled by the plant (summary.json warns where the wheels "
            "would slip). Each scheme has its own energy scale.", 380 * -(-len(with_ledger) // 4) + 120)
            + note + f"<details><summary>The ledger in numbers</summary>{ledger_table(with_ledger, signals)}</details>"))
    sections.append(page.Section("scenario", "Scenario as run", page.key_values(scenario, "summary.json scenario")
                                 + f'<details><summary>JSON</summary><pre>{html.escape(json.dumps(scenario, indent=1))}</pre></details>'))
    title = f"offroad-mpc run on {road.name}"
    return page.page(title, _intro(document, road), sections, full_library=False), figures


def write_run_report(path: Path, summary_path: Path, results: Sequence[RunResult], road: Terrain,
                     optimum: OptimalCrossing | None = None) -> Path:
    """Write ``report.html`` of a run from the ``summary.json`` the run wrote and its results.

    Parameters
    ----------
    path : pathlib.Path
        The HTML file to write.
    summary_path : pathlib.Path
        The run's ``summary.json`` (read back: the report shows what the file says).
    results, road, optimum
        As for :func:`run_report`.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    document = json.loads(Path(summary_path).read_text())
    text, _ = run_report(document, results, road, optimum)
    atomic_write_text(path, text)
    return path
