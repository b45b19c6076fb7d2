"""Economic MPC of the crossing (ours): the spatial dynamic program's cost-to-go as a feedback law.

The controller sees the road ``horizon_s`` x the rated speed ahead (or to the finish line if that
is nearer). Over that window the spatial planner (:mod:`offroad_mpc.control.planning.spatial_dp`)
computes the cost-to-go ``V(x, v)`` of the electrical energy (drawn, or with regeneration
credited) plus ``lambda`` times the time, under the voltage, current and speed limits. Every
control period the controller measures ``(x, v)`` and applies the held current that minimises the
energy of the step to the next grid position plus the cost-to-go there (the dynamic program's own
minimisation, from the measured state: this is the MPC's feedback), as the armature voltage that
gives that current at mid-period speed.

* **What lies beyond the window** is taken as level road to the finish: the terminal cost at the
  window's end is the planner's cost-to-go of that level road (so a plan never coasts to a stop at
  the end of what it can see: stopping would cost the energy of starting again). The level road is
  planned over the route's length but at most :data:`LEVEL_CAP_M`: on level road the cost-to-go
  from further away is that of the cap plus a cruise cost per metre, the same for every speed
  (the plan from any speed has settled to the cruise speed well within the cap), so the cost of
  a re-plan is bounded by the window, not by the route. It is kept per time multiplier.
* **Re-planning on events**: between re-plans every control period is one minimisation from the
  measured state on the stored cost-to-go (the plan is followed, with feedback). The cost-to-go
  is recomputed from the robot's grid position

  - while a *feature* (a stretch steeper than ``feature_slope_deg``,
    :func:`offroad_mpc.core.routes.find_features`) or the finish lies within the preview distance
    ahead: whenever the window's end could move by ``replan_distance_m``;
  - elsewhere (benign road ahead, ``lookahead_min_m`` set): when the stored window's look-ahead
    (its end minus the robot's position) falls below ``lookahead_min_m``, or, once the window
    could move by ``replan_distance_m``, when the measured speed is more than ``tube_mps`` off the
    speed planned at that position from the state of the last re-plan (the robot has left the
    plan's tube; this is also what re-checks the deadline there);
  - whenever the map changes (a new map published, a new planning model), and every period while
    the robot is at rest short of the finish (so that the deadline is checked there).

  With ``lookahead_min_m`` None it re-plans whenever the window's end could move by
  ``replan_distance_m`` everywhere (the rule before events). With the finish in view the
  cost-to-go does not change. :meth:`EconomicMPC.engage` makes it plan afresh (a supervisor
  handing over to it).
* **The deadline** (finish within the metrics window) is met by the multiplier ``lambda`` on time,
  found by bisection when the plan from the measured state would arrive late.
* **When the road it sees cannot be crossed from rest at the start**, it tries a run-up backwards
  onto the level road behind the start (the planner's :func:`plan_legs`, the same run-ups as the
  optimum's) and drives it first; if none helps it does not start, and says so.
* **A road mapped while moving** (``Preview.known_until_m`` finite): the window ends where the map's
  knowledge does, and there the plan must arrive slowly enough to stop within ``map_edge_stop_m``
  (what lies beyond may be a drop it cannot climb out of): a free end speed up to that one, nothing
  credited for speed carried into the unknown (``None``: it must arrive at rest). It re-plans
  whenever a new map is published. When a re-plan
  finds no speed at all at its next node from which the road it sees can be driven (a climb it
  cannot make), it stops (``phase`` "hold") and says so in ``decision``. A longer partial map
  whose plan is infeasible from the measured state (it ends where the robot could no longer stop,
  or needs more speed than it has) does not replace a plan that works: the robot plans to stop
  where the previous map ended, and if it comes to rest there with the longer map still not
  drivable from there, it stays and says so (what lies beyond is unseen: a climb above the
  sensor's view, say).
* **A planning model that changes while it drives** (:meth:`EconomicMPC.update_planning_model`:
  an online estimate of the robot, a margin below the speed limit): the next step re-plans with it.
* **Breakaway** (``breakaway_acceleration_mps2``, off unless set, or a robot stuck at rest; the uncertain world sets it):
  creeping to a drop's edge is the energy-optimal approach, and there a plan with a slightly wrong
  model (a map slope 1 deg off is most of the rolling load) holds a current that does not move the
  robot. Below the creep speed the held current is then at least the one that accelerates
  the planning robot at that rate on the mapped slope (level if it falls), until it reaches the
  release speed (:class:`~offroad_mpc.control.planning.held_command.Breakaway`, shared with the
  plan tracker).
* **The command is held for a control period**, which at speed spans several grid steps (3 m/s x
  20 ms = 6 cm against 2 cm): the best step is planned to the grid node nearest to where the period
  ends, over that stretch's mean slope, and checked against the feasible speed interval there (a
  held step that would leave it, riding the speed limit down a drop or arriving at a crest with
  just enough speed, is replaced by the current that ends it on the boundary; counted as
  ``tube_corrections``). Planned to the next node only, the corpus's steepest drops were ridden
  past the limit and then braked by plugging (ditch-1-nominal: 3.007 m/s, 1.47x the optimum).
  The held step and its check live in :mod:`~offroad_mpc.control.planning.held_command`.
* **When the measured state is outside the feasible set** (slower than a climb ahead needs, or
  too fast to keep the speed limit before a drop), the controller relaxes in this order and counts
  each in its summary: (1) the deadline (``lambda`` back to zero), (2) the goal: it accelerates as
  hard as the speed limit allows (too slow) or brakes as hard as it can (too fast). It never falls
  back to an unbounded command.
"""

from __future__ import annotations

import math
import time

import numpy as np

from offroad_mpc.control.controllers.base import Controller, Measurement, Preview
from offroad_mpc.control.planning import transitions as tr
from offroad_mpc.control.planning.held_command import (
    STOPPED_MPS, Breakaway, breakaway_current, held_node, held_voltage, keep_in_interval, same_ground,
)
from offroad_mpc.control.planning.spatial_dp import (
    DEFAULT_TRACTION_MARGIN, RUN_UPS_M, Objective, PlannedSteps, Road, SpatialPlanner, ValueFunction, least_multiplier,
    plan_legs,
)
from offroad_mpc.core.errors import InputError
from offroad_mpc.core.grounds import Ground
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.routes import FEATURE_MERGE_M, FEATURE_SLOPE_DEG, find_features
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.physics import laws
from offroad_mpc.physics.plant import Converter


LEVEL_CAP_M = 30.0
"""The level road beyond the window is planned over at most this length [m]; further away, its
cost-to-go is extrapolated by the cruise cost per metre. On the X80 the cost-to-go of 30 m of
level road, relative to its least value, is within 0.11 J of that of 60 m at every speed (5 cm x
0.04 m/s grid; 4 J apart for 9.4 m: the kinetic energy is worth less when the road ends soon)."""

LEVEL_CACHE = 8
"""Level-road value functions kept (one per time multiplier met in deadline searches)."""

DEADLINE_MARGIN_S = 0.1
"""The controller plans to arrive this much before the end of the window: a plan that meets the
deadline to the millisecond misses it by a hair in a plant that is not its model (the slip plant:
4 um short of the finish at 14 s on a level road of dry asphalt without it)."""

DEADLINE_CHECK_PERIODS = 10
"""With the finish in view, the planned arrival is checked against the deadline at most every this
many control periods (a forward pass of the plan; a late one re-searches the multiplier)."""

class EconomicMPC(Controller):
    """``economic_mpc``: energy-minimising feedback on the spatial DP's cost-to-go, with terrain preview."""

    name = "economic_mpc"
    manipulated_variable = Converter.VOLTAGE
    uses_preview = True

    def __init__(
        self,
        params: RobotParams,
        horizon_s: float,
        objective: Objective,
        speed_limit_mps: float,
        period_s: float,
        dx_m: float,
        dv_mps: float,
        speed_margin_mps: float,
        window_s: float,
        replan_distance_m: float,
        name: str | None = None,
        traction_margin: float = DEFAULT_TRACTION_MARGIN,
        lookahead_min_m: float | None = None,
        tube_mps: float = 0.1,
        feature_slope_deg: float = FEATURE_SLOPE_DEG,
    ) -> None:
        if not (np.isfinite(horizon_s) and horizon_s > 0):
            raise InputError(f"economic_mpc.horizon_s = {horizon_s!r} is invalid (allowed range > 0 s)")
        if not 0 <= speed_margin_mps < speed_limit_mps:
            raise InputError(f"economic_mpc.speed_margin_mps = {speed_margin_mps!r} is invalid "
                             f"(allowed range [0, {speed_limit_mps:g}) m/s)")
        self.params = params
        self.horizon_s = float(horizon_s)
        self.objective = objective
        self.period_s = float(period_s)
        self.speed_limit = float(speed_limit_mps)
        self.window_s = float(window_s)
        self.replan_distance = float(replan_distance_m)
        if lookahead_min_m is not None and not 0 <= lookahead_min_m <= self.preview_distance_m:
            raise InputError(f"economic_mpc.lookahead_min_m = {lookahead_min_m!r} is invalid "
                             f"(allowed range [0, {self.preview_distance_m:g}] m, the preview distance, or none)")
        if not (np.isfinite(tube_mps) and tube_mps > 0):
            raise InputError(f"economic_mpc.tube_mps = {tube_mps!r} is invalid (allowed range > 0 m/s)")
        self.lookahead_min = None if lookahead_min_m is None else float(lookahead_min_m)
        self.tube_mps = float(tube_mps)
        self.feature_slope_deg = float(feature_slope_deg)
        self.speed_margin = float(speed_margin_mps)
        self.dv_mps = float(dv_mps)
        self.model_version = 0
        self.breakaway_acceleration_mps2: float | None = None
        self.map_edge_stop_m: float | None = None
        self._edge_speed: tuple[int, float] | None = None
        # plan a little below the limit: the quasi-static plan does not see the electrical lag
        self.planner = SpatialPlanner(params, objective, speed_limit_mps - speed_margin_mps, dx_m, dv_mps,
                                      traction_margin=traction_margin)
        self._constants = tr.robot_constants(params)
        if name:
            self.name = name
        # the level road's value functions depend on the robot and the grid only: kept across runs
        self._levels: dict[tuple[float, float, str | None], tuple[ValueFunction, float]] = {}
        self.reset()

    @property
    def breakaways(self) -> int:
        """Breakaways begun in this run."""
        return self._breakaway.count

    @property
    def preview_distance_m(self) -> float:
        return self.horizon_s * self.params.rated_speed_mps

    def reset(self) -> None:
        self._value: ValueFunction | None = None
        self._window_end = -np.inf
        self._road_key: object = None
        self.multiplier = 0.0
        self.replans = 0
        self.deadline_searches = 0
        self.deadline_relaxed_steps = 0
        self.infeasible_steps = 0
        self.replan_times: list[float] = []
        self.phase = "cross"
        self.run_up_m = 0.0
        self.decision: str | None = None
        self._run_up_value: ValueFunction | None = None
        self._since_check = 0
        self._check_periods = DEADLINE_CHECK_PERIODS
        self.deadline_checks = 0
        self._map_edge = False
        self._rejected_end: float | None = None
        self._breakaway = Breakaway()
        self._terrain_now: Terrain | None = None
        self.map_limited_replans = 0
        self.kept_plans = 0
        self.model_updates = 0
        self.tube_replans = 0
        self.lookahead_replans = 0
        self._tube: PlannedSteps | None = None
        self._features: tuple[Terrain, list[tuple[float, float]]] | None = None
        self.tube_corrections = 0
        self.reused_value_functions = 0
        self._last_values: tuple[tuple, Terrain, ValueFunction] | None = None

    def engage(self) -> None:
        """Plan afresh from the next measurement (a supervisor hands over to this controller);
        the time multiplier, the counters and the level-road terminal costs are kept."""
        self._value = None
        self._window_end = -np.inf
        self.phase = "cross"

    def update_planning_model(self, params: RobotParams, speed_margin_mps: float | None = None) -> None:
        """Plan with ``params`` from now on (e.g. an online estimate of the robot) and, if given, plan
        ``speed_margin_mps`` below the speed limit; the next step re-plans."""
        margin = self.speed_margin if speed_margin_mps is None else float(speed_margin_mps)
        if not (np.isfinite(margin) and 0 <= margin < self.speed_limit):
            raise InputError(f"economic_mpc.speed_margin_mps = {margin!r} is invalid "
                             f"(allowed range [0, {self.speed_limit:g}) m/s)")
        self.params = params
        self.speed_margin = margin
        self.planner = SpatialPlanner(params, self.objective, self.speed_limit - margin, self.planner.dx, self.dv_mps)
        self._constants = tr.robot_constants(params)
        self._levels.clear()
        self.model_version += 1
        self.model_updates += 1
        if self._run_up_value is not None:
            level = Terrain.from_segments([(self.run_up_m, 0.0)], name="run-up")
            self._run_up_value = self.planner.values(Road.of(level, 0.0, self.run_up_m, self.planner.dx),
                                                     terminal_speed_max_mps=0.0)

    # ------------------------------------------------------------------ planning
    def _terrain(self, preview: Preview, measurement: Measurement) -> Terrain:
        if preview.road_indexing == "time":
            return preview.terrain_as_planned(measurement.time_s, measurement.position_m, self.params.rated_speed_mps)
        return preview.terrain

    def _level(self, length_m: float = LEVEL_CAP_M, ground: Ground | None = None) -> tuple[ValueFunction, float]:
        """The level road's value function over ``length_m`` (at most :data:`LEVEL_CAP_M`) on
        ``ground`` (default: rigid) and its cruise cost [J/m] at the current multiplier."""
        cap = max(min(float(length_m), LEVEL_CAP_M), 4 * self.planner.dx)
        key = (self.multiplier, cap, None if ground is None else ground.name)
        cached = self._levels.get(key)
        if cached is None:
            road = Road.of(Terrain.from_segments([(cap, 0.0)], name="level", ground=ground), 0.0, cap, self.planner.dx)
            value = self.planner.values(road, self.multiplier)
            # the cruise cost per metre: the growth of the least cost-to-go over the first half of the cap
            half = int(np.searchsorted(road.position_m, 0.5 * cap))
            cruise = (np.min(value.values[0]) - np.min(value.values[half])) / road.position_m[half]
            if len(self._levels) >= LEVEL_CACHE:
                self._levels.pop(next(iter(self._levels)))
            self._levels[key] = cached = (value, float(cruise))
        return cached

    def cruise_speed_mps(self) -> float:
        """The speed the planner holds on long level road at the current multiplier [m/s]: the
        fixed point of its best step on level road with :data:`LEVEL_CAP_M` still to go."""
        level, _ = self._level()
        dx = self.planner.dx
        load = tr.load_torque(self._constants, 0.0)
        speed = self.params.rated_speed_mps
        for _ in range(10_000):
            _, control, kind = self.planner.best_control(level, 1, 0.0, dx, speed)
            if not np.isfinite(control):
                break
            if kind == 1:
                after = tr.transition_at_voltage(self._constants, load, dx, speed, control, self.planner.speed_limit)[0]
            else:
                after = tr.transition(self._constants, load, dx, speed, control)[0]
            if not np.isfinite(after) or abs(after - speed) < 1e-7:
                break
            speed = float(after)
        return speed

    def _terminal(self, terrain: Terrain, window_end: float) -> np.ndarray | None:
        """Cost-to-go at the window's end: that of level road from there to the finish (None at the finish)."""
        rest = terrain.finish_m - window_end
        if rest <= 1e-9:
            return None
        level, cruise = self._level(terrain.finish_m, terrain.grounds[-1])
        positions = level.road.position_m
        if rest >= positions[-1]:
            # beyond the cap: the cap's values plus the same cruise cost for every speed
            return level.values[0] + cruise * (rest - positions[-1])
        # the level road's value at the node with ``rest`` still to go
        j = int(np.clip(np.searchsorted(positions, positions[-1] - rest), 0, len(positions) - 1))
        return level.values[j]

    def _start(self, measurement: Measurement, preview: Preview, terrain: Terrain) -> None:
        """The first plan: cross from here if the road allows, else with a run-up, else stay."""
        self._replan(measurement, preview, terrain)
        if self._plan_from(measurement) is not None or measurement.ground_speed_mps > 1e-3:
            return
        end = min(terrain.finish_m, measurement.position_m + self.preview_distance_m)
        for run_up in RUN_UPS_M:
            legs = plan_legs(self.planner, terrain, run_up)
            if legs is not None:
                self.phase, self.run_up_m = "run_up", run_up
                level = Terrain.from_segments([(run_up, 0.0)], name="run-up", ground=terrain.grounds[0])
                self._run_up_value = self.planner.values(Road.of(level, 0.0, run_up, self.planner.dx),
                                                         terminal_speed_max_mps=0.0)
                self._replan(measurement, preview, terrain, start=-run_up, end=end, check_deadline=False)
                self.decision = f"run-up of {run_up:g} m backwards before crossing"
                return
        self.phase = "hold"
        self.decision = (f"cannot cross what it sees ({end - measurement.position_m:.2f} m ahead) from rest, "
                         f"nor after a run-up of up to {max(RUN_UPS_M):g} m: stays at x = {measurement.position_m:.3f} m")

    def _replan(self, measurement: Measurement, preview: Preview, terrain: Terrain, start: float | None = None,
                end: float | None = None, check_deadline: bool = True) -> None:
        started = time.perf_counter()
        dx = self.planner.dx
        if start is None:
            start = math.floor(measurement.position_m / dx + 1e-9) * dx
        if end is None:
            end = min(terrain.finish_m, start + max(self.preview_distance_m, 2 * dx))
        self._map_edge = preview.known_until_m < end - 1e-9
        if self._map_edge:  # plan only over what is known, and be able to stop where that ends
            end = max(preview.known_until_m, start + 2 * dx)
            self.map_limited_replans += 1
        road = Road.of(terrain, start, end, dx)
        self._value = self._values(road, terrain, end)
        self._window_end = end
        self.replans += 1
        # with a map's edge in the window the arrival is a guess (rated speed beyond): the deadline
        # is searched once the finish is in view (a search is some fifteen dynamic programs)
        if check_deadline and not self._map_edge and self._late(measurement, terrain):
            self._search_deadline(measurement, terrain, road, end)
        self.replan_times.append(time.perf_counter() - started)

    def _arrival(self, measurement: Measurement, terrain: Terrain) -> float:
        """Planned time of arrival at the finish from the measured state [s] (inf if infeasible)."""
        plan = self._plan_from(measurement)
        if plan is None:
            return np.inf
        arrival = measurement.time_s + plan.time_s[-1]
        rest = terrain.finish_m - self._window_end
        if rest > 1e-9:  # at the speed it leaves the window with (at a map's edge: it goes on at the rated speed)
            leaving = max(plan.speed_mps[-1], self.params.rated_speed_mps if self._map_edge else 1e-3)
            arrival += rest / leaving
        return arrival

    def _late(self, measurement: Measurement, terrain: Terrain) -> bool:
        return self._arrival(measurement, terrain) > self.window_s - DEADLINE_MARGIN_S

    def _search_deadline(self, measurement: Measurement, terrain: Terrain, road: Road, end: float) -> None:
        """The least ``lambda`` whose plan from the measured state arrives within the window; with
        none, the deadline is dropped (relaxation 1)."""
        self.deadline_searches += 1
        if not np.isfinite(self._arrival(measurement, terrain)):
            # infeasible from the measured state: no multiplier helps (the feasible set does not depend
            # on it), the search would end at lambda = 0 after a dozen value functions
            self.deadline_relaxed_steps += 1
            if self.multiplier != 0.0:
                self.multiplier = 0.0
                self._value = self.planner.values(road, 0.0, self._terminal(terrain, end))
            return
        values: dict[float, ValueFunction] = {}

        def duration(multiplier: float) -> float:
            self.multiplier = multiplier
            self._value = values[multiplier] = self._values(road, terrain, end)
            return self._arrival(measurement, terrain) - measurement.time_s

        multiplier, found = least_multiplier(duration, self.window_s - DEADLINE_MARGIN_S - measurement.time_s,
                                             start=self.multiplier)
        if not found:
            multiplier = 0.0
            self.deadline_relaxed_steps += 1
        self.multiplier = multiplier
        self._value = values.get(multiplier) or self._values(road, terrain, end)

    def _values(self, road: Road, terrain: Terrain, end: float) -> ValueFunction:
        """The cost-to-go on the window: to rest at a map's edge, else onto the level road beyond.

        The same window of the same terrain at the same multiplier and planning model has the same
        cost-to-go: the last one is reused (a robot at rest re-plans every period until it moves)."""
        key = (float(road.position_m[0]), float(road.position_m[-1]), len(road.position_m), end, self.multiplier,
               self._map_edge, self.map_edge_stop_m, self.model_version)
        last = self._last_values
        if last is not None and last[0] == key and last[1] is terrain:
            self.reused_value_functions += 1
            return last[2]
        value = self._window_values(road, terrain, end)
        self._last_values = (key, terrain, value)
        return value

    def _window_values(self, road: Road, terrain: Terrain, end: float) -> ValueFunction:
        if self._map_edge:
            if self.map_edge_stop_m is None:
                return self.planner.values(road, self.multiplier, terminal_speed_max_mps=0.0)
            # free end speed up to the stoppable one: nothing is credited for speed carried into the unknown
            return self.planner.values(road, self.multiplier, terminal_speed_max_mps=self._stoppable_speed())
        return self.planner.values(road, self.multiplier, self._terminal(terrain, end))

    def _stoppable_speed(self) -> float:
        """The highest speed from which the planning robot can stop within ``map_edge_stop_m`` on
        level road [m/s] (the planner's own feasible set; cached per planning model)."""
        if self._edge_speed is None or self._edge_speed[0] != self.model_version:
            level = Terrain.from_segments([(self.map_edge_stop_m, 0.0)], name="stop")
            value = self.planner.values(Road.of(level, 0.0, self.map_edge_stop_m, self.planner.dx),
                                        terminal_speed_max_mps=0.0)
            self._edge_speed = (self.model_version, float(max(value.high_speed[0], 0.0)))
        return self._edge_speed[1]

    def _cannot_cross(self, measurement: Measurement) -> bool:
        """No speed at the next node of the window from which its road can be driven."""
        road = self._value.road
        j = int(np.searchsorted(road.position_m, measurement.position_m + 1e-9))
        if j >= len(road.position_m):
            return False
        return not self._value.low_speed[j] <= self._value.high_speed[j]

    def _plan_from(self, measurement: Measurement):
        """The plan from the measured state along the current value function's road."""
        return self.planner.plan_from(self._value, measurement.position_m, max(measurement.ground_speed_mps, 0.0))

    def planned(self, measurement: Measurement):
        """What the controller plans from ``measurement`` over the road it sees (None before its
        first step, or where nothing is admissible): a :class:`offroad_mpc.control.planning.spatial_dp.PlannedSteps`."""
        return None if self._value is None else self._plan_from(measurement)

    # ------------------------------------------------------------------ control
    def step(self, measurement: Measurement, preview: Preview) -> float:
        terrain = self._terrain(preview, measurement)
        key = (id(preview.terrain), preview.road_indexing, self.model_version)
        if self._value is None:
            self._road_key = key
            self._start(measurement, preview, terrain)
            self._set_tube(measurement)
        if self.phase == "hold":
            return self._hold(measurement, terrain)
        if self.phase == "run_up":
            back = self.run_up_m + measurement.position_m  # distance still to go backwards
            if back > 1e-3 or measurement.ground_speed_mps < -1e-3:
                return -self._command(self._run_up_value, self.run_up_m - back, -measurement.ground_speed_mps,
                                      measurement, sign=-1.0)
            self.phase = "cross"
        x = measurement.position_m
        at_rest = abs(measurement.ground_speed_mps) < STOPPED_MPS and x < terrain.finish_m and not self._map_edge
        self._breakaway.observe(at_rest)
        self._terrain_now = terrain
        sees_finish = self._window_end >= terrain.finish_m - 1e-9
        moved_on = not sees_finish and x + self.preview_distance_m >= self._window_end + self.replan_distance
        if moved_on and self.lookahead_min is not None and not self._feature_in_view(terrain, x):
            # benign road ahead: the stored plan is followed until its look-ahead runs short or the
            # robot leaves its tube
            short = x + self.lookahead_min >= self._window_end
            off_tube = not short and self._off_tube(x, measurement.ground_speed_mps)
            moved_on = short or off_tube
            self.lookahead_replans += short
            self.tube_replans += off_tube
        # at rest short of the finish the window does not move: re-plan anyway, so that the deadline
        # is checked (a plan that creeps to rest where time is free would otherwise stay there); at
        # the edge of a partial map the map's own rule below decides
        stopped = abs(measurement.ground_speed_mps) < STOPPED_MPS and x < terrain.finish_m and not self._map_edge
        if (key != self._road_key or preview.road_indexing == "time" or stopped
                or (moved_on and not self._map_edge)):
            self._road_key = key
            kept = (self._value, self._window_end, self._map_edge)
            self._replan(measurement, preview, terrain)
            if (self._map_edge and kept[0] is not None and self._plan_from(measurement) is None
                    and not self._cannot_cross(measurement)):
                # a longer partial map that ends where the robot could no longer stop (on a drop) does
                # not replace a plan that still works: it drives on the previous one until the map
                # shows more
                new = (self._value, self._window_end, self._map_edge)
                self._value, self._window_end, self._map_edge = kept
                # ... and the robot plans to stop where the previous map ended
                self._value = self.planner.values(self._value.road, self.multiplier, terminal_speed_max_mps=0.0)
                if self._plan_from(measurement) is None:
                    self._value, self._window_end, self._map_edge = new
                else:
                    self.kept_plans += 1
                    self._rejected_end = new[1]
            elif self._plan_from(measurement) is not None:
                self._rejected_end = None
            self._set_tube(measurement)
        elif sees_finish and x < terrain.finish_m:
            # with the finish in view nothing is re-planned; a plan that arrives just in time can
            # still fall behind it (the plant is not the plan's model): the deadline is re-checked.
            # A robot driving on falls behind its plan by a fraction of the time that passes, so a
            # check that finds S seconds to spare is repeated after S / 2 (at the earliest after
            # DEADLINE_CHECK_PERIODS periods)
            self._since_check += 1
            if self._since_check >= self._check_periods:
                self._since_check = 0
                spare = self.window_s - DEADLINE_MARGIN_S - self._arrival(measurement, terrain)
                self._check_periods = DEADLINE_CHECK_PERIODS
                if spare < 0.0:
                    self._search_deadline(measurement, terrain, self._value.road, self._window_end)
                elif np.isfinite(spare):
                    self._check_periods = max(DEADLINE_CHECK_PERIODS, int(0.5 * spare / self.period_s))
                self.deadline_checks += 1
        if (self._map_edge and self._rejected_end is not None and abs(measurement.ground_speed_mps) < 5e-3
                and x >= self._window_end - 1.5 * self.planner.dx):
            # at rest where the known road ends, and the longer map cannot be driven from here
            self.phase = "hold"
            self.decision = (f"cannot cross the road it has mapped up to x = {self._rejected_end:.2f} m from rest at "
                             f"x = {x:.2f} m (what lies beyond is unseen): stops")
            return self._hold(measurement, terrain)
        return self._command(self._value, x, max(measurement.ground_speed_mps, 0.0), measurement)

    def _feature_in_view(self, terrain: Terrain, x: float) -> bool:
        """Whether a feature (or the finish) lies within the preview distance ahead of ``x``."""
        if self._features is None or self._features[0] is not terrain:
            self._features = (terrain, find_features(terrain, self.feature_slope_deg, FEATURE_MERGE_M))
        ahead = x + self.preview_distance_m
        return ahead >= terrain.finish_m or any(start <= ahead and end >= x for start, end in self._features[1])

    def _set_tube(self, measurement: Measurement) -> None:
        """Keep the plan from the measured state (the tube the robot is expected to stay in)."""
        if self.lookahead_min is not None and self._value is not None and self.phase == "cross":
            self._tube = self._plan_from(measurement)

    def _off_tube(self, x: float, speed_mps: float) -> bool:
        """Whether the measured speed is more than ``tube_mps`` off the plan's at ``x`` (or there is no plan)."""
        plan = self._tube
        if plan is None or not plan.road.position_m[0] <= x <= plan.road.position_m[-1]:
            return True
        return abs(float(np.interp(x, plan.road.position_m, plan.speed_mps)) - speed_mps) > self.tube_mps

    def _hold(self, measurement: Measurement, terrain: Terrain) -> float:
        """Bring the robot to rest and keep it there (the road ahead cannot be crossed)."""
        p = self.params
        slope = float(terrain.slope_at(measurement.position_m))
        # at rest only the grade loads the shaft (rolling resistance opposes motion, it drives none)
        load = laws.static_wheel_torque_Nm(p.weight_N * p.wheel_radius_m / p.motor_count, 0.0, math.sin(slope),
                                           math.cos(slope), 1.0) / p.gear_ratio
        w = measurement.motor_speed_rad_s
        current = laws.quasi_static_current_A(load, w, -w / 0.2, p.torque_constant_Nm_per_A, p.damping_Nm_s_per_rad,
                                              p.effective_inertia_kg_m2)
        return self._voltage(min(max(float(current), -p.current_limit_A), p.current_limit_A), measurement, load)

    def _command(self, value: ValueFunction, x: float, v: float, measurement: Measurement, sign: float = 1.0) -> float:
        """The best command from ``(x, v)`` on ``value``'s road; ``sign`` -1: the road is driven
        backwards (``x``, ``v`` measured backwards; the command returned is then negated)."""
        road = value.road
        p = self.params
        j = int(np.searchsorted(road.position_m, x + 1e-9))
        peaks, rollings = road.grounds()
        if j >= len(road.position_m):  # beyond the road's end: coast
            load = self.planner.step_limits(0.0, peaks[-1], rollings[-1])[0]
            return self._voltage(0.0, measurement, load, sign)
        step = j - 1 if j > 0 else 0
        slope = road.slope_rad[step]
        ds = road.position_m[j] - x
        on_one_ground = j + 1 < len(road.position_m) and same_ground(peaks, rollings, road.curve_table(), j, step)
        if ds < 0.25 * self.planner.dx and on_one_ground and road.slope_rad[j] == slope:
            j += 1  # a step too short to steer: plan to the next node
            ds = road.position_m[j] - x
        held = held_node(road, x, v, j, self.period_s, peaks, rollings)
        if held > j:
            # the command is held for a whole control period, which at speed spans several grid
            # steps: the step is planned to the node nearest to where the period ends, over that
            # stretch's mean slope (its elevation change exact), not to the next node
            ds = road.position_m[held] - x
            slope = road.mean_slope_rad(x, road.position_m[held])
            j = held
        ground = (peaks[step], rollings[step], road.curve_table()[step])
        load, static, grip = self.planner.step_limits(slope, *ground)
        best, control, kind = self.planner.best_control(value, j, slope, ds, v, *ground)
        if not np.isfinite(best):
            self.infeasible_steps += 1
            lower, upper = tr.current_bounds(self._constants, load, ds, v, self.planner.speed_limit, static, grip)
            if np.isnan(lower):
                if not np.isfinite(grip):  # too fast to keep the limit: brake as hard as the converter can
                    return -p.voltage_limit_V
                # on a slip ground, as hard as the traction allows (harder locks the wheels)
                braking = tr.current_for_force(self._constants, load, static, self._constants[tr.C_RATIO] * v, -grip)
                return self._voltage(max(braking, -p.current_limit_A), measurement, load, sign)
            return self._voltage(upper, measurement, load, sign)  # too slow: the strongest acceleration allowed
        if kind == 1:  # the converter's limit held: the current it gives at the measured speed
            held = laws.quasi_static_current_at_voltage_A(float(control), sign * measurement.motor_speed_rad_s,
                                                          p.armature_resistance_ohm, p.torque_constant_Nm_per_A,
                                                          p.brush_drop_fraction)
        else:
            held = control
            rate = self._breakaway.rate(self.breakaway_acceleration_mps2)
            if rate is not None and sign > 0 and self._breakaway.engage(v, self.breakaway_acceleration_mps2):
                w = measurement.motor_speed_rad_s
                if self.breakaway_acceleration_mps2 is None:
                    # stuck where the map is right (the plan's step slope is its stretch's mean):
                    # the slope under the wheels, downhill included
                    under = float(self._terrain_now.slope_at(x)) if self._terrain_now is not None else slope
                    breakaway = breakaway_current(p, self._constants, under, w, rate, level_if_falling=False)
                else:
                    breakaway = breakaway_current(p, self._constants, slope, w, rate)
                control = held = max(control, breakaway)
        # checked against the feasible interval with the planning margin as slack above it, i.e.
        # against the speed limit itself: a plan a hair over its own boundary is not braked harder
        # for nothing, which on a drop that needs plugging costs energy drawn (ditch-1-m8 of the
        # corpus 1.065x the optimum checked against the planning limit, 1.016x against the limit)
        kept = keep_in_interval(self.planner, self._constants, road, value.low_speed, value.high_speed, x, v, held,
                                ground, self.period_s, self.speed_margin)
        if kept is not None:
            self.tube_corrections += 1
            return self._voltage(kept, measurement, load, sign)
        return float(control) if kind == 1 else self._voltage(control, measurement, load, sign)

    def _voltage(self, current: float, measurement: Measurement, load: float, sign: float = 1.0) -> float:
        """The armature voltage that gives ``current`` at the speed the model expects half a period
        ahead (``load``: the model's load torque; ``sign`` -1: both in the backwards frame)."""
        return held_voltage(self.params, current, sign * measurement.motor_speed_rad_s, load, self.period_s)

    def describe(self) -> dict[str, object]:
        return {
            "period_s": self.period_s,
            "horizon_s": self.horizon_s,
            "preview_distance_m": self.preview_distance_m,
            "objective": self.objective,
            "speed_limit_mps": self.speed_limit,
            "planned_speed_max_mps": float(self.planner.speeds[-1]),
            "window_s": self.window_s,
            "replan_distance_m": self.replan_distance,
            "grid_dx_m": self.planner.dx,
            "grid_dv_mps": self.planner.dv,
            "replans": self.replans,
            "deadline_searches": self.deadline_searches,
            "time_multiplier_J_per_s": self.multiplier,
            "deadline_relaxed_steps": self.deadline_relaxed_steps,
            "infeasible_steps": self.infeasible_steps,
            "run_up_m": self.run_up_m,
            "decision": self.decision,
            "terminal_level_road_m": float(max((value.road.position_m[-1] for value, _ in self._levels.values()), default=0.0)),
            "cannot_cross": self.phase == "hold",
            "map_limited_replans": self.map_limited_replans,
            "kept_plans": self.kept_plans,
            "model_updates": self.model_updates,
            "lookahead_min_m": self.lookahead_min,
            "tube_mps": self.tube_mps,
            "lookahead_replans": self.lookahead_replans,
            "tube_replans": self.tube_replans,
            "tube_corrections": self.tube_corrections,
            "breakaways": self.breakaways,
            "reused_value_functions": self.reused_value_functions,
            "deadline_checks": self.deadline_checks,
            "planned_speed_margin_mps": self.speed_margin,
            "replan_time_median_ms": float(np.median(self.replan_times) * 1e3) if self.replan_times else None,
            "replan_time_max_ms": float(np.max(self.replan_times) * 1e3) if self.replan_times else None,
        }
