"""Maximum effort: full forward voltage, braking only as the speed limit needs, optionally after a
run-up backwards. The crossability oracle (:mod:`offroad_mpc.sim.oracle`) drives it; it knows
nothing of the planners."""

from __future__ import annotations

import math

from offroad_mpc.control.controllers.base import Controller, Measurement, Preview
from offroad_mpc.core.params import RobotParams
from offroad_mpc.physics import laws
from offroad_mpc.physics.plant import Converter


LEVEL_SLOPE_RAD = math.radians(1.0)
"""Ground this close to level counts as level for ``level_speed_mps`` [rad]."""


class MaxEffort(Controller):
    """Full voltage forward; above ``speed_limit_mps - margin`` a proportional brake holds the limit.

    Parameters
    ----------
    params
        The robot (converter limit, motor constants for the braking law).
    speed_limit_mps
        Speed to hold (``inf``: never brake).
    run_up_m
        Drive backwards at full voltage until this far behind the start (level road there), then
        forward (0: no run-up).
    period_s
        Control period [s].
    level_speed_mps
        Speed held on level ground (slopes within :data:`LEVEL_SLOPE_RAD`), ``inf``: none. A robot
        that reaches a steep drop fast may be unable to brake within the speed limit on it (too
        heavy for the current limit) where one that arrives slowly can: the oracle tries a few.
    """

    name = "max_effort"
    manipulated_variable = Converter.VOLTAGE

    def __init__(self, params: RobotParams, speed_limit_mps: float, run_up_m: float, period_s: float,
                 margin_mps: float = 0.02, level_speed_mps: float = math.inf) -> None:
        self.params = params
        self.level_speed = float(level_speed_mps)
        self.speed_limit = float(speed_limit_mps)
        self.run_up = float(run_up_m)
        self.period_s = float(period_s)
        self.margin = float(margin_mps)
        self.reset()

    def reset(self) -> None:
        self._forward = self.run_up <= 0.0

    def step(self, measurement: Measurement, preview: Preview) -> float:
        p = self.params
        limit = p.voltage_limit_V
        if not self._forward:
            if measurement.position_m > -self.run_up:
                return -limit
            self._forward = True
        slope = float(preview.slope_at_positions([measurement.position_m])[0])
        target = self.speed_limit - self.margin
        if abs(slope) <= LEVEL_SLOPE_RAD:
            target = min(target, self.level_speed)
        if not math.isfinite(target):
            return limit
        speed = measurement.ground_speed_mps
        if speed < target - 0.05 * min(1.0, target):
            return limit
        # near the target: the current that brings the speed back to it within 0.1 s against the
        # load of the slope under the robot (from the map), as a voltage
        w = measurement.motor_speed_rad_s
        wheel = laws.static_wheel_torque_Nm(p.weight_N * p.wheel_radius_m / p.motor_count, p.rolling_resistance,
                                            math.sin(slope), math.cos(slope), 1.0)
        load = laws.shaft_load_torque_Nm(wheel, 1.0, p.gearbox_efficiency, p.gear_ratio)
        acceleration = -(speed - target) / 0.1 * p.gear_ratio / p.wheel_radius_m
        current = laws.quasi_static_current_A(load, w, acceleration, p.torque_constant_Nm_per_A, p.damping_Nm_s_per_rad,
                                              p.effective_inertia_kg_m2)
        current = max(-p.current_limit_A, min(p.current_limit_A, current))
        voltage = laws.quasi_static_voltage_V(current, w, p.armature_resistance_ohm, p.torque_constant_Nm_per_A,
                                              p.brush_drop_fraction, 0.0)
        return max(-limit, min(limit, voltage))

    def describe(self) -> dict[str, object]:
        return {"period_s": self.period_s, "speed_limit_mps": self.speed_limit, "run_up_m": self.run_up,
                "level_speed_mps": self.level_speed if math.isfinite(self.level_speed) else None}
