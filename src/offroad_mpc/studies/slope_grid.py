"""Where each controller crosses over a grid of ditch angles, and what it costs (thesis 5.3).

For every (downhill, uphill) pair: the energy-optimal crossing (is crossing possible at all, and
its energy), the economic MPC, the thesis PID and the tuned PID (anti-windup, gain search). The
checks: the economic MPC crosses wherever the optimum says crossing is possible, and
draws at most 0.4 of the PID's energy to cross wherever the PID crosses.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from offroad_mpc.core.scenario import Scenario, TerrainSpec
from offroad_mpc.core.workers import parallel_map
from offroad_mpc.sim.runner import run_optimum, run_scheme

SCHEMES = ("economic_mpc", "pid_voltage", "pid_voltage_tuned")


def _case(arguments: tuple[dict[str, Any], float, float, str | None, tuple[str, ...], bool]) -> dict[str, Any]:
    data, downhill, uphill, ground_name, schemes, certify = arguments
    scenario = Scenario.create(**data)
    if not certify:  # the DP alone: whether a crossing exists is the question, not its energy
        settings = dict(scenario.schemes)
        settings["optimum"] = {**settings.get("optimum", {}), "certify": False}
        scenario = scenario.with_changes(schemes=settings)
    scenario = scenario.with_changes(terrain=TerrainSpec(downhill_deg=downhill, uphill_deg=uphill, ground=ground_name))
    _, optimum = run_optimum(scenario)
    row: dict[str, Any] = {
        "ground": ground_name,
        "downhill_deg": downhill,
        "uphill_deg": uphill,
        "optimum_crossed": optimum.crossed,
        "optimum_drawn_J": optimum.energy_drawn_to_cross_J,
    }
    for scheme in schemes:
        s = run_scheme(scenario, scheme).summary
        row[f"{scheme}_crossed"] = s.crossed
        row[f"{scheme}_practicable"] = s.practicable
        row[f"{scheme}_drawn_to_cross_J"] = s.energy_drawn_to_cross_J
    return row


def grid_rows(
    scenario: Scenario,
    downhills_deg: Sequence[float],
    uphills_deg: Sequence[float],
    schemes: Sequence[str] = SCHEMES,
    grounds: Sequence[str | None] = (None,),
    certify: bool = True,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """One row per (ground, downhill, uphill) ditch of the default shape: whether the optimum crosses
    and its energy drawn to cross [J], and for each of ``schemes`` crossed, practicable and energy.

    ``grounds``: the ground of every segment (``None``: the rigid contact); ``certify=False`` runs the
    optimum's DP without the certificate (collocation and tracked plans), enough for "crossable".
    """
    data = scenario.to_data()
    jobs = [(data, float(d), float(u), g, tuple(schemes), bool(certify))
            for g in grounds for d in downhills_deg for u in uphills_deg]
    return parallel_map(_case, jobs, workers, progress)


def slope_grid(
    scenario: Scenario,
    downhills_deg: Sequence[float] = tuple(np.linspace(-47.0, 0.0, 5)),
    uphills_deg: Sequence[float] = tuple(np.linspace(0.0, 13.0, 5)),
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """The rigid ditches of the grid with the certified optimum and :data:`SCHEMES` (:func:`grid_rows`)."""
    return grid_rows(scenario, downhills_deg, uphills_deg, SCHEMES, workers=workers, progress=progress)


def check(rows: list[dict[str, Any]], pid_ratio: float = 0.4) -> dict[str, Any]:
    """The issue's two claims over the grid, with the worst ratios."""
    missed = [(r["downhill_deg"], r["uphill_deg"]) for r in rows if r["optimum_crossed"] and not r["economic_mpc_practicable"]]
    ratios = {}
    for pid in ("pid_voltage", "pid_voltage_tuned"):
        values = [
            r["economic_mpc_drawn_to_cross_J"] / r[f"{pid}_drawn_to_cross_J"]
            for r in rows
            if r[f"{pid}_crossed"] and r["economic_mpc_crossed"] and r[f"{pid}_drawn_to_cross_J"]
        ]
        ratios[pid] = {"cases": len(values), "worst": max(values) if values else None}
    optimum = [r["economic_mpc_drawn_to_cross_J"] / r["optimum_drawn_J"] for r in rows
               if r["optimum_crossed"] and r["economic_mpc_crossed"] and r["optimum_drawn_J"]]
    return {
        "economic_mpc_misses_where_optimum_crosses": missed,
        "economic_over_pid": ratios,
        "economic_over_pid_ok": all(v["worst"] is None or v["worst"] <= pid_ratio for v in ratios.values()),
        "economic_over_optimum": {"min": min(optimum), "max": max(optimum)} if optimum else None,
    }


def markdown(rows: list[dict[str, Any]]) -> str:
    def cell(crossed, value):
        return "–" if not crossed else f"{value:.2f}"

    header = "| down [deg] | up [deg] | optimum [J] | economic MPC [J] | PID thesis [J] | PID tuned [J] |"
    lines = [header, "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['downhill_deg']:g} | {r['uphill_deg']:g} | {cell(r['optimum_crossed'], r['optimum_drawn_J'] or 0)} | "
            f"{cell(r['economic_mpc_crossed'], r['economic_mpc_drawn_to_cross_J'] or 0)} | "
            f"{cell(r['pid_voltage_crossed'], r['pid_voltage_drawn_to_cross_J'] or 0)} | "
            f"{cell(r['pid_voltage_tuned_crossed'], r['pid_voltage_tuned_drawn_to_cross_J'] or 0)} |"
        )
    return "\n".join(lines)
