"""The energy-optimal crossing of the full dynamic model by direct collocation (CasADi + IPOPT).

An independent second method for the optimum of :mod:`offroad_mpc.control.planning.spatial_dp`:
where the dynamic program uses the quasi-static motor (inductance dropped), this one optimises the
full model of the plant, per motor::

    J dw/dt = K I - b w - T_w g / i,    T_w = r W (f cos(a) s(v) + sin(a)),  s(v) = clip(v / band)
    L dI/dt = V - beta |V| s_I(I) - R I - K w,                          s_I(I) = clip(I / band_I)
    dx/dt = v = r w / i

with the gearbox factor ``g`` by power flow (``1/eta`` where the motor drives the wheel, ``eta``
where the wheel drives it, linear in ``s(v)`` inside the band, as in the plant), the converter
voltage ``V`` (constant per mesh interval) as the control, ``|V| <= V_max``, ``|I| <= I_max``
and ``v_min <= v <= v_max``, from rest at the start to the finish line within the time window.
The energy drawn is the integral of a slack ``p >= n V I, p >= 0`` (exact at the optimum).

Position is the independent variable (``dt/dx = 1 / v``) on the mesh of the DP's plan, every
interval subdivided ``mesh_factor`` times: slope edges the plan keeps are mesh nodes, so each
interval has one slope; an interval that spans several segments of a rough road takes their mean
slope (the exact rise), as the plan does. The first step, from rest (where ``1 / v`` is
singular), is a short phase with time as the independent variable and a free duration. The robot
may not crawl below ``v_min`` (1 mm/s) between the first and the last node: a plan that creeps
to the edge of a drop slower than that changes its energy by less than a micro-joule.
Each interval has Radau IIA collocation of degree 3. The nonsmooth terms ``|V|`` and ``clip`` are
smoothed (``sqrt(V^2 + eps^2)``, ``(sqrt((z+1)^2 + d^2) - sqrt((z-1)^2 + d^2)) / 2``); the
solve is repeated with the smoothing divided by ten to show that the optimum does not depend on
it. The initial guess is the DP's plan.

How the NLP is posed so that IPOPT converges on long and stepped roads (before, it stopped at its
iteration limit on ISO-rough, hilly and stepped profiles, 540-2100 intervals):

* **residuals scaled**: each collocation equation ``d(state)/dx = rate / v`` is multiplied by
  ``v / h`` (bilinear in the speed, not singular where a plan creeps to an edge at a few mm/s) and
  divided by its row's nominal rate; the current's row is multiplied by ``L`` (volts: the
  armature's time constant ``L / R`` is 0.5 ms, so ``dI/dt`` residuals were 1e3 times the others);
* **variables scaled** (``Opti.set_linear_scale``): motor speed by the gear ratio over the wheel
  radius, time by the plan's crossing time, energy by the plan's energy, slack by their ratio;
* **a consistent warm start**: the first step at the constant acceleration that reaches the plan's
  speed (its nodes and collocation points), the energy at the plan's cumulative step energies and
  the slack at the plan's power drawn (the initial infeasibility fell from about 60 to about 1);
* **a monotone barrier from mu = 1e-5** (IPOPT's adaptive default from 0.1 threw the warm start
  away: on a staircase it went to 18 J from 2.7 J and wandered for 1000 iterations), the exact
  Hessian by CasADi's AD, MUMPS, ``tol`` 1e-8 (unchanged); the smoothing re-solve is
  warm-started in the primal and dual variables.

On a slip ground each interval takes the rolling resistance of the ground at its middle, and the
tangential force the motion needs of a driven wheel, ``F = (W/n)(f cos(a) s(v) + sin(a)) + m_v dv/dt``,
is bounded at every collocation point by the interval's traction ``(1 - margin) mu_peak N_d``
(the least adhesion of the segments it touches), as the dynamic program bounds it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi
import numpy as np

from offroad_mpc.control.planning.spatial_dp import OptimalCrossing
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.physics import laws

MINIMUM_SPEED_MPS = 1e-3
"""Slowest speed allowed after the start, where position is the independent variable [m/s]."""


@dataclass(frozen=True)
class CollocationResult:
    """The collocation optimum: energies of all motors, trajectories at the mesh points."""

    success: bool
    status: str
    energy_drawn_J: float
    energy_J: float
    crossing_time_s: float
    time_s: np.ndarray
    position_m: np.ndarray
    speed_mps: np.ndarray
    current_A: np.ndarray
    voltage_V: np.ndarray
    intervals: int
    smoothing: tuple[float, float]
    iterations: int
    solve_time_s: float
    refined: list[dict[str, float]] = field(default_factory=list)
    """The re-solves with smaller smoothing: smoothing and energy drawn of each."""
    cpu_time_s: float = 0.0
    """CPU time of this process for building and solving (all re-solves) [s]."""

    @property
    def max_speed_mps(self) -> float:
        return float(np.max(self.speed_mps)) if len(self.speed_mps) else 0.0


def _smooth_abs(value, eps):
    return casadi.sqrt(value * value + eps * eps)


def _smooth_clip(value, delta):
    return 0.5 * (casadi.sqrt((value + 1) ** 2 + delta * delta) - casadi.sqrt((value - 1) ** 2 + delta * delta))


def _radau_matrix(tau: np.ndarray) -> np.ndarray:
    """``C[r, j]``: derivative at collocation point ``j`` of the Lagrange basis polynomial of node
    ``r`` (node 0 the interval's start), on [0, 1]."""
    nodes = np.concatenate([[0.0], tau])
    size = len(nodes)
    matrix = np.zeros((size, size))
    for j in range(size):
        polynomial = np.poly1d([1.0])
        for r in range(size):
            if r != j:
                polynomial *= np.poly1d([1.0, -nodes[r]]) / (nodes[j] - nodes[r])
        derivative = np.polyder(polynomial)
        for r in range(size):
            matrix[j, r] = derivative(nodes[r])
    return matrix


def collocate(
    params: RobotParams,
    terrain: Terrain,
    plan: OptimalCrossing,
    window_s: float,
    speed_limit_mps: float,
    objective: str = "energy_drawn",
    mesh_factor: int = 1,
    smoothing: tuple[float, float] = (0.01, 0.01),
    refinements: int = 1,
    tolerance: float = 1e-8,
    max_iterations: int = 1000,
    max_seconds: float = 60.0,
    traction_margin: float = 0.0,
    print_level: int = 0,
    ipopt_options: dict | None = None,
) -> CollocationResult:
    """Optimise the full model's crossing on the mesh of the dynamic program's ``plan`` (its nodes,
    each interval split ``mesh_factor`` times), started from that plan.

    Parameters
    ----------
    smoothing
        ``(eps_V [V], delta)``: the smoothing of ``|V|`` and of the clip functions (relative to their band).
    refinements
        Re-solves with both smoothings divided by ten, each from the previous solution.
    max_iterations, max_seconds
        IPOPT's limits per solve (a solve that hits one is reported as not successful).
    traction_margin
        On a slip ground: the share of the adhesion left unused (the dynamic program's).
    """
    started, cpu_started = time.perf_counter(), time.process_time()
    p = params
    n = p.motor_count
    ratio = p.gear_ratio / p.wheel_radius_m
    weight_radius = p.weight_N * p.wheel_radius_m / n
    vehicle_mass = p.mass_factor * p.mass_kg / n
    tau = np.asarray(casadi.collocation_points(3, "radau"))
    degree = len(tau)
    C = _radau_matrix(tau)
    # the mesh: the plan's nodes, each interval split; the first plan step is the time-domain phase
    nodes = np.asarray(plan.position_m, dtype=float)
    fine = np.concatenate([np.linspace(a, b, mesh_factor + 1)[:-1] for a, b in zip(nodes[1:-1], nodes[2:])] + [nodes[-1:]])
    x_mesh = np.concatenate([[nodes[0]], fine])
    h = np.diff(x_mesh)[1:]  # the position intervals after the first
    count = len(h)
    # each interval's mean slope from the elevations at its ends: its own slope where it lies in one
    # segment, the exact rise where it spans several (a rough road)
    rise = np.diff(np.asarray(terrain.elevation_at(x_mesh[1:]), dtype=float))
    slopes = np.arcsin(np.clip(rise / h, -1.0, 1.0))
    sines, cosines = np.sin(slopes), np.cos(slopes)
    # the ground of each interval (the first phase's too): rolling resistance and traction [N]
    first_slope = float(terrain.slope_at(0.5 * (x_mesh[0] + x_mesh[1])))
    rolling_all, grip_all = _interval_grounds(p, terrain, x_mesh, np.concatenate([[math.cos(first_slope)], cosines]),
                                              traction_margin)
    rolling, grips = rolling_all[1:], grip_all[1:]
    full = np.array([laws.gearbox_factor(weight_radius * (f_ * c_ + s_), 1.0, p.gearbox_efficiency)
                     for s_, c_, f_ in zip(sines, cosines, rolling)])
    w_max = ratio * speed_limit_mps
    w_min = ratio * MINIMUM_SPEED_MPS
    key = "energy_drawn_J" if objective == "energy_drawn" else "energy_J"
    plan_energy = plan.energy_drawn_J if objective == "energy_drawn" else plan.energy_J

    # nominal magnitudes: of the states (time, motor speed, current, energy) and of their rates
    nominal_time = max(float(plan.crossing_time_s), 1.0)
    nominal_energy = max(float(plan_energy), 1.0)
    nominal_power = nominal_energy / nominal_time
    state_scale = casadi.DM([nominal_time, ratio, 1.0, nominal_energy])
    row_scale = casadi.DM([1.0, 1.0 / ratio, p.armature_inductance_H, 1.0 / nominal_power])

    opti = casadi.Opti()
    eps_v = opti.parameter()
    delta = opti.parameter()

    def rates(w, current, voltage, sine, cosine, gear_full, f):
        """(dw/dt, dI/dt, power, tangential force) of the full model at the given points (rows broadcast)."""
        speed = w / ratio
        s = _smooth_clip(speed / p.rolling_speed_band_mps, delta)
        wheel = weight_radius * (f * cosine * s + sine)
        load = wheel * (1 + (gear_full - 1) * s) / p.gear_ratio  # the gearbox law, linear in s(v) in its band
        brush = p.brush_drop_fraction * _smooth_abs(voltage, eps_v) * _smooth_clip(current / p.brush_current_band_A, delta)
        acceleration = (p.torque_constant_Nm_per_A * current - p.damping_Nm_s_per_rad * w - load) / p.effective_inertia_kg_m2
        current_rate = (voltage - brush - p.armature_resistance_ohm * current - p.torque_constant_Nm_per_A * w) \
            / p.armature_inductance_H
        force = wheel / p.wheel_radius_m + vehicle_mass * acceleration / ratio
        return acceleration, current_rate, n * voltage * current, force

    # --- the first step, from rest: time is the independent variable, the duration free
    first_count = 6
    duration = opti.variable()
    start_nodes = opti.variable(4, first_count + 1)  # x, w, I, E
    start_inner = opti.variable(4, degree * first_count)
    start_voltage = opti.variable(1, first_count)
    start_slack = opti.variable(1, degree * first_count)
    start_scale = casadi.DM([1.0, ratio, 1.0, nominal_energy])
    opti.set_linear_scale(start_nodes, casadi.repmat(start_scale, 1, first_count + 1))
    opti.set_linear_scale(start_inner, casadi.repmat(start_scale, 1, degree * first_count))
    opti.set_linear_scale(start_slack, nominal_power)
    opti.subject_to(start_nodes[:, 0] == np.zeros(4))
    opti.subject_to(duration >= 1e-4)
    first_full = laws.gearbox_factor(weight_radius * (rolling_all[0] * math.cos(first_slope) + math.sin(first_slope)),
                                     1.0, p.gearbox_efficiency)
    held = casadi.repmat(start_voltage, degree, 1).reshape((1, degree * first_count))
    acc, irate, power, force = rates(start_inner[1, :], start_inner[2, :], held, math.sin(first_slope),
                                     math.cos(first_slope), first_full, rolling_all[0])
    if np.isfinite(grip_all[0]):
        opti.subject_to(opti.bounded(-grip_all[0], force, grip_all[0]))
    step = duration / first_count
    derivative_of = casadi.vertcat(start_inner[1, :] / ratio, acc, irate, start_slack if objective == "energy_drawn" else power)
    for j in range(degree):
        columns = list(range(j, degree * first_count, degree))
        derivative = C[0, j + 1] * start_nodes[:, :first_count]
        for r in range(degree):
            derivative = derivative + C[r + 1, j + 1] * start_inner[:, list(range(r, degree * first_count, degree))]
        opti.subject_to(row_scale * (derivative / step - derivative_of[:, columns]) == 0)
    opti.subject_to(start_nodes[:, 1:] == start_inner[:, list(range(degree - 1, degree * first_count, degree))])
    opti.subject_to(start_slack >= power)
    opti.subject_to(start_slack >= 0)
    opti.subject_to(opti.bounded(0, start_inner[1, :], w_max))
    opti.subject_to(opti.bounded(-p.current_limit_A, start_inner[2, :], p.current_limit_A))
    opti.subject_to(opti.bounded(-p.voltage_limit_V, start_voltage, p.voltage_limit_V))
    opti.subject_to(start_nodes[0, first_count] == x_mesh[1])
    # --- the rest: position is the independent variable, state (t, w, I, E)
    states = opti.variable(4, count + 1)
    inner = opti.variable(4, degree * count)
    voltage = opti.variable(1, count)
    slack = opti.variable(1, degree * count)
    opti.set_linear_scale(states, casadi.repmat(state_scale, 1, count + 1))
    opti.set_linear_scale(inner, casadi.repmat(state_scale, 1, degree * count))
    opti.set_linear_scale(slack, nominal_power)
    first_time = plan.time_s[1] - plan.time_s[0]
    opti.subject_to(states[0, 0] == duration)
    opti.subject_to(states[1:, 0] == start_nodes[1:, first_count])
    held = casadi.repmat(voltage, degree, 1).reshape((1, degree * count))
    repeat = lambda values: casadi.DM(np.repeat(values, degree)).T  # noqa: E731  per collocation point
    acc, irate, power, force = rates(inner[1, :], inner[2, :], held, repeat(sines), repeat(cosines), repeat(full),
                                     repeat(rolling))
    limited = np.flatnonzero(np.repeat(np.isfinite(grips), degree))
    if len(limited):
        bound = casadi.DM(np.repeat(grips, degree)[limited]).T
        opti.subject_to(opti.bounded(-bound, force[:, limited.tolist()], bound))
    # the collocation equations d(state)/dx = rate / v multiplied by v / h and each row divided by
    # its nominal rate (time, speed, current in volts through L, power): O(1) residuals, bilinear
    # in the speed instead of singular at low speed
    time_rate = casadi.vertcat(casadi.DM.ones(1, degree * count), acc, irate,
                               slack if objective == "energy_drawn" else power)
    per_length = casadi.repmat(casadi.DM(1.0 / h).T, 4, 1)
    for j in range(degree):
        columns = list(range(j, degree * count, degree))
        derivative = C[0, j + 1] * states[:, :count]
        for r in range(degree):
            derivative = derivative + C[r + 1, j + 1] * inner[:, list(range(r, degree * count, degree))]
        speed_here = casadi.repmat(inner[1, columns] / ratio, 4, 1)
        residual = speed_here * derivative * per_length - time_rate[:, columns]
        opti.subject_to(row_scale * residual == 0)
    opti.subject_to(states[:, 1:] == inner[:, list(range(degree - 1, degree * count, degree))])
    opti.subject_to(slack >= power)
    opti.subject_to(slack >= 0)
    opti.subject_to(opti.bounded(w_min, inner[1, :], w_max))
    opti.subject_to(opti.bounded(-p.current_limit_A, inner[2, :], p.current_limit_A))
    opti.subject_to(opti.bounded(-p.voltage_limit_V, voltage, p.voltage_limit_V))
    opti.subject_to(states[0, count] <= window_s)
    opti.minimize(states[3, count])
    # --- initial guess along the plan (times, speeds, currents, energies at the mesh)
    plan_times = np.asarray(plan.time_s) - plan.time_s[0]
    steps_energy = plan.step_energy_drawn_J if objective == "energy_drawn" else plan.step_energy_J
    if steps_energy is not None and len(steps_energy) == len(plan.position_m) - 1:
        spent = np.concatenate([[0.0], np.cumsum(steps_energy)])  # the plan's energy at its nodes
    else:
        spent = plan_energy * plan_times / max(plan_times[-1], 1e-9)
    # the first step at the constant acceleration that reaches the plan's speed at its end
    first_time = max(first_time, 1e-3)
    opti.set_initial(duration, first_time)
    guess_current = plan.current_A[0] if len(plan.current_A) else 0.0
    node_times = np.linspace(0.0, first_time, first_count + 1)
    point_times = (node_times[:-1, None] + (first_time / first_count) * tau[None, :]).ravel()
    for variable, at_time in ((start_nodes, node_times), (start_inner, point_times)):
        share = at_time / first_time
        opti.set_initial(variable, np.vstack([x_mesh[0] + (x_mesh[1] - x_mesh[0]) * share ** 2,
                                              ratio * plan.speed_mps[1] * share, np.full(len(at_time), guess_current),
                                              spent[1] * share]))
    opti.set_initial(start_voltage, plan.voltage_V[0] if len(plan.voltage_V) else 0.0)
    x_nodes = x_mesh[1:]
    x_points = (x_nodes[:-1, None] + h[:, None] * tau[None, :]).ravel()
    for variable, positions in ((states, x_nodes), (inner, x_points)):
        speed = np.maximum(np.sqrt(np.interp(positions, plan.position_m, np.asarray(plan.speed_mps) ** 2)), MINIMUM_SPEED_MPS)
        steps = np.clip(np.searchsorted(plan.position_m, positions) - 1, 0, max(len(plan.current_A) - 1, 0))
        opti.set_initial(variable, np.vstack([np.interp(positions, plan.position_m, plan_times), ratio * speed,
                                              plan.current_A[steps], np.interp(positions, plan.position_m, spent)]))
    middle = 0.5 * (x_nodes[:-1] + x_nodes[1:])
    steps = np.clip(np.searchsorted(plan.position_m, middle) - 1, 0, max(len(plan.voltage_V) - 1, 0))
    opti.set_initial(voltage, plan.voltage_V[steps][None, :])
    # the slack at the plan's power drawn, so that the energy equations hold at the start
    point_steps = np.clip(np.searchsorted(plan.position_m, x_points) - 1, 0, max(len(plan.voltage_V) - 1, 0))
    plan_power = n * np.asarray(plan.voltage_V)[point_steps] * np.asarray(plan.current_A)[point_steps]
    opti.set_initial(slack, (np.maximum(plan_power, 0.0) if objective == "energy_drawn" else plan_power)[None, :])
    opti.set_initial(start_slack, max(n * float(plan.voltage_V[0]) * float(plan.current_A[0]), 0.0) if len(plan.voltage_V) else 0.0)
    # IPOPT (MUMPS, exact Hessian by CasADi's AD): a monotone barrier from a small mu keeps the
    # warm start from the DP plan (the default mu 0.1 pushes it far into the interior first);
    # each re-solve with smaller smoothing is warm-started in the primal and dual variables
    plugin = {"print_time": False, "ipopt.print_level": print_level, "ipopt.sb": "yes"}
    options = {"tol": tolerance, "max_iter": max_iterations, "max_cpu_time": max_seconds,
               "mu_strategy": "monotone", "mu_init": 1e-5, **(ipopt_options or {})}
    opti.solver("ipopt", plugin, options)
    eps, dlt = smoothing
    refined: list[dict[str, float]] = []
    result = None
    iterations = 0
    for level in range(refinements + 1):
        opti.set_value(eps_v, eps)
        opti.set_value(delta, dlt)
        try:
            solution = opti.solve()
            success = True
        except RuntimeError:
            solution = opti.debug
            success = False
        stats = opti.stats()
        iterations += int(stats.get("iter_count", 0))
        refined.append({"eps_V": eps, "delta": dlt, key: float(solution.value(states[3, count])), "success": success,
                        "iterations": int(stats.get("iter_count", 0))})
        if level == 0 or success:
            result = (solution, success, str(stats.get("return_status")), stats, (eps, dlt))
        if not success:
            break
        opti.set_initial(solution.value_variables())
        opti.set_initial(opti.lam_g, solution.value(opti.lam_g))
        if level == 0:
            opti.solver("ipopt", plugin, {**options, "warm_start_init_point": "yes", "mu_init": 1e-7,
                                          "warm_start_bound_push": 1e-9, "warm_start_mult_bound_push": 1e-9})
        eps, dlt = eps / 10.0, dlt / 10.0
    solution, success, status, stats, used = result
    first = np.atleast_2d(np.asarray(solution.value(start_nodes)))
    rest = np.atleast_2d(np.asarray(solution.value(states)))
    first_length = float(solution.value(duration))
    time_s = np.concatenate([first_length * np.arange(first_count) / first_count, rest[0]])
    position_m = np.concatenate([first[0, :first_count], x_nodes])
    speed_mps = np.concatenate([first[1, :first_count], rest[1]]) / ratio
    current_A = np.concatenate([first[2, :first_count], rest[2]])
    voltage_V = np.concatenate([np.atleast_1d(np.asarray(solution.value(start_voltage))).ravel(),
                                np.atleast_1d(np.asarray(solution.value(voltage))).ravel()])
    final = rest[:, -1]
    energy_drawn, energy = _energies(time_s, voltage_V, current_A, n)
    return CollocationResult(
        success=success, status=status,
        energy_drawn_J=float(final[3]) if objective == "energy_drawn" else energy_drawn,
        energy_J=energy if objective == "energy_drawn" else float(final[3]), crossing_time_s=float(final[0]),
        time_s=time_s, position_m=position_m, speed_mps=speed_mps, current_A=current_A, voltage_V=voltage_V,
        intervals=int(count + first_count), smoothing=used, iterations=iterations,
        solve_time_s=time.perf_counter() - started, refined=refined, cpu_time_s=time.process_time() - cpu_started,
    )


def _interval_grounds(p: RobotParams, terrain: Terrain, x_mesh: np.ndarray, cosines: np.ndarray,
                      margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Per mesh interval: the rolling resistance of the ground at its middle and the traction
    ``(1 - margin) mu_peak N_d`` of the least adhesive ground it touches [N] (inf: rigid)."""
    padded = terrain.padded_grounds()
    first = np.searchsorted(terrain.edges_m, x_mesh[:-1], side="right")
    last = np.maximum(np.searchsorted(terrain.edges_m, x_mesh[1:], side="left"), first)
    middle = np.searchsorted(terrain.edges_m, 0.5 * (x_mesh[:-1] + x_mesh[1:]), side="right")
    rolling = np.array([padded[j].rolling_resistance_for(p.rolling_resistance) for j in middle])
    driven = p.driven_weight_share * p.weight_N / p.motor_count
    grips = np.full(len(middle), np.inf)
    for k, (a, b) in enumerate(zip(first, last)):
        touched = [g for g in padded[a:b + 1] if not g.rigid]
        if touched:
            peak = min(laws.burckhardt_peak(g.c1, g.c2, g.c3)[1] for g in touched)
            grips[k] = laws.traction_limit_N(peak, laws.normal_load_N(driven, cosines[k]), margin)
    return rolling, grips


def _energies(times: np.ndarray, voltages: np.ndarray, currents: np.ndarray, motors: int) -> tuple[float, float]:
    """Energy drawn and net energy of the mesh values, the voltage held per interval (for
    reporting the objective not optimised)."""
    power = motors * voltages * 0.5 * (currents[:-1] + currents[1:])
    dt = np.diff(times)
    return float(np.sum(np.maximum(power, 0.0) * dt)), float(np.sum(power * dt))
