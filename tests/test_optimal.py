"""The energy-optimal crossing (dynamic programming) against hand-checkable cases and its limits."""

import numpy as np
import pytest

from offroad_mpc.control.planning.spatial_dp import optimal_crossing
from offroad_mpc.core.errors import InputError
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.sim.summary import summarize_optimum

THESIS = dict(window_s=14.0, objective="energy_drawn", speed_limit_mps=3.0)
"""The thesis's 14 s window and our 3 m/s limit, energy drawn."""


def crossing(params, terrain, **changes):
    return optimal_crossing(params, terrain, **{**THESIS, "dx_m": 0.02, "dv_mps": 0.02, **changes})


def test_frictionless_flat_road_matches_an_independent_convex_optimum(params):
    # No rolling resistance, damping, brush drop or gearbox loss, on a level road. The energy drawn
    # is then the copper loss plus the kinetic energy: with forward currents only, a convex
    # quadratic in the current profile, and the distance by the deadline is linear in it. Solved
    # here as a QP over 400 piecewise-constant currents (scipy SLSQP), independently of the DP.
    from scipy.optimize import minimize

    p = params.replace(rolling_resistance=0.0, damping_Nm_s_per_rad=0.0, brush_drop_fraction=0.0, gearbox_efficiency=1.0)
    length, window = 4.0, 10.0
    n, J, i, r, K, R = p.motor_count, p.effective_inertia_kg_m2, p.gear_ratio, p.wheel_radius_m, p.torque_constant_Nm_per_A, p.armature_resistance_ohm
    steps = 400
    h = window / steps
    # shaft speed at the end: (K / J) h sum(I); distance: (r / i) sum over steps of the mean speed x h
    weights = (r / i) * (K / J) * h * h * (steps - np.arange(steps) - 0.5)

    def energy(currents):
        speed = (K / J) * h * np.sum(currents)
        return n * (R * h * np.sum(currents**2) + 0.5 * J * speed**2)

    solution = minimize(energy, np.full(steps, 0.3), method="SLSQP", bounds=[(0.0, p.current_limit_A)] * steps,
                        constraints=[{"type": "ineq", "fun": lambda c: weights @ c - length, "jac": lambda c: weights}],
                        options={"maxiter": 500, "ftol": 1e-12})
    assert solution.success
    result = optimal_crossing(p, Terrain.from_segments([(length, 0.0)]), window_s=window, objective="energy_drawn",
                              speed_limit_mps=1.5, dx_m=0.02, dv_mps=0.01)
    assert result.feasible and result.crossing_time_s <= window + 1e-9
    assert result.energy_drawn_J == pytest.approx(solution.fun, rel=0.01)
    # the profile accelerates with a falling current, then coasts at constant speed with none
    coasting = np.isclose(result.current_A, 0.0, atol=1e-9)
    assert coasting.mean() > 0.3
    assert np.all(np.diff(result.speed_mps[: np.argmax(result.speed_mps) + 1]) >= -1e-12)


def test_time_window_is_met_by_the_multiplier(params):
    road = Terrain.from_segments([(3.0, 0.0)])
    slow = crossing(params, road, window_s=60.0)
    fast = crossing(params, road, window_s=5.0)
    assert fast.crossing_time_s <= 5.0 + 1e-9 and fast.time_multiplier > 0
    assert fast.energy_drawn_J > slow.energy_drawn_J


def test_optimum_on_the_ditch_respects_every_limit_and_converges(params, ditch):
    # refining the position step and the speed step independently changes the optimum by < 0.5 %
    # (the earlier planner, rounding each step's end speed to its grid, was stuck at 3.85 J here)
    base = crossing(params, ditch)
    for result in (base, crossing(params, ditch, dx_m=0.01), crossing(params, ditch, dv_mps=0.01)):
        assert result.feasible and result.crossing_time_s <= 14.0
        assert np.max(np.abs(result.voltage_V)) <= 4.3 * (1 + 1e-9)
        assert np.max(np.abs(result.current_A)) <= 8.0 * (1 + 1e-9)
        assert result.max_speed_mps <= 3.0 * (1 + 1e-9)
        assert result.speed_mps[0] == 0.0 and result.position_m[-1] == pytest.approx(4.3)
        assert result.energy_drawn_J == pytest.approx(base.energy_drawn_J, rel=5e-3)
    # independent reference (a separate DP in kinetic energy with PCHIP cost-to-go, and a CasADi
    # collocation of the full model, written without this code): 2.90 J drawn to cross
    assert base.energy_drawn_J == pytest.approx(2.90, rel=0.01)
    # crediting regeneration can only lower the energy
    credited = crossing(params, ditch, objective="energy")
    assert credited.energy_J <= base.energy_J + 1e-9


def test_impossible_limits_are_reported_not_invented(params, ditch):
    result = crossing(params.replace(voltage_limit_V=0.1), Terrain.from_segments([(1.0, 10.0)]))
    assert not result.feasible and summarize_optimum(result, params.motor_count).crossed is False
    assert "no admissible" in result.notes[0]
    with pytest.raises(InputError, match="dx_m"):
        crossing(params, ditch, dx_m=0.0)
    with pytest.raises(InputError, match="objective"):
        crossing(params, ditch, objective="cheap")


def _quasi_static_rhs(params, slope, voltage=None, current=None, frozen_damping_speed=None):
    """d(x, w, charge)/dt of the quasi-static motor, written here from (2-1), (2-2) and the wheel load
    of docs/model.md (forward motion, gearbox by power flow), independently of the planner's code. With
    ``frozen_damping_speed`` the damping torque is b times that speed (the planner's stated model
    for a held current)."""
    p = params
    weight = p.mass_kg * p.gravity_mps2
    wheel = weight * p.wheel_radius_m / p.motor_count * (p.rolling_resistance * np.cos(slope) + np.sin(slope))
    load = wheel / (p.gear_ratio * p.gearbox_efficiency) if wheel >= 0 else wheel * p.gearbox_efficiency / p.gear_ratio
    K, R, beta = p.torque_constant_Nm_per_A, p.armature_resistance_ohm, p.brush_drop_fraction

    def rhs(t, y):
        w = y[1]
        if current is not None:
            i = current
        else:  # V - beta |V| sign(I) - R I - K w = 0, the brush drop opposing the current
            i = (voltage - beta * abs(voltage) - K * w) / R
            if i <= 0:
                i = min((voltage + beta * abs(voltage) - K * w) / R, 0.0)
        damping = p.damping_Nm_s_per_rad * (w if frozen_damping_speed is None else frozen_damping_speed)
        return [w * p.wheel_radius_m / p.gear_ratio, (K * i - damping - load) / p.effective_inertia_kg_m2, i]

    return rhs


@pytest.mark.parametrize("slope_deg, v_a, current", [(0.0, 0.5, 1.0), (13.0, 1.2, 0.5), (-47.0, 2.0, -3.0), (-20.0, 0.0, 0.3)])
def test_held_current_transition_is_exact(params, slope_deg, v_a, current):
    # the planner's closed form against scipy's integration of the same dynamics until x = ds
    # (damping, 1e-6 N m s/rad, is taken at the start speed by the planner: a 1e-6 effect)
    from scipy.integrate import solve_ivp

    from offroad_mpc.control.planning import transitions as tr

    c = tr.robot_constants(params)
    slope = np.radians(slope_deg)
    ds = 0.05
    v_b, dt, energy, drawn, _, _ = tr.transition(c, tr.load_torque(c, slope), ds, v_a, current)
    ratio = params.gear_ratio / params.wheel_radius_m
    event = lambda t, y: y[0] - ds  # noqa: E731
    event.terminal = True
    # the planner's model (damping at the start speed): exact
    frozen = solve_ivp(_quasi_static_rhs(params, slope, current=current, frozen_damping_speed=ratio * v_a), (0, 10),
                       [0.0, ratio * v_a, 0.0], events=event, rtol=1e-11, atol=1e-12)
    assert frozen.t_events[0][0] == pytest.approx(dt, rel=1e-8)
    assert frozen.y_events[0][0][1] / ratio == pytest.approx(v_b, rel=1e-8)
    # against the damping at the instantaneous speed: the acceleration then differs by at most
    # b |w_b - w_a| over the net torque, a bound on the relative error of time and speed
    solution = solve_ivp(_quasi_static_rhs(params, slope, current=current), (0, 10), [0.0, ratio * v_a, 0.0],
                         events=event, rtol=1e-11, atol=1e-12)
    torque = params.torque_constant_Nm_per_A * current - params.damping_Nm_s_per_rad * ratio * v_a - tr.load_torque(c, slope)
    bound = params.damping_Nm_s_per_rad * ratio * abs(v_b - v_a) / abs(torque)
    assert abs(solution.t_events[0][0] - dt) <= bound * dt
    assert abs(solution.y_events[0][0][1] / ratio - v_b) <= bound * max(v_b, v_a)
    # the energy of the step: V I with V = (R I + K w) / (1 -+ beta), the brush drop opposing the
    # current, integrated over the exact trajectory (dense output, 20001 points)
    dense = solve_ivp(_quasi_static_rhs(params, slope, current=current, frozen_damping_speed=ratio * v_a), (0, dt),
                      [0.0, ratio * v_a, 0.0], rtol=1e-11, atol=1e-12, dense_output=True)
    times = np.linspace(0.0, dt, 20001)
    net = params.armature_resistance_ohm * current + params.torque_constant_Nm_per_A * dense.sol(times)[1]
    beta = params.brush_drop_fraction * (1.0 if current >= 0 else -1.0)
    voltage = np.where(net >= 0, net / (1 - beta), net / (1 + beta))
    power = params.motor_count * voltage * current
    assert energy == pytest.approx(np.trapezoid(power, times), rel=1e-6)
    assert drawn == pytest.approx(np.trapezoid(np.maximum(power, 0.0), times), rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("slope_deg, v_a, voltage", [(13.0, 1.6, 4.3), (0.0, 0.2, 4.3), (-47.0, 2.5, -4.3), (5.0, 1.0, 4.3)])
def test_held_voltage_transition_is_exact(params, slope_deg, v_a, voltage):
    from scipy.integrate import solve_ivp

    from offroad_mpc.control.planning import transitions as tr

    c = tr.robot_constants(params)
    slope = np.radians(slope_deg)
    ds = 0.05
    v_b, dt, energy, drawn, mean_current = tr.transition_at_voltage(c, tr.load_torque(c, slope), ds, v_a, voltage, 3.0)
    ratio = params.gear_ratio / params.wheel_radius_m
    event = lambda t, y: y[0] - ds  # noqa: E731
    event.terminal = True
    solution = solve_ivp(_quasi_static_rhs(params, slope, voltage=voltage), (0, 10), [0.0, ratio * v_a, 0.0],
                         events=event, rtol=1e-11, atol=1e-12)
    assert solution.t_events[0][0] == pytest.approx(dt, rel=1e-7)
    assert solution.y_events[0][0][1] / ratio == pytest.approx(v_b, rel=1e-7)
    charge = solution.y_events[0][0][2]
    assert energy == pytest.approx(params.motor_count * voltage * charge, rel=1e-6)


def test_current_bounds_sit_on_the_limits(params):
    # the strongest acceleration from 1.5 m/s on the level is limited by the voltage at the end of
    # the step (the back-emf grows), the strongest braking on the 47 deg drop by the current limit
    from offroad_mpc.control.planning import transitions as tr

    c = tr.robot_constants(params)
    for slope, v_a in ((0.0, 1.5), (np.radians(-47.0), 2.5), (np.radians(13.0), 0.3)):
        load = tr.load_torque(c, slope)
        lower, upper = tr.current_bounds(c, load, 0.02, v_a, 3.0)
        for current in (lower, upper):
            _, _, _, _, v_start, v_end = tr.transition(c, load, 0.02, v_a, current)
            at_limit = max(abs(v_start), abs(v_end)) == pytest.approx(4.3, rel=1e-9) or abs(current) == pytest.approx(8.0)
            stops = tr.transition(c, load, 0.02, v_a, current)[0] <= 1e-6
            assert at_limit or stops, (slope, v_a, current)
