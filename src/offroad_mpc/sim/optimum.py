"""The certified energy-optimal crossing: three methods that must agree.

1. **Dynamic programming** of the quasi-static model (:func:`optimal_crossing`), on the scenario's
   planning grid and again with the position step and the speed step each halved on its own: the
   changes are the grid's convergence estimate.
2. **Direct collocation of the full dynamic model** (:func:`collocate`: inductance, brush drop,
   gearbox by power flow, rolling band) with IPOPT, started from the DP plan.
3. **The plans tracked in the full plant** (:class:`PlanTracker`): demonstrated crossings, each an
   upper bound on the optimum if it keeps the speed limit (the tracker keeps its held command
   ``tracking_speed_margin_mps`` below it, :mod:`offroad_mpc.control.planning.held_command`).

The optimum reported is the collocation's (the full model's optimum, which the DP certifies to be
global: a local optimum of the NLP far above the DP would show as a gap); where collocation
fails it is the better tracked plan, marked not certified. The summary carries every method's
energy and the gaps between them.

**Long routes** (longer than :data:`COLLOCATION_MAX_M`): the dynamic program runs in bounded
memory (:func:`offroad_mpc.control.planning.route_dp.route_crossing`, the same values and plan
as the whole-route program), and is certified by the grid refinement (each halving, in bounded
memory too) and the plan tracked in the full plant; collocation over tens of thousands of
intervals is not attempted, so the DP's plan is reported, marked not certified by collocation.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import Field, ValidationError

from offroad_mpc.control.controllers.plan_tracker import PlanTracker
from offroad_mpc.control.planning.collocation import CollocationResult, collocate
from offroad_mpc.control.planning.route_dp import route_crossing
from offroad_mpc.control.planning.spatial_dp import OptimalCrossing, Road, SpatialPlanner, optimal_crossing
from offroad_mpc.core.errors import input_error_from_validation
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.core.settings import Settings
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.physics.plant import build_plant
from offroad_mpc.sim.metrics import signals
from offroad_mpc.sim.simulate import simulate
from offroad_mpc.sim.summary import OPTIMUM, RunSummary, speed_flags, summarize, summarize_optimum


COLLOCATION_MAX_M = 60.0
"""Longest road certified by collocation [m]; longer ones are long routes (module doc)."""


GRID_TOLERANCE = 0.005
"""Largest change of the DP under grid refinement that certifies it (relative)."""
COLLOCATION_TOLERANCE = 0.01
"""Largest gap between the collocation and the DP that certifies the optimum (relative)."""
TRACKED_TOLERANCE = 0.02
"""Largest gap between the best tracked plan and the DP that certifies the optimum (relative)."""
FINER_SPEED_STEP_FACTOR = 4
"""Where the planning grid's refinement changes the DP by more than :data:`GRID_TOLERANCE`, the
certified optimum re-plans once with the speed step divided by this (docs/optimum.md: at the
corpus's heavy robots on steep ditches the DP at dv 0.02 m/s is 0.5-1 % high, at 0.005 m/s it
converges in the position step and meets the collocation within 0.1 %)."""


class OptimumSettings(Settings):
    """``[schemes.optimum]``: what the optimum minimises, how it may end and how it is certified
    (its grid is the scenario's ``[planning]``)."""

    objective: Literal["energy", "energy_drawn"] = "energy_drawn"
    terminal_speed_max_mps: float | None = Field(None, ge=0, le=100)
    certify: bool = Field(True, description="collocation of the full model, grid refinement and tracked plans")
    collocation_mesh_factor: int = Field(2, ge=1, le=20, description="collocation intervals per DP step")
    # the plant is not the tracker's quasi-static model: with no margin the held command on
    # ditch-1-m8 of the corpus (8 kg, -43 deg) ends 0.3 mm/s over the limit; every mm/s of margin
    # there costs about 1 % more energy drawn (plugging at the foot of the drop: 1.5 % at 1 mm/s,
    # 5.3 % at 5 mm/s above the DP)
    tracking_speed_margin_mps: float = Field(0.001, ge=0, le=1, description=(
        "a tracked plan's held command keeps this much below simulation.speed_limit_mps (the plant is not the "
        "planner's model)"))


@dataclass
class CertifiedOptimum:
    """The optimum by each method and what is reported."""

    plan: OptimalCrossing
    summary: RunSummary
    refinement: dict[str, float] = field(default_factory=dict)
    collocation: CollocationResult | None = None
    tracked: dict[str, RunSummary] = field(default_factory=dict)


def settings_of(scenario: Scenario) -> OptimumSettings:
    try:
        return OptimumSettings(**scenario.schemes.get(OPTIMUM, {}))
    except ValidationError as error:
        raise input_error_from_validation(error, OptimumSettings, prefix=f"schemes.{OPTIMUM}") from None


def _dp(scenario: Scenario, road: Terrain, settings: OptimumSettings, dx: float, dv: float,
        multiplier_guess: float = 0.0) -> OptimalCrossing:
    sim = scenario.simulation
    if road.finish_m > COLLOCATION_MAX_M:
        planner = SpatialPlanner(scenario.robot, settings.objective, sim.speed_limit_mps, dx, dv)
        return route_crossing(planner, road, sim.window, terminal_speed_max_mps=settings.terminal_speed_max_mps,
                              multiplier_guess=multiplier_guess)[0]
    return optimal_crossing(scenario.robot, road, window_s=sim.window, objective=settings.objective,
                            speed_limit_mps=sim.speed_limit_mps, dx_m=dx, dv_mps=dv,
                            terminal_speed_max_mps=settings.terminal_speed_max_mps, multiplier_guess=multiplier_guess,
                            traction_margin=scenario.planning.traction_margin)


def _track(scenario: Scenario, road: Terrain, settings: OptimumSettings, name: str, position, speed, voltage, current,
           low_speed=None, high_speed=None) -> RunSummary:
    """The plan tracked in the full plant, its held command kept inside the plan's feasible speed
    interval (``low_speed``, ``high_speed`` at its nodes; default from rest to the speed limit)."""
    tracker = PlanTracker(name, scenario.robot, position, speed, voltage, current, scenario.simulation.control_period_s,
                          road=Road.on_nodes(road, position), speed_limit_mps=scenario.simulation.speed_limit_mps,
                          speed_margin_mps=settings.tracking_speed_margin_mps, low_speed_mps=low_speed,
                          high_speed_mps=high_speed)
    trajectory = simulate(build_plant(scenario, road), tracker, scenario.simulation.duration_s,
                          log_rows=scenario.simulation.log_rows)
    return summarize(trajectory, scenario.simulation, signals(trajectory))


def _relative(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or not (np.isfinite(a) and np.isfinite(b)) or b == 0:
        return None
    return float(abs(a - b) / abs(b))


def _refine(scenario: Scenario, road: Terrain, settings: OptimumSettings, plan: OptimalCrossing, key: str,
            dx_m: float, dv_mps: float) -> tuple[dict[str, float | None], float]:
    """The DP's value on its grid and with the position step and the speed step each halved on
    its own, and the larger relative change."""
    value = getattr(plan, key)
    refinement: dict[str, float | None] = {"dp_J": value}
    for label, dx, dv in (("dx_halved_J", dx_m / 2, dv_mps), ("dv_halved_J", dx_m, dv_mps / 2)):
        finer = _dp(scenario, road, settings, dx, dv, plan.time_multiplier)
        refinement[label] = getattr(finer, key) if finer.feasible else None
    return refinement, max(_relative(refinement[k], value) or 0.0 for k in ("dx_halved_J", "dv_halved_J"))


def certified_optimum(scenario: Scenario, terrain: Terrain | None = None) -> CertifiedOptimum:
    """The optimum of the scenario (its road unless ``terrain``), certified as the module says."""
    settings = settings_of(scenario)
    road = terrain or scenario.build_terrain()
    planning = scenario.planning
    plan = _dp(scenario, road, settings, planning.dx_m, planning.dv_mps)
    base = summarize_optimum(plan, scenario.robot.motor_count, scenario.simulation.speed_limit_mps, road)
    drawn_only = settings.objective == "energy_drawn"
    key = "energy_drawn_J" if drawn_only else "energy_J"
    if not plan.feasible or not settings.certify or plan.run_up_m > 0:
        note = [] if plan.feasible and not settings.certify else (
            ["a plan with a run-up is certified by the grid refinement only"] if plan.feasible else [])
        return CertifiedOptimum(plan, dataclasses.replace(base, optimum={**base.optimum, "certified": False,
                                                                           "notes": base.optimum["notes"] + note}))
    dx_m, dv_mps = planning.dx_m, planning.dv_mps
    refinement, convergence = _refine(scenario, road, settings, plan, key, dx_m, dv_mps)
    if road.finish_m > COLLOCATION_MAX_M:
        return _long_route(scenario, road, settings, plan, base, refinement, convergence, key)
    grid_note: list[str] = []
    if convergence > GRID_TOLERANCE:
        # the speed step too coarse for this road: halving the position step at it accumulates
        # more of the cost-to-go's interpolation loss (docs/optimum.md); re-plan at a finer one
        finer_dv = dv_mps / FINER_SPEED_STEP_FACTOR
        finer = _dp(scenario, road, settings, dx_m, finer_dv, plan.time_multiplier)
        if finer.feasible:
            grid_note = [f"the planning grid's refinement changed the DP by {convergence:.2%}: re-planned at "
                         f"dv {finer_dv:g} m/s"]
            plan, dv_mps = finer, finer_dv
            base = summarize_optimum(plan, scenario.robot.motor_count, scenario.simulation.speed_limit_mps, road)
            refinement, convergence = _refine(scenario, road, settings, plan, key, dx_m, dv_mps)
    value = getattr(plan, key)
    collocation = collocate(scenario.robot, road, plan, scenario.simulation.window, scenario.simulation.speed_limit_mps,
                            settings.objective, settings.collocation_mesh_factor,
                            traction_margin=scenario.planning.traction_margin)
    tracked = {"dp_plan": _track(scenario, road, settings, "optimum_dp_tracked", plan.position_m, plan.speed_mps,
                                 plan.voltage_V, plan.current_A, plan.low_speed_mps, plan.high_speed_mps)}
    if collocation.success:
        positions, keep = np.unique(collocation.position_m, return_index=True)
        step = np.minimum(keep[:-1], len(collocation.voltage_V) - 1)
        current = 0.5 * (collocation.current_A[keep[:-1]] + collocation.current_A[keep[1:]])
        tracked["collocation_plan"] = _track(scenario, road, settings, "optimum_collocation_tracked", positions,
                                             collocation.speed_mps[keep], collocation.voltage_V[step], current)
    # a demonstrated crossing (an upper bound) keeps every limit: a tracked plan over the speed limit is none
    tracked_energy = {name: (run.energy_drawn_to_cross_J if drawn_only else run.energy_to_cross_J)
                      for name, run in tracked.items() if run.crossed and not run.speed_limit_broken}
    colloc_value = getattr(collocation, key) if collocation.success else None
    gap = _relative(colloc_value, value)
    best_tracked = min(tracked_energy.values()) if tracked_energy else None
    certified = bool(collocation.success and gap is not None and gap <= COLLOCATION_TOLERANCE
                     and convergence <= GRID_TOLERANCE and best_tracked is not None
                     and _relative(best_tracked, value) <= TRACKED_TOLERANCE)
    if collocation.success:
        reported, energy_drawn, energy, crossing = "collocation", collocation.energy_drawn_J, collocation.energy_J, collocation.crossing_time_s
        peak = float(np.max(scenario.robot.motor_count * collocation.voltage_V * collocation.current_A[:-1]))
        vmax = collocation.max_speed_mps
    else:
        reported, energy_drawn, energy, crossing = "dynamic programming", plan.energy_drawn_J, plan.energy_J, plan.crossing_time_s
        peak, vmax = base.peak_power_W, base.max_speed_mps
    record: dict[str, Any] = {
        **base.optimum,
        "certified": certified,
        "reported": reported,
        "dynamic_programming": {**refinement, "crossing_time_s": plan.crossing_time_s,
                                "grid_convergence_relative": convergence, "dx_m": dx_m, "dv_mps": dv_mps},
        "notes": base.optimum["notes"] + grid_note,
        "collocation": {"success": collocation.success, "status": collocation.status, key: colloc_value,
                        "crossing_time_s": collocation.crossing_time_s, "intervals": collocation.intervals,
                        "smoothing_levels": collocation.refined, "solve_time_s": collocation.solve_time_s},
        "tracked": {name: {"crossed": run.crossed, "practicable": run.practicable, key.replace("_J", "_to_cross_J"):
                           tracked_energy.get(name), "max_speed_mps": run.max_speed_mps,
                           "crossing_time_s": run.crossing_time_s} for name, run in tracked.items()},
        "gap_collocation_dp_relative": gap,
        "gap_tracked_dp_relative": _relative(best_tracked, value),
    }
    summary = dataclasses.replace(
        base, energy_J=energy, energy_drawn_J=energy_drawn, energy_to_cross_J=energy, energy_drawn_to_cross_J=energy_drawn,
        crossing_time_s=crossing, window_s=crossing, peak_power_W=peak, max_speed_mps=vmax, optimum=record,
        **speed_flags(base.crossed, base.stalled, vmax, scenario.simulation.speed_limit_mps),
    )
    return CertifiedOptimum(plan, summary, refinement, collocation, tracked)


def _long_route(scenario: Scenario, road: Terrain, settings: OptimumSettings, plan: OptimalCrossing, base: RunSummary,
                refinement: dict[str, float], convergence: float, key: str) -> CertifiedOptimum:
    """A long route's optimum: the DP's plan, certified by the grid refinement and the tracked plan."""
    tracked = {"dp_plan": _track(scenario, road, settings, "optimum_dp_tracked", plan.position_m, plan.speed_mps,
                                 plan.voltage_V, plan.current_A, plan.low_speed_mps, plan.high_speed_mps)}
    run = tracked["dp_plan"]
    tracked_value = (run.energy_drawn_to_cross_J if key == "energy_drawn_J" else run.energy_to_cross_J) if run.crossed else None
    value = getattr(plan, key)
    record: dict[str, Any] = {
        **base.optimum,
        "certified": False,
        "reported": "dynamic programming",
        "dynamic_programming": {**refinement, "crossing_time_s": plan.crossing_time_s,
                                "grid_convergence_relative": convergence},
        "collocation": {"success": False, "status": f"not attempted beyond {COLLOCATION_MAX_M:g} m"},
        "tracked": {"dp_plan": {"crossed": run.crossed, "practicable": run.practicable,
                                key.replace("_J", "_to_cross_J"): tracked_value, "max_speed_mps": run.max_speed_mps,
                                "crossing_time_s": run.crossing_time_s}},
        "gap_tracked_dp_relative": _relative(tracked_value, value),
        "notes": base.optimum["notes"] + ["long route: certified by grid refinement and the tracked plan, not collocation"],
    }
    return CertifiedOptimum(plan, dataclasses.replace(base, optimum=record), refinement, None, tracked)
