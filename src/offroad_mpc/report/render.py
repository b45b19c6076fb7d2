"""Render the figures of ``offroad-mpc run``: one ten-panel figure per run and one overlay."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from offroad_mpc.control.planning.spatial_dp import OptimalCrossing
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.physics import laws
from offroad_mpc.report.figures import optimum_figure, overlay_figure, ten_panel_figure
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


def render_run_figures(results: Sequence[RunResult], road: Terrain, scenario: Scenario, output: Path,
                       optimum: OptimalCrossing | None = None, per_run: bool = True) -> list[Path]:
    """Write ``<scheme>.png`` for each run (unless ``per_run`` is False), ``optimum.png`` and
    ``comparison.png``; return the paths."""
    paths = []
    indexing = scenario.simulation.road_indexing
    if per_run:
        paths.extend(render_run_figure(result, scenario, output) for result in results)
    positions = np.linspace(0.0, road.finish_m * 1.1, 400)
    elevation = (positions, np.asarray(road.elevation_at(positions)))
    runs = [(r.scheme, r.signals) for r in results]
    if optimum is not None and optimum.feasible:
        paths.append(optimum_figure(optimum, elevation, scenario.simulation.speed_limit_mps, output / "optimum.png"))
        runs.append(("optimum", optimum_signals(optimum, scenario.robot.motor_count)))
    paths.append(
        overlay_figure(
            runs,
            elevation,
            road.finish_m,
            scenario.simulation.speed_limit_mps,
            f"Schemes compared on {road.name} ({indexing}-indexed road)",
            output / "comparison.png",
        )
    )
    return paths


_drawn_power = laws.elementwise(laws.drawn_power_W)


def optimum_signals(optimum: OptimalCrossing, motor_count: int) -> dict[str, np.ndarray]:
    """The optimum as overlay signals (position, speed, time, voltage, current, energy drawn by all motors)."""
    voltage = np.concatenate([optimum.voltage_V, optimum.voltage_V[-1:]])
    current = np.concatenate([optimum.current_A, optimum.current_A[-1:]])
    dt = np.diff(optimum.time_s)
    power = motor_count * _drawn_power(voltage[:-1], current[:-1])
    energy = np.concatenate([[0.0], np.cumsum(power * dt)])
    return {"time_s": optimum.time_s, "position_m": optimum.position_m, "speed_mps": optimum.speed_mps,
            "armature_voltage_V": voltage, "armature_current_A": current, "energy_J": energy}
