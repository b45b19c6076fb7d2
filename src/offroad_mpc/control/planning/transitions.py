"""Exact transitions of the quasi-static robot over one position step (numba).

Over a step of length ``ds`` on one slope the armature current ``I`` is held (the quasi-static
motor: the inductance dropped, ``dI/dt = 0``). The load torque is then constant, so the shaft
acceleration is constant (damping taken at the step's starting speed: ``b`` is 1e-6 N m s/rad), the
squared speed changes linearly with distance, ``v_b^2 = v_a^2 + 2 a ds``, and the step takes
``dt = 2 ds / (v_a + v_b)`` exactly. The armature voltage ``V = (R I + K w) / (1 -+ beta)`` is
linear in time on each side of the zero of ``R I + K w``, so the electrical energy of the step
(and the energy drawn, its positive part) is exact too.

The admissible currents from a speed form one interval ``[I_lo, I_hi]`` (current limit, voltage
limit at both ends of the step, speed limit at the end, not stopping inside the step), found in
closed form (the voltage limit at the end of the step is a quadratic in the end speed).

On a slip ground a step is admissible only if the tangential force it needs of the driven wheel,
``F = F_static + m_v dv/dt`` (constant over a held-current step, monotone over a held-voltage one),
stays within ``traction``, the plan's share of the adhesion (``(1 - margin) mu_peak N_d``; inf on the
rigid ground): the held currents become an interval in closed form, a held voltage is checked at
both ends of its step. The wheel's own inertia and its slip are not modelled here (the rigid
model); the margin covers them.

All physics comes from :mod:`offroad_mpc.physics.laws`; the robot's constants are packed by
:func:`robot_constants`. The robot only moves forward here (``v >= 0``): rolling resistance and
the gearbox follow the sign rule with a forward direction.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from offroad_mpc.core.params import RobotParams
from offroad_mpc.physics import laws

(C_WEIGHT_RADIUS, C_ROLLING, C_EFFICIENCY, C_GEAR, C_RATIO, C_DAMPING, C_INERTIA, C_TORQUE_CONSTANT, C_RESISTANCE,
 C_BRUSH, C_VOLTAGE_LIMIT, C_CURRENT_LIMIT, C_MOTORS, C_WEIGHT, C_DRIVEN_WEIGHT, C_VEHICLE_MASS) = range(16)

TOLERANCE = 1e-9
"""Relative slack on the limits for values computed at them (a plan on the voltage limit)."""


def robot_constants(params: RobotParams) -> np.ndarray:
    """The robot's constants in the order the compiled functions read them."""
    p = params
    return np.array([
        p.wheel_radius_m * p.weight_N / p.motor_count, p.rolling_resistance, p.gearbox_efficiency, p.gear_ratio,
        p.gear_ratio / p.wheel_radius_m, p.damping_Nm_s_per_rad, p.effective_inertia_kg_m2, p.torque_constant_Nm_per_A,
        p.armature_resistance_ohm, p.brush_drop_fraction, p.voltage_limit_V, p.current_limit_A, float(p.motor_count),
        p.weight_N / p.motor_count, p.driven_weight_share * p.weight_N / p.motor_count,
        p.mass_factor * p.mass_kg / p.motor_count,
    ])


@njit(cache=True)
def load_torque(c: np.ndarray, slope_rad: float, rolling_resistance: float = np.nan) -> float:
    """Shaft load torque of forward motion on a slope (the sign rule) [N m]; ``rolling_resistance``:
    the ground's ``f`` (NaN: the robot's own)."""
    f = c[C_ROLLING] if np.isnan(rolling_resistance) else rolling_resistance
    wheel = laws.static_wheel_torque_Nm(c[C_WEIGHT_RADIUS], f, math.sin(slope_rad), math.cos(slope_rad), 1.0)
    return laws.shaft_load_torque_Nm(wheel, 1.0, c[C_EFFICIENCY], c[C_GEAR])


@njit(cache=True)
def static_force(c: np.ndarray, slope_rad: float, rolling_resistance: float = np.nan) -> float:
    """Grade and rolling resistance of forward motion on one driven wheel, ``F_static`` [N]."""
    f = c[C_ROLLING] if np.isnan(rolling_resistance) else rolling_resistance
    return laws.static_wheel_torque_Nm(c[C_WEIGHT], f, math.sin(slope_rad), math.cos(slope_rad), 1.0)


@njit(cache=True)
def traction(c: np.ndarray, slope_rad: float, peak_friction: float, margin: float) -> float:
    """The tangential force a step may ask of one driven wheel [N] (inf: no limit, the rigid ground)."""
    if not np.isfinite(peak_friction):
        return np.inf
    return laws.traction_limit_N(peak_friction, laws.normal_load_N(c[C_DRIVEN_WEIGHT], math.cos(slope_rad)), margin)


@njit(cache=True)
def contact_force(c: np.ndarray, load: float, static: float, w: float, current: float) -> float:
    """The tangential force the step needs at motor speed ``w`` and ``current`` [N]."""
    acceleration = laws.shaft_acceleration(current, w, load, c[C_TORQUE_CONSTANT], c[C_DAMPING], c[C_INERTIA])
    return laws.required_contact_force_N(static, c[C_VEHICLE_MASS], acceleration / c[C_RATIO])


(G_STATIC, G_GRIP, G_C1, G_C2, G_C3, G_NORMAL) = range(6)
"""Entries of a step's ground row (:func:`ground_row`)."""


def ground_row(static: float, grip: float, curve: tuple[float, float, float] | None, normal_N: float) -> np.ndarray:
    """A step's ground as the compiled functions read it: static force, traction, Burckhardt's
    ``c1, c2, c3`` (NaN: the rigid ground, no slip) and the normal load of a driven wheel."""
    c1, c2, c3 = curve if curve is not None else (np.nan, np.nan, np.nan)
    return np.array([static, grip, c1, c2, c3, normal_N])


@njit(cache=True)
def slip_speed_factor(step: np.ndarray, force: float) -> float:
    """``v_w / v`` of the wheel at the quasi-static slip that transmits ``force`` (1 on the rigid
    ground): the slip on the rising branch of the curve where ``mu(s) N_d = |F|`` (bisection), then
    ``v_w = v / (1 - s)`` driving, ``v (1 + s)`` braking (the inverse of :func:`laws.slip_ratio`)."""
    if np.isnan(step[G_C1]) or force == 0.0:
        return 1.0
    c1, c2, c3 = step[G_C1], step[G_C2], step[G_C3]
    target = abs(force) / step[G_NORMAL]
    s_peak, mu_peak = laws.burckhardt_peak(c1, c2, c3)
    low, high = 0.0, s_peak
    if target < mu_peak:
        for _ in range(50):
            middle = 0.5 * (low + high)
            if laws.burckhardt_friction(middle, c1, c2, c3) < target:
                low = middle
            else:
                high = middle
    s = 0.5 * (low + high)
    return laws.wheel_speed_over_vehicle_speed(s if force > 0.0 else -s)


@njit(cache=True)
def current_for_force(c, load, static, w_a, force):
    """The held current whose step needs the tangential force ``force`` [A]."""
    acceleration = c[C_RATIO] * (force - static) / c[C_VEHICLE_MASS]
    return laws.quasi_static_current_A(load, w_a, acceleration, c[C_TORQUE_CONSTANT], c[C_DAMPING], c[C_INERTIA])


@njit(cache=True)
def _end_speed_squared(c, load, ds, w_a, current):
    """Squared motor speed at the end of the step with ``current`` held [rad^2/s^2]."""
    acceleration = laws.shaft_acceleration(current, w_a, load, c[C_TORQUE_CONSTANT], c[C_DAMPING], c[C_INERTIA])
    return w_a * w_a + 2.0 * ds * c[C_RATIO] * acceleration


@njit(cache=True)
def current_for_end_speed(c, load, ds, w_a, w_b):
    """The held current that ends the step at motor speed ``w_b`` [A]."""
    acceleration = (w_b * w_b - w_a * w_a) / (2.0 * ds * c[C_RATIO])
    return laws.quasi_static_current_A(load, w_a, acceleration, c[C_TORQUE_CONSTANT], c[C_DAMPING], c[C_INERTIA])


@njit(cache=True)
def _current_for_end_voltage(c, load, ds, w_a, net_end):
    """The held current whose end-of-step net armature voltage ``R I + K w_b`` is ``net_end``, or NaN
    when no forward end speed gives it. Substituting ``I = (net_end - K w_b) / R`` into the end
    speed gives ``w_b^2 + B w_b - C = 0``."""
    k, r = c[C_TORQUE_CONSTANT], c[C_RESISTANCE]
    g = 2.0 * ds * c[C_RATIO] / c[C_INERTIA]
    b_coefficient = g * k * k / r
    c_coefficient = w_a * w_a + g * (k * net_end / r - c[C_DAMPING] * w_a - load)
    if c_coefficient < 0.0:
        return np.nan
    w_b = 0.5 * (-b_coefficient + math.sqrt(b_coefficient * b_coefficient + 4.0 * c_coefficient))
    return (net_end - k * w_b) / r


@njit(cache=True)
def _upper_current(c, load, ds, w_a, w_max, positive):
    """Largest admissible current on one side of zero (``positive``: I >= 0, else I < 0), or NaN."""
    k, r, limit = c[C_TORQUE_CONSTANT], c[C_RESISTANCE], c[C_VOLTAGE_LIMIT]
    sign = 1.0 if positive else -1.0
    net_max = laws.net_armature_voltage_V(limit, sign, c[C_BRUSH], 0.0)  # V (1 -+ beta) at +V_limit
    upper = c[C_CURRENT_LIMIT]
    upper = min(upper, (net_max - k * w_a) / r)  # voltage limit at the start
    at_end = _current_for_end_voltage(c, load, ds, w_a, net_max)
    if np.isnan(at_end):
        return np.nan  # even stopping at the end of the step needs more than the voltage limit
    upper = min(upper, at_end)
    upper = min(upper, current_for_end_speed(c, load, ds, w_a, w_max))  # speed limit at the end
    if positive:
        return upper if upper >= 0.0 else np.nan
    return min(upper, -1e-12)


@njit(cache=True)
def _lower_current(c, load, ds, w_a, positive):
    """Smallest admissible current on one side of zero, or NaN."""
    k, r, limit = c[C_TORQUE_CONSTANT], c[C_RESISTANCE], c[C_VOLTAGE_LIMIT]
    sign = 1.0 if positive else -1.0
    net_min = laws.net_armature_voltage_V(-limit, sign, c[C_BRUSH], 0.0)  # -V (1 +- beta) at -V_limit
    lower = -c[C_CURRENT_LIMIT]
    lower = max(lower, (net_min - k * w_a) / r)
    at_end = _current_for_end_voltage(c, load, ds, w_a, net_min)
    if not np.isnan(at_end):
        lower = max(lower, at_end)
    # the robot must reach the end of the step (it may arrive at rest only if it started moving)
    stop = current_for_end_speed(c, load, ds, w_a, 0.0)
    lower = max(lower, stop * (1.0 + 1e-12) + 1e-12 if w_a <= 0.0 else stop)
    if positive:
        return max(lower, 0.0)
    return lower if lower < 0.0 else np.nan


@njit(cache=True)
def current_bounds(c: np.ndarray, load: float, ds: float, v_a: float, v_max: float, static: float = 0.0,
                   grip: float = np.inf) -> tuple:
    """``(I_lo, I_hi)``: the admissible held currents from ground speed ``v_a`` over ``ds`` with the
    end speed at most ``v_max`` and the tangential force within ``grip`` (:func:`traction`; ``static``:
    :func:`static_force`) [A]; NaN, NaN when none is admissible."""
    w_a = c[C_RATIO] * v_a
    w_max = c[C_RATIO] * v_max
    upper = _upper_current(c, load, ds, w_a, w_max, True)
    if np.isnan(upper):
        upper = _upper_current(c, load, ds, w_a, w_max, False)
    lower = _lower_current(c, load, ds, w_a, False)
    if np.isnan(lower):
        lower = _lower_current(c, load, ds, w_a, True)
    if np.isnan(upper) or np.isnan(lower) or lower > upper:
        return np.nan, np.nan
    if np.isfinite(grip):
        w_a = c[C_RATIO] * v_a
        lower = max(lower, current_for_force(c, load, static, w_a, -grip))
        upper = min(upper, current_for_force(c, load, static, w_a, grip))
        if lower > upper:
            return np.nan, np.nan
    return lower, upper


@njit(cache=True)
def transition_at_voltage(c: np.ndarray, load: float, ds: float, v_a: float, voltage: float, v_max: float,
                          static: float = 0.0, grip: float = np.inf, factor: float = 1.0) -> tuple:
    """One step with the converter ``voltage`` held (the current follows the back-emf):
    ``(v_b, dt, energy, drawn, mean_current)``, ``v_b`` NaN where inadmissible.

    With the quasi-static armature the shaft obeys ``dw/dt = a0 - w / tau``: ``w(t)`` is an
    exponential and the distance its integral; the step's time solves ``x(dt) = ds`` (Newton, the
    distance is monotone while the robot moves forward). Only steps over which the current keeps
    its sign are taken (the brush drop's sign then holds); the current limit is checked at both
    ends (the current is monotone over the step), the speed limit at the end, the tangential force
    against ``grip`` at both ends (it is linear in the speed over the step). ``factor``: the wheel's
    speed over the vehicle's (quasi-static slip, :func:`slip_speed_factor`): the back-emf is that of
    the wheel's speed, the slip loss is in the energy.
    """
    nan = (np.nan, np.nan, np.nan, np.nan, np.nan)
    ratio, k, r = c[C_RATIO], c[C_TORQUE_CONSTANT], c[C_RESISTANCE]
    w_a = ratio * v_a
    kf = k * factor  # the back-emf of the slipping wheel's speed
    sign = 1.0
    net = laws.net_armature_voltage_V(voltage, sign, c[C_BRUSH], 0.0)
    if (net - kf * w_a) / r <= 0.0:
        sign = -1.0
        net = laws.net_armature_voltage_V(voltage, sign, c[C_BRUSH], 0.0)
        if (net - kf * w_a) / r >= 0.0:
            return nan  # inside the brush drop's dead band: no current of either sign
    a1 = (k * kf / r + c[C_DAMPING]) / c[C_INERTIA]
    a0 = (k * net / r - load) / c[C_INERTIA]
    w_inf = a0 / a1
    tau = 1.0 / a1
    target = ratio * ds  # the shaft angle to turn [rad]
    # time at which the shaft would stop (if it decelerates towards a negative speed)
    t_stop = np.inf
    if w_inf < 0.0:
        if w_a <= 0.0:
            return nan
        t_stop = tau * math.log((w_a - w_inf) / (-w_inf))
        reach = w_inf * t_stop + (w_a - w_inf) * tau * (1.0 - math.exp(-t_stop / tau))
        if reach < target:
            return nan
    elif w_a <= 0.0 and w_inf <= 0.0:
        return nan
    # Newton on angle(t) = target from the constant-speed estimate, kept inside [0, t_stop]
    t = target / max(w_a, 0.5 * (w_a + max(w_inf, 0.0)), 1e-9)
    if t > t_stop:
        t = 0.5 * t_stop
    for _ in range(60):
        e = math.exp(-t / tau)
        angle = w_inf * t + (w_a - w_inf) * tau * (1.0 - e)
        speed = w_inf + (w_a - w_inf) * e
        if speed <= 0.0:
            t *= 0.5
            continue
        step = (angle - target) / speed
        t_next = t - step
        if t_next <= 0.0:
            t_next = 0.5 * t
        if t_next >= t_stop:
            t_next = 0.5 * (t + t_stop)
        if abs(t_next - t) <= 1e-14 * max(t, 1e-12):
            t = t_next
            break
        t = t_next
    w_b = w_inf + (w_a - w_inf) * math.exp(-t / tau)
    if w_b < 0.0:
        return nan
    current_a = (net - kf * w_a) / r
    current_b = (net - kf * w_b) / r
    if current_a * current_b <= 0.0 or max(abs(current_a), abs(current_b)) > c[C_CURRENT_LIMIT] * (1 + TOLERANCE):
        return nan
    v_b = w_b / ratio
    if v_b > v_max * (1 + TOLERANCE):
        return nan
    if np.isfinite(grip):
        limit = grip * (1 + TOLERANCE)
        if abs(contact_force(c, load, static, w_a, current_a)) > limit or abs(contact_force(c, load, static, w_b, current_b)) > limit:
            return nan
    charge = (net * t - kf * target) / r  # the integral of the current [C]
    energy = c[C_MOTORS] * laws.electrical_power_W(voltage, charge)
    drawn = energy if energy > 0.0 else 0.0
    return v_b, t, energy, drawn, charge / t


@njit(cache=True)
def transition(c: np.ndarray, load: float, ds: float, v_a: float, current: float, factor: float = 1.0) -> tuple:
    """One step with ``current`` held: ``(v_b, dt, energy, drawn, voltage_start, voltage_end)``
    (energies of all motors [J]); ``v_b`` is NaN if the robot does not reach the end of the step.
    ``factor``: the wheel's speed over the vehicle's (:func:`slip_speed_factor`; constant over the
    step, the force being constant): the back-emf follows the wheel, so the slip loss is in the energy."""
    ratio = c[C_RATIO]
    w_a = ratio * v_a
    squared = _end_speed_squared(c, load, ds, w_a, current)
    if squared < 0.0:
        if squared < -1e-9 * (w_a * w_a + 1.0):
            return np.nan, np.nan, np.nan, np.nan, np.nan, np.nan
        squared = 0.0  # braked to rest at the end of the step, up to rounding
    w_b = math.sqrt(squared)
    v_b = w_b / ratio
    if v_a + v_b <= 0.0:
        return np.nan, np.nan, np.nan, np.nan, np.nan, np.nan
    dt = 2.0 * ds / (v_a + v_b)
    k, r, beta = c[C_TORQUE_CONSTANT], c[C_RESISTANCE], c[C_BRUSH]
    net_a = laws.armature_voltage_drop(current, 0.0, w_a * factor, r, 0.0, k)
    net_b = laws.armature_voltage_drop(current, 0.0, w_b * factor, r, 0.0, k)
    voltage_a = laws.applied_voltage_V(net_a, current, beta, 0.0)
    voltage_b = laws.applied_voltage_V(net_b, current, beta, 0.0)
    motors = c[C_MOTORS]
    if net_a * net_b >= 0.0:
        energy = motors * 0.5 * (laws.electrical_power_W(voltage_a, current) + laws.electrical_power_W(voltage_b, current)) * dt
        drawn = energy if energy > 0.0 else 0.0
    else:  # the voltage passes through zero (and the brush factor switches) inside the step
        share = net_a / (net_a - net_b)
        first = motors * 0.5 * laws.electrical_power_W(voltage_a, current) * share * dt
        second = motors * 0.5 * laws.electrical_power_W(voltage_b, current) * (1.0 - share) * dt
        energy = first + second
        drawn = (first if first > 0.0 else 0.0) + (second if second > 0.0 else 0.0)
    return v_b, dt, energy, drawn, voltage_a, voltage_b
