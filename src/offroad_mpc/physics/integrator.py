"""Compiled integration kernel of the plant (numba); :class:`offroad_mpc.physics.plant.Plant` drives it.

State per motor ``u = [position x (m), motor speed w (rad/s), armature current I (A)]``. The
linear part ``A`` (back-emf, resistance, damping, kinematics) is integrated exactly by the
exponential Runge-Kutta method ETD2RK (Cox & Matthews 2002); the nonlinear terms (load torque,
brush drop, applied voltage) enter through the phi-functions. Every power term is integrated with
Simpson's rule on the same sub-step so the energy balance closes to the integration error. The
physics comes from :mod:`offroad_mpc.physics.laws`; the log layout from
:mod:`offroad_mpc.physics.log_layout`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from offroad_mpc.core.params import RobotParams
from offroad_mpc.physics import laws
from offroad_mpc.physics.log_layout import (
    CONTACT_FORCE,
    CURRENT,
    ENERGY_TERMS,
    FIRST_ENERGY,
    LOAD_TORQUE,
    MOTOR_SPEED,
    POSITION,
    SATURATED,
    SLIP,
    SLOPE,
    TIME,
    VEHICLE_ACCELERATION,
    VEHICLE_SPEED,
    VOLTAGE,
)

# indices into the parameter vector of parameter_vector()
(
    P_J, P_L, P_K, P_R, P_B, P_R_OVER_I, P_GR_OVER_N, P_F, P_ETA,
    P_BRUSH, P_IBAND, P_VEPS, P_VLIM, P_ILIM, P_VNOM, P_G_OVER_N, P_INV_I,
    P_JM, P_MV, P_ND, P_SBAND, P_MV_SHARE, P_MW_SHARE,
) = range(23)
N_ENERGIES = len(ENERGY_TERMS)


def parameter_vector(params: RobotParams, nominal_speed_mps: float) -> np.ndarray:
    """The robot's parameters as the kernels read them (``nominal_speed_mps``: time-indexed road).

    The last six serve the slip plant (:mod:`offroad_mpc.physics.slip_integrator`) and the rigid
    plant's contact-force log: the motor + wheel inertia ``J`` alone, the vehicle's mass per driven
    wheel ``m_v = Theta_0 m / n``, the normal load on a driven wheel on the level ``share W / n``,
    the slip band, and the mass shares ``m_v / M``, ``m_w / M`` of the two-mass contact
    (``m_w = J i^2 / r^2``, ``M = m_v + m_w``: ``J_eff = M r^2 / i^2``).
    """
    p = params
    vector = np.empty(23)
    vector[P_J] = p.effective_inertia_kg_m2
    vector[P_L] = p.armature_inductance_H
    vector[P_K] = p.torque_constant_Nm_per_A
    vector[P_R] = p.armature_resistance_ohm
    vector[P_B] = p.damping_Nm_s_per_rad
    vector[P_R_OVER_I] = p.wheel_radius_m / p.gear_ratio
    vector[P_GR_OVER_N] = p.weight_N * p.wheel_radius_m / p.motor_count
    vector[P_F] = p.rolling_resistance
    vector[P_ETA] = p.gearbox_efficiency
    vector[P_BRUSH] = p.brush_drop_fraction
    vector[P_IBAND] = p.brush_current_band_A
    vector[P_VEPS] = p.rolling_speed_band_mps
    vector[P_VLIM] = p.voltage_limit_V
    vector[P_ILIM] = p.current_limit_A
    vector[P_VNOM] = nominal_speed_mps
    vector[P_G_OVER_N] = p.weight_N / p.motor_count
    vector[P_INV_I] = 1.0 / p.gear_ratio
    vector[P_JM] = p.motor_inertia_kg_m2
    vehicle = p.mass_factor * p.mass_kg / p.motor_count
    wheel = p.motor_inertia_kg_m2 * (p.gear_ratio / p.wheel_radius_m) ** 2
    vector[P_MV] = vehicle
    vector[P_ND] = p.driven_weight_share * p.weight_N / p.motor_count
    vector[P_SBAND] = p.slip_speed_band_mps
    vector[P_MV_SHARE] = vehicle / (vehicle + wheel)
    vector[P_MW_SHARE] = wheel / (vehicle + wheel)
    return vector


SATURATION_TOLERANCE = 1.0 - 1e-9
"""A command within this fraction of its limit counts as saturated (controllers that clip their own
output to the converter limit are at the limit, not below it)."""

MODE_VOLTAGE = 0
MODE_CURRENT = 1


@njit(cache=True)
def segment_of(edges: np.ndarray, x: float) -> int:
    """Index of the segment containing x, or -1 when the road is level there (outside the profile)."""
    n = edges.shape[0]
    if x < edges[0] or x >= edges[n - 1]:
        return -1
    lo = 0
    hi = n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if edges[mid] <= x:
            lo = mid
        else:
            hi = mid
    return lo


@njit(cache=True)
def slope_trig(edges: np.ndarray, sines: np.ndarray, cosines: np.ndarray, coordinate: float) -> tuple:
    """(sin alpha, cos alpha, alpha) at a path coordinate."""
    k = segment_of(edges, coordinate)
    if k < 0:
        return 0.0, 1.0, 0.0
    return sines[k], cosines[k], math.atan2(sines[k], cosines[k])


@njit(cache=True)
def load_terms(p: np.ndarray, sin_a: float, cos_a: float, w: float) -> tuple:
    """Load torque on one motor shaft and the loss/work powers it implies.

    Returns ``(T_mech, P_gearbox_loss, P_rolling_loss, P_grade)`` in N m and W, by the laws of
    :mod:`offroad_mpc.physics.laws` with the plant's speed band.
    """
    v = p[P_R_OVER_I] * w
    s = laws.regularised_sign(v, p[P_VEPS])
    t_wheel = laws.static_wheel_torque_Nm(p[P_GR_OVER_N], p[P_F], sin_a, cos_a, s)
    g = laws.gearbox_factor(t_wheel, s, p[P_ETA])
    t_mech = t_wheel * g * p[P_INV_I]
    p_gear = laws.gearbox_loss_W(t_wheel, w * p[P_INV_I], g)
    p_roll = laws.rolling_resistance_force_N(p[P_G_OVER_N], p[P_F], cos_a, s) * v
    p_grade = laws.grade_force_N(p[P_G_OVER_N], sin_a) * v
    return t_mech, p_gear, p_roll, p_grade


@njit(cache=True)
def nonlinear(p, edges, sines, cosines, coordinate, w, current, voltage):
    """Nonlinear right-hand side terms for (w, I) and the load torque."""
    sin_a, cos_a, _ = slope_trig(edges, sines, cosines, coordinate)
    t_mech, _, _, _ = load_terms(p, sin_a, cos_a, w)
    return -t_mech / p[P_J], laws.net_armature_voltage_V(voltage, current, p[P_BRUSH], p[P_IBAND]) / p[P_L], t_mech


@njit(cache=True)
def powers(p, edges, sines, cosines, coordinate, w, current, voltage, out):
    """Fill ``out`` with the eight power terms of one motor [W]."""
    sin_a, cos_a, _ = slope_trig(edges, sines, cosines, coordinate)
    _, p_gear, p_roll, p_grade = load_terms(p, sin_a, cos_a, w)
    out[0] = laws.electrical_power_W(voltage, current)
    out[1] = laws.drawn_power_W(voltage, current)
    out[2] = laws.copper_loss_W(p[P_R], current)
    out[3] = laws.brush_drop_V(voltage, current, p[P_BRUSH], p[P_IBAND]) * current
    out[4] = laws.damping_loss_W(p[P_B], w)
    out[5] = p_gear
    out[6] = p_roll
    out[7] = p_grade
    out[8] = 0.0  # no slip on the rigid ground


@njit(cache=True)
def derivatives(p, edges, sines, cosines, time_indexed, t, x, w, current, voltage):
    """Full right-hand side (dx/dt, dw/dt, dI/dt) for reference integrators and diagnostics."""
    coordinate = p[P_VNOM] * t if time_indexed else x
    sin_a, cos_a, _ = slope_trig(edges, sines, cosines, coordinate)
    t_mech, _, _, _ = load_terms(p, sin_a, cos_a, w)
    dx = p[P_R_OVER_I] * w
    dw = laws.shaft_acceleration(current, w, t_mech, p[P_K], p[P_B], p[P_J])
    net = laws.net_armature_voltage_V(voltage, current, p[P_BRUSH], p[P_IBAND])
    di = laws.armature_current_rate(net, current, w, p[P_R], p[P_L], p[P_K])
    return dx, dw, di


@njit(cache=True)
def _matvec_add(m, a0, a1, a2, out0, out1, out2):
    return (
        out0 + m[0, 0] * a0 + m[0, 1] * a1 + m[0, 2] * a2,
        out1 + m[1, 0] * a0 + m[1, 1] * a1 + m[1, 2] * a2,
        out2 + m[2, 0] * a0 + m[2, 1] * a1 + m[2, 2] * a2,
    )


@njit(cache=True)
def constant_remainder(p, w, current, w_end, current_end) -> bool:
    """Whether the sub-step from ``(w, I)`` to ``(w_end, I_end)`` stays on one side of the brush
    current band and of the rolling speed band, where the brush drop, the rolling resistance and
    the gearbox factor are constant (their regularised signs are +-1)."""
    band_i = p[P_IBAND]
    band_v = p[P_VEPS] / p[P_R_OVER_I]
    if abs(current) < band_i or abs(current_end) < band_i or (current > 0.0) != (current_end > 0.0):
        return False
    return not (abs(w) < band_v or abs(w_end) < band_v or (w > 0.0) != (w_end > 0.0))


@njit(cache=True)
def exact_energies(h, phi1, spread, p, edges, sines, cosines, coordinate, w, current, voltage, n_w, n_i, energies):
    """Add the exact integrals over a sub-step of every power term when the remainder ``(n_w, n_i)``
    is constant: ``y = (w, I)`` then solves ``y' = B y + n`` exactly (``B``: the (w, I) block of the
    linear part), ``y(t) = y* + exp(tB) d`` with ``y* = -B^-1 n``, ``d = y(0) - y*``, so

        int y dt     = h y* + Phi1 d,                  Phi1 = int_0^h exp(tB) dt
        int y y^T dt = h y* y*^T + (Phi1 d) y*^T + y* (Phi1 d)^T + M,
        vec(M)       = S vec(d d^T),                   S = int_0^h exp(t (B (+) B)) dt

    (Van Loan, Computing integrals involving the matrix exponential, IEEE TAC 23, 1978). Every power
    term is linear in w and I or a multiple of w^2 or I^2 there (:func:`powers` with the signs
    held), so its integral is exact; the state the ETD2RK step reaches is the same exact solution.
    """
    # (w, I) block of the linear part and its inverse (det = (b R + K^2) / (J L) > 0)
    b11 = -p[P_B] / p[P_J]
    b12 = p[P_K] / p[P_J]
    b21 = -p[P_K] / p[P_L]
    b22 = -p[P_R] / p[P_L]
    det = b11 * b22 - b12 * b21
    star_w = -(b22 * n_w - b12 * n_i) / det
    star_i = -(-b21 * n_w + b11 * n_i) / det
    d_w = w - star_w
    d_i = current - star_i
    g_w = phi1[1, 1] * d_w + phi1[1, 2] * d_i
    g_i = phi1[2, 1] * d_w + phi1[2, 2] * d_i
    int_w = h * star_w + g_w
    int_i = h * star_i + g_i
    # vec(d d^T) row-major: (ww, wI, Iw, II)
    dd_wi = d_w * d_i
    m_ww = spread[0, 0] * d_w * d_w + (spread[0, 1] + spread[0, 2]) * dd_wi + spread[0, 3] * d_i * d_i
    m_ii = spread[3, 0] * d_w * d_w + (spread[3, 1] + spread[3, 2]) * dd_wi + spread[3, 3] * d_i * d_i
    int_ww = h * star_w * star_w + 2.0 * g_w * star_w + m_ww
    int_ii = h * star_i * star_i + 2.0 * g_i * star_i + m_ii
    sin_a, cos_a, _ = slope_trig(edges, sines, cosines, coordinate)
    s = laws.regularised_sign(p[P_R_OVER_I] * w, p[P_VEPS])
    t_wheel = laws.static_wheel_torque_Nm(p[P_GR_OVER_N], p[P_F], sin_a, cos_a, s)
    g = laws.gearbox_factor(t_wheel, s, p[P_ETA])
    electrical = voltage * int_i
    energies[0] += electrical
    if voltage * current > 0.0:  # the current keeps its sign: drawn power all step or none
        energies[1] += electrical
    energies[2] += p[P_R] * int_ii
    energies[3] += laws.brush_drop_V(voltage, current, p[P_BRUSH], p[P_IBAND]) * int_i
    energies[4] += p[P_B] * int_ww
    energies[5] += laws.gearbox_loss_W(t_wheel, p[P_INV_I], g) * int_w
    energies[6] += laws.rolling_resistance_force_N(p[P_G_OVER_N], p[P_F], cos_a, s) * p[P_R_OVER_I] * int_w
    energies[7] += laws.grade_force_N(p[P_G_OVER_N], sin_a) * p[P_R_OVER_I] * int_w


@njit(cache=True)
def etd_step(
    h, phi0, phi1, phi2, phi0_half, phi1_half, spread, p, edges, sines, cosines, time_indexed,
    t, x, w, current, voltage, nw0, energies, p_start, p_mid, p_end,
):
    """One ETD2RK sub-step with the voltage held; adds the sub-step's energies.

    Where the nonlinear remainder is the same at the start and at the predictor and the state stays
    outside the current and speed bands (:func:`constant_remainder`), the step is the exact affine
    solution and its energies are integrated exactly (:func:`exact_energies`, ``spread``: the
    sub-step's :func:`offroad_mpc.physics.plant.Plant` second-moment propagator); elsewhere by
    Simpson's rule with the ETD1 midpoint. Returns the new (x, w, I), the road coordinate at the
    predictor (for edge detection) and the ETD2RK correction of (w, I) over the ETD1 predictor.
    """
    coordinate = p[P_VNOM] * t if time_indexed else x
    n1w = nw0
    n1i = laws.net_armature_voltage_V(voltage, current, p[P_BRUSH], p[P_IBAND]) / p[P_L]
    ax, aw, ai = _matvec_add(phi0, x, w, current, 0.0, 0.0, 0.0)
    ax, aw, ai = _matvec_add(phi1, 0.0, n1w, n1i, ax, aw, ai)
    # midpoint (ETD1 half step) for the Simpson quadrature
    mx, mw, mi = _matvec_add(phi0_half, x, w, current, 0.0, 0.0, 0.0)
    mx, mw, mi = _matvec_add(phi1_half, 0.0, n1w, n1i, mx, mw, mi)
    coordinate_a = p[P_VNOM] * (t + h) if time_indexed else ax
    n2w, n2i, _ = nonlinear(p, edges, sines, cosines, coordinate_a, aw, ai, voltage)
    nx, nw, ni = _matvec_add(phi2, 0.0, n2w - n1w, n2i - n1i, ax, aw, ai)
    if n2w == n1w and n2i == n1i and constant_remainder(p, w, current, nw, ni):
        exact_energies(h, phi1, spread, p, edges, sines, cosines, coordinate, w, current, voltage, n1w, n1i, energies)
        return nx, nw, ni, coordinate_a, 0.0, 0.0
    powers(p, edges, sines, cosines, coordinate, w, current, voltage, p_start)
    coordinate_m = p[P_VNOM] * (t + 0.5 * h) if time_indexed else mx
    powers(p, edges, sines, cosines, coordinate_m, mw, mi, voltage, p_mid)
    coordinate_e = p[P_VNOM] * (t + h) if time_indexed else nx
    powers(p, edges, sines, cosines, coordinate_e, nw, ni, voltage, p_end)
    for j in range(N_ENERGIES):
        energies[j] += h / 6.0 * (p_start[j] + 4.0 * p_mid[j] + p_end[j])
    return nx, nw, ni, coordinate_a, nw - aw, ni - ai


REFINE_LEVEL = 6
"""Halvings from the sub-step to the refinement micro-step (:data:`REFINE`)."""
REFINE = 1 << REFINE_LEVEL
"""A sub-step whose predictor crosses a slope edge is redone in this many micro-steps, and a
micro-step that still crosses it in as many nano-steps: the jump of the load torque at the edge
costs 1/4096 of the first-order error it would otherwise."""
NANO_LEVEL = 2 * REFINE_LEVEL
"""Halvings from the sub-step to the nano-step."""
NANO_CROSSINGS = 4
"""Micro-steps per converter period refined into nano-steps. A robot that passes an edge needs one
or two; one held on an edge (a stall at the foot of a climb: pushed up on the flat, rolled back on
the slope) crosses it in nearly every micro-step, at almost zero speed, where nano-steps add
4096 x the work for nothing (the mis-timed load jump moves the speed by alternating amounts that
cancel). Further crossings in the period keep the 1/64 micro-step resolution."""


@njit(cache=True)
def refined_step(
    h, ladder, spreads, p, edges, sines, cosines, time_indexed, t, x, w, current, voltage,
    energies, p_start, p_mid, p_end, trial, nano_budget,
):
    """A sub-step that crosses a slope edge, in REFINE micro-steps; a micro-step that still
    crosses one is itself redone in REFINE nano-steps (the load torque jumps at the edge), up to
    ``nano_budget`` of them (``ladder``, ``spreads``: the propagators by halving level, as
    :func:`band_step`). Returns the state and the number of micro-steps nano-refined."""
    nano_used = 0
    fine_props = ladder[REFINE_LEVEL]
    nano_props = ladder[NANO_LEVEL]
    hf = h / REFINE
    hn = hf / REFINE
    for m in range(REFINE):
        tm = t + m * hf
        cm = p[P_VNOM] * tm if time_indexed else x
        nw0, _, _ = nonlinear(p, edges, sines, cosines, cm, w, current, 0.0)
        for j in range(N_ENERGIES):
            trial[j] = energies[j]
        nx, nw, ni, ca, _, _ = etd_step(
            hf, fine_props[0], fine_props[1], fine_props[2], fine_props[3], fine_props[4], spreads[REFINE_LEVEL],
            p, edges, sines, cosines, time_indexed, tm, x, w, current, voltage, nw0,
            trial, p_start, p_mid, p_end,
        )
        if segment_of(edges, ca) != segment_of(edges, cm) and nano_used < nano_budget:
            nano_used += 1
            for q in range(REFINE):
                tq = tm + q * hn
                cq = p[P_VNOM] * tq if time_indexed else x
                qw0, _, _ = nonlinear(p, edges, sines, cosines, cq, w, current, 0.0)
                x, w, current, _, _, _ = etd_step(
                    hn, nano_props[0], nano_props[1], nano_props[2], nano_props[3], nano_props[4], spreads[NANO_LEVEL],
                    p, edges, sines, cosines, time_indexed, tq, x, w, current, voltage, qw0,
                    energies, p_start, p_mid, p_end,
                )
        else:
            for j in range(N_ENERGIES):
                energies[j] = trial[j]
            x = nx
            w = nw
            current = ni
    return x, w, current, nano_used


BAND_TOLERANCE = 1e-3
"""A sub-step in a band is redone in band steps when the energy of its ETD2RK correction (the
embedded error estimate) exceeds this fraction of the energy that flows in the sub-step."""


@njit(cache=True)
def band_step_needed(p, h, w, current, voltage, w_end, current_end, correction_w, correction_i) -> bool:
    """Whether a step that touches the current or the speed band needs halving: it crosses a band's
    edge (the remainder has a kink there), or its ETD2RK correction over the ETD1 predictor
    (``correction_w``, ``correction_i``: the standard embedded estimate of the ETD1 error, of
    order ``h^2``) carries more energy, ``|J_eff w dw| + |L I dI|``, than :data:`BAND_TOLERANCE`
    of the step's flow ``(|V I| + R I^2 + b w^2) h``. A robot at rest or holding still inside the
    speed band sits at a fixed point, which every ETD method integrates exactly: no halving there."""
    speed_band = p[P_VEPS] / p[P_R_OVER_I]
    if band_zone(current, p[P_IBAND]) != band_zone(current_end, p[P_IBAND]):
        return True
    if band_zone(w, speed_band) != band_zone(w_end, speed_band):
        return True
    correction = abs(p[P_J] * w_end * correction_w) + abs(p[P_L] * current_end * correction_i)
    flow = (abs(voltage * current) + p[P_R] * current * current + p[P_B] * w * w) * h
    return correction > BAND_TOLERANCE * flow


@njit(cache=True)
def band_step(
    h, ladder, spreads, depth, p, edges, sines, cosines, time_indexed,
    t, x, w, current, voltage, energies, p_start, p_mid, p_end, trial,
):
    """A sub-step of ``h`` that touches the brush current band or the rolling speed band, redone in
    dyadic steps: a step of ``h / 2^level`` is halved while it crosses a band's edge (the remainder
    has a kink there) or its ETD2RK correction is large (:func:`band_step_needed`: inside a band the
    regularised sign is linear with a slope the explicit remainder must resolve), down to
    ``h / 2^depth`` (:func:`offroad_mpc.physics.plant.band_depth`); a step that passes is taken and
    the next one is doubled again where the dyadic grid allows. Only the stretch around an edge
    crossing is resolved finely: about two steps per level instead of ``2^depth`` uniform ones.
    ``ladder[level]``, ``spreads[level]``: the propagators of ``h / 2^level``. Returns the state."""
    finest = 1 << depth
    position = 0
    level = 1
    while position < finest:
        span = 1 << (depth - level)
        hl = h / (1 << level)
        tl = t + position * (h / finest)
        cl = p[P_VNOM] * tl if time_indexed else x
        nw0, _, _ = nonlinear(p, edges, sines, cosines, cl, w, current, 0.0)
        for j in range(N_ENERGIES):
            trial[j] = energies[j]
        stack = ladder[level]
        nx, nw, ni, _, correction_w, correction_i = etd_step(
            hl, stack[0], stack[1], stack[2], stack[3], stack[4], spreads[level], p, edges, sines, cosines,
            time_indexed, tl, x, w, current, voltage, nw0, trial, p_start, p_mid, p_end,
        )
        if level < depth and not constant_remainder(p, w, current, nw, ni) and band_step_needed(
                p, hl, w, current, voltage, nw, ni, correction_w, correction_i):
            level += 1
            continue
        for j in range(N_ENERGIES):
            energies[j] = trial[j]
        x, w, current = nx, nw, ni
        position += span
        if level > 1 and position % (2 * span) == 0:
            level -= 1
    return x, w, current


@njit(cache=True)
def band_zone(value: float, band: float) -> int:
    """-1 below the band, 0 inside it, +1 above it."""
    return -1 if value <= -band else (1 if value >= band else 0)


@njit(cache=True)
def limited(command: float, limit: float) -> tuple:
    """``(command within +-limit, at the limit)``: a command within :data:`SATURATION_TOLERANCE` of
    the limit counts as saturated (a controller that clips its own output is at the limit)."""
    if command >= limit * SATURATION_TOLERANCE:
        return min(command, limit), True
    if command <= -limit * SATURATION_TOLERANCE:
        return max(command, -limit), True
    return command, False


@njit(cache=True)
def converter_output(p, effective: float, current: float) -> tuple:
    """``(converter voltage, clipped)`` of the current loop: the voltage whose net armature voltage
    is ``effective`` (the brush law inverted), within the voltage limit."""
    voltage = laws.applied_voltage_V(effective, current, p[P_BRUSH], p[P_IBAND])
    if voltage > p[P_VLIM]:
        return p[P_VLIM], True
    if voltage < -p[P_VLIM]:
        return -p[P_VLIM], True
    return voltage, False


@njit(cache=True)
def advance(
    state, t0, n_sub, h, ladder, spreads, band_depth,
    p, edges, sines, cosines, time_indexed, mode, command, log, row, energies,
):
    """Integrate ``n_sub`` sub-steps of length ``h`` with the converter command held.

    ``ladder[level]`` stacks (exp(hA), h phi1, h phi2, exp(hA/2), h/2 phi1(hA/2)) for the step
    ``h / 2^level`` and ``spreads[level]`` its second-moment propagator of :func:`exact_energies`
    (level 0: the sub-step; :data:`REFINE_LEVEL`, :data:`NANO_LEVEL`: the refinement micro- and
    nano-step; down to ``band_depth``: the band steps of :func:`band_step`, none when it is 0).
    ``state`` (x, w, I) and ``energies`` (cumulative,
    one motor) are updated in place; one log row per sub-step is written from ``row`` on (the
    state at the end of the sub-step). Returns the time spent at a converter limit [s].
    """
    x = state[0]
    w = state[1]
    current = state[2]
    saturated_time = 0.0
    p_start = np.empty(N_ENERGIES)
    p_mid = np.empty(N_ENERGIES)
    p_end = np.empty(N_ENERGIES)
    trial = np.empty(N_ENERGIES)
    nano_budget = NANO_CROSSINGS
    props = ladder[0]
    phi0 = props[0]
    phi1 = props[1]
    for k in range(n_sub):
        t = t0 + k * h
        saturated = False
        coordinate = p[P_VNOM] * t if time_indexed else x
        nw0, _, _ = nonlinear(p, edges, sines, cosines, coordinate, w, current, 0.0)
        if mode == MODE_VOLTAGE:
            voltage, saturated = limited(command, p[P_VLIM])
        else:
            # Current-controlled converter: a dead-beat current loop at the sub-step rate. It
            # applies the voltage that brings I to the reference at the end of the sub-step (by the
            # exact linear propagation), limited to the converter voltage.
            reference, saturated = limited(command, p[P_ILIM])
            free = phi0[2, 0] * x + phi0[2, 1] * w + phi0[2, 2] * current + phi1[2, 1] * nw0
            effective = (reference - free) * p[P_L] / phi1[2, 2]
            voltage, clipped = converter_output(p, effective, current)
            saturated = saturated or clipped
        for j in range(N_ENERGIES):
            trial[j] = energies[j]
        nx, nw, ni, coordinate_a, correction_w, correction_i = etd_step(
            h, props[0], props[1], props[2], props[3], props[4], spreads[0], p, edges, sines, cosines,
            time_indexed, t, x, w, current, voltage, nw0, trial, p_start, p_mid, p_end,
        )
        if segment_of(edges, coordinate_a) == segment_of(edges, coordinate) and band_depth > 0 and (
                not constant_remainder(p, w, current, nw, ni)) and band_step_needed(
                    p, h, w, current, voltage, nw, ni, correction_w, correction_i):
            x, w, current = band_step(
                h, ladder, spreads, band_depth, p, edges, sines, cosines, time_indexed, t, x, w, current, voltage,
                energies, p_start, p_mid, p_end, trial,
            )
        elif segment_of(edges, coordinate_a) != segment_of(edges, coordinate):
            x, w, current, nano_used = refined_step(
                h, ladder, spreads, p, edges, sines, cosines, time_indexed, t, x, w, current, voltage,
                energies, p_start, p_mid, p_end, trial, nano_budget,
            )
            nano_budget -= nano_used
        else:
            for j in range(N_ENERGIES):
                energies[j] = trial[j]
            x = nx
            w = nw
            current = ni
        if saturated:
            saturated_time += h
        coordinate_e = p[P_VNOM] * (t + h) if time_indexed else x
        sin_e, cos_e, alpha_e = slope_trig(edges, sines, cosines, coordinate_e)
        t_mech_e, _, _, _ = load_terms(p, sin_e, cos_e, w)
        r = row + k
        log[r, TIME] = t + h
        log[r, POSITION] = x
        log[r, MOTOR_SPEED] = w
        log[r, CURRENT] = current
        log[r, VOLTAGE] = voltage
        log[r, SLOPE] = alpha_e
        log[r, LOAD_TORQUE] = t_mech_e
        log[r, SATURATED] = 1.0 if saturated else 0.0
        # what the rigid contact must transmit: the static force and the vehicle's inertial force
        v_e = p[P_R_OVER_I] * w
        acceleration = p[P_R_OVER_I] * laws.shaft_acceleration(current, w, t_mech_e, p[P_K], p[P_B], p[P_J])
        static = laws.static_wheel_torque_Nm(p[P_G_OVER_N], p[P_F], sin_e, cos_e, laws.regularised_sign(v_e, p[P_VEPS]))
        log[r, VEHICLE_SPEED] = v_e
        log[r, SLIP] = 0.0
        log[r, CONTACT_FORCE] = laws.required_contact_force_N(static, p[P_MV], acceleration)
        log[r, VEHICLE_ACCELERATION] = acceleration
        for j in range(N_ENERGIES):
            log[r, FIRST_ENERGY + j] = energies[j]
    state[0] = x
    state[1] = w
    state[2] = current
    return saturated_time
