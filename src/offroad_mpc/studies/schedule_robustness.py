"""How a distance-indexed schedule fares on a robot that differs from the one it was made for.

For each variation of the robot (mass, rolling resistance, battery voltage) the schedule is
replayed open loop by encoder distance, and the closed-loop scheme it came from is run on the
same robot, so the two can be compared: crossed or not, energy drawn to cross.
"""

from __future__ import annotations

from typing import Any, Callable

from offroad_mpc.control.controllers.schedule_replay import ScheduleReplay
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.core.schedule import Schedule
from offroad_mpc.physics.plant import build_plant
from offroad_mpc.sim.runner import run_scheme
from offroad_mpc.sim.simulate import simulate
from offroad_mpc.sim.summary import summarize

DUTY_CYCLE = 0.6
"""The experiments' duty cycle (thesis 3.3): the converter limit is 0.6 of the battery voltage."""


def default_variations(scenario: Scenario) -> list[tuple[str, dict[str, float]]]:
    robot = scenario.robot
    low_battery = 0.9 * robot.battery_voltage_V
    return [
        ("nominal", {}),
        ("mass -20 %", {"mass_kg": 0.8 * robot.mass_kg}),
        ("mass +20 %", {"mass_kg": 1.2 * robot.mass_kg}),
        ("rolling resistance x2", {"rolling_resistance": 2 * robot.rolling_resistance}),
        ("battery -10 %", {"battery_voltage_V": low_battery, "voltage_limit_V": min(robot.voltage_limit_V, DUTY_CYCLE * low_battery)}),
    ]


def robustness(scenario: Scenario, schedule: Schedule, encoder_resolution_m: float,
               variations: list[tuple[str, dict[str, float]]] | None = None,
               progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
    """Replay ``schedule`` on each robot variation (and run its source scheme there); one row each.

    ``progress(done, total)`` is called after each variation.
    """
    rows = []
    chosen = variations or default_variations(scenario)
    for label, change in chosen:
        varied = scenario.with_changes(robot=scenario.robot.replace(**change))
        replay = summarize(simulate(build_plant(varied), ScheduleReplay(schedule, encoder_resolution_m),
                                    varied.simulation.duration_s), varied.simulation)
        closed = run_scheme(varied, schedule.source_scheme).summary if schedule.source_scheme else None
        rows.append({
            "variation": label,
            "changes": change,
            "schedule_crossed": replay.crossed,
            "schedule_practicable": replay.practicable,
            "schedule_drawn_to_cross_J": replay.energy_drawn_to_cross_J,
            "schedule_drawn_J": replay.energy_drawn_J,
            "closed_loop_crossed": None if closed is None else closed.crossed,
            "closed_loop_practicable": None if closed is None else closed.practicable,
            "closed_loop_drawn_to_cross_J": None if closed is None else closed.energy_drawn_to_cross_J,
        })
        if progress:
            progress(len(rows), len(chosen))
    return rows


def markdown(rows: list[dict[str, Any]], source: str) -> str:
    def energy(crossed, value):
        return "does not cross" if not crossed else f"{value:.2f}"

    lines = [f"| robot | schedule: drawn to cross [J] | {source} closed loop: drawn to cross [J] |", "|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['variation']} | {energy(r['schedule_crossed'], r['schedule_drawn_to_cross_J'])} | "
                     f"{energy(r['closed_loop_crossed'], r['closed_loop_drawn_to_cross_J'])} |")
    return "\n".join(lines)
