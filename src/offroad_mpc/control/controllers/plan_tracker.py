"""Track a planned crossing (position-indexed voltage and speed) in the full plant.

The command is the voltage that gives the plan's current at the measured speed (the quasi-static
armature law, so a speed error does not turn into a current error through the back-emf) plus a
proportional correction of the speed error, ``V = V(I_plan(x), w) + k (v_plan(x) - v)``; where
the plan holds the converter at its limit, the limit. The feedback keeps the robot on the plan
where the plant (inductance, regularised frictions, the exact road) differs from the planner's
model. Tracking a plan demonstrates it: a crossing of the full plant
with the energy it draws, an upper bound on the optimum.

Given the road (:class:`~offroad_mpc.control.planning.spatial_dp.Road` on the plan's nodes), the
command held for a control period is checked as the economic MPC checks its own
(:mod:`offroad_mpc.control.planning.held_command`): at every node the period passes, the held
current's speed (over the stretch's mean slope) must lie inside the plan's feasible interval,
with ``speed_margin_mps`` below the speed limit, else it is replaced by the current that ends
the stretch on the boundary (``tube_corrections``). Riding the limit down a drop, the plan's
step at the period's start (its regenerating current) was held over the next steps' hard
braking and the robot crossed the limit between nodes (ditch-1-nominal of the corpus: 3.017 m/s).
And a robot at rest for two periods short of the finish where the plan moves on breaks away on
the slope under its wheels (:class:`~offroad_mpc.control.planning.held_command.Breakaway`): the
plan creeps to a step's edge, coasting over a step whose mean slope falls, while the ground
under the wheels is too gentle to beat rolling resistance (staircase-down-2-f0.04: the tracked
plan stalled there). The tracker never re-plans: it follows the stored plan.
"""

from __future__ import annotations

import numpy as np

from offroad_mpc.control.controllers.base import Controller, Measurement, Preview
from offroad_mpc.control.planning import transitions as tr
from offroad_mpc.control.planning.held_command import (
    STOPPED_MPS, Breakaway, breakaway_current, held_node, held_voltage, keep_in_interval,
)
from offroad_mpc.control.planning.spatial_dp import Road, SpatialPlanner
from offroad_mpc.core.errors import InputError
from offroad_mpc.core.params import RobotParams
from offroad_mpc.physics import laws
from offroad_mpc.physics.plant import Converter


class PlanTracker(Controller):
    """Follows ``voltage_V`` (per step between ``position_m`` nodes) and ``speed_mps`` (at the nodes).

    Parameters
    ----------
    road
        The road on the plan's nodes (:meth:`Road.on_nodes`); with it the held command is kept
        inside the feasible interval and a stuck robot breaks away (module doc). None: neither.
    speed_limit_mps
        The speed limit the held command keeps, ``speed_margin_mps`` below it [m/s] (with ``road``).
    low_speed_mps, high_speed_mps
        The plan's feasible speed interval at its nodes (:class:`OptimalCrossing`); None: from rest
        to the speed limit [m/s].
    """

    manipulated_variable = Converter.VOLTAGE

    def __init__(self, name: str, params: RobotParams, position_m: np.ndarray, speed_mps: np.ndarray,
                 voltage_V: np.ndarray, current_A: np.ndarray, period_s: float, speed_gain_V_per_mps: float = 3.0,
                 road: Road | None = None, speed_limit_mps: float | None = None, speed_margin_mps: float = 0.0,
                 low_speed_mps: np.ndarray | None = None, high_speed_mps: np.ndarray | None = None) -> None:
        position_m, speed_mps, voltage_V, current_A = (np.asarray(a, dtype=float)
                                                       for a in (position_m, speed_mps, voltage_V, current_A))
        if (len(position_m) < 2 or len(speed_mps) != len(position_m) or len(voltage_V) != len(position_m) - 1
                or len(current_A) != len(voltage_V)):
            raise InputError("plan tracker: needs N + 1 positions and speeds and N voltages and currents, N >= 1")
        self.name = name
        self.params = params
        self.position = position_m
        self.speed = speed_mps
        self.voltage = voltage_V
        self.current = current_A
        self.limit = float(params.voltage_limit_V)
        self.period_s = float(period_s)
        self.gain = float(speed_gain_V_per_mps)
        self.road = road
        self.planner: SpatialPlanner | None = None
        if road is not None:
            if (len(road.position_m) != len(position_m)
                    or not np.allclose(road.position_m, position_m, rtol=0, atol=1e-9)):
                raise InputError("plan tracker: the road's nodes must be the plan's positions")
            if speed_limit_mps is None or not (np.isfinite(speed_limit_mps) and 0 < speed_limit_mps <= 100):
                raise InputError(f"plan tracker: speed_limit_mps = {speed_limit_mps!r} is invalid with a road "
                                 "(allowed range (0, 100] m/s)")
            if not (np.isfinite(speed_margin_mps) and 0 <= speed_margin_mps < speed_limit_mps):
                raise InputError(f"plan tracker: speed_margin_mps = {speed_margin_mps!r} is invalid "
                                 f"(allowed range [0, {speed_limit_mps:g}) m/s)")
            kept = float(speed_limit_mps) - float(speed_margin_mps)
            n = len(position_m)
            low = np.zeros(n) if low_speed_mps is None else np.asarray(low_speed_mps, dtype=float)
            high = (np.full(n, kept) if high_speed_mps is None
                    else np.minimum(np.asarray(high_speed_mps, dtype=float), kept))
            if len(low) != n or len(high) != n:
                raise InputError("plan tracker: the feasible interval needs one speed per plan position")
            self.low_speed, self.high_speed = low, high
            # the planner's step limits (load, traction) only: the tracker does not plan
            dx = float(np.max(np.diff(position_m)))
            self.planner = SpatialPlanner(params, "energy_drawn", float(speed_limit_mps), min(dx, 1.0), 0.1)
            self._constants = tr.robot_constants(params)
            self._peaks, self._rollings = road.grounds()
            self._curves = road.curve_table()
        self.speed_limit = speed_limit_mps
        self.speed_margin = float(speed_margin_mps)
        self.reset()

    def reset(self) -> None:
        self.tube_corrections = 0
        self._breakaway = Breakaway()

    @property
    def breakaways(self) -> int:
        """Breakaways begun in this run."""
        return self._breakaway.count

    def step(self, measurement: Measurement, preview: Preview) -> float:
        x = measurement.position_m
        j = int(np.clip(np.searchsorted(self.position, x, side="right") - 1, 0, len(self.voltage) - 1))
        share = float(np.clip((x - self.position[j]) / (self.position[j + 1] - self.position[j]), 0.0, 1.0))
        # between nodes the planned squared speed is linear in position (constant force)
        planned = float(np.sqrt((1 - share) * self.speed[j] ** 2 + share * self.speed[j + 1] ** 2))
        feedback = self.gain * (planned - measurement.ground_speed_mps)
        p = self.params
        if abs(self.voltage[j]) >= self.limit * (1 - 1e-9):
            command = float(np.clip(self.voltage[j] + feedback, -self.limit, self.limit))  # the plan holds the limit
        else:
            feedforward = laws.quasi_static_voltage_V(self.current[j], measurement.motor_speed_rad_s,
                                                      p.armature_resistance_ohm, p.torque_constant_Nm_per_A,
                                                      p.brush_drop_fraction, p.brush_current_band_A)
            command = float(np.clip(feedforward + feedback, -self.limit, self.limit))
        if self.road is None:
            return command
        return self._held(measurement, preview, command, j, planned)

    def _held(self, measurement: Measurement, preview: Preview, command: float, j: int, planned: float) -> float:
        """``command`` as a held current checked over the control period (module doc)."""
        p = self.params
        road = self.road
        x, v = measurement.position_m, max(measurement.ground_speed_mps, 0.0)
        w = measurement.motor_speed_rad_s
        at_rest = abs(measurement.ground_speed_mps) < STOPPED_MPS and x < self.position[-1]
        self._breakaway.observe(at_rest and max(planned, self.speed[j + 1]) > STOPPED_MPS)
        # the load of the held stretch: to the node nearest where the period ends, over its mean slope
        node = int(np.searchsorted(road.position_m, x + 1e-9))
        ground = (self._peaks[j], self._rollings[j], self._curves[j])
        held = held_node(road, x, v, min(node, len(road.position_m) - 1), self.period_s, self._peaks, self._rollings)
        slope = road.mean_slope_rad(x, road.position_m[held]) if road.position_m[held] > x + 1e-9 else road.slope_rad[j]
        load = tr.load_torque(self._constants, slope, float(ground[1]))
        current = laws.quasi_static_current_at_voltage_A(command, w, p.armature_resistance_ohm,
                                                         p.torque_constant_Nm_per_A, p.brush_drop_fraction)
        changed = False
        rate = self._breakaway.rate(None)
        if rate is not None and self._breakaway.engage(v, None):
            # stuck: the slope under the wheels, downhill included
            under = float(preview.terrain.slope_at(x))
            breakaway = breakaway_current(p, self._constants, under, w, rate, level_if_falling=False)
            changed = breakaway > current
            current = max(current, breakaway)
        kept = keep_in_interval(self.planner, self._constants, road, self.low_speed, self.high_speed, x, v, current,
                                ground, self.period_s)
        if kept is not None:
            self.tube_corrections += 1
            current, changed = kept, True
        return held_voltage(p, current, w, load, self.period_s) if changed else command

    def describe(self) -> dict[str, object]:
        record: dict[str, object] = {"period_s": self.period_s, "speed_gain_V_per_mps": self.gain,
                                     "plan_steps": len(self.voltage)}
        if self.road is not None:
            record.update({"speed_limit_mps": self.speed_limit, "speed_margin_mps": self.speed_margin,
                           "tube_corrections": self.tube_corrections, "breakaways": self.breakaways})
        return record
