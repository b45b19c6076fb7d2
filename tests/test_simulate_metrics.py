"""Simulator and metrics: the summary contract, crossing, stall, window, random robustness."""

import json
import math
import pathlib
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from offroad_mpc.control.controllers import ConstantCommand
from offroad_mpc.control.controllers.base import Controller
from offroad_mpc.core.errors import InputError
from offroad_mpc.core.grounds import ground_table, parse_grounds
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.scenario import Scenario, SimulationSettings
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.physics.plant import Converter, Plant
from offroad_mpc.sim.metrics import energy_balance
from offroad_mpc.sim.runner import run_optimum, run_schemes
from offroad_mpc.sim.simulate import ControllerError, simulate
from offroad_mpc.sim.summary import summarize

sys.path.insert(0, str(pathlib.Path(__file__).parent / "data"))
from pin_default_run import pinned  # noqa: E402

CONTRACT = {
    "scheme", "manipulated_variable", "crossed", "crossing_time_s", "energy_J", "energy_drawn_J",
    "energy_to_cross_J", "energy_drawn_to_cross_J", "peak_power_W", "max_speed_mps", "final_position_m",
    "saturation_time_s", "stalled", "practicable", "energy_balance_residual",
}


@pytest.fixture(scope="module")
def default_runs():
    return {r.scheme: r for r in run_schemes(Scenario())}


def test_summary_contract_for_every_scheme(default_runs):
    assert set(default_runs) == {"open_loop_voltage", "open_loop_current", "pid_voltage", "pid_voltage_tuned", "p_current",
                                 "mpc_voltage", "mpc_current", "economic_mpc"}
    for result in default_runs.values():
        summary = result.summary.to_record()
        assert CONTRACT <= set(summary)
        assert summary["manipulated_variable"] in ("voltage", "current")
        assert summary["energy_balance_residual"] <= 5e-3
        if summary["crossed"]:
            assert 0 < summary["crossing_time_s"] <= 14.0
            assert summary["energy_drawn_to_cross_J"] <= summary["energy_drawn_J"] + 1e-9
        else:
            assert summary["crossing_time_s"] is None and summary["energy_to_cross_J"] is None
        assert summary["energy_drawn_J"] >= summary["energy_J"] - 1e-9


def test_physical_ditch_outcomes(default_runs):
    """What happens on the position-indexed ditch with Table 2-1 (see README, results)."""
    runs = {name: r.summary.to_record() for name, r in default_runs.items()}
    # full voltage keeps the momentum of the 1.1 m drop and crosses, far too fast to be practicable
    assert runs["open_loop_voltage"]["crossed"] and runs["open_loop_voltage"]["max_speed_mps"] > 3.0
    # 135 mA is below the 0.25 A the level road needs: the robot never starts
    assert runs["open_loop_current"]["stalled"] and runs["open_loop_current"]["final_position_m"] < 0.05
    # the thesis's speed loops brake to rated speed on the 13 deg side, beyond the 12.05 deg
    # gradeability, and stall there
    for name in ("pid_voltage", "p_current"):
        assert not runs[name]["crossed"] and runs[name]["stalled"]
        assert 2.7 < runs[name]["final_position_m"] < 3.8
    assert runs["pid_voltage_tuned"]["practicable"]
    # the thesis MPC-V settings (V weight 1 against speed weight 0.1) also give up on the climb
    assert not runs["mpc_voltage"]["crossed"] and runs["mpc_voltage"]["stalled"]
    assert not runs["mpc_current"]["crossed"] and runs["mpc_current"]["stalled"]
    assert runs["economic_mpc"]["practicable"]


def test_crossing_time_and_energy_are_interpolated_at_the_finish(default_runs):
    result = default_runs["open_loop_voltage"]
    t, x = result.signals["time_s"], result.signals["position_m"]
    crossing = result.summary.crossing_time_s
    assert np.interp(crossing, t, x) == pytest.approx(4.3, abs=1e-6)
    assert result.summary.energy_to_cross_J == pytest.approx(np.interp(crossing, t, result.signals["energy_J"]))


def test_stall_needs_half_a_second_below_one_percent_of_rated(params):
    flat = Terrain.from_segments([(100.0, 0.0)])
    trajectory = simulate(Plant(params, flat), ConstantCommand("c", Converter.VOLTAGE, 0.0, 0.02), 2.0)
    assert summarize(trajectory).stalled
    assert not summarize(trajectory, SimulationSettings(stall_duration_s=2.5)).stalled


def test_window_limits_the_energy(params, ditch):
    trajectory = simulate(Plant(params, ditch), ConstantCommand("c", Converter.VOLTAGE, 4.3, 0.02), 4.0)
    full = summarize(trajectory, SimulationSettings(window_s=4.0)).to_record()
    short = summarize(trajectory, SimulationSettings(window_s=1.0)).to_record()
    assert short["window_s"] == pytest.approx(1.0)
    assert short["energy_drawn_J"] < full["energy_drawn_J"]
    assert not short["crossed"] and full["crossed"]


class Broken(Controller):
    name = "broken"
    manipulated_variable = Converter.VOLTAGE
    period_s = 0.02

    def step(self, measurement, preview):
        return float("nan")


def test_nan_command_is_an_error_not_a_result(params, ditch):
    with pytest.raises(ControllerError, match="non-finite"):
        simulate(Plant(params, ditch), Broken(), 1.0)


def test_duration_must_fit_the_period(params, ditch):
    with pytest.raises(InputError, match="whole number"):
        simulate(Plant(params, ditch), ConstantCommand("c", Converter.VOLTAGE, 1.0, 0.02), 1.01)


@pytest.mark.xfail(strict=True, reason="issue 14, open: a light robot whose current settles inside the brush "
                   "band (1 kg, 0.25 ohm, 0.1 mH, 3 V on level road) leaves 0.77 % of its input unexplained: inside "
                   "the band the brush drop acts as a resistance of 1.2 ohm (5 x R), which the integrator's exact "
                   "linear part does not carry")
def test_ledger_of_a_light_robot_with_its_current_in_the_brush_band():
    # found by the random test below (before it was derandomized for a reproducible CI)
    params = RobotParams.create(mass_kg=1.0, armature_resistance_ohm=0.25, armature_inductance_H=1e-4,
                                rolling_resistance=0.0, gearbox_efficiency=1.0)
    trajectory = simulate(Plant(params, Terrain.from_segments([(1.0, 0.0)])),
                          ConstantCommand("c", Converter.VOLTAGE, 3.0, 0.02), 1.0)
    assert abs(energy_balance(trajectory)["residual_relative"]) <= 1e-6


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True,
          database=None)
@given(
    mass=st.floats(0.5, 50.0),
    resistance=st.floats(0.2, 10.0),
    inductance=st.floats(1e-4, 5e-3),
    friction=st.floats(0.0, 0.3),
    efficiency=st.floats(0.3, 1.0),
    segments=st.lists(st.tuples(st.floats(0.05, 3.0), st.floats(-60.0, 60.0)), min_size=1, max_size=5),
    command=st.floats(-10.0, 10.0),
    current_mode=st.booleans(),
)
def test_random_valid_robots_and_terrains_never_produce_nan(mass, resistance, inductance, friction, efficiency, segments, command, current_mode):
    params = RobotParams.create(mass_kg=mass, armature_resistance_ohm=resistance, armature_inductance_H=inductance,
                                rolling_resistance=friction, gearbox_efficiency=efficiency)
    terrain = Terrain.from_segments(segments)
    converter = Converter.CURRENT if current_mode else Converter.VOLTAGE
    trajectory = simulate(Plant(params, terrain), ConstantCommand("c", converter, command, 0.02), 1.0)
    assert np.all(np.isfinite(trajectory.log))
    summary = summarize(trajectory).to_record()
    for key, value in summary.items():
        if isinstance(value, float):
            assert math.isfinite(value), key
    assert energy_balance(trajectory)["residual_relative"] <= 5e-3


def test_slip_warning_follows_the_adhesion_limit(params):
    level = Terrain.from_segments([(100.0, 0.0)])
    cruise = summarize(simulate(Plant(params, level), ConstantCommand("c", Converter.VOLTAGE, 1.5, 0.02), 6.0))
    assert not cruise.slip_warning and cruise.max_traction_over_adhesion < 0.5
    # stalled on 13 deg at full voltage: the wheels must carry f + tan(13 deg) = 0.251 of the weight,
    # the uncoated ramp (the rigid ground's warning ground) gives mu_peak x share = f + tan(12.5 deg)
    climb = Terrain.from_segments([(20.0, 13.0)])
    stalled = summarize(simulate(Plant(params, climb), ConstantCommand("c", Converter.VOLTAGE, 4.3, 0.02), 3.0))
    assert stalled.slip_warning
    assert stalled.ground == "rigid" and stalled.peak_slip == 0.0 and stalled.slip_energy_J == 0.0
    coated = ground_table(parse_grounds({"rigid_coated": {"contact": "rigid", "warning_ground": "ramp_coated"}}))
    grippy_climb = Terrain.from_segments([(20.0, 13.0)], ground=coated["rigid_coated"])
    grippy = summarize(simulate(Plant(params, grippy_climb), ConstantCommand("c", Converter.VOLTAGE, 4.3, 0.02), 3.0))
    assert not grippy.slip_warning


def test_a_motor_faster_than_the_integration_step_keeps_its_energy_ledger():
    # found by the property test above: L_a/R_a = 0.2 ms below the 0.25 ms step closed the
    # ledger to 2.6 % only; the plant now halves its step below the electrical time constant
    params = RobotParams.create(mass_kg=1.0, armature_resistance_ohm=0.5, armature_inductance_H=1e-4,
                                rolling_resistance=0.0, gearbox_efficiency=1.0)
    plant = Plant(params, Terrain.from_segments([(1.0, 0.0)]))
    assert plant.step_s <= params.electrical_time_constant_s
    trajectory = simulate(plant, ConstantCommand("c", Converter.VOLTAGE, 3.0, 0.02), 1.0)
    assert energy_balance(trajectory)["residual_relative"] <= 1e-4


def test_the_default_run_is_pinned(default_runs):
    # tests/data/default_run.json is written by tests/data/pin_default_run.py; a change of these
    # numbers must be deliberate (regenerate the file and say why in the commit)
    expected = json.loads((pathlib.Path(__file__).parent / "data" / "default_run.json").read_text())
    actual = {name: pinned(result.summary) for name, result in default_runs.items()}
    actual["optimum"] = pinned(run_optimum(Scenario())[1])
    assert set(actual) == set(expected)
    for scheme, values in expected.items():
        for key, value in values.items():
            if isinstance(value, float):
                assert actual[scheme][key] == pytest.approx(value, rel=1e-6, abs=1e-9), (scheme, key)
            else:
                assert actual[scheme][key] == value, (scheme, key)
