"""Online estimation of the robot's load: mass and rolling resistance by recursive least squares.

The shaft equation of the plant (the identification's stage 2, now with the mass unknown)::

    K I - b w - J dw/dt = m [Theta r^2 / (n i^2) dw/dt + g r gamma sin(alpha) / (n i)]
                          + (m f) [g r gamma cos(alpha) sgn(v) / (n i)]

is linear in ``theta = (m, m f)`` (``gamma``: the gearbox factor of the load law, 1/eta when the
motor drives the wheel, eta when the wheel drives the motor, taken by the sign the current model
gives). ``K``, ``b``, ``J``, ``r``, ``eta`` are the nominal ones: their errors are lumped into the
estimate. The derivative comes from a state-variable filter: every signal is passed through the
same first-order low-pass ``F(s) = 1 / (tau s + 1)`` and the speed also through ``s F(s)``, both
discretised by the bilinear (Tustin) rule, under which the second is exactly the discrete
derivative of the first; the regression then holds between filtered signals.

Recursive least squares with exponential forgetting, started from the nominal robot with the prior
covariance of the stated parameter spread (a Bayesian start: with no excitation the estimate stays
the prior). Samples are used only while the robot moves (``|v|`` above a threshold) on a stretch of
constant mapped slope (the map's slope is least certain at an edge). The filter's time constant,
1 s by default, is long because the encoder's quantisation makes the derivative noisy, and noise
in a regressor biases least squares towards zero (errors in variables): with 1200 counts per
wheel turn, at 0.1 m/s, a 0.2 s filter gave the mass 50 % low, a 1 s one within 2 %.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offroad_mpc.core.params import RobotParams
from offroad_mpc.physics import laws


@dataclass(frozen=True)
class LoadEstimate:
    """The estimate and its standard deviations."""

    mass_kg: float
    rolling_load_kg: float  # m f
    mass_std_kg: float
    rolling_load_std_kg: float
    samples: int

    @property
    def rolling_resistance(self) -> float:
        return self.rolling_load_kg / self.mass_kg

    def robot(self, nominal: RobotParams, sigmas: float = 0.0) -> RobotParams:
        """The nominal robot with the estimated mass and rolling resistance, ``sigmas`` standard
        deviations to the heavy side (``sigmas`` > 0: a pessimistic robot for climbs and drops)."""
        mass = max(0.2 * nominal.mass_kg, self.mass_kg + sigmas * self.mass_std_kg)
        rolling = max(0.0, self.rolling_load_kg + sigmas * self.rolling_load_std_kg)
        return nominal.replace(mass_kg=mass, rolling_resistance=min(0.99, rolling / mass))


class LoadEstimator:
    """Recursive least squares of ``(m, m f)`` from measured current, encoder speed and mapped slope.

    Parameters
    ----------
    nominal
        The robot the controllers were designed for (the prior's mean and the known constants).
    mass_std, rolling_std
        Relative standard deviations of the prior on ``m`` and ``f``.
    period_s
        Sample time of :meth:`update` [s].
    current_noise_A
        Standard deviation of the current measurement [A] (the regression's noise, with a floor).
    forgetting
        Forgetting factor per sample (1: none).
    filter_s
        Time constant ``tau`` of the state-variable filter [s].
    """

    def __init__(self, nominal: RobotParams, mass_std: float, rolling_std: float, period_s: float,
                 current_noise_A: float = 0.02, forgetting: float = 0.9995, filter_s: float = 1.0,
                 min_speed_mps: float = 0.1) -> None:
        self.nominal = nominal
        self.period_s = float(period_s)
        self.forgetting = float(forgetting)
        self.filter_s = float(filter_s)
        self.min_speed = float(min_speed_mps)
        p = nominal
        m, mf = p.mass_kg, p.mass_kg * p.rolling_resistance
        self.prior = np.array([m, mf])
        # m f: relative variances of a product of independent factors add (to first order)
        self.prior_covariance = np.diag([(mass_std * m) ** 2, (math.hypot(mass_std, rolling_std) * mf) ** 2])
        # noise of the filtered torque: K sigma_I through the low-pass (variance ratio dt / (2 tau)),
        # plus a floor for what the model does not capture (the nominal K, r, eta, the map's slope)
        filtered = p.torque_constant_Nm_per_A * current_noise_A * math.sqrt(self.period_s / (2 * self.filter_s))
        self.noise_floor = filtered ** 2 + (1e-4) ** 2
        self.level_load_Nm = laws.shaft_load_torque_Nm(
            laws.static_wheel_torque_Nm(p.weight_N * p.wheel_radius_m / p.motor_count, p.rolling_resistance, 0.0, 1.0,
                                        1.0), 1.0, p.gearbox_efficiency, p.gear_ratio)
        self.reset()

    def reset(self) -> None:
        self.theta = self.prior.copy()
        self.covariance = self.prior_covariance.copy()
        self._filtered: np.ndarray | None = None
        # until the innovations say otherwise, the regression is taken to be as uncertain as a
        # quarter of the nominal robot's level-road load (a cautious start)
        self.noise_variance = max(self.noise_floor, (0.25 * self.level_load_Nm) ** 2)
        self.samples = 0

    def estimate(self) -> LoadEstimate:
        std = np.sqrt(np.diag(self.covariance))
        return LoadEstimate(float(self.theta[0]), float(self.theta[1]), float(std[0]), float(std[1]), self.samples)

    def update(self, motor_speed_rad_s: float, current_A: float, slope_rad: float, steady_slope: bool) -> None:
        """One sample: measured motor speed and current, the mapped slope under the robot and
        whether it is constant over the filter's memory."""
        p = self.nominal
        gear, radius, n = p.gear_ratio, p.wheel_radius_m, p.motor_count
        ground_speed = motor_speed_rad_s * radius / gear
        direction = laws.regularised_sign(ground_speed, p.rolling_speed_band_mps)
        # the load's wheel torque per unit mass, and the gearbox factor by the model's power flow
        per_mass = p.gravity_mps2 * radius / n
        wheel = laws.static_wheel_torque_Nm(self.theta[0] * per_mass, self.theta[1] / max(self.theta[0], 1e-9),
                                            math.sin(slope_rad), math.cos(slope_rad), direction)
        gamma = laws.gearbox_factor(wheel, direction, p.gearbox_efficiency)
        raw = np.array([
            p.torque_constant_Nm_per_A * current_A - p.damping_Nm_s_per_rad * motor_speed_rad_s,  # y without J dw/dt
            motor_speed_rad_s,
            per_mass * gamma * math.sin(slope_rad) / gear,
            per_mass * gamma * math.cos(slope_rad) * direction / gear,
        ])
        if self._filtered is None:  # the filters start at rest with the first sample
            self._filtered, self._raw, self._acceleration = raw.copy(), raw.copy(), 0.0
            return
        dt, tau = self.period_s, self.filter_s
        pole = (2 * tau - dt) / (2 * tau + dt)
        self._filtered = pole * self._filtered + dt / (2 * tau + dt) * (raw + self._raw)
        self._acceleration = pole * self._acceleration + 2.0 / (2 * tau + dt) * (raw[1] - self._raw[1])
        self._raw = raw
        y_f, _, grade_f, rolling_f = self._filtered
        acceleration = self._acceleration
        if abs(ground_speed) < self.min_speed or not steady_slope:
            return
        inertia_per_mass = p.mass_factor * radius**2 / (n * gear**2)
        y = y_f - p.motor_inertia_kg_m2 * acceleration
        phi = np.array([inertia_per_mass * acceleration + grade_f, rolling_f])
        P = self.covariance
        innovation = y - phi @ self.theta
        # the regression's noise, learnt from the innovations (an honest deviation: what the model
        # does not explain counts as noise), never below the sensor's
        self.noise_variance = max(self.noise_floor, 0.99 * self.noise_variance + 0.01 * (innovation ** 2 - phi @ P @ phi))
        gain_denominator = self.forgetting * self.noise_variance + phi @ P @ phi
        gain = P @ phi / gain_denominator
        self.theta = self.theta + gain * innovation
        self.covariance = (P - np.outer(gain, phi @ P)) / self.forgetting
        self.samples += 1
