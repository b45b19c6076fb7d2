"""Ditch controllers: preview from the map only, economic MPC limits and energy, thesis MPC-V."""

import numpy as np
import pytest

from offroad_mpc.control.controllers.base import Measurement, Preview
from offroad_mpc.control.controllers.preview_mpc import static_load_torque
from offroad_mpc.control.controllers.schemes import build_controller
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.physics.plant import Plant
from offroad_mpc.sim.runner import run_optimum, run_scheme
from offroad_mpc.sim.simulate import simulate
from offroad_mpc.sim.summary import summarize
from offroad_mpc.studies.horizon import horizon_study
from offroad_mpc.studies.slope_grid import check, slope_grid

START = Measurement(time_s=0.0, position_m=0.0, motor_speed_rad_s=0.0, armature_current_A=0.0, armature_voltage_V=0.0, ground_speed_mps=0.0)


def test_mpc_voltage_first_prediction_ignores_road_it_cannot_reach(params):
    # 400 steps of 20 ms at most 3 m/s reach 24 m: a change of the road beyond that cannot matter
    near = Terrain.from_segments([(1.2, 0), (1.5, -47), (1.1, 13), (0.5, 0), (30.0, 0.0)])
    far = Terrain.from_segments([(1.2, 0), (1.5, -47), (1.1, 13), (0.5, 0), (26.0, 0.0), (4.0, 20.0)])
    predictions = []
    for road in (near, far):
        controller = build_controller("mpc_voltage", Scenario())
        controller.step(START, Preview(road))
        predictions.append(controller.last_info.predicted_outputs)
    np.testing.assert_array_equal(predictions[0], predictions[1])
    # ... while the ditch ahead does shape the plan: the same controller on a level road plans otherwise
    controller = build_controller("mpc_voltage", Scenario())
    controller.step(START, Preview(Terrain.from_segments([(40.0, 0.0)])))
    assert np.max(np.abs(controller.last_info.predicted_outputs - predictions[0])) > 1.0


def test_economic_mpc_plan_ignores_road_beyond_its_window(params):
    # the controller knows where the finish is, not the shape of the road beyond what it sees:
    # two roads to the same finish that differ only there give the same plan
    near = Terrain.from_segments([(1.2, 0), (1.5, -47), (1.1, 13), (0.5, 0), (5.0, 0.0)])
    plans = []
    for road in (near, Terrain.from_segments([(1.2, 0), (1.5, -47), (1.1, 13), (0.5, 0), (5.0, 10.0)])):
        controller = build_controller("economic_mpc", Scenario(), {"horizon_s": 4.0})  # sees 1.9 m
        controller.step(START, Preview(road))
        plans.append(controller.planned(START).speed_mps)
    np.testing.assert_array_equal(plans[0], plans[1])


def test_load_preview_follows_the_planned_positions(params):
    controller = build_controller("mpc_voltage", Scenario(), {"horizon_steps": 50})
    speeds = np.full(51, params.motor_speed_rad_s(1.0))  # 1 m/s: 0.02 m per step
    loads, positions = controller.loads.loads(START, Preview(Terrain.from_segments([(0.5, 0.0), (2.0, 10.0)])), speeds)
    assert positions[25] == pytest.approx(0.5)
    assert loads[10] == pytest.approx(float(static_load_torque(params, np.array(0.0), np.array(speeds[0]))))
    assert loads[30] == pytest.approx(float(static_load_torque(params, np.radians(10.0), np.array(speeds[0]))))


@pytest.fixture(scope="module")
def economic_run():
    return run_scheme(Scenario(), "economic_mpc")


def test_economic_mpc_crosses_within_every_limit(economic_run):
    s = economic_run.summary.to_record()
    sig = economic_run.signals
    assert s["crossed"] and s["practicable"] and not s["stalled"]
    assert s["crossing_time_s"] <= 14.0
    assert np.max(np.abs(sig["armature_voltage_V"])) <= 4.3 + 1e-12
    assert np.max(np.abs(sig["armature_current_A"])) <= 8.0
    assert s["max_speed_mps"] <= 3.0
    assert s["energy_balance_residual"] <= 5e-3


def test_economic_mpc_plans_once_at_rest_and_checks_its_deadline(economic_run):
    # starting from rest it re-plans every period until it moves: the same window at the same
    # multiplier, whose value function is reused (the pinned default run is unchanged by it)
    controller = economic_run.summary.controller
    assert controller["reused_value_functions"] >= 1
    assert controller["replans"] > controller["reused_value_functions"]
    # with the finish in view the arrival is still checked (fewer times when there is time to spare)
    assert controller["deadline_checks"] >= 1
    assert controller["deadline_relaxed_steps"] == 0


def test_economic_mpc_energy_against_the_optimum_and_the_tuned_pid(economic_run, params, ditch):
    _, optimum = run_optimum(Scenario())
    drawn = economic_run.summary.energy_drawn_to_cross_J
    # measured 1.002 of the certified optimum (2.902 J)
    assert drawn <= 1.02 * optimum.energy_drawn_to_cross_J
    assert optimum.optimum["certified"]
    pid = run_scheme(Scenario(), "pid_voltage_tuned").summary
    assert drawn <= 0.4 * pid.energy_drawn_to_cross_J


def test_mpc_voltage_short_horizon_smoke(params, ditch):
    plant = Plant(params, ditch)
    with_preview = build_controller("mpc_voltage", Scenario(), {"horizon_steps": 50})
    ablation = build_controller("mpc_voltage", Scenario(), {"horizon_steps": 50, "preview": False})
    runs = [summarize(simulate(plant, controller, 4.0)) for controller in (with_preview, ablation)]
    for run in runs:
        assert run.energy_balance_residual <= 5e-3
    assert with_preview.describe()["mean_preview_iterations"] >= 1
    # the move-agreement test settles the preview iteration on most steps
    assert with_preview.describe()["preview_converged_fraction"] >= 0.5
    assert runs[0].energy_drawn_J != pytest.approx(runs[1].energy_drawn_J, rel=1e-6)


def test_mpc_current_measures_chi_as_the_thesis_describes(params):
    controller = build_controller("mpc_current", Scenario(), {"horizon_steps": 20})
    controller.reset()
    m = Measurement(time_s=0.0, position_m=0.0, motor_speed_rad_s=10.0, armature_current_A=0.5, armature_voltage_V=2.0, ground_speed_mps=0.07)
    chi = controller.measured_outputs(m)
    # S_a integrates the applied voltage over the period; chi_1 = S_a - L_a I_a / 0.98 (2-51)
    assert chi[0] == pytest.approx(2.0 * 0.02 - 0.7e-3 * 0.5 / 0.98)
    assert chi[1] == 10.0
    assert controller.manipulated_variable.value == "current"


def test_horizon_study_small(params):
    rows = horizon_study(Scenario(), horizons_s=(4.0, 6.0), schemes=("economic_mpc",), workers=1)
    assert [r["horizon_s"] for r in rows] == [4.0, 6.0]
    assert all(r["practicable"] for r in rows)


def test_slope_grid_checks_on_two_corners():
    rows = slope_grid(Scenario(), downhills_deg=(-47.0,), uphills_deg=(0.0, 13.0), workers=1)
    summary = check(rows)
    assert summary["economic_mpc_misses_where_optimum_crosses"] == []
    steep = rows[0]  # -47 / 0: a drop to exploit
    assert steep["economic_mpc_drawn_to_cross_J"] <= 0.4 * steep["pid_voltage_tuned_drawn_to_cross_J"]
    assert 0.9 <= summary["economic_over_optimum"]["max"] <= 1.2
