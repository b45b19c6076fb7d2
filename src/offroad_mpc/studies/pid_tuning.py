"""The thesis's PID gain search (2.2.1) made reproducible.

The thesis tried gains "starting with low values, 0.001, and ending with high values, 10,000, with
logarithmically ascending increment ... until a reasonable performance, minimum speed error, is
achieved". Here that is a grid search with a stated objective:

* every gain takes the log-spaced values ``10^-3 .. 10^4`` (``points_per_decade`` per decade);
* each candidate is simulated on the scenario with the anti-windup on (clamping);
* a candidate is admissible when it is practicable (crossed, no stall, within the speed limit) and
  does not chatter: the total variation of the armature voltage over the window is at most
  ``CHATTER_LIMIT_V_PER_S`` (a limit-to-limit swing about six times a second). Without that
  condition the search prefers bang-bang loops (Kd N ~ 1000 V s/rad) that switch +-4.3 V every
  millisecond: the smallest speed error, but no engineer would ship them;
* admissible candidates are ranked by the integrated absolute motor-speed error over the window,
  IAE [rad]; the others follow, by IAE;
* the best point is refined coordinate-wise on a finer log grid (``refine_per_decade``) within one
  decade either side.
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from offroad_mpc.control.controllers.schemes import build_controller
from offroad_mpc.core.io import atomic_write_text, strict_json
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.core.workers import default_workers, parallel_map
from offroad_mpc.physics.plant import build_plant
from offroad_mpc.sim.simulate import simulate
from offroad_mpc.sim.summary import summarize


@dataclass(frozen=True)
class Candidate:
    """One evaluated gain set."""

    kp: float
    ki: float
    kd: float
    practicable: bool
    iae_rad: float
    energy_drawn_J: float
    crossed: bool
    voltage_variation_V_per_s: float

    @property
    def admissible(self) -> bool:
        return self.practicable and self.voltage_variation_V_per_s <= CHATTER_LIMIT_V_PER_S

    def rank_key(self) -> tuple[int, float]:
        return (0 if self.admissible else 1, self.iae_rad)


@dataclass
class SearchResult:
    best: Candidate
    evaluated: list[Candidate] = field(default_factory=list)
    objective: str = ""
    grid: dict[str, Any] = field(default_factory=dict)

    def to_record(self, scenario: Scenario) -> dict[str, Any]:
        return {
            "gains": {"kp": self.best.kp, "ki": self.best.ki, "kd": self.best.kd},
            "anti_windup": "clamping",
            "objective": self.objective,
            "grid": self.grid,
            "best": {**self.best.__dict__, "admissible": self.best.admissible},
            "practicable_candidates": sum(c.practicable for c in self.evaluated),
            "admissible_candidates": sum(c.admissible for c in self.evaluated),
            "evaluated_candidates": len(self.evaluated),
            "scenario_terrain": scenario.build_terrain().to_dict(),
            "generated_by": "offroad-mpc tune-pid",
        }


CHATTER_LIMIT_V_PER_S = 50.0
"""Largest admissible total variation of the armature voltage [V/s]."""

OBJECTIVE = (
    "admissible first (crossed, no stall, max speed <= limit, armature-voltage total variation <= "
    f"{CHATTER_LIMIT_V_PER_S:g} V/s), then minimum integrated absolute motor-speed error over the "
    "window (IAE, rad); PID with clamping anti-windup at 1 ms"
)


def log_grid(low: float, high: float, per_decade: int) -> np.ndarray:
    """Log-spaced values from ``low`` to ``high`` inclusive, ``per_decade`` per decade."""
    decades = np.log10(high) - np.log10(low)
    return np.logspace(np.log10(low), np.log10(high), int(round(decades * per_decade)) + 1)


def evaluate(scenario: Scenario, kp: float, ki: float, kd: float) -> Candidate:
    """Simulate one gain set on the scenario and score it."""
    controller = build_controller("pid_voltage", scenario, {"kp": kp, "ki": ki, "kd": kd, "anti_windup": "clamping"})
    trajectory = simulate(build_plant(scenario), controller, scenario.simulation.duration_s)
    sim = scenario.simulation
    summary = summarize(trajectory, sim)
    t = trajectory.time_s
    within = t <= sim.window + 1e-12
    error = np.abs(controller.reference_rad_s - trajectory.column("motor_speed_rad_s"))[within]
    iae = float(np.trapezoid(error, t[within]))
    return Candidate(
        float(kp), float(ki), float(kd), summary.practicable, iae, summary.energy_drawn_J,
        summary.crossed, summary.voltage_variation_V_per_s,
    )


def _evaluate_packed(arguments: tuple[dict[str, Any], float, float, float]) -> Candidate:
    scenario_data, kp, ki, kd = arguments
    return evaluate(Scenario.create(**scenario_data), kp, ki, kd)


def _evaluate_many(
    scenario: Scenario,
    gains: Sequence[tuple[float, float, float]],
    workers: int,
    progress: Callable[[int, int], None] | None,
) -> list[Candidate]:
    data = scenario.to_data()
    return parallel_map(_evaluate_packed, [(data, *g) for g in gains], workers, progress, chunksize=4)


def search_gains(
    scenario: Scenario,
    points_per_decade: int = 1,
    refine_per_decade: int = 4,
    refine_passes: int = 2,
    low: float = 1e-3,
    high: float = 1e4,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SearchResult:
    """Grid search over (Kp, Ki, Kd), then coordinate-wise refinement around the best point."""
    workers = workers if workers is not None else default_workers()
    coarse = log_grid(low, high, points_per_decade)
    evaluated = _evaluate_many(scenario, list(itertools.product(coarse, coarse, coarse)), workers, progress)
    best = min(evaluated, key=Candidate.rank_key)
    seen = {(c.kp, c.ki, c.kd) for c in evaluated}
    for _ in range(refine_passes):
        for axis in range(3):
            centre = (best.kp, best.ki, best.kd)[axis]
            values = log_grid(max(low, centre / 10), min(high, centre * 10), refine_per_decade)
            gains: list[tuple[float, float, float]] = []
            for value in values:
                point = [best.kp, best.ki, best.kd]
                point[axis] = float(value)
                if tuple(point) not in seen:
                    gains.append((point[0], point[1], point[2]))
                    seen.add((point[0], point[1], point[2]))
            new = _evaluate_many(scenario, gains, workers, progress)
            evaluated.extend(new)
            best = min([best, *new], key=Candidate.rank_key)
    grid = {
        "low": low,
        "high": high,
        "points_per_decade": points_per_decade,
        "refine_per_decade": refine_per_decade,
        "refine_passes": refine_passes,
    }
    return SearchResult(best=best, evaluated=evaluated, objective=OBJECTIVE, grid=grid)


def write_record(result: SearchResult, scenario: Scenario, path: str | os.PathLike[str]) -> None:
    atomic_write_text(Path(path), strict_json(result.to_record(scenario)) + "\n")
