"""Render the figures of ``offroad-mpc run``: one ten-panel figure per run, the overlay, the optimum, and
for long or real routes the route profile and (over a DEM) the map."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from offroad_mpc.control.planning.spatial_dp import OptimalCrossing
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.physics import laws
from offroad_mpc.report.figures import (
    optimum_figure,
    overlay_figure,
    route_map_figure,
    route_profile_figure,
    ten_panel_figure,
)
from offroad_mpc.report.route_map import RouteMap, route_map
from offroad_mpc.sim.runner import RunResult


def render_run_figure(result: RunResult, scenario: Scenario, output: Path) -> Path:
    """Write ``<scheme>.png``, the ten-panel figure of one run."""
    s = result.summary
    status = "crossed" if s.crossed else "did not cross"
    title = (
        f"{result.scheme} on {result.trajectory.plant.terrain.name} ({scenario.simulation.road_indexing}-indexed): "
        f"{status}, {s.energy_J:.1f} J ({s.energy_drawn_J:.1f} J drawn) in {s.window_s:g} s"
    )  # a simulated run always has its window energies; only the optimum's may be None
    return ten_panel_figure(result.signals, title, output / f"{result.scheme}.png", s.crossing_time_s)


class FigureWriter:
    """Writes each run's ten-panel figure into ``output``: the runner's ``after`` hook, so that each
    worker process renders the runs it made."""

    def __init__(self, output: Path) -> None:
        self.output = Path(output)

    def __call__(self, result: RunResult, scenario: Scenario) -> Path:
        return render_run_figure(result, scenario, self.output)


ROUTE_FIGURE_MIN_M = 50.0
"""Roads at least this long [m] get ``route.png`` (as do roads from real or generated data)."""


def is_route(scenario: Scenario, road: Terrain) -> bool:
    """Whether the run is on a route worth ``route.png``: position-indexed, and long
    (:data:`ROUTE_FIGURE_MIN_M`) or sampled from data (a DEM, a GPS track, ISO 8608 roughness)."""
    if scenario.simulation.road_indexing != "position":
        return False
    return road.finish_m >= ROUTE_FIGURE_MIN_M or scenario.terrain.source_fields() is not None


def route_map_of(scenario: Scenario, road: Terrain) -> RouteMap | None:
    """The map of the scenario's DEM road (``None`` for any other road or a time-indexed run)."""
    if scenario.simulation.road_indexing != "position":
        return None
    base = Path(scenario.base_directory) if scenario.base_directory else None
    return route_map(scenario.terrain, base, road)


def render_run_figures(results: Sequence[RunResult], road: Terrain, scenario: Scenario, output: Path,
                       optimum: OptimalCrossing | None = None, per_run: bool = True,
                       route: RouteMap | None = None) -> list[Path]:
    """Write ``<scheme>.png`` for each run (unless ``per_run`` is False), ``optimum.png``,
    ``comparison.png``, ``route.png`` on a route (:func:`is_route`) and ``route_map.png`` when
    ``route`` (the map of a DEM road) is given; return the paths."""
    paths = []
    indexing = scenario.simulation.road_indexing
    if per_run:
        paths.extend(render_run_figure(result, scenario, output) for result in results)
    positions = np.linspace(0.0, road.finish_m * 1.1, 400)
    elevation = (positions, np.asarray(road.elevation_at(positions)))
    runs = [(r.scheme, r.signals) for r in results]
    crossings = {r.scheme: (r.summary.crossing_time_s, r.summary.energy_drawn_to_cross_J) for r in results if r.summary.crossed}
    if optimum is not None and optimum.feasible:
        paths.append(optimum_figure(optimum, elevation, scenario.simulation.speed_limit_mps, output / "optimum.png"))
        plan = optimum_signals(optimum, scenario.robot.motor_count)
        runs.append((OPTIMUM_PLAN, plan))
        crossings[OPTIMUM_PLAN] = (float(plan["time_s"][-1]), float(plan["energy_drawn_J"][-1]))
    paths.append(
        overlay_figure(
            runs,
            elevation,
            road.finish_m,
            scenario.simulation.speed_limit_mps,
            f"Schemes compared on {road.name} ({indexing}-indexed road)",
            output / "comparison.png",
            crossings,
        )
    )
    if is_route(scenario, road):
        profile = (np.concatenate([road.edges_m, [road.finish_m * 1.05]]),
                   np.asarray(road.elevation_at(np.concatenate([road.edges_m, [road.finish_m * 1.05]]))))
        paths.append(route_profile_figure(runs, profile, scenario.robot.motor_count, scenario.simulation.speed_limit_mps,
                                          f"Along the route {road.name} ({road.finish_m:.4g} m): speed, power and energy drawn",
                                          output / "route.png", road.finish_m))
    if route is not None:
        stops = {r.scheme: float(r.summary.final_position_m) for r in results if not r.summary.crossed}
        paths.append(route_map_figure(route, output / "route_map.png", stops))
    return paths


_drawn_power = laws.elementwise(laws.drawn_power_W)

OPTIMUM_PLAN = "optimum (DP plan)"
"""The name under which the dynamic program's plan is drawn beside the runs (summary.json reports the
certified optimum, whose numbers may differ slightly from the plan's)."""


def optimum_signals(optimum: OptimalCrossing, motor_count: int) -> dict[str, np.ndarray]:
    """The optimum's plan as overlay signals: position, speed, time, voltage and current per motor (the
    last step's held to the end), ``energy_drawn_J`` drawn by all motors from the start."""
    voltage = np.concatenate([optimum.voltage_V, optimum.voltage_V[-1:]])
    current = np.concatenate([optimum.current_A, optimum.current_A[-1:]])
    dt = np.diff(optimum.time_s)
    power = motor_count * _drawn_power(voltage[:-1], current[:-1])
    energy = np.concatenate([[0.0], np.cumsum(power * dt)])
    return {"time_s": optimum.time_s, "position_m": optimum.position_m, "speed_mps": optimum.speed_mps,
            "armature_voltage_V": voltage, "armature_current_A": current, "energy_drawn_J": energy}
