"""Adhesion-aware control (issue 16): the planners keep the traction limit, MPC-V's soft traction
outputs, the gradeability and traversability study."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from offroad_mpc.control.motor_models import (
    motor_current_model, motor_voltage_model, with_input_memory, with_traction_outputs,
)
from offroad_mpc.control.planning.spatial_dp import optimal_crossing
from offroad_mpc.core.grounds import ground
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.scenario import PlanningSettings, Scenario
from offroad_mpc.core.terrain import parse_terrain
from offroad_mpc.physics import laws
from offroad_mpc.sim.metrics import slipping
from offroad_mpc.sim.runner import run_optimum, run_scheme
from offroad_mpc.studies.traction import gradeability

G = 9.81
MARGIN = PlanningSettings().traction_margin


def peak(g):
    s = math.log(g.c1 * g.c2 / g.c3) / g.c2
    return g.c1 * (1 - math.exp(-g.c2 * s)) - g.c3 * s


def plan(params, spec, dx=0.02, dv=0.02):
    return optimal_crossing(params, parse_terrain(spec), window_s=14.0, objective="energy_drawn", speed_limit_mps=3.0,
                            dx_m=dx, dv_mps=dv)


def planned_force_ratio(params, crossing, terrain, g):
    """max |F| / (mu_peak share (W/n) cos a) over a plan's steps, F = (W/n)(sin a + f cos a) +
    m_v (v_b^2 - v_a^2) / (2 ds) from the plan's own speeds; and the ratios on the drop."""
    x, v = crossing.position_m, crossing.speed_mps
    slope = np.asarray(terrain.slope_at(0.5 * (x[1:] + x[:-1])))
    share = params.weight_N / params.motor_count
    acceleration = (v[1:] ** 2 - v[:-1] ** 2) / (2 * np.diff(x))
    force = (share * (np.sin(slope) + g.rolling_resistance * np.cos(slope))
             + params.mass_factor * params.mass_kg / params.motor_count * acceleration)
    return np.abs(force) / (peak(g) * params.driven_weight_share * share * np.cos(slope))


def test_the_optimum_keeps_the_traction_limit(params):
    """On wet grass (-20/10 ditch, f = 0.1) the plan's force reaches (1 - margin) of the adhesion and
    never exceeds it; on packed snow (-30/10) the rigid ground's plan would need 1.7 x the adhesion
    on the drop and no plan within the limits exists."""
    grass = ground("grass")
    crossing = plan(params, "ditch:-20,10:grass")
    assert crossing.feasible
    ratios = planned_force_ratio(params, crossing, parse_terrain("ditch:-20,10:grass"), grass)
    assert ratios.max() <= (1 - MARGIN) * (1 + 1e-6)
    assert ratios.max() >= (1 - MARGIN) * 0.999  # the limit binds
    snow = ground("snow_packed")
    rigid = plan(params, "ditch:-30,10")
    assert planned_force_ratio(params, rigid, parse_terrain("ditch:-30,10"), snow).max() > 1.5
    assert not plan(params, "ditch:-30,10:snow_packed").feasible


def test_no_plan_keeps_the_speed_limit_on_gravel(params):
    """Braking at the full adhesion from rest at the top of 1.5 m of 47 deg gravel still reaches
    v^2 = 2 L g (sin a - f cos a - mu_peak share cos a) / Theta_0 > (3 m/s)^2 at the foot: the optimum
    says there is no admissible crossing, the economic MPC does not start and says so."""
    g = ground("gravel")
    a = math.radians(47.0)
    deceleration = G * (math.sin(a) - g.rolling_resistance * math.cos(a) - peak(g) * params.driven_weight_share * math.cos(a))
    foot = math.sqrt(2 * 1.5 * deceleration / params.mass_factor)
    assert foot > 3.0
    assert not plan(params, "ditch:-47,13:gravel").feasible
    scenario = Scenario.create(terrain={"name": "ditch", "ground": "gravel"})
    economic = run_scheme(scenario, "economic_mpc").summary
    assert not economic.crossed and "cannot cross" in economic.controller["decision"]


def test_economic_mpc_near_the_optimum_and_without_spin_on_dry_asphalt():
    scenario = Scenario.create(terrain={"name": "ditch", "ground": "asphalt_dry"},
                               schemes={"optimum": {"certify": False}})
    _, optimum = run_optimum(scenario)
    economic = run_scheme(scenario, "economic_mpc").summary
    assert optimum.crossed and economic.crossed and economic.practicable
    assert economic.energy_drawn_to_cross_J <= 1.05 * optimum.energy_drawn_to_cross_J
    assert not economic.wheels_spun and not economic.wheels_locked
    assert economic.peak_slip < laws.burckhardt_peak(*(getattr(ground("asphalt_dry"), k) for k in ("c1", "c2", "c3")))[0]


def test_mpc_voltage_traction_outputs_are_the_contact_force(params):
    """The two added outputs equal F - F_max and F + F_max with F of laws.required_contact_force_N."""
    model = with_traction_outputs(motor_voltage_model(params), params)
    rng = np.random.default_rng(3)
    p = params
    for _ in range(5):
        w, current, load, upper, lower = rng.normal(size=5) * (50, 1, 0.02, 5, 5)
        y = model.C @ np.array([w, current]) + model.D @ np.array([4.0, load, 0.1, upper, lower])
        acceleration = laws.shaft_acceleration(current, w, load, p.torque_constant_Nm_per_A, p.damping_Nm_s_per_rad,
                                               p.effective_inertia_kg_m2) * p.wheel_radius_m / p.gear_ratio
        force = laws.required_contact_force_N(0.0, p.mass_factor * p.mass_kg / p.motor_count, acceleration)
        assert y[2] == pytest.approx(force + upper) and y[3] == pytest.approx(force + lower)
        assert y[:2] == pytest.approx([w, current])


def test_mpc_voltage_with_the_traction_constraint_slips_less_on_gravel():
    """Gravel, the default ditch, a 2 s horizon: the soft traction constraint (the default on a slip
    ground) against the same MPC-V without it (margin None: the thesis's design)."""
    from offroad_mpc.control.controllers.preview_mpc import MPCVoltage
    from offroad_mpc.physics.plant import build_plant
    from offroad_mpc.sim.simulate import simulate
    from offroad_mpc.sim.summary import summarize

    scenario = Scenario.create(terrain={"name": "ditch", "ground": "gravel"}, simulation={"duration_s": 6.0})
    road = scenario.build_terrain()
    runs = {}
    for label, margin in (("constrained", MARGIN), ("thesis", None)):
        controller = MPCVoltage(scenario.robot, 100, 0.02, (1.0, 0.1, 0.1), traction_margin=margin)
        runs[label] = summarize(simulate(build_plant(scenario, road), controller, 6.0), scenario.simulation)
    assert runs["constrained"].slip_energy_J < 0.6 * runs["thesis"].slip_energy_J
    assert runs["constrained"].peak_slip < runs["thesis"].peak_slip


def test_mpc_current_traction_outputs_are_the_contact_force_of_the_applied_current(params):
    """MPC-I's model keeps the applied current as a state (its MV may not feed through): the next
    state holds the move exactly, the other states move as the discretised model says, and the
    traction outputs are F -+ F_max with that current (the same law as MPC-V's)."""
    base = motor_current_model(params).model.discretize(0.02)
    model = with_traction_outputs(with_input_memory(base, 0, "applied_current"), params, speed_state=1, current_state=2)
    assert model.states == 3 and model.dt == 0.02
    rng = np.random.default_rng(5)
    p = params
    for _ in range(5):
        chi, w, held, current, load, upper, lower = rng.normal(size=7) * (1, 50, 1, 1, 0.02, 5, 5)
        u = np.array([current, load, upper, lower])
        x_next = model.A @ np.array([chi, w, held]) + model.B @ u
        assert x_next[2] == current
        np.testing.assert_allclose(x_next[:2], base.A @ [chi, w] + base.B @ [current, load], rtol=1e-12, atol=1e-12)
        y = model.C @ x_next + model.D @ u
        acceleration = laws.shaft_acceleration(current, x_next[1], load, p.torque_constant_Nm_per_A, p.damping_Nm_s_per_rad,
                                               p.effective_inertia_kg_m2) * p.wheel_radius_m / p.gear_ratio
        force = laws.required_contact_force_N(0.0, p.mass_factor * p.mass_kg / p.motor_count, acceleration)
        assert y[2] == pytest.approx(force + upper) and y[3] == pytest.approx(force + lower)


def wet_asphalt_mpc_current(margin, duration_s=4.0):
    """MPC-I (100-step horizon) on the default ditch on wet asphalt: its summary and its committed steps."""
    from offroad_mpc.control.controllers.preview_mpc import MPCCurrent
    from offroad_mpc.physics.plant import build_plant
    from offroad_mpc.sim.simulate import simulate
    from offroad_mpc.sim.summary import summarize

    scenario = Scenario.create(terrain={"name": "ditch", "ground": "asphalt_wet"}, simulation={"duration_s": duration_s})
    controller = MPCCurrent(scenario.robot, 100, 0.02, (1.0, 0.1), traction_margin=margin)
    steps = []
    commit = controller.mpc.commit
    controller.mpc.commit = lambda info: (steps.append(info), commit(info))
    trajectory = simulate(build_plant(scenario, scenario.build_terrain()), controller, duration_s)
    spinning, locked = slipping(trajectory)
    runaway = np.flatnonzero(spinning | locked)
    first = float(trajectory.time_s[runaway[0]]) if len(runaway) else math.inf
    return summarize(trajectory, scenario.simulation), steps, controller, first


def test_mpc_current_with_the_traction_constraint_slips_less_braking_on_wet_asphalt():
    """Braking on the 47 deg drop on wet asphalt (the grade alone asks 1.5 x the adhesion): the soft
    traction constraint (the default on a slip ground) against the thesis's MPC-I without it. The
    slip energy and the peak slip drop; every committed plan keeps the contact force within the
    limit ``(1 - margin) mu_peak N_d`` plus its slack (ECR 1: the slack in newtons), and until the
    wheels first pass the curve's peak the slack stays below 1 % of that limit. (After that the
    rigid model and its disturbance estimate no longer describe the locked wheel: the plans
    violate the bound by up to thousands of newtons of slack, as they would any output bound.)"""
    constrained, steps, controller, runaway_s = wet_asphalt_mpc_current(MARGIN)
    thesis, _, _, thesis_runaway_s = wet_asphalt_mpc_current(None)
    assert thesis_runaway_s < runaway_s < 3.7  # both lock on the drop (1.2 .. 2.7 m), the constrained later
    assert controller.mpc.solver_name == "stagewise"
    assert constrained.slip_energy_J < 0.9 * thesis.slip_energy_J
    assert constrained.peak_slip < 0.6 * thesis.peak_slip
    g = ground("asphalt_wet")
    limit = laws.traction_limit_N(peak(g), laws.normal_load_N(params_driven_weight(), math.cos(math.radians(47))), MARGIN)
    worst = 0.0
    for k, info in enumerate(steps):
        y = info.predicted_outputs
        assert np.all(y[:, 2] <= info.slack + 1e-6) and np.all(y[:, 3] >= -info.slack - 1e-6)
        if k * 0.02 < runaway_s:
            worst = max(worst, info.slack)
    assert 0 < worst <= 0.01 * limit  # the constraint was active on the drop


def params_driven_weight():
    p = RobotParams()
    return p.driven_weight_share * p.weight_N / p.motor_count


def test_mpc_current_traction_qp_equals_an_independent_cvxpy_solve():
    """One MPC-I step at the top of the wet-asphalt drop, the traction offsets varying along the
    horizon (level road, then the drop): the engine's move and slack equal CVXPY + Clarabel's."""
    from offroad_mpc.control.mpc.cvxpy_reference import solve_reference

    _, steps, controller, _ = wet_asphalt_mpc_current(MARGIN, duration_s=2.76)
    info = steps[-1]
    preview = info._preview
    assert np.ptp(preview[:, 1]) > 5.0  # the bound moves along the horizon (F_static - F_max changes at the edge)
    expected, slack, status = solve_reference(controller.mpc, info.state_estimate, info._previous_input, preview,
                                              info._reference, info._target)
    assert status == "optimal"
    np.testing.assert_allclose(info.move, expected[0], atol=1e-6)
    assert info.slack == pytest.approx(slack, abs=1e-6)


def test_gradeability_by_motor_and_by_adhesion():
    duty_06, full = RobotParams(), RobotParams(voltage_limit_V=7.2)
    uncoated, coated = ground("ramp_uncoated"), ground("ramp_coated")
    # at duty 0.6 the motor limits (12.05 deg) before the uncoated ramp's adhesion (12.5 deg)
    low = gradeability(duty_06, uncoated)
    assert low["motor_deg"] == pytest.approx(12.05, abs=0.01) and low["adhesion_deg"] == pytest.approx(12.5, abs=0.01)
    assert low["limited_by"] == "motor"
    # at full voltage the adhesion limits on the uncoated ramp, the motor (21.3 deg) on the coated one
    assert gradeability(full, uncoated)["limited_by"] == "adhesion"
    high = gradeability(full, coated)
    assert high["limited_by"] == "motor" and high["motor_deg"] == pytest.approx(21.3, abs=0.1)
    assert math.isinf(gradeability(full, ground("rigid"))["adhesion_deg"])


@pytest.mark.slow
def test_traction_map_command(tmp_path):
    result = subprocess.run([sys.executable, "-m", "offroad_mpc.cli", "traction-map", "--ground", "rigid", "--ground",
                             "gravel", "--points", "2", "-q", "--output", str(tmp_path)],
                            capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr
    record = json.loads((tmp_path / "traction_map.json").read_text())
    assert len(record["rows"]) == 8 and (tmp_path / "traction_map.png").stat().st_size > 10_000
    rows = {(r["ground"], r["downhill_deg"], r["uphill_deg"]): r for r in record["rows"]}
    # the level road is crossed on both; the 47/13 ditch by the optimum only on the rigid ground
    assert rows[("gravel", 0.0, 0.0)]["optimum_crossed"] and rows[("rigid", -47.0, 13.0)]["optimum_crossed"]
    assert not rows[("gravel", -47.0, 13.0)]["optimum_crossed"]


def test_the_time_indexed_road_refuses_slip_grounds(params):
    """The time-indexed road (the thesis's Simulink reproduction, rigid contact) takes the rigid
    ground only: its planners see a road that follows the clock, and a ground that follows the clock
    is no ground; a slip ground there is a one-line error, exit status 2 in the CLI."""
    from offroad_mpc.core.errors import InputError
    from offroad_mpc.physics.plant import Plant

    with pytest.raises(InputError, match="road_indexing = 'time'.*rigid ground only, not gravel"):
        Plant(params, parse_terrain("ditch:-30,10:gravel"), road_indexing="time")
    Plant(params, parse_terrain("ditch:-30,10"), road_indexing="time")  # the rigid ditch as before
    result = subprocess.run([sys.executable, "-m", "offroad_mpc.cli", "run", "--terrain", "ditch:-30,10:gravel",
                             "--road-indexing", "time", "--scheme", "open_loop_voltage", "--quiet", "--no-figures"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "road_indexing = 'time'" in result.stderr
