"""The robot's physics laws, each in exactly one place.

Every consumer calls these: the plant's integration kernel, the preview MPC's load model, the
spatial planner (economic MPC and optimum), the metrics and the parameter identification. An
approximation is the same law with a parameter, never a second copy:

* the **sign rule** (rolling resistance and gearbox efficiency switching at zero speed, the brush
  drop switching at zero current) is :func:`regularised_sign` with a band of zero;
* the **quasi-static motor** (the current follows the torque at once) is the armature balance
  :func:`armature_voltage_drop` with the current rate zero.

All functions are numba-compiled scalar functions in SI units, callable from Python and from
other compiled code; :func:`shaft_load_torques` is the array form of the load law.

Laws (thesis numbers; corrections to the thesis noted, see docs/model.md)::

    s(v)   = clip(v / band, -1, 1)                          regularised sign (band 0: sign, s(0) = +1)
    F_roll = f W cos(alpha) s(v)                            rolling resistance, opposing motion
    F_grade = W sin(alpha)                                  grade force
    N      = W cos(alpha)                                   normal load
    T_w    = r (F_roll + F_grade)                           wheel torque to hold speed (2-6, static)
    g      = 1/eta if power flows motor -> wheel, eta if wheel -> motor (sign of T_w w), blended
             linearly in s(v) inside the band                gearbox factor by power flow
    T_mech = T_w g / i                                      load torque on the motor shaft
    V_brush = beta |V| s_I(I)                               brush drop (from 2-42)
    L dI/dt = V - V_brush - R I - K w                       armature (2-1)
    J dw/dt = K I - b w - T_mech                            shaft (2-2, vehicle inertia folded into J)
    P      = V I                                            electrical input power

Wheel-ground contact with slip (issue 16; the ``rigid`` ground keeps the laws above)::

    s      = (v_w - v) / max(|v_w|, |v|, v_eps)              slip, regular at standstill and reversing
    mu(s)  = sign(s) [c1 (1 - exp(-c2 |s|)) - c3 |s|], |s| clipped at 1     Burckhardt (1993), odd
    N_d    = share W cos(alpha)                              normal load on the driven wheel(s)
    F      = mu(s) N_d                                       tangential (tractive or braking) force
    T_c    = (r / i) [g F_static + (F - F_static)]           shaft torque of the contact force: the
             gearbox factor on the static share (the rigid plant's rule), the dynamic share loss-free
    P_slip = F (v_w - v)                                     slip loss (never negative)
    F_req  = F_static + m_v dv/dt                            force a no-slip motion needs (planners:
             |F_req| <= (1 - margin) mu_peak N_d)
"""

from __future__ import annotations

import math
import types

import numpy as np
from numba import njit, vectorize


@njit(cache=True)
def regularised_sign(value: float, band: float) -> float:
    """``clip(value / band, -1, 1)``; with ``band <= 0`` the sign rule, taking ``sign(0) = +1``.

    Parameters
    ----------
    value
        The signed quantity (speed in m/s, current in A).
    band
        Width over which the sign changes linearly (same unit as ``value``); 0 for a hard switch.
    """
    if band <= 0.0:
        return 1.0 if value >= 0.0 else -1.0
    s = value / band
    if s > 1.0:
        return 1.0
    if s < -1.0:
        return -1.0
    return s


@njit(cache=True)
def normal_load_N(weight_N: float, cos_slope: float) -> float:
    """Load normal to the road, ``W cos(alpha)`` [N], for the weight ``W`` it is computed for."""
    return weight_N * cos_slope


@njit(cache=True)
def grade_force_N(weight_N: float, sin_slope: float) -> float:
    """Component of the weight along the road, ``W sin(alpha)`` [N], positive uphill."""
    return weight_N * sin_slope


@njit(cache=True)
def rolling_resistance_force_N(weight_N: float, rolling_resistance: float, cos_slope: float, direction: float) -> float:
    """Rolling resistance ``f W cos(alpha) s(v)`` [N]; ``direction`` is ``s(v)`` of :func:`regularised_sign`."""
    return rolling_resistance * weight_N * cos_slope * direction


@njit(cache=True)
def static_wheel_torque_Nm(
    weight_radius_Nm: float, rolling_resistance: float, sin_slope: float, cos_slope: float, direction: float
) -> float:
    """Wheel torque that holds the speed on a slope, ``r W (f cos(alpha) s(v) + sin(alpha))`` [N m].

    Parameters
    ----------
    weight_radius_Nm
        ``r W`` for the wheel it is computed for (per motor: ``r m g / n``) [N m].
    rolling_resistance
        Coefficient f.
    sin_slope, cos_slope
        Of the slope angle alpha (positive uphill).
    direction
        ``s(v)``: +1 moving forward, -1 backward, in between inside the speed band.
    """
    return weight_radius_Nm * (rolling_resistance * cos_slope * direction + sin_slope)


@njit(cache=True)
def gearbox_factor(wheel_torque_Nm: float, direction: float, efficiency: float) -> float:
    """Shaft-torque factor ``g`` of the gearbox by the direction of power flow.

    ``g = 1/eta`` when the motor drives the wheel (``T_w w > 0``), ``eta`` when the wheel drives the
    motor, linear in ``direction`` (``s(v)``) in between, so the loss is never negative and the
    torque has no jump at standstill. A factor 1/eta in both directions (the thesis's form) would
    create energy downhill.
    """
    flow = direction if wheel_torque_Nm >= 0.0 else -direction
    if flow >= 0.0:
        return 1.0 + (1.0 / efficiency - 1.0) * flow
    return 1.0 + (1.0 - efficiency) * flow


@njit(cache=True)
def shaft_load_torque_Nm(wheel_torque_Nm: float, direction: float, efficiency: float, gear_ratio: float) -> float:
    """Load torque on the motor shaft, ``T_mech = T_w g / i`` [N m]."""
    return wheel_torque_Nm * gearbox_factor(wheel_torque_Nm, direction, efficiency) * (1.0 / gear_ratio)


@njit(cache=True)
def gearbox_loss_W(wheel_torque_Nm: float, wheel_speed_rad_s: float, factor: float) -> float:
    """Power lost in the gearbox, ``T_w w_wheel (g - 1)`` [W] (never negative)."""
    return wheel_torque_Nm * wheel_speed_rad_s * (factor - 1.0)


@njit(cache=True)
def shaft_load_torques(
    slopes_rad: np.ndarray, motor_speeds_rad_s: np.ndarray, weight_radius_Nm: float, rolling_resistance: float,
    gear_ratio: float, efficiency: float, out: np.ndarray,
) -> None:
    """:func:`shaft_load_torque_Nm` with the sign rule (band 0) along arrays of slopes and speeds."""
    previous = np.nan
    cosine, sine = 1.0, 0.0
    for k in range(slopes_rad.shape[0]):
        if slopes_rad[k] != previous:  # along a plan the slope is piecewise constant: few evaluations
            previous = slopes_rad[k]
            cosine, sine = math.cos(previous), math.sin(previous)
        direction = regularised_sign(motor_speeds_rad_s[k], 0.0)
        wheel = static_wheel_torque_Nm(weight_radius_Nm, rolling_resistance, sine, cosine, direction)
        out[k] = shaft_load_torque_Nm(wheel, direction, efficiency, gear_ratio)


@njit(cache=True)
def slip_ratio(wheel_speed_mps: float, vehicle_speed_mps: float, band_mps: float) -> float:
    """Longitudinal slip ``s = (v_w - v) / max(|v_w|, |v|, v_eps)`` [-].

    ``v_w`` is the wheel's circumferential speed (``r w / i``), ``v`` the vehicle's. Positive when
    the wheel drives (spins faster than the vehicle moves), negative when it brakes; 1 is a wheel
    spinning on a vehicle at rest, -1 a locked wheel on a moving vehicle; between 1 and 2 in
    magnitude when wheel and vehicle move in opposite directions. The denominator is the larger of
    the two speeds (the driving-slip and braking-slip definitions of SAE J670 in one formula), kept
    above ``band_mps`` so that it stays regular at standstill and through reversal: below that speed
    the slip is the slip velocity over ``band_mps``.
    """
    denominator = max(abs(wheel_speed_mps), abs(vehicle_speed_mps), band_mps)
    return (wheel_speed_mps - vehicle_speed_mps) / denominator


@njit(cache=True)
def wheel_speed_over_vehicle_speed(slip: float) -> float:
    """``v_w / v`` at a slip of :func:`slip_ratio` above the band: ``1 / (1 - s)`` driving (``s >= 0``,
    denominator ``|v_w|``), ``1 + s`` braking (denominator ``|v|``) [-]."""
    return 1.0 / (1.0 - slip) if slip >= 0.0 else 1.0 + slip


@njit(cache=True)
def slip_ratio_gradient(wheel_speed_mps: float, vehicle_speed_mps: float, band_mps: float) -> tuple:
    """``(ds/dv_w, ds/dv)`` of :func:`slip_ratio` [s/m] (one-sided where the denominator switches)."""
    aw, av = abs(wheel_speed_mps), abs(vehicle_speed_mps)
    if aw >= av and aw >= band_mps:  # denominator |v_w|
        d = aw
        sign_w = 1.0 if wheel_speed_mps >= 0.0 else -1.0
        return vehicle_speed_mps * sign_w / (d * d), -1.0 / d
    if av >= band_mps:  # denominator |v|
        d = av
        sign_v = 1.0 if vehicle_speed_mps >= 0.0 else -1.0
        return 1.0 / d, -wheel_speed_mps * sign_v / (d * d)
    return 1.0 / band_mps, -1.0 / band_mps


@njit(cache=True)
def burckhardt_friction_with_slope(slip: float, c1: float, c2: float, c3: float) -> tuple:
    """``(mu(s), d mu / d s)`` of Burckhardt's curve: the friction coefficient, odd in ``s``, and
    its slope, even in ``s`` (one exponential for both).

    ``mu = sign(s) [c1 (1 - exp(-c2 |s|)) - c3 |s|]`` for ``|s| <= 1`` (Burckhardt, *Fahrwerktechnik:
    Radschlupf-Regelsysteme*, Vogel 1993; Kiencke & Nielsen, *Automotive Control Systems*, 2005);
    beyond full slip (wheel and vehicle in opposite directions) the sliding value ``mu(1)``, slope 0.
    """
    magnitude = abs(slip)
    if magnitude > 1.0:
        decay = math.exp(-c2)
        value = c1 * (1.0 - decay) - c3
        slope = 0.0
    else:
        decay = math.exp(-c2 * magnitude)
        value = c1 * (1.0 - decay) - c3 * magnitude
        slope = c1 * c2 * decay - c3
    return (value if slip >= 0.0 else -value), slope


@njit(cache=True)
def burckhardt_friction(slip: float, c1: float, c2: float, c3: float) -> float:
    """Friction coefficient ``mu(s)`` of Burckhardt's curve (:func:`burckhardt_friction_with_slope`)."""
    return burckhardt_friction_with_slope(slip, c1, c2, c3)[0]


@njit(cache=True)
def burckhardt_friction_slope(slip: float, c1: float, c2: float, c3: float) -> float:
    """``d mu / d s`` of :func:`burckhardt_friction` (even in ``s``; 0 beyond full slip) [-]."""
    return burckhardt_friction_with_slope(slip, c1, c2, c3)[1]


@njit(cache=True)
def burckhardt_peak(c1: float, c2: float, c3: float) -> tuple:
    """``(s_peak, mu_peak)`` of Burckhardt's curve on ``0 < s <= 1``: the zero of the slope,
    ``s = ln(c1 c2 / c3) / c2``, or full slip where the curve still rises there."""
    if c3 <= 0.0 or c1 * c2 * math.exp(-c2) >= c3:
        return 1.0, burckhardt_friction(1.0, c1, c2, c3)
    s = math.log(c1 * c2 / c3) / c2
    return s, burckhardt_friction(s, c1, c2, c3)


@njit(cache=True)
def tangential_force_N(friction: float, normal_load_N: float) -> float:
    """Tangential force of the contact, ``F = mu N_d`` [N] (positive: drives the vehicle forward)."""
    return friction * normal_load_N


@njit(cache=True)
def contact_shaft_torque_Nm(contact_force_N: float, static_force_N: float, factor: float, radius_over_ratio: float) -> float:
    """Torque the contact force puts on the motor shaft, ``(r / i) [g F_static + (F - F_static)]`` [N m].

    The gearbox factor ``g`` (:func:`gearbox_factor`, by the power flow of the static wheel torque)
    applies to the static share of the force (grade and rolling resistance at the vehicle's state),
    as in the rigid plant, whose inertial torque passes the gearbox loss-free; with ``F`` equal to
    the static force plus the vehicle's inertial force this is the rigid plant's load torque with
    the vehicle inertia folded into ``J_eff``: the no-slip limit.
    """
    return radius_over_ratio * (factor * static_force_N + (contact_force_N - static_force_N))


@njit(cache=True)
def required_contact_force_N(static_force_N: float, vehicle_mass_kg: float, acceleration_mps2: float) -> float:
    """Tangential force a driven wheel must transmit for the vehicle's motion without slip,
    ``F = F_static + m_v dv/dt`` [N]: grade and rolling resistance (``F_static``) and the vehicle's
    inertial force (``m_v``: its mass per driven wheel, the wheel's own inertia excluded)."""
    return static_force_N + vehicle_mass_kg * acceleration_mps2


@njit(cache=True)
def traction_limit_N(peak_friction: float, normal_load_N: float, margin: float) -> float:
    """The tangential force a plan may ask of the contact, ``(1 - margin) mu_peak N_d`` [N]."""
    return (1.0 - margin) * tangential_force_N(peak_friction, normal_load_N)


@njit(cache=True)
def adhesion_gradeability_rad(peak_friction: float, driven_share: float, rolling_resistance: float) -> float:
    """Steepest slope the contact holds a steady climb on, ``atan(mu_peak share - f)`` [rad]: from
    ``mu_peak share W cos(a) = W (sin(a) + f cos(a))``."""
    return math.atan(peak_friction * driven_share - rolling_resistance)


@njit(cache=True)
def slip_loss_W(contact_force_N: float, wheel_speed_mps: float, vehicle_speed_mps: float) -> float:
    """Power dissipated in the contact by slip, ``F (v_w - v)`` [W] (never negative: ``mu`` is odd)."""
    return contact_force_N * (wheel_speed_mps - vehicle_speed_mps)


@njit(cache=True)
def brush_drop_V(voltage_V: float, current_A: float, fraction: float, current_band_A: float) -> float:
    """Brush drop ``beta |V_a| s_I(I)`` [V], opposing the current."""
    return fraction * abs(voltage_V) * regularised_sign(current_A, current_band_A)


@njit(cache=True)
def net_armature_voltage_V(voltage_V: float, current_A: float, fraction: float, current_band_A: float) -> float:
    """Voltage across the armature after the brushes, ``V_a - V_brush`` [V]."""
    return voltage_V - brush_drop_V(voltage_V, current_A, fraction, current_band_A)


@njit(cache=True)
def applied_voltage_V(net_voltage_V: float, current_A: float, fraction: float, current_band_A: float) -> float:
    """Inverse of :func:`net_armature_voltage_V`: the converter voltage that leaves ``net_voltage_V``
    across the armature at the given current [V]."""
    s = regularised_sign(current_A, current_band_A)
    if net_voltage_V >= 0.0:
        return net_voltage_V / (1.0 - fraction * s)
    return net_voltage_V / (1.0 + fraction * s)


@njit(cache=True)
def armature_voltage_drop(
    current_A: float, current_rate_A_per_s: float, motor_speed_rad_s: float, resistance_ohm: float,
    inductance_H: float, torque_constant: float,
) -> float:
    """Net armature voltage the current and speed require, ``R I + L dI/dt + K w`` (2-1) [V].

    With ``current_rate_A_per_s = 0`` it is the quasi-static motor (inductance dropped).
    """
    return resistance_ohm * current_A + inductance_H * current_rate_A_per_s + torque_constant * motor_speed_rad_s


@njit(cache=True)
def armature_current_rate(
    net_voltage_V: float, current_A: float, motor_speed_rad_s: float, resistance_ohm: float, inductance_H: float,
    torque_constant: float,
) -> float:
    """``dI/dt`` from the armature balance (2-1) [A/s]; the inverse of :func:`armature_voltage_drop`."""
    return (net_voltage_V - resistance_ohm * current_A - torque_constant * motor_speed_rad_s) / inductance_H


@njit(cache=True)
def shaft_acceleration(
    current_A: float, motor_speed_rad_s: float, load_torque_Nm: float, torque_constant: float, damping: float,
    inertia_kg_m2: float,
) -> float:
    """``dw/dt = (K I - b w - T_mech) / J_eff`` (2-2) [rad/s^2]."""
    return (torque_constant * current_A - damping * motor_speed_rad_s - load_torque_Nm) / inertia_kg_m2


@njit(cache=True)
def quasi_static_current_A(
    load_torque_Nm: float, motor_speed_rad_s: float, acceleration_rad_s2: float, torque_constant: float,
    damping: float, inertia_kg_m2: float,
) -> float:
    """Current that gives the shaft acceleration against the load, the inverse of (2-2) [A]."""
    return (load_torque_Nm + damping * motor_speed_rad_s + inertia_kg_m2 * acceleration_rad_s2) / torque_constant


@njit(cache=True)
def quasi_static_voltage_V(
    current_A: float, motor_speed_rad_s: float, resistance_ohm: float, torque_constant: float, brush_fraction: float,
    current_band_A: float,
) -> float:
    """Converter voltage of the quasi-static motor: (2-1) with ``dI/dt = 0`` and the brush drop [V]."""
    net = armature_voltage_drop(current_A, 0.0, motor_speed_rad_s, resistance_ohm, 0.0, torque_constant)
    return applied_voltage_V(net, current_A, brush_fraction, current_band_A)


@njit(cache=True)
def quasi_static_current_at_voltage_A(
    voltage_V: float, motor_speed_rad_s: float, resistance_ohm: float, torque_constant: float, brush_fraction: float,
) -> float:
    """Current of the quasi-static motor at the converter voltage ``voltage_V``: the inverse of
    :func:`quasi_static_voltage_V` with a sharp brush sign (the drop opposes the current that results) [A]."""
    back_emf = torque_constant * motor_speed_rad_s
    current = (net_armature_voltage_V(voltage_V, 1.0, brush_fraction, 0.0) - back_emf) / resistance_ohm
    if current > 0.0:
        return current
    current = (net_armature_voltage_V(voltage_V, -1.0, brush_fraction, 0.0) - back_emf) / resistance_ohm
    return current if current < 0.0 else 0.0


@njit(cache=True)
def electrical_power_W(voltage_V: float, current_A: float) -> float:
    """Electrical input power of one motor, ``V_a I_a`` [W] (negative when regenerating)."""
    return voltage_V * current_A


@njit(cache=True)
def drawn_power_W(voltage_V: float, current_A: float) -> float:
    """Power drawn from the battery by one motor, ``max(V_a I_a, 0)`` [W] (no credit for regeneration)."""
    power = voltage_V * current_A
    return power if power > 0.0 else 0.0


@njit(cache=True)
def copper_loss_W(resistance_ohm: float, current_A: float) -> float:
    """Resistive loss of the armature, ``R I^2`` [W]."""
    return resistance_ohm * current_A * current_A


@njit(cache=True)
def damping_loss_W(damping: float, motor_speed_rad_s: float) -> float:
    """Viscous loss on the shaft, ``b w^2`` [W]."""
    return damping * motor_speed_rad_s * motor_speed_rad_s


@njit(cache=True)
def kinetic_energy_J(inertia_kg_m2: float, motor_speed_rad_s: float) -> float:
    """Kinetic energy on one shaft, ``J_eff w^2 / 2`` [J] (the vehicle's share folded into J_eff)."""
    return 0.5 * inertia_kg_m2 * motor_speed_rad_s**2


@njit(cache=True)
def magnetic_energy_J(inductance_H: float, current_A: float) -> float:
    """Energy in the armature inductance, ``L I^2 / 2`` [J]."""
    return 0.5 * inductance_H * current_A**2


def elementwise(law):
    """The scalar ``law`` as a numpy ufunc (the same source compiled element by element), for the
    consumers that apply it to arrays (metrics, identification).

    The ufunc is compiled from a copy of the law's Python function under its own name: numba
    keys its on-disk cache by the function's name and line, and a ufunc and a scalar function
    sharing one cache entry would load each other's machine code.
    """
    source = law.py_func
    kernel = types.FunctionType(source.__code__, source.__globals__, f"{source.__name__}_elementwise",
                                source.__defaults__, source.__closure__)
    kernel.__qualname__ = f"{source.__qualname__}_elementwise"
    return vectorize(cache=True)(kernel)
