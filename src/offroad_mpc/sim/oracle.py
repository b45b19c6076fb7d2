"""Crossability oracle: can this robot cross this road at all? Independent of the planners.

It simulates the full plant under maximum effort (:class:`offroad_mpc.control.controllers.max_effort.MaxEffort`:
full forward voltage, braking only as the speed limit needs), from rest at the start and after
run-ups backwards onto the level road behind the start, and, where those cross only above the
speed limit, with a lower speed held on level ground (arriving slowly at a drop that a fast robot
cannot brake on), for a long time (no metrics window, no energy): a road is crossable when one of
them reaches the finish. It answers with and without the
speed limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from offroad_mpc.control.controllers.max_effort import MaxEffort
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.physics.plant import build_plant
from offroad_mpc.sim.simulate import simulate

RUN_UPS_M = (0.0, 0.5, 1.0, 2.0, 4.0)
"""Run-ups tried, in this order [m] (0: from rest at the start)."""

SLOW_DOWNS = ((0.1, math.inf), (0.3, math.inf), (0.6, math.inf), (0.3, 0.5), (0.6, 0.25))
"""``(braking margin below the speed limit [m/s], speed held on level ground [m/s])`` tried from
rest when full effort breaks the speed limit somewhere: a heavy robot on a steep drop needs to start
braking earlier, or to arrive at the drop slowly, to stay within the limit."""


@dataclass(frozen=True)
class Attempt:
    run_up_m: float
    crossed: bool
    crossing_time_s: float | None
    max_speed_mps: float
    final_position_m: float


@dataclass(frozen=True)
class Crossability:
    """The oracle's answer for one road and robot."""

    crossable: bool
    """With the speed limit kept (the question the planners answer)."""
    crossable_without_speed_limit: bool
    run_up_m: float | None
    """The shortest run-up that crosses within the speed limit (0: from rest), None if none does."""
    attempts: list[Attempt] = field(default_factory=list)

    def to_record(self) -> dict[str, object]:
        return {"crossable": self.crossable, "crossable_without_speed_limit": self.crossable_without_speed_limit,
                "run_up_m": self.run_up_m,
                "attempts": [vars(a) for a in self.attempts]}


def _attempt(scenario: Scenario, terrain: Terrain, speed_limit_mps: float, run_up_m: float, duration_s: float,
             margin_mps: float = 0.02, level_speed_mps: float = math.inf) -> Attempt:
    controller = MaxEffort(scenario.robot, speed_limit_mps, run_up_m, scenario.simulation.control_period_s,
                           margin_mps=margin_mps, level_speed_mps=level_speed_mps)
    trajectory = simulate(build_plant(scenario, terrain), controller, duration_s)
    position = trajectory.column("position_m")
    speed = trajectory.column("motor_speed_rad_s") * scenario.robot.wheel_radius_m / scenario.robot.gear_ratio
    reached = position >= terrain.finish_m
    end = int(reached.argmax()) if reached.any() else len(position) - 1
    # a stall on the way is no crossing: inside the regularisation band of rolling resistance a
    # stalled robot creeps (below 1 mm/s), a model artefact, not a way up a climb
    after_run_up = np.flatnonzero(position >= 0.0)
    begin = int(after_run_up[0]) if len(after_run_up) else 0
    slow = np.abs(speed[begin:end + 1]) < scenario.simulation.stall_speed_fraction * scenario.robot.rated_speed_mps
    stalled = _longest(slow) * (trajectory.time_s[1] - trajectory.time_s[0]) > scenario.simulation.stall_duration_s
    crossed = bool(reached.any()) and not stalled
    return Attempt(run_up_m, crossed, float(trajectory.time_s[end]) if crossed else None,
                   float(abs(speed[: end + 1]).max()), float(position[end]))


def _longest(mask: np.ndarray) -> int:
    """Length of the longest run of True in ``mask`` (samples)."""
    if not mask.any():
        return 0
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    changes = np.flatnonzero(np.diff(padded))
    return int(np.max(changes[1::2] - changes[0::2]))


def crossability(scenario: Scenario, terrain: Terrain | None = None, run_ups_m: tuple[float, ...] = RUN_UPS_M,
                 duration_s: float | None = None) -> Crossability:
    """Whether the scenario's robot can cross ``terrain`` (default: the scenario's road) at all.

    ``duration_s`` defaults to the time to cover the road at a tenth of the rated speed, at
    least 60 s, a whole number of control periods.
    """
    road = terrain or scenario.build_terrain()
    period = scenario.simulation.control_period_s
    if duration_s is None:
        duration_s = max(60.0, 10.0 * (road.finish_m + max(run_ups_m)) / scenario.robot.rated_speed_mps)
    duration_s = math.ceil(duration_s / period) * period
    limit = scenario.simulation.speed_limit_mps
    attempts = []
    within = None
    for run_up in run_ups_m:
        attempt = _attempt(scenario, road, limit, run_up, duration_s)
        attempts.append(attempt)
        if attempt.crossed and attempt.max_speed_mps <= limit * (1 + 1e-3):
            within = run_up
            break
    if within is None and any(a.crossed for a in attempts):
        # it crosses, but too fast somewhere: brake earlier, or arrive at the features slowly
        for margin, level_speed in SLOW_DOWNS:
            attempt = _attempt(scenario, road, limit, 0.0, duration_s, margin, level_speed)
            attempts.append(attempt)
            if attempt.crossed and attempt.max_speed_mps <= limit * (1 + 1e-3):
                within = 0.0
                break
    free = any(a.crossed for a in attempts)
    if not free:
        for run_up in run_ups_m:
            attempt = _attempt(scenario, road, math.inf, run_up, duration_s)
            attempts.append(attempt)
            if attempt.crossed:
                free = True
                break
    return Crossability(within is not None, free or within is not None, within, attempts)
