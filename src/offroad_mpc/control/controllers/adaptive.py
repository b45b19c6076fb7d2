"""A model-based controller that estimates the robot's load while it drives and plans with it.

Around any controller with ``update_planning_model(params, speed_margin_mps)`` (the economic MPC,
MPC-V, MPC-I): every period the load estimator (:mod:`offroad_mpc.control.load_estimation`) takes
the measurement and the slope under the robot (the inclinometer's pitch where the measurement has
one: a map's slope errors of a degree near an edge are most of the level-road load and would bias
the estimate; else the mapped slope); when the planning robot has moved by more
than ``update_tolerance`` (relative mass or rolling load) or the margin by a centimetre per second,
the inner controller gets the new one. What it plans with is **pessimistic**:

* the robot is ``pessimism_sigmas`` standard deviations heavier and rolls that much harder than the
  estimate: it needs the most momentum for each climb and brakes hardest on each drop (a
  tightened model; with a heavy robot's plan the lighter true one arrives with momentum to spare);
* the speed limit is planned ``base_margin + pessimism_sigmas x (sigma_m / m) x g x reaction_time_s``
  below the limit: the speed an unmodelled share ``k sigma_m / m`` of the weight can add on the
  steepest drop (``sin(alpha) <= 1``) before the feedback reacts (one control period plus the
  command delay). A wider margin costs energy by physics: on a drop that the converter cannot
  hold by regenerative braking alone, planning below the limit means braking with current drawn
  from the battery.

As the estimate converges, both shrink towards the nominal plan, but never below
``min_relative_std`` (3 %) of the estimate: the recursive deviation counts only the noise, while the
estimate's systematic errors (the map's slope, the encoder's quantisation, the nominal ``K`` and
``eta``) are of that size (the estimator's tests measure 1-3 %). Without it a plan at the edge of
feasibility (creeping to a drop's edge on the least current the model says moves the robot) stalls
on a 2 % error.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from typing import Any

from offroad_mpc.control.controllers.base import Controller, ControllerWrapper, Measurement, Preview
from offroad_mpc.control.load_estimation import LoadEstimate, LoadEstimator
from offroad_mpc.core.errors import InputError
from offroad_mpc.core.params import RobotParams


STEADY_SLOPE_RAD = math.radians(0.5)
"""Largest change of the mapped slope within :data:`EDGE_CLEARANCE_M` for a sample to be used."""

EDGE_CLEARANCE_M = 0.1
"""Without an inclinometer: samples this close to a change of the mapped slope are not used [m]."""

PITCH_MEMORY = 10
"""With an inclinometer: samples are used while the pitch has been steady over this many periods."""


class EstimatingController(ControllerWrapper):
    """``inner`` planning with the online load estimate (see the module docstring)."""

    def __init__(self, inner: Controller, nominal: RobotParams, estimator: LoadEstimator, speed_limit_mps: float,
                 base_margin_mps: float, reaction_time_s: float, pessimism_sigmas: float = 2.0,
                 update_tolerance: float = 0.05, min_update_interval_s: float = 1.0,
                 min_relative_std: float = 0.03) -> None:
        if not hasattr(inner, "update_planning_model"):
            raise InputError(f"estimation: {inner.name} does not plan with a model (it has no update_planning_model)")
        if not (math.isfinite(pessimism_sigmas) and 0 <= pessimism_sigmas <= 10):
            raise InputError(f"estimation.pessimism_sigmas = {pessimism_sigmas!r} is invalid (allowed range [0, 10])")
        super().__init__(inner)
        self.uses_preview = True
        self.nominal = nominal
        self.estimator = estimator
        self.speed_limit = float(speed_limit_mps)
        self.base_margin = float(base_margin_mps)
        self.sigmas = float(pessimism_sigmas)
        self.reaction_time = float(reaction_time_s)
        self.tolerance = float(update_tolerance)
        self.min_interval = float(min_update_interval_s)
        self.min_relative_std = float(min_relative_std)
        self.history: list[tuple[float, float, LoadEstimate]] = []
        self._applied: tuple[float, float, float] | None = None
        self._applied_at = -math.inf

    def planning(self, estimate: LoadEstimate) -> tuple[RobotParams, float]:
        """The pessimistic robot and the speed margin for an estimate (its deviations at least
        ``min_relative_std`` of the values)."""
        floor = self.min_relative_std
        estimate = dataclasses.replace(
            estimate, mass_std_kg=max(estimate.mass_std_kg, floor * estimate.mass_kg),
            rolling_load_std_kg=max(estimate.rolling_load_std_kg, floor * estimate.rolling_load_kg))
        robot = estimate.robot(self.nominal, self.sigmas)
        relative = estimate.mass_std_kg / max(estimate.mass_kg, 1e-9)
        extra = self.sigmas * relative * self.nominal.gravity_mps2 * self.reaction_time
        margin = min(0.5 * self.speed_limit, self.base_margin + extra)
        return robot, margin

    def _apply(self, estimate: LoadEstimate, time_s: float, force: bool = False) -> None:
        robot, margin = self.planning(estimate)
        key = (robot.mass_kg, robot.mass_kg * robot.rolling_resistance, margin)
        if not force:
            if self._applied is None or time_s - self._applied_at < self.min_interval:
                return
            mass, load, old_margin = self._applied
            if (abs(key[0] / mass - 1) <= self.tolerance and abs(key[1] / max(load, 1e-12) - 1) <= self.tolerance
                    and abs(margin - old_margin) < 0.01):
                return
        self.inner.update_planning_model(robot, margin)
        self._applied, self._applied_at = key, time_s

    def reset(self) -> None:
        self.estimator.reset()
        self.history = []
        self._pitches: deque[float] = deque(maxlen=PITCH_MEMORY)
        self._applied = None
        self._apply(self.estimator.estimate(), 0.0, force=True)
        self.inner.reset()

    def step(self, measurement: Measurement, preview: Preview) -> float:
        x = measurement.position_m
        if measurement.pitch_rad is not None:  # the inclinometer: steady while the pitch has not changed
            slope = measurement.pitch_rad
            self._pitches.append(slope)
            steady = max(self._pitches) - min(self._pitches) <= STEADY_SLOPE_RAD
        else:  # the map's slope, away from its edges
            terrain = preview.terrain
            slope = float(terrain.slope_at(x))
            steady = all(abs(float(terrain.slope_at(x + d)) - slope) <= STEADY_SLOPE_RAD
                         for d in (-EDGE_CLEARANCE_M, EDGE_CLEARANCE_M))
        self.estimator.update(measurement.motor_speed_rad_s, measurement.armature_current_A, slope, steady)
        estimate = self.estimator.estimate()
        self.history.append((measurement.time_s, x, estimate))
        self._apply(estimate, measurement.time_s)
        return self.inner.step(measurement, preview)

    def describe(self) -> dict[str, Any]:
        out = super().describe()
        final = self.estimator.estimate()
        robot, margin = self.planning(final)
        out["estimation"] = {
            "method": "recursive least squares of (m, m f), forgetting per sample",
            "forgetting": self.estimator.forgetting,
            "pessimism_sigmas": self.sigmas,
            "mass_kg": final.mass_kg,
            "mass_std_kg": final.mass_std_kg,
            "rolling_resistance": final.rolling_resistance,
            "rolling_load_std_kg": final.rolling_load_std_kg,
            "samples": final.samples,
            "planning_mass_kg": robot.mass_kg,
            "planning_rolling_resistance": robot.rolling_resistance,
            "planning_speed_margin_mps": margin,
        }
        return out
