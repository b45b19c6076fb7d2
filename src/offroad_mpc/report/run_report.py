"""``report.html`` of ``offroad-mpc run``: the summary table, the road with each scheme's speed and
power, the thesis's ten panels (a)-(j) of every scheme with linked zoom, the energy ledger and the
scenario as it was run, in one self-contained page (:mod:`offroad_mpc.report.html`).

Every number comes from ``summary.json`` (read back from the file the run wrote) or from the runs'
own signals; the time series are decimated for display (:func:`~offroad_mpc.report.decimate.display_indices`),
the CSVs on disk keep every sample.
"""

from __future__ import annotations

import base64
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
from offroad_mpc.report.figures import ENERGY_FLOOR_J, PANEL_SHORT, PANELS, log_energy, robot_power_per_motor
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
from offroad_mpc.report.route_map import RouteMap, colour_scale, hillshade, png_bytes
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
"""Losses of the ledger in ``energy_balance_J`` with their labels and colours (a term the plant does not
model is absent from the record and so from the report; any other ``*_loss_J`` term of the record is
drawn too, labelled by its key: :func:`loss_terms`)."""

OTHER_LOSS_COLOURS = ("#6b4c9a", "#8c6d31", "#3b7ea1", "#b35806")
"""Colours of loss terms that :data:`LEDGER_USES` does not name (a loss a later plant models)."""


def loss_terms(records: Sequence[dict[str, Any]]) -> list[tuple[str, str, str]]:
    """The losses the records' ledgers hold, as (key, label, colour): the known ones of
    :data:`LEDGER_USES` in its order, then any other ``*_loss_J`` term, labelled by its key."""
    present = list(dict.fromkeys(k for r in records for k in r["energy_balance_J"]))
    known = [term for term in LEDGER_USES if term[0] in present]
    names = {key for key, _, _ in LEDGER_USES}
    others = [key for key in present if key.endswith("_loss_J") and key not in names]
    return known + [(key, key.removesuffix("_J").replace("_", " "), OTHER_LOSS_COLOURS[i % len(OTHER_LOSS_COLOURS)])
                    for i, key in enumerate(others)]


def slip_modelled(records: Sequence[dict[str, Any]]) -> bool:
    """Whether a ledger holds a wheel-slip loss (a plant that models slip)."""
    return any("slip" in key for r in records for key in r["energy_balance_J"])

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


ANNOTATED_SEGMENTS = 12
"""Most segments whose slope is written on the road profile (a sampled route has thousands)."""


def road_line(road: Terrain, end_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The road's elevation at its segment edges up to ``end_m`` (exact: the profile is piecewise
    straight), level beyond the finish, min-max decimated for display."""
    x = np.concatenate([road.edges_m[road.edges_m <= end_m], [end_m]])
    z = np.asarray(road.elevation_at(x))
    cut = display_indices(z, 2 * BUCKETS)
    return x[cut], z[cut]


def profile_figure(runs: Sequence[tuple[str, Mapping[str, np.ndarray]]], road: Terrain, scenario: dict[str, Any],
                   position_indexed: bool) -> go.Figure:
    """The road's elevation, each scheme's speed, the electrical power of both motors and the energy
    drawn so far, against position (schemes toggle together in all rows)."""
    motors = scenario["robot"]["motor_count"]
    finish = scenario["terrain"]["finish_m"]
    limit = scenario["simulation"]["speed_limit_mps"]
    logarithmic = log_energy([signal["energy_drawn_J"][-1] for _, signal in runs])
    titles = ["speed", "electrical input power, both motors",
              "energy drawn from the battery, both motors" + (" (log scale)" if logarithmic else "")]
    if position_indexed:
        titles.insert(0, "road profile")
    rows = len(titles)
    fig = make_subplots(rows=rows, cols=1, shared_xaxes=True, vertical_spacing=0.06, subplot_titles=titles)
    if position_indexed:
        x, z = road_line(road, finish * 1.1)
        depth = max(float(np.ptp(z)), 0.1)
        bottom = float(z.min()) - 0.1 * depth
        fig.add_trace(go.Scatter(x=x, y=np.full(len(x), bottom), mode="lines", line={"width": 0}, showlegend=False,
                                 hoverinfo="skip", legendgroup="road"), row=1, col=1)
        fig.add_trace(go.Scatter(x=_float32(x), y=_float32(z), mode="lines", name="road elevation", fill="tonexty",
                                 fillcolor=GROUND, line={"color": "#8c6d31", "width": 1}, legendgroup="road",
                                 hovertemplate="%{x:.3f} m: elevation %{y:.3f} m<extra></extra>"), row=1, col=1)
        segments = scenario["terrain"].get("segments", [])
        if len(segments) <= ANNOTATED_SEGMENTS:
            start = 0.0
            for segment in segments:
                middle = start + 0.5 * segment["length_m"]
                fig.add_annotation(x=middle, y=float(road.elevation_at(np.array([middle]))[0]), text=f"{segment['slope_deg']:g}°",
                                   showarrow=False, yshift=14, row=1, col=1)
                start += segment["length_m"]
        fig.update_yaxes(page.axis("elevation [m]", range=[bottom, float(z.max()) + 0.15 * depth]), row=1, col=1)
    speed_row, power_row, energy_row = rows - 2, rows - 1, rows
    for name, signal in runs:
        position = signal["position_m"]
        shape = "hv" if name == OPTIMUM_PLAN else "linear"
        cut = display_indices(signal["speed_mps"], BUCKETS)
        fig.add_trace(_line(name, position[cut], signal["speed_mps"][cut], "%{x:.3f} m: %{y:.3f} m/s"),
                      row=speed_row, col=1)
        power = motors * robot_power_per_motor(signal)
        cut = display_indices(power, BUCKETS)
        fig.add_trace(_line(name, position[cut], power[cut], "%{x:.3f} m: %{y:.3f} W", shape, showlegend=False),
                      row=power_row, col=1)
        cut = display_indices(signal["energy_drawn_J"], BUCKETS)
        energy = signal["energy_drawn_J"][cut]
        fig.add_trace(_line(name, position[cut], np.maximum(energy, ENERGY_FLOOR_J) if logarithmic else energy,
                            "%{x:.3f} m: %{y:.4g} J drawn", showlegend=False), row=energy_row, col=1)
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
    fig.update_yaxes(page.axis("energy drawn [J]", type="log" if logarithmic else "linear"), row=energy_row, col=1)
    fig.update_layout(page.layout(hovermode="x unified", legend={"title": {"text": "schemes"}},
                                  title={"text": "Along the road: speed, electrical power and energy drawn of every scheme"}))
    return fig


def map_figure(route: RouteMap, records: Sequence[dict[str, Any]]) -> go.Figure:
    """The map of a DEM route: the raster's hillshade as a background image, the path (hover: the
    distance on the ground, the road position of the robot-scale model and the elevation), start,
    finish and where each run that did not cross stopped."""
    rgb, norm = hillshade(route)
    west, east, south, north = route.extent
    fig = go.Figure()
    fig.add_layout_image(source="data:image/png;base64," + base64.b64encode(png_bytes(rgb)).decode("ascii"),
                         xref="x", yref="y", x=west, y=north, sizex=east - west, sizey=north - south,
                         sizing="stretch", layer="below", xanchor="left", yanchor="top")
    road_position = route.model_scale * route.path_distance_m
    custom = np.column_stack([route.path_distance_m, road_position, route.path_elevation_m]).astype(np.float32)
    fig.add_trace(go.Scatter(x=route.path_x, y=route.path_y, mode="lines", line={"color": "white", "width": 7},
                             hoverinfo="skip", showlegend=False, name="route outline"))
    fig.add_trace(go.Scatter(
        x=route.path_x, y=route.path_y, mode="lines+markers", name="route (dots: its elevation)",
        line={"color": BLACK, "width": 4},
        marker={"size": 5, "color": route.path_elevation_m, "colorscale": colour_scale(), "cmin": norm.vmin, "cmax": norm.vmax,
                "colorbar": {"title": {"text": "elevation [m]"}, "len": 0.8}},
        customdata=custom,
        hovertemplate="%{customdata[0]:.0f} m along the route on the ground (road position %{customdata[1]:.3f} m):"
                      " elevation %{customdata[2]:.1f} m<extra></extra>"))
    fig.add_trace(go.Scatter(x=route.path_x[:1], y=route.path_y[:1], mode="markers", name="start",
                             marker={"symbol": "circle", "size": 12, "color": BLUISH_GREEN, "line": {"color": BLACK, "width": 1}}))
    fig.add_trace(go.Scatter(x=route.path_x[-1:], y=route.path_y[-1:], mode="markers", name="finish",
                             marker={"symbol": "square", "size": 12, "color": VERMILLION, "line": {"color": BLACK, "width": 1}}))
    for record in records:
        if record["crossed"] or record.get("final_position_m") is None:
            continue
        x, y = route.at_road_position(record["final_position_m"])
        fig.add_trace(go.Scatter(x=np.atleast_1d(x), y=np.atleast_1d(y), mode="markers",
                                 name=f"{record['scheme']} stops at {record['final_position_m']:.3g} m",
                                 marker={"symbol": "x", "size": 12, "color": look(record["scheme"]).colour,
                                         "line": {"color": BLACK, "width": 1}}))
    xtitle, ytitle = route.axis_titles()
    fig.update_xaxes(page.axis(xtitle, range=[west, east], showgrid=False, constrain="domain",
                               tickformat=".3f" if route.geographic else ""))
    fig.update_yaxes(page.axis(ytitle, range=[south, north], showgrid=False, scaleanchor="x", scaleratio=route.aspect,
                               tickformat=".3f" if route.geographic else ""))
    fig.update_layout(page.layout(
        title={"text": f"{html.escape(route.name)}: {route.real_length_m / 1000:.3g} km on the ground, driven as a "
                       f"{route.model_scale * route.real_length_m:.3g} m model (1:{1 / route.model_scale:.0f})"},
        legend={"orientation": "h", "x": 0.0, "y": -0.12, "yanchor": "top"}))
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
    uses = {label: terms[key] for key, label, _ in loss_terms([record]) if key in terms}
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
    colours = {label: colour for _, label, colour in loss_terms(records)}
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
        fig.update_yaxes(page.axis("energy [J]"), row=row, col=col)  # each panel its own scale
        fig.update_xaxes(page.axis("", categoryorder="array", categoryarray=["sources", "uses"], showgrid=False), row=row, col=col)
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


SCENARIO_SEGMENTS = 40
"""Most road segments listed in the page's scenario tables (summary.json keeps them all)."""


def scenario_shown(scenario: dict[str, Any]) -> dict[str, Any]:
    """The scenario as the page lists it: a sampled road of more than :data:`SCENARIO_SEGMENTS`
    segments summarised (count, length and slope range), everything else as run."""
    segments = scenario["terrain"].get("segments", [])
    if len(segments) <= SCENARIO_SEGMENTS:
        return scenario
    slopes = [segment["slope_deg"] for segment in segments]
    lengths = [segment["length_m"] for segment in segments]
    summary = (f"{len(segments)} segments (listed in summary.json), {min(lengths):.3g} .. {max(lengths):.3g} m long, "
               f"slopes {min(slopes):.3g} .. {max(slopes):.3g} deg")
    return {**scenario, "terrain": {**scenario["terrain"], "segments": summary}}


def run_report(document: dict[str, Any], results: Sequence[RunResult], road: Terrain,
               optimum: OptimalCrossing | None = None, route: RouteMap | None = None) -> tuple[str, list[go.Figure]]:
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
    route : RouteMap, optional
        The map of a DEM road (:func:`offroad_mpc.report.route_map.route_map`), drawn in its own section.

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
    figures = [profile]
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
        "position, and the energy each has drawn from the battery so far. The optimum is the dynamic program's plan. "
        "Legend: click hides or shows a scheme in every row, double-click shows it alone; drag to zoom, double-click "
        "the plot to reset.", 1150 if position_indexed else 900)))
    if route is not None:
        route_fig = map_figure(route, records)
        figures.append(route_fig)
        sections.append(page.Section("map", "Map of the route", page.figure(
            route_fig, "plot-map", f"The route over the elevation raster {route.name} (hillshade, light from the north-west, "
            f"coloured by elevation; every {route.stride} raster cell drawn), from start (circle) to finish (square); crosses "
            "mark where a run that did not cross stopped. Hover on the route for the distance on the ground, the position on "
            "the robot-scale road and the elevation.", 760)))
    figures.append(panels)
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
            "and the stored energy gained. " + ("Wheel slip is modelled: its loss is a term of the ledger. "
            if slip_modelled(with_ledger) else "Slip is not modelled by the plant (summary.json warns where the wheels "
            "would slip). ") + "Each scheme has its own energy scale.", 380 * -(-len(with_ledger) // 4) + 120)
            + note + f"<details><summary>The ledger in numbers</summary>{ledger_table(with_ledger, signals)}</details>"))
    shown = scenario_shown(scenario)
    sections.append(page.Section("scenario", "Scenario as run", page.key_values(shown, "summary.json scenario")
                                 + f'<details><summary>JSON</summary><pre>{html.escape(json.dumps(shown, indent=1))}</pre></details>'))
    title = f"offroad-mpc run on {road.name}"
    return page.page(title, _intro(document, road), sections, full_library=False), figures


def write_run_report(path: Path, summary_path: Path, results: Sequence[RunResult], road: Terrain,
                     optimum: OptimalCrossing | None = None, route: RouteMap | None = None) -> Path:
    """Write ``report.html`` of a run from the ``summary.json`` the run wrote and its results.

    Parameters
    ----------
    path : pathlib.Path
        The HTML file to write.
    summary_path : pathlib.Path
        The run's ``summary.json`` (read back: the report shows what the file says).
    results, road, optimum, route
        As for :func:`run_report`.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    document = json.loads(Path(summary_path).read_text())
    text, _ = run_report(document, results, road, optimum, route)
    atomic_write_text(path, text)
    return path
