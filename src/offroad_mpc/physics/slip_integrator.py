"""Compiled integration kernel of the plant with wheel slip (numba).

State per motor ``u = [position x (m), motor speed w (rad/s), armature current I (A), vehicle speed
v (m/s)]``: the wheel (motor + wheel inertia ``J`` on the motor side) and the vehicle (mass per
driven wheel ``m_v = Theta_0 m / n``) are separate bodies coupled by the tangential contact force
``F = mu(s) N_d`` of :mod:`offroad_mpc.physics.laws`::

    J dw/dt     = K I - b w - T_c,      T_c = (r/i) [g F_static + (F - F_static)]
    m_v dv/dt   = F - F_static,         F_static = (W/n)(f cos(alpha) s(v) + sin(alpha))
    L dI/dt     = V - V_brush - R I - K w
    dx/dt       = v

**Why an exponential-Rosenbrock step.** The contact is stiff: the slip velocity ``D = r w / i - v``
relaxes at ``k / m_red`` with ``k = dF/dD`` (up to ``mu'(0) N_d / v_eps``: 7e4 N s/m on dry
asphalt) and the reduced mass ``m_red`` of wheel (0.18 kg reflected) and vehicle: time constants
from 0.25 ms at 1 m/s down to a few microseconds near standstill, far below the 0.25 ms sub-step.
ETD2RK (Cox & Matthews 2002) stays stable for an explicit remainder only while that remainder is
small against the linear part, so the linearised contact stiffness goes into the linear part:

    du/dt = A(k) u + N_k(u),    A(k) = A_0 + k (contact coupling),  N_k = N - k (contact coupling)

with ``k`` the contact stiffness at the sub-step's start, taken from a geometric grid of stiffness
values whose propagators ``exp(hA), h phi1, h phi2`` (and the half-step pair of the Simpson
midpoint) are computed once per plant (:func:`stiffness_grid`). The grid ratio bounds the
mismatch between the grid's and the true stiffness; for ``|k h / m_red| >> 1`` the amplification
of ETD2RK with the mismatch ``rho`` in the remainder is ``rho^2`` (stable for ``|rho| < 1``; the
ratio 1.5 gives ``rho <= 0.22``). Negative stiffness (beyond the curve's peak the contact is
unstable: a wheel runs away to spin or lock) has its own grid branch: the exponential of an
unstable linear part is as exact as that of a stable one. Fixed points (steady slip) are exact,
as in every ETD method.

Power terms are integrated by Simpson's rule with the ETD1 midpoint, as in the rigid kernel; the
ledger adds the slip loss ``F (v_w - v)`` and the kinetic energy of wheel and vehicle. Sub-steps
that cross a segment edge (slope or ground changes) are refined exactly as in
:mod:`offroad_mpc.physics.integrator`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from offroad_mpc.physics import laws
from offroad_mpc.physics.integrator import (
    MODE_VOLTAGE,
    N_ENERGIES,
    NANO_CROSSINGS,
    P_B,
    P_BRUSH,
    P_ETA,
    P_G_OVER_N,
    P_GR_OVER_N,
    P_IBAND,
    P_ILIM,
    P_INV_I,
    P_JM,
    P_K,
    P_L,
    P_MV,
    P_MV_SHARE,
    P_MW_SHARE,
    P_ND,
    P_R,
    P_R_OVER_I,
    P_SBAND,
    P_VEPS,
    P_VLIM,
    P_VNOM,
    REFINE,
    converter_output,
    limited,
)
from offroad_mpc.physics.log_layout import (
    CONTACT_FORCE,
    CURRENT,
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

G_F, G_C1, G_C2, G_C3 = range(4)
"""Columns of the per-segment ground table: rolling resistance, Burckhardt c1, c2, c3."""

STIFFNESS_RATIO = 1.5
"""Ratio of neighbouring stiffness values in the grid of propagators."""

STIFFNESS_FLOOR = 0.05
"""The smallest nonzero grid stiffness makes ``k h / m_red`` this small: below it the contact is
left to the explicit remainder (zero stiffness in the linear part)."""

(C_FORCE, C_STATIC, C_STATIC_TORQUE, C_FACTOR, C_SLIP, C_TORQUE, C_STIFFNESS, C_GEAR_BAND, C_ROLL_BAND,
 C_ROAD) = range(10)
"""Entries of a contact evaluation (:func:`contact_at`)."""
N_CONTACT = 10

(G_K_LOW, G_K_LOG, G_K_POSITIVE, G_K_NEGATIVE, G_GEAR_LOW, G_GEAR_COUNT, G_ROLL_LOW, G_ROLL_COUNT) = range(8)
"""Entries of the grid description (:func:`stiffness_grid`)."""

CACHE_SLOTS = 2048
"""Propagator stacks kept per integration level (sub-, micro-, nano-step)."""


@njit(cache=True)
def road_index(edges: np.ndarray, coordinate: float) -> int:
    """Index into the padded per-segment tables: 0 before the start, ``k + 1`` in segment ``k``,
    ``n + 1`` from the finish on (``Terrain.slope_table``'s convention)."""
    return np.searchsorted(edges, coordinate, side="right")


@njit(cache=True)
def contact(p, ground, sin_a, cos_a, w, v):
    """The contact of one driven wheel at a state.

    Returns ``(F, F_static, T_static, g, s, T_c, dF/dD, kappa_gear, kappa_roll)``: the tangential
    force, the static force (grade and rolling resistance), the static wheel torque, the gearbox
    factor (by the power flow of the static torque at the wheel's speed), the slip, the shaft
    torque, the contact stiffness along the slip velocity ``D = r w / i - v`` at constant momentum,
    ``mu'(s) N_d (m_v ds/dv_w - m_w ds/dv) / (m_v + m_w)``, and the stiffnesses of the two speed
    bands where the wheel or the vehicle is inside one (zero outside): ``dT_c/dw`` of the gearbox
    factor's blend, ``(r/i)^2 |F_static| g' / v_eps`` [N m s], and ``dF_roll/dv`` of the rolling
    resistance's, ``f (W/n) cos(alpha) / v_eps`` [N s/m]. Inside its band each is linear through
    zero speed, so the linear part can carry it exactly.
    """
    v_w = p[P_R_OVER_I] * w
    rolling = ground[G_F]
    direction = laws.regularised_sign(v, p[P_VEPS])
    static = laws.static_wheel_torque_Nm(p[P_G_OVER_N], rolling, sin_a, cos_a, direction)
    static_torque = laws.static_wheel_torque_Nm(p[P_GR_OVER_N], rolling, sin_a, cos_a, direction)
    factor = laws.gearbox_factor(static_torque, laws.regularised_sign(v_w, p[P_VEPS]), p[P_ETA])
    s = laws.slip_ratio(v_w, v, p[P_SBAND])
    normal = laws.normal_load_N(p[P_ND], cos_a)
    mu, slope = laws.burckhardt_friction_with_slope(s, ground[G_C1], ground[G_C2], ground[G_C3])
    force = laws.tangential_force_N(mu, normal)
    torque = laws.contact_shaft_torque_Nm(force, static, factor, p[P_R_OVER_I])
    ds_dw, ds_dv = laws.slip_ratio_gradient(v_w, v, p[P_SBAND])
    stiffness = slope * normal * (p[P_MV_SHARE] * ds_dw - p[P_MW_SHARE] * ds_dv)
    band = p[P_VEPS]
    gear = 0.0
    if abs(v_w) < band:  # g = 1 + c flow, flow = sign(T_static) v_w / band: the slope c by side
        flow = v_w if static_torque >= 0.0 else -v_w
        blend = (1.0 / p[P_ETA] - 1.0) if flow >= 0.0 else (1.0 - p[P_ETA])
        gear = p[P_R_OVER_I] * p[P_R_OVER_I] * abs(static) * blend / band
    roll = 0.0
    if abs(v) < band:
        roll = rolling * p[P_G_OVER_N] * cos_a / band
    return force, static, static_torque, factor, s, torque, stiffness, gear, roll


@njit(cache=True)
def contact_at(p, edges, sines, cosines, grounds, coordinate, w, v, out):
    """:func:`contact` at a road coordinate, into ``out`` (``C_*`` entries; ``C_ROAD``: the road index)."""
    j = road_index(edges, coordinate)
    force, static, static_torque, factor, s, torque, stiffness, gear, roll = contact(
        p, grounds[j], sines[j], cosines[j], w, v)
    out[C_FORCE] = force
    out[C_STATIC] = static
    out[C_STATIC_TORQUE] = static_torque
    out[C_FACTOR] = factor
    out[C_SLIP] = s
    out[C_TORQUE] = torque
    out[C_STIFFNESS] = stiffness
    out[C_GEAR_BAND] = gear
    out[C_ROLL_BAND] = roll
    out[C_ROAD] = j


@njit(cache=True)
def _zone(speed, band):
    return -1 if speed <= -band else (1 if speed >= band else 0)


@njit(cache=True)
def crosses_stiff_band(p, cosines, grounds, c, h, w, v, w_end, v_end):
    """Whether a sub-step from ``(w, v)`` (contact ``c``) to ``(w_end, v_end)`` crosses the edge of a
    speed band whose stiffness is too high for the explicit remainder: the gearbox factor's blend on
    the wheel (``(r/i)^2 |F_static| (1/eta - 1) / v_eps`` on the wheel's own inertia ``J``: 1.7e4 1/s
    on the 47 deg drop) unless the contact ties the wheel to the vehicle, or the rolling
    resistance's on the vehicle (``f (W/n) cos(alpha) / v_eps`` on ``m_v``). Inside a band the
    linear part carries its stiffness exactly; a step across its edge (a steep saturation) is
    refined like one across a slope edge."""
    ratio = p[P_R_OVER_I]
    band = p[P_VEPS]
    gear = ratio * ratio * abs(c[C_STATIC]) * (1.0 / p[P_ETA] - 1.0) / band
    if gear * h > 0.5 * p[P_JM] and gear > abs(c[C_STIFFNESS]) * ratio * ratio:
        if _zone(ratio * w, band) != _zone(ratio * w_end, band):
            return True
    j = int(c[C_ROAD])
    roll = grounds[j][G_F] * p[P_G_OVER_N] * cosines[j] / band
    return roll * h > 0.5 * p[P_MV] and _zone(v, band) != _zone(v_end, band)


@njit(cache=True)
def remainder(p, c, w, current, v, voltage, k, gear, roll):
    """Nonlinear remainder ``N`` of (w, I, v) from a contact ``c``, the linear part carrying the
    grid stiffnesses ``k`` (contact), ``gear`` and ``roll`` (the bands)."""
    slip_velocity = p[P_R_OVER_I] * w - v
    n_w = (-c[C_TORQUE] + p[P_R_OVER_I] * k * slip_velocity + gear * w) / p[P_JM]
    n_i = laws.net_armature_voltage_V(voltage, current, p[P_BRUSH], p[P_IBAND]) / p[P_L]
    n_v = (c[C_FORCE] - c[C_STATIC] - k * slip_velocity + roll * v) / p[P_MV]
    return n_w, n_i, n_v


@njit(cache=True)
def powers_of(p, cosines, sines, grounds, c, w, current, v, voltage, out):
    """The nine power terms of one motor and its driven wheel [W] (``ENERGY_TERMS`` order)."""
    j = int(c[C_ROAD])
    out[0] = laws.electrical_power_W(voltage, current)
    out[1] = laws.drawn_power_W(voltage, current)
    out[2] = laws.copper_loss_W(p[P_R], current)
    out[3] = laws.brush_drop_V(voltage, current, p[P_BRUSH], p[P_IBAND]) * current
    out[4] = laws.damping_loss_W(p[P_B], w)
    out[5] = laws.gearbox_loss_W(c[C_STATIC_TORQUE], w * p[P_INV_I], c[C_FACTOR])
    direction = laws.regularised_sign(v, p[P_VEPS])
    out[6] = laws.rolling_resistance_force_N(p[P_G_OVER_N], grounds[j][G_F], cosines[j], direction) * v
    out[7] = laws.grade_force_N(p[P_G_OVER_N], sines[j]) * v
    out[8] = laws.slip_loss_W(c[C_FORCE], p[P_R_OVER_I] * w, v)


@njit(cache=True)
def powers(p, edges, sines, cosines, grounds, coordinate, w, current, v, voltage, out):
    """:func:`powers_of` at a road coordinate (for reference integrators)."""
    c = np.empty(N_CONTACT)
    contact_at(p, edges, sines, cosines, grounds, coordinate, w, v, c)
    powers_of(p, cosines, sines, grounds, c, w, current, v, voltage, out)


@njit(cache=True)
def derivatives(p, edges, sines, cosines, grounds, time_indexed, t, x, w, current, v, voltage):
    """Full right-hand side (dx/dt, dw/dt, dI/dt, dv/dt) for reference integrators."""
    coordinate = p[P_VNOM] * t if time_indexed else x
    j = road_index(edges, coordinate)
    force, static, _, _, _, torque, _, _, _ = contact(p, grounds[j], sines[j], cosines[j], w, v)
    dw = laws.shaft_acceleration(current, w, torque, p[P_K], p[P_B], p[P_JM])
    net = laws.net_armature_voltage_V(voltage, current, p[P_BRUSH], p[P_IBAND])
    di = laws.armature_current_rate(net, current, w, p[P_R], p[P_L], p[P_K])
    return v, dw, di, (force - static) / p[P_MV]


@njit(cache=True)
def grid_index(k, k_low, log_ratio, positive, negative):
    """Index of the grid stiffness nearest ``k`` (in ratio): 0 for zero stiffness, ``1 + j`` for
    ``+k_low ratio^j`` (``j < positive``), ``1 + positive + j`` for ``-k_low ratio^j``."""
    a = abs(k)
    if a < 0.5 * k_low:
        return 0
    j = int(math.floor(math.log(a / k_low) / log_ratio + 0.5))
    if j < 0:
        j = 0
    if k > 0.0:
        return 1 + (j if j < positive else positive - 1)
    return 1 + positive + (j if j < negative else negative - 1)


@njit(cache=True)
def grid_value(index, low, log_ratio, positive):
    """The stiffness of a :func:`grid_index` index."""
    if index == 0:
        return 0.0
    if index <= positive:
        return low * math.exp((index - 1) * log_ratio)
    return -low * math.exp((index - 1 - positive) * log_ratio)


@njit(cache=True)
def linear_matrix_of(p, k, gear, roll):
    """``A(k, gear, roll)`` of d(x, w, I, v)/dt: kinematics, damping, back-emf, resistance, the
    contact linearised with stiffness ``k`` (``F ~ k (r w / i - v)``) and the two speed bands'
    stiffnesses on the wheel (``gear``, N m s) and on the vehicle (``roll``, N s/m)."""
    ratio = p[P_R_OVER_I]
    j, m = p[P_JM], p[P_MV]
    a = np.zeros((4, 4))
    a[0, 3] = 1.0
    a[1, 1] = -p[P_B] / j - k * ratio * ratio / j - gear / j
    a[1, 2] = p[P_K] / j
    a[1, 3] = k * ratio / j
    a[2, 1] = -p[P_K] / p[P_L]
    a[2, 2] = -p[P_R] / p[P_L]
    a[3, 1] = k * ratio / m
    a[3, 3] = -k / m - roll / m
    return a


@njit(cache=True)
def propagators(cache_slots, cache_store, cache_used, level, h, p, grid, c):
    """The propagator stack for the stiffnesses of contact ``c`` at an integration level (0: the
    sub-step ``h``; the caller passes its own ``h``), computed on first use into the cache.
    Returns ``(stack, k, gear, roll)`` with the grid values used."""
    ik = grid_index(c[C_STIFFNESS], grid[G_K_LOW], grid[G_K_LOG], int(grid[G_K_POSITIVE]), int(grid[G_K_NEGATIVE]))
    ig = grid_index(c[C_GEAR_BAND], grid[G_GEAR_LOW], grid[G_K_LOG], int(grid[G_GEAR_COUNT]), 1)
    ir = grid_index(c[C_ROLL_BAND], grid[G_ROLL_LOW], grid[G_K_LOG], int(grid[G_ROLL_COUNT]), 1)
    k = grid_value(ik, grid[G_K_LOW], grid[G_K_LOG], int(grid[G_K_POSITIVE]))
    gear = grid_value(ig, grid[G_GEAR_LOW], grid[G_K_LOG], int(grid[G_GEAR_COUNT]))
    roll = grid_value(ir, grid[G_ROLL_LOW], grid[G_K_LOG], int(grid[G_ROLL_COUNT]))
    slot = cache_slots[level, ik, ig, ir]
    if slot < 0:
        slot = cache_used[level]
        if slot < cache_store.shape[1] - 1:
            cache_used[level] += 1
            cache_slots[level, ik, ig, ir] = slot
        # else: the cache is full; the last slot is scratch, recomputed at every use
        cache_store[level, slot] = phi_stack(linear_matrix_of(p, k, gear, roll), h)
    return cache_store[level, slot], k, gear, roll


@njit(cache=True)
def _matvec(m, a0, a1, a2, a3):
    return (
        m[0, 0] * a0 + m[0, 1] * a1 + m[0, 2] * a2 + m[0, 3] * a3,
        m[1, 0] * a0 + m[1, 1] * a1 + m[1, 2] * a2 + m[1, 3] * a3,
        m[2, 0] * a0 + m[2, 1] * a1 + m[2, 2] * a2 + m[2, 3] * a3,
        m[3, 0] * a0 + m[3, 1] * a1 + m[3, 2] * a2 + m[3, 3] * a3,
    )


@njit(cache=True)
def etd_step(h, level, cache_slots, cache_store, cache_used, grid, p, edges, sines, cosines, grounds, time_indexed,
             t, x, w, current, v, voltage, energies, c_start, c_work, c_end, p_start, p_mid, p_end):
    """One ETD2RK sub-step from the state whose contact is ``c_start`` (with its power terms in
    ``p_start``), the voltage held, the grid stiffnesses nearest the contact's in the linear part;
    adds the Simpson-integrated energies. ``c_end`` and ``p_end`` receive the end state's contact
    and powers (the next step's start). Returns the new state and the predictor's road coordinate."""
    stack, k, gear, roll = propagators(cache_slots, cache_store, cache_used, level, h, p, grid, c_start)
    phi0, phi1, phi2, half0, half1 = stack[0], stack[1], stack[2], stack[3], stack[4]
    n1w, n1i, n1v = remainder(p, c_start, w, current, v, voltage, k, gear, roll)
    e0, e1, e2, e3 = _matvec(phi0, x, w, current, v)
    f0, f1, f2, f3 = _matvec(phi1, 0.0, n1w, n1i, n1v)
    ax, aw, ai, av = e0 + f0, e1 + f1, e2 + f2, e3 + f3
    # the midpoint for Simpson's rule: an ETD1 half step (as the rigid kernel; ETD2RK's dense
    # output was tried and closed the ledger worse where the command chatters)
    e0, e1, e2, e3 = _matvec(half0, x, w, current, v)
    f0, f1, f2, f3 = _matvec(half1, 0.0, n1w, n1i, n1v)
    mx, mw, mi, mv = e0 + f0, e1 + f1, e2 + f2, e3 + f3
    coordinate_a = p[P_VNOM] * (t + h) if time_indexed else ax
    contact_at(p, edges, sines, cosines, grounds, coordinate_a, aw, av, c_work)
    n2w, n2i, n2v = remainder(p, c_work, aw, ai, av, voltage, k, gear, roll)
    g0, g1, g2, g3 = _matvec(phi2, 0.0, n2w - n1w, n2i - n1i, n2v - n1v)
    nx, nw, ni, nv = ax + g0, aw + g1, ai + g2, av + g3
    if crosses_stiff_band(p, cosines, grounds, c_start, h, w, v, aw, av):
        coordinate_a = np.nan  # tells the caller to refine (as a step across a slope edge)
    coordinate_m = p[P_VNOM] * (t + 0.5 * h) if time_indexed else mx
    contact_at(p, edges, sines, cosines, grounds, coordinate_m, mw, mv, c_work)
    powers_of(p, cosines, sines, grounds, c_work, mw, mi, mv, voltage, p_mid)
    coordinate_e = p[P_VNOM] * (t + h) if time_indexed else nx
    contact_at(p, edges, sines, cosines, grounds, coordinate_e, nw, nv, c_end)
    powers_of(p, cosines, sines, grounds, c_end, nw, ni, nv, voltage, p_end)
    for j in range(N_ENERGIES):
        energies[j] += h / 6.0 * (p_start[j] + 4.0 * p_mid[j] + p_end[j])
    return nx, nw, ni, nv, coordinate_a


@njit(cache=True)
def refined_step(h, cache_slots, cache_store, cache_used, grid, p, edges, sines, cosines, grounds, time_indexed, t, x,
                 w, current, v, voltage, energies, c_start, c_work, c_end, p_start, p_mid, p_end, trial, nano_budget):
    """A sub-step that crosses a segment edge, in REFINE micro-steps (each with the stiffnesses at
    its start); a micro-step that still crosses one is redone in REFINE nano-steps, up to
    ``nano_budget`` of them. ``c_start``/``p_start`` hold the start's contact and powers on entry;
    on return ``c_end``/``p_end`` hold the end's. Returns the state and the nano-refined count."""
    nano_used = 0
    hf = h / REFINE
    hn = hf / REFINE
    for m in range(REFINE):
        tm = t + m * hf
        cm = p[P_VNOM] * tm if time_indexed else x
        if m > 0:
            contact_at(p, edges, sines, cosines, grounds, cm, w, v, c_start)
            powers_of(p, cosines, sines, grounds, c_start, w, current, v, voltage, p_start)
        for j in range(N_ENERGIES):
            trial[j] = energies[j]
        nx, nw, ni, nv, ca = etd_step(hf, 1, cache_slots, cache_store, cache_used, grid, p, edges, sines, cosines,
                                      grounds, time_indexed, tm, x, w, current, v, voltage, trial, c_start, c_work,
                                      c_end, p_start, p_mid, p_end)
        if road_index(edges, ca) != road_index(edges, cm) and nano_used < nano_budget:
            nano_used += 1
            for q in range(REFINE):
                tq = tm + q * hn
                cq = p[P_VNOM] * tq if time_indexed else x
                contact_at(p, edges, sines, cosines, grounds, cq, w, v, c_start)
                powers_of(p, cosines, sines, grounds, c_start, w, current, v, voltage, p_start)
                x, w, current, v, _ = etd_step(hn, 2, cache_slots, cache_store, cache_used, grid, p, edges, sines,
                                               cosines, grounds, time_indexed, tq, x, w, current, v, voltage, energies,
                                               c_start, c_work, c_end, p_start, p_mid, p_end)
        else:
            for j in range(N_ENERGIES):
                energies[j] = trial[j]
            x, w, current, v = nx, nw, ni, nv
    return x, w, current, v, nano_used


@njit(cache=True)
def advance(state, t0, n_sub, h, cache_slots, cache_store, cache_used, grid,
            p, edges, sines, cosines, grounds, time_indexed, mode, command, log, row, energies):
    """Integrate ``n_sub`` sub-steps of length ``h`` with the converter command held (as
    :func:`offroad_mpc.physics.integrator.advance`, with the vehicle speed as a fourth state).

    ``cache_*``: the propagator cache of :func:`new_cache` (filled on use); ``grid``: the
    stiffness grids of :func:`stiffness_grid`. ``sines``, ``cosines``, ``grounds`` are padded
    (:func:`road_index`). Returns the time spent at a converter limit [s].
    """
    x = state[0]
    w = state[1]
    current = state[2]
    v = state[3]
    saturated_time = 0.0
    p_start = np.empty(N_ENERGIES)
    p_mid = np.empty(N_ENERGIES)
    p_end = np.empty(N_ENERGIES)
    trial = np.empty(N_ENERGIES)
    c_start = np.empty(N_CONTACT)
    c_work = np.empty(N_CONTACT)
    c_end = np.empty(N_CONTACT)
    nano_budget = NANO_CROSSINGS
    previous_voltage = np.nan
    coordinate = p[P_VNOM] * t0 if time_indexed else x
    contact_at(p, edges, sines, cosines, grounds, coordinate, w, v, c_start)
    for k in range(n_sub):
        t = t0 + k * h
        saturated = False
        coordinate = p[P_VNOM] * t if time_indexed else x
        if mode == MODE_VOLTAGE:
            voltage, saturated = limited(command, p[P_VLIM])
        else:
            # dead-beat current loop at the sub-step rate (as in the rigid kernel): the voltage that
            # brings I to the reference at the end of the sub-step by the ETD1 propagation
            reference, saturated = limited(command, p[P_ILIM])
            stack, k_used, gear_used, roll_used = propagators(cache_slots, cache_store, cache_used, 0, h, p, grid, c_start)
            phi0 = stack[0]
            phi1 = stack[1]
            n0w, _, n0v = remainder(p, c_start, w, current, v, 0.0, k_used, gear_used, roll_used)
            free = (phi0[2, 0] * x + phi0[2, 1] * w + phi0[2, 2] * current + phi0[2, 3] * v
                    + phi1[2, 1] * n0w + phi1[2, 3] * n0v)
            effective = (reference - free) * p[P_L] / phi1[2, 2]
            voltage, clipped = converter_output(p, effective, current)
            saturated = saturated or clipped
        if voltage != previous_voltage:  # the powers at the start depend on the voltage held
            powers_of(p, cosines, sines, grounds, c_start, w, current, v, voltage, p_start)
            previous_voltage = voltage
        for j in range(N_ENERGIES):
            trial[j] = energies[j]
        nx, nw, ni, nv, coordinate_a = etd_step(h, 0, cache_slots, cache_store, cache_used, grid, p, edges, sines,
                                                cosines, grounds, time_indexed, t, x, w, current, v, voltage, trial,
                                                c_start, c_work, c_end, p_start, p_mid, p_end)
        if np.isnan(coordinate_a) or road_index(edges, coordinate_a) != road_index(edges, coordinate):
            x, w, current, v, nano_used = refined_step(
                h, cache_slots, cache_store, cache_used, grid, p, edges, sines, cosines, grounds, time_indexed, t, x,
                w, current, v, voltage, energies, c_start, c_work, c_end, p_start, p_mid, p_end, trial, nano_budget)
            nano_budget -= nano_used
        else:
            for j in range(N_ENERGIES):
                energies[j] = trial[j]
            x, w, current, v = nx, nw, ni, nv
        # the end state's contact and powers are the next sub-step's start
        for j in range(N_CONTACT):
            c_start[j] = c_end[j]
        for j in range(N_ENERGIES):
            p_start[j] = p_end[j]
        if saturated:
            saturated_time += h
        je = int(c_end[C_ROAD])
        r = row + k
        log[r, TIME] = t + h
        log[r, POSITION] = x
        log[r, MOTOR_SPEED] = w
        log[r, CURRENT] = current
        log[r, VOLTAGE] = voltage
        log[r, SLOPE] = math.atan2(sines[je], cosines[je])
        log[r, LOAD_TORQUE] = c_end[C_TORQUE]
        log[r, SATURATED] = 1.0 if saturated else 0.0
        log[r, VEHICLE_SPEED] = v
        log[r, SLIP] = c_end[C_SLIP]
        log[r, CONTACT_FORCE] = c_end[C_FORCE]
        log[r, VEHICLE_ACCELERATION] = (c_end[C_FORCE] - c_end[C_STATIC]) / p[P_MV]
        for j in range(N_ENERGIES):
            log[r, FIRST_ENERGY + j] = energies[j]
    state[0] = x
    state[1] = w
    state[2] = current
    state[3] = v
    return saturated_time


def stiffness_grid(p: np.ndarray, step_s: float, largest: float, most_negative: float, largest_gear: float,
                   largest_roll: float) -> np.ndarray:
    """The grids of the linear part's stiffnesses, as :func:`grid_index` reads them: the contact's
    (zero, then positive values from ``k_low``, where ``k h / m_red`` is :data:`STIFFNESS_FLOOR`, up to
    at least ``largest``, negative ones down to at least ``-most_negative``) [N s/m], the gearbox
    band's on the wheel (from ``STIFFNESS_FLOOR J / h`` up to ``largest_gear``) [N m s] and the
    rolling band's on the vehicle (from ``STIFFNESS_FLOOR m_v / h`` up to ``largest_roll``) [N s/m],
    all in the ratio :data:`STIFFNESS_RATIO`."""
    reduced = 1.0 / (1.0 / p[P_MV] + p[P_R_OVER_I] ** 2 / p[P_JM])
    ratio = math.log(STIFFNESS_RATIO)

    def count(low: float, high: float) -> int:
        return max(1, int(math.ceil(math.log(max(high, low) / low) / ratio)) + 2)

    k_low = STIFFNESS_FLOOR * reduced / step_s
    gear_low = STIFFNESS_FLOOR * p[P_JM] / step_s
    roll_low = STIFFNESS_FLOOR * p[P_MV] / step_s
    return np.array([k_low, ratio, count(k_low, largest), count(k_low, most_negative), gear_low,
                     count(gear_low, largest_gear), roll_low, count(roll_low, largest_roll)], dtype=float)


def new_cache(grid: np.ndarray, slots: int = CACHE_SLOTS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An empty propagator cache for the grids: ``(slots index, stacks, used count)`` per level."""
    shape = (3, 1 + int(grid[G_K_POSITIVE]) + int(grid[G_K_NEGATIVE]), 2 + int(grid[G_GEAR_COUNT]),
             2 + int(grid[G_ROLL_COUNT]))
    return np.full(shape, -1, dtype=np.int64), np.zeros((3, slots, 5, 4, 4)), np.zeros(3, dtype=np.int64)


def linear_matrix(p: np.ndarray, k: float, gear: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """:func:`linear_matrix_of` (for tests and diagnostics)."""
    return linear_matrix_of(p, float(k), float(gear), float(roll))


@njit(cache=True)
def _block_exponential(block):
    """``exp(block)`` by scaling and squaring with a Taylor series (norm <= 1/4 after scaling: the
    truncation after 18 terms is below 1e-22 relative)."""
    n = block.shape[0]
    norm = 0.0
    for j in range(n):
        column = 0.0
        for i in range(n):
            column += abs(block[i, j])
        norm = max(norm, column)
    squarings = 0
    if norm > 0.25:
        squarings = int(math.ceil(math.log2(norm / 0.25)))
    scaled = block / (2.0 ** squarings)
    result = np.eye(n)
    term = np.eye(n)
    for order in range(1, 19):
        term = term @ scaled / order
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


@njit(cache=True)
def phi_stack(a, h):
    """(exp(hA), h phi1(hA), h phi2(hA), exp(hA/2), h/2 phi1(hA/2)) from block exponentials
    ``exp([[hA, I, 0], [0, 0, I], [0, 0, 0]])`` (Higham, Functions of Matrices, 2008, 10.7.4)."""
    n = a.shape[0]
    out = np.empty((5, n, n))
    for level, step in enumerate((h, 0.5 * h)):
        block = np.zeros((3 * n, 3 * n))
        for i in range(n):
            for j in range(n):
                block[i, j] = a[i, j] * step
            block[i, n + i] = 1.0
            block[n + i, 2 * n + i] = 1.0
        e = _block_exponential(block)
        if level == 0:
            out[0] = e[:n, :n]
            out[1] = e[:n, n:2 * n] * step
            out[2] = e[:n, 2 * n:] * step
        else:
            out[3] = e[:n, :n]
            out[4] = e[:n, n:2 * n] * step
    return out
