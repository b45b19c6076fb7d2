"""Energy against prediction horizon (thesis 5.4, Figures 5-2 .. 5-7) for MPC-V and the economic MPC.

MPC-V keeps the thesis's settings except that, for horizons beyond 8 s, the moves are blocked in
groups of ``blocking_steps`` (0.1 s by default) so that an 18 s horizon (900 steps) stays a QP of
180 moves; at 8 s and below every step is a free move (m = p), as in the thesis. The economic MPC
sees ``horizon_s`` times the rated speed of road ahead.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

from offroad_mpc.controllers.economic_mpc import EconomicMPC
from offroad_mpc.controllers.mpc_voltage import MPCVoltage
from offroad_mpc.runner import metric_settings
from offroad_mpc.scenario import Scenario
from offroad_mpc.simulate import simulate
from offroad_mpc.metrics import summarize
from offroad_mpc.study.parallel import parallel_map

HORIZONS_S = (4.0, 6.0, 8.0, 12.0, 16.0, 18.0)


def _case(arguments: tuple[dict[str, Any], str, float, int]) -> dict[str, Any]:
    data, scheme, horizon_s, blocking_steps = arguments
    scenario = Scenario.create(**data)
    params = scenario.robot
    period = 0.02
    steps = int(round(horizon_s / period))
    if scheme == "mpc_voltage":
        blocks = None
        if steps > 400 and blocking_steps > 1:
            blocks = [blocking_steps] * (steps // blocking_steps) + ([steps % blocking_steps] if steps % blocking_steps else [])
        controller = MPCVoltage(params, horizon=steps, control_horizon=blocks)
    else:
        controller = EconomicMPC(params, horizon_s=horizon_s, window_s=scenario.simulation.window)
    summary = summarize(simulate(scenario.build_plant(), controller, scenario.simulation.duration_s), metric_settings(scenario))
    return {"scheme": scheme, "horizon_s": horizon_s, **{k: summary[k] for k in (
        "crossed", "crossing_time_s", "energy_J", "energy_drawn_J", "energy_drawn_to_cross_J", "max_speed_mps",
        "final_position_m", "stalled", "practicable")}}


def horizon_study(
    scenario: Scenario,
    horizons_s: Sequence[float] = HORIZONS_S,
    schemes: Sequence[str] = ("mpc_voltage", "economic_mpc"),
    blocking_steps: int = 5,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """One row per (scheme, horizon)."""
    data = scenario.to_data()
    jobs = [(data, scheme, float(h), blocking_steps) for scheme in schemes for h in horizons_s]
    return parallel_map(_case, jobs, workers, progress)
