"""Run schemes on a scenario and collect their results (the engine behind ``offroad-mpc run``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from offroad_mpc.controllers.schemes import SCHEMES, build_controller
from offroad_mpc.metrics import MetricSettings, signals, summarize
from offroad_mpc.scenario import Scenario
from offroad_mpc.simulate import Trajectory, simulate
from offroad_mpc.terrain import Terrain


@dataclass
class RunResult:
    """One scheme's run: the full trajectory, its signals and its summary record."""

    scheme: str
    trajectory: Trajectory
    signals: dict[str, np.ndarray]
    summary: dict[str, Any]


def metric_settings(scenario: Scenario) -> MetricSettings:
    sim = scenario.simulation
    return MetricSettings(
        window_s=sim.window,
        speed_limit_mps=sim.speed_limit_mps,
        stall_speed_fraction=sim.stall_speed_fraction,
        stall_duration_s=sim.stall_duration_s,
    )


def run_scheme(
    scenario: Scenario,
    scheme: str,
    terrain: Terrain | None = None,
    progress: Callable[[float], None] | None = None,
) -> RunResult:
    """Simulate one named scheme on the scenario."""
    road = terrain or scenario.build_terrain()
    controller = build_controller(scheme, scenario.robot, scenario.schemes.get(scheme))
    trajectory = simulate(scenario.build_plant(road), controller, scenario.simulation.duration_s, progress)
    return RunResult(scheme, trajectory, signals(trajectory), summarize(trajectory, metric_settings(scenario)))


def run_schemes(
    scenario: Scenario,
    schemes: Sequence[str] | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> list[RunResult]:
    """Simulate several schemes (default: all known) on the same road."""
    road = scenario.build_terrain()
    names = list(schemes) if schemes else list(SCHEMES)
    results = []
    for name in names:
        callback = (lambda fraction, name=name: progress(name, fraction)) if progress else None
        results.append(run_scheme(scenario, name, road, callback))
    return results
