"""Traction studies (issue 16): gradeability by motor and by adhesion, which ditches can be crossed on
each ground, and the ground x scheme table of the default ditch.

* :func:`gradeability`: for a robot and a ground, the steepest climb the motor holds at the
  converter's limit (stall, the brush drop included) and the steepest the contact holds
  (``tan(alpha) = mu_peak share - f``), both in closed form from :mod:`offroad_mpc.physics.laws`.
* :func:`traversability`: over a grid of ditch angles, per ground, whether the optimum (the DP,
  uncertified: its feasibility is the question), the economic MPC and the tuned PID cross.
* :func:`ground_runs`: one road on every ground, the schemes of the issue's table and the optimum:
  crossed, energy drawn to cross, slip energy, peak slip, speed limit respected.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np

from offroad_mpc.core.grounds import Ground
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.core.workers import parallel_map
from offroad_mpc.physics import laws
from offroad_mpc.sim.runner import run_optimum, run_scheme
from offroad_mpc.studies.slope_grid import grid_rows

MAP_SCHEMES = ("economic_mpc", "pid_voltage_tuned")
TABLE_SCHEMES = ("open_loop_voltage", "pid_voltage_tuned", "mpc_voltage", "economic_mpc")


def gradeability(params: RobotParams, ground: Ground) -> dict[str, float]:
    """``{"motor_deg", "adhesion_deg", "limit_deg", "limited_by"}``: the steepest steady climb the motor
    holds at ``voltage_limit_V`` (stall) and the steepest the ground's adhesion holds (inf: rigid)."""
    p = params
    f = ground.rolling_resistance_for(p.rolling_resistance)
    stall_current = laws.net_armature_voltage_V(p.voltage_limit_V, 1.0, p.brush_drop_fraction, 0.0) / p.armature_resistance_ohm
    stall_current = min(stall_current, p.current_limit_A)
    wheel = p.torque_constant_Nm_per_A * stall_current * p.gear_ratio * p.gearbox_efficiency
    ratio = wheel / (p.weight_N * p.wheel_radius_m / p.motor_count)
    # sin(a) + f cos(a) = ratio
    motor = math.degrees(math.asin(min(ratio / math.sqrt(1 + f * f), 1.0)) - math.atan(f))
    adhesion = math.inf
    if not ground.rigid:
        _, peak = laws.burckhardt_peak(ground.c1, ground.c2, ground.c3)
        adhesion = math.degrees(laws.adhesion_gradeability_rad(peak, p.driven_weight_share, f))
    return {"motor_deg": motor, "adhesion_deg": adhesion, "limit_deg": min(motor, adhesion),
            "limited_by": "motor" if motor <= adhesion else "adhesion"}


def traversability(
    scenario: Scenario,
    grounds: Sequence[str],
    downhills_deg: Sequence[float],
    uphills_deg: Sequence[float],
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """Rows per (ground, downhill, uphill): which of the optimum (uncertified DP), the economic MPC
    and the tuned PID cross (:func:`offroad_mpc.studies.slope_grid.grid_rows` with the ground)."""
    return grid_rows(scenario, downhills_deg, uphills_deg, MAP_SCHEMES, grounds, certify=False, workers=workers,
                     progress=progress)


def _table_case(arguments: tuple[dict[str, Any], str]) -> dict[str, Any]:
    data, ground_name = arguments
    scenario = Scenario.create(**data)
    terrain = scenario.terrain.model_copy(update={"ground": None if ground_name == "rigid" else ground_name})
    scenario = scenario.with_changes(terrain=terrain)
    limit = scenario.simulation.speed_limit_mps
    rows: dict[str, Any] = {"ground": ground_name}
    _, optimum = run_optimum(scenario)
    rows["optimum"] = {"crossed": optimum.crossed, "energy_drawn_to_cross_J": optimum.energy_drawn_to_cross_J,
                       "slip_energy_J": None, "peak_slip": None,
                       "speed_limit_respected": optimum.crossed and optimum.max_speed_mps <= limit * (1 + 1e-9),
                       "certified": optimum.optimum.get("certified"), "notes": optimum.optimum.get("notes", [])}
    for scheme in TABLE_SCHEMES:
        s = run_scheme(scenario, scheme).summary
        rows[scheme] = {"crossed": s.crossed, "energy_drawn_to_cross_J": s.energy_drawn_to_cross_J,
                        "slip_energy_J": s.slip_energy_J, "peak_slip": s.peak_slip,
                        "speed_limit_respected": s.max_speed_mps <= limit, "max_speed_mps": s.max_speed_mps,
                        "wheels_spun": s.wheels_spun, "wheels_locked": s.wheels_locked, "slip_time_s": s.slip_time_s}
    return rows


def ground_runs(scenario: Scenario, grounds: Sequence[str], workers: int | None = None,
                progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
    """The scenario's road on each ground: the schemes of :data:`TABLE_SCHEMES` and the optimum."""
    data = scenario.to_data()
    return parallel_map(_table_case, [(data, g) for g in grounds], workers, progress)


def check(rows: list[dict[str, Any]], ratio: float = 1.05) -> dict[str, Any]:
    """The economic MPC against the optimum on every ground where the optimum crosses."""
    ratios = {}
    for row in rows:
        optimum, economic = row["optimum"], row["economic_mpc"]
        if optimum["crossed"]:
            ratios[row["ground"]] = (economic["energy_drawn_to_cross_J"] / optimum["energy_drawn_to_cross_J"]
                                     if economic["crossed"] else None)
    misses = [g for g, r in ratios.items() if r is None or r > ratio]
    return {"economic_over_optimum": ratios, "within": ratio, "grounds_missed": misses, "ok": not misses}


def markdown(rows: list[dict[str, Any]]) -> str:
    """The ground x scheme table: crossed, energy drawn to cross, slip energy, peak slip, speed limit."""
    names = {"open_loop_voltage": "open-loop V", "pid_voltage_tuned": "tuned PID", "mpc_voltage": "MPC-V",
             "economic_mpc": "economic MPC", "optimum": "optimum"}

    def cell(entry: dict[str, Any]) -> str:
        if not entry["crossed"]:
            return "no" + ("" if entry.get("peak_slip") is None else f" (slip {entry['slip_energy_J']:.2f} J, peak {entry['peak_slip']:.2f})")
        text = f"{entry['energy_drawn_to_cross_J']:.2f} J"
        if entry.get("peak_slip") is not None:
            text += f", slip {entry['slip_energy_J']:.2f} J, peak {entry['peak_slip']:.2f}"
        text += "" if entry["speed_limit_respected"] else ", **over limit**"
        return text

    order = (*TABLE_SCHEMES, "optimum")
    lines = ["| ground | " + " | ".join(names[s] for s in order) + " |", "|---|" + "---|" * len(order)]
    for row in rows:
        lines.append(f"| {row['ground']} | " + " | ".join(cell(row[s]) for s in order) + " |")
    return "\n".join(lines)


def map_markdown(rows: list[dict[str, Any]]) -> str:
    """Per ground: the ditches each of the optimum, the economic MPC and the tuned PID crosses."""
    lines = ["| ground | ditches | optimum | economic MPC crossed (practicable) | tuned PID crossed (practicable) |",
             "|---|---|---|---|---|"]
    for ground_name in dict.fromkeys(r["ground"] for r in rows):
        mine = [r for r in rows if r["ground"] == ground_name]
        optimum = sum(bool(r["optimum_crossed"]) for r in mine)
        cells = [f"{sum(bool(r[f'{s}_crossed']) for r in mine)} ({sum(bool(r[f'{s}_practicable']) for r in mine)})"
                 for s in MAP_SCHEMES]
        lines.append(f"| {ground_name} | {len(mine)} | {optimum} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def grid(points: int, steepest_down: float = -47.0, steepest_up: float = 13.0) -> tuple[np.ndarray, np.ndarray]:
    """The slope grid of ``offroad-mpc slope-grid``: downhill steepest..0, uphill 0..steepest."""
    return np.linspace(steepest_down, 0.0, points), np.linspace(0.0, steepest_up, points)
