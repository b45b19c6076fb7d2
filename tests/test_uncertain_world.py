"""The uncertain world: drawn robots, the measurement chain, online estimation, the robust economic
MPC's decisions and the campaign's store."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offroad_mpc.control.controllers.base import Controller, Measurement, Preview
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.scenario import Scenario, TerrainSpec
from offroad_mpc.core.uncertainty import MeasurementSettings, ParameterSpread, UncertaintySettings, draw_robot
from offroad_mpc.physics.plant import Converter, build_plant
from offroad_mpc.sim.runner import run_optimum
from offroad_mpc.sim.simulate import simulate
from offroad_mpc.sim.uncertain_loop import SensedLoop
from offroad_mpc.sim.uncertain_run import run_uncertain
from offroad_mpc.studies.robustness import Level, RobustnessSpec, aggregate, campaign, outcomes
from offroad_mpc.studies.store import ResultStore


def test_drawn_robots_stay_within_the_spread_and_repeat_with_the_seed():
    nominal = RobotParams()
    spread = ParameterSpread()
    robots = [draw_robot(nominal, spread, np.random.default_rng([7, k])) for k in range(200)]
    masses = np.array([r.mass_kg for r in robots]) / nominal.mass_kg - 1
    radii = np.array([r.wheel_radius_m for r in robots]) / nominal.wheel_radius_m - 1
    assert masses.min() >= -0.2 and masses.max() <= 0.2 and masses.std() > 0.1  # uniform +-20 %: std 11.5 %
    assert radii.min() >= -0.05 and radii.max() <= 0.05
    assert draw_robot(nominal, spread, np.random.default_rng([7, 3])) == robots[3]
    # a level at half the spread draws the same variates, halved
    half = draw_robot(nominal, spread.scaled(0.5), np.random.default_rng([7, 3]))
    assert half.mass_kg / nominal.mass_kg - 1 == pytest.approx(0.5 * masses[3], rel=1e-12)


class Recorder(Controller):
    """Holds a constant voltage and records what it is told (and counts its steps)."""

    name = "recorder"
    manipulated_variable = Converter.VOLTAGE
    period_s = 0.02

    def __init__(self) -> None:
        self.seen: list[Measurement] = []

    def reset(self) -> None:
        self.seen = []

    def step(self, measurement: Measurement, preview: Preview) -> float:
        self.seen.append(measurement)
        return 2.0 + 0.01 * len(self.seen)  # a command that says which step made it


def test_encoder_quantises_the_wheel_angle_and_odometry_uses_the_nominal_radius():
    scenario = Scenario()
    true = scenario.robot.replace(wheel_radius_m=0.092)
    settings = UncertaintySettings(measurement=MeasurementSettings(encoder_counts_per_wheel_rev=1200, current_noise_A=0.0))
    inner = Recorder()
    loop = SensedLoop(inner, true, scenario.robot, settings, 0.02)
    trajectory = simulate(build_plant(scenario.with_changes(robot=true), scenario.build_terrain()), loop, 2.0)
    # the state at control instant k is the log's row k x substeps (row 0: the start)
    true_position = trajectory.column("position_m")[:: trajectory.plant.substeps(0.02)][: len(inner.seen)]
    step = 2 * math.pi / 1200
    assert true_position[-1] > 0.3
    for seen, truth in zip(inner.seen, true_position):
        counts = math.floor(truth / 0.092 / step + 1e-9)
        assert seen.position_m == pytest.approx(counts * step * scenario.robot.wheel_radius_m, abs=1e-12)
    assert inner.seen[-1].position_m < true_position[-1]  # a wheel 3 % larger than assumed: odometry short


def test_command_delay_holds_each_command_for_the_stated_periods():
    scenario = Scenario()
    settings = UncertaintySettings(measurement=MeasurementSettings(command_delay_periods=3))
    loop = SensedLoop(Recorder(), scenario.robot, scenario.robot, settings, 0.02)
    loop.reset()
    preview = Preview(scenario.build_terrain())
    out = [loop.step(Measurement(0.02 * k, 0.0, 0.0, 0.0, 0.0, 0.0), preview) for k in range(6)]
    assert out[:3] == [0.0, 0.0, 0.0]
    assert out[3:] == pytest.approx([2.01, 2.02, 2.03])


def estimate_before_drop(preview: str):
    scenario = Scenario()
    true = scenario.robot.replace(mass_kg=1.2 * scenario.robot.mass_kg)
    settings = UncertaintySettings().model_copy(update={"sensor": UncertaintySettings().sensor.model_copy(
        update={"preview": preview})})
    result = run_uncertain(scenario, "economic_mpc", true, settings, seed=1)
    history = result.controller.inner.history
    # the last estimate while the robot is still on the level approach (the edge is at 1.2 m)
    before = [estimate for _, x, estimate in history if x < 1.15][-1]
    return true, before, result


def test_load_estimate_converges_before_the_drop_with_mass_plus_20_percent():
    # the known answer: the plant's own mass and rolling load; the estimator starts from the nominal
    # robot (5 kg) and sees only the noisy, quantised measurements and the sensed map
    true, estimate, result = estimate_before_drop("sensed")
    lumped = true.mass_kg * true.rolling_resistance
    assert estimate.rolling_load_kg == pytest.approx(lumped, rel=0.05)
    assert estimate.mass_kg == pytest.approx(true.mass_kg, rel=0.05)
    assert result.summary.crossed


def test_robust_economic_mpc_stops_before_a_ditch_it_cannot_leave():
    # a short drop (0.22 m) into a long 40 deg climb (0.96 m rise): no crossing exists
    segments = [(1.2, 0.0), (0.3, -47.0), (1.5, 40.0), (0.5, 0.0)]
    scenario = Scenario().with_changes(terrain=TerrainSpec(segments=segments))
    optimum = run_optimum(scenario.with_changes(schemes={"optimum": {"certify": False}}))[1]
    assert not optimum.crossed
    result = run_uncertain(scenario, "economic_mpc", scenario.robot, UncertaintySettings(spread=ParameterSpread().scaled(0)),
                           seed=2)
    controller = result.summary.controller
    assert controller["cannot_cross"] and "cannot cross" in controller["decision"]
    assert result.summary.final_position_m < 1.2  # at rest on the approach, before the edge
    assert abs(scenario.robot.ground_speed_mps(result.trajectory.column("motor_speed_rad_s")[-1])) < 1e-3  # held


def test_campaign_stores_rows_and_resumes(tmp_path):
    spec = RobustnessSpec(draws=2, schemes=["pid_voltage_tuned"], terrains=["ditch"],
                          levels=[Level(name="perfect", preview="perfect")])
    scenario = Scenario()
    first = campaign(spec, scenario, tmp_path / "r.sqlite", workers=1)
    assert first["computed"] == first["runs"] and first["failed"] == 0
    again = campaign(spec, scenario, tmp_path / "r.sqlite", workers=1)
    assert again["computed"] == 0 and again["already_stored"] == first["runs"]
    with ResultStore(tmp_path / "r.sqlite") as store:
        records = outcomes(spec, store.rows(), scenario)
    assert len(records) == 2 and all(r["optimum_crosses"] for r in records)
    (summary,) = aggregate(records)
    assert summary["draws"] == 2 and summary["eligible"] <= 2
    for record in records:
        if record["crossed"]:
            assert record["energy_ratio"] > 1.0  # nothing beats the true robot's optimum
