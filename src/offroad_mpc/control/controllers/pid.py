"""Speed PID control (thesis 2.2): one discrete PID, parametrised by discretisation and anti-windup.

The thesis's loops were continuous Simulink blocks, ``C(s) = Kp + Ki/s + Kd s`` (2-9). Here they
run at a fast inner rate (1 ms by default) with the derivative filtered as Simulink's PID block
does, ``Kd N s / (s + N)``, N = 100. The same class gives the thesis's discrete form (5-6) at any
period (trapezoidal integral, unfiltered backward-difference derivative) and an optional
anti-windup, off by default as in the thesis. The P speed loop by current (2.2.2) is this class
with ``ki = kd = 0`` driving the current-controlled converter.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from offroad_mpc.control.controllers.base import Controller, Measurement, Preview
from offroad_mpc.control.lti import discrete_pid_coefficients
from offroad_mpc.core.errors import InputError
from offroad_mpc.physics.plant import Converter

Integrator = Literal["forward_euler", "backward_euler", "trapezoidal"]
AntiWindup = Literal["none", "clamping", "back_calculation"]


__all__ = ["AntiWindup", "Integrator", "SpeedPID", "discrete_pid_coefficients"]


class SpeedPID(Controller):
    """PID on the motor-speed error ``e = w_ref - w`` [rad/s].

    Parameters
    ----------
    name
        Scheme name.
    converter
        Voltage source (output in V) or current-controlled source (output in A).
    kp, ki, kd
        Gains: V (or A) per rad/s, per rad, per rad/s^2.
    reference_rad_s
        Motor-speed reference [rad/s] (thesis: 5.3 rad/s at the wheel = 66.25 rad/s at the motor).
    period_s
        Controller sample time [s].
    output_limit
        Saturation of the output (the converter limit, used by the anti-windup) [V or A].
    derivative_filter
        Filter coefficient N [1/s]; ``None`` for the unfiltered backward difference of (5-6).
    integrator
        Discretisation of the integral term.
    anti_windup
        ``"none"`` (thesis), ``"clamping"`` (conditional integration) or ``"back_calculation"``.
    tracking_gain
        Back-calculation gain [1/s]; default ``ki / kp`` (i.e. 1/Ti), or 1/period when kp is 0.
    """

    def __init__(
        self,
        name: str,
        converter: Converter,
        kp: float,
        ki: float,
        kd: float,
        reference_rad_s: float,
        period_s: float = 1e-3,
        output_limit: float = 4.3,
        derivative_filter: float | None = 100.0,
        integrator: Integrator = "trapezoidal",
        anti_windup: AntiWindup = "none",
        tracking_gain: float | None = None,
    ) -> None:
        for label, value in (("kp", kp), ("ki", ki), ("kd", kd)):
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"{name}.{label} = {value!r} is invalid (allowed range >= 0)")
        if not (np.isfinite(period_s) and 0 < period_s <= 1.0):
            raise InputError(f"{name}.period_s = {period_s!r} is invalid (allowed range (0, 1] s)")
        if not (np.isfinite(output_limit) and output_limit > 0):
            raise InputError(f"{name}.output_limit = {output_limit!r} is invalid (allowed range > 0)")
        if derivative_filter is not None and not (np.isfinite(derivative_filter) and derivative_filter > 0):
            raise InputError(f"{name}.derivative_filter = {derivative_filter!r} is invalid (allowed range > 0, or none)")
        if integrator not in ("forward_euler", "backward_euler", "trapezoidal"):
            raise InputError(f"{name}.integrator = {integrator!r} is invalid: forward_euler, backward_euler or trapezoidal")
        if anti_windup not in ("none", "clamping", "back_calculation"):
            raise InputError(f"{name}.anti_windup = {anti_windup!r} is invalid: none, clamping or back_calculation")
        self.name = name
        self.manipulated_variable = converter
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.reference_rad_s = float(reference_rad_s)
        self.period_s = float(period_s)
        self.output_limit = float(output_limit)
        self.derivative_filter = None if derivative_filter is None else float(derivative_filter)
        self.integrator: Integrator = integrator
        self.anti_windup: AntiWindup = anti_windup
        if tracking_gain is None:
            tracking_gain = self.ki / self.kp if self.kp > 0 else 1.0 / self.period_s
        self.tracking_gain = float(tracking_gain)
        self.reset()

    def reset(self) -> None:
        self._integral = 0.0
        self._derivative = 0.0
        self._previous_error: float | None = None

    def update(self, error: float) -> float:
        """Advance one period with speed error ``error`` [rad/s]; return the limited output."""
        period = self.period_s
        previous = error if self._previous_error is None else self._previous_error
        if self.integrator == "trapezoidal":
            increment = self.ki * period * 0.5 * (error + previous)
        elif self.integrator == "forward_euler":
            increment = self.ki * period * previous
        else:
            increment = self.ki * period * error
        integral = self._integral + increment
        if self.derivative_filter is None:
            derivative = self.kd * (error - previous) / period
        else:
            n = self.derivative_filter
            derivative = (self._derivative + self.kd * n * (error - previous)) / (1.0 + n * period)
        raw = self.kp * error + integral + derivative
        limited = min(max(raw, -self.output_limit), self.output_limit)
        if self.anti_windup == "clamping" and raw != limited and (error > 0) == (raw > 0) and (error < 0) == (raw < 0):
            integral = self._integral  # hold the integrator while it would deepen the saturation
            raw = self.kp * error + integral + derivative
            limited = min(max(raw, -self.output_limit), self.output_limit)
        elif self.anti_windup == "back_calculation":
            integral += self.tracking_gain * period * (limited - raw)
        self._integral = integral
        self._derivative = derivative
        self._previous_error = error
        return limited

    def track(self, output: float, error: float) -> None:
        """Bumpless take-over: set the state so that the loop's output is ``output`` [V or A] at the
        speed error ``error`` [rad/s] (the integrator takes the difference, the derivative restarts)."""
        self._integral = float(output) - self.kp * float(error)
        self._derivative = 0.0
        self._previous_error = float(error)

    def step(self, measurement: Measurement, preview: Preview) -> float:
        return self.update(self.reference_rad_s - measurement.motor_speed_rad_s)

    def describe(self) -> dict[str, object]:
        return {
            "period_s": self.period_s,
            "kp": self.kp,
            "ki": self.ki,
            "kd": self.kd,
            "reference_motor_speed_rad_s": self.reference_rad_s,
            "output_limit": self.output_limit,
            "derivative_filter_N": self.derivative_filter,
            "integrator": self.integrator,
            "anti_windup": self.anti_windup,
        }

