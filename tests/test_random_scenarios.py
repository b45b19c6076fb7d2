"""Random valid scenarios (hypothesis): every run ends in a record without a traceback or NaN, its
energy ledger closes to 1e-6, and every summary flag agrees with the numbers it summarises.

The default suite draws 20 scenarios, each with one scheme drawn from the quick ones; the slow
suite draws 200 scenarios, each run with every scheme (the MPCs included, ledger asserted for each)
and the optimum.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from offroad_mpc.control.controllers.schemes import SCHEMES
from offroad_mpc.core.io import strict_json
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.scenario import Scenario, SimulationSettings, TerrainSpec
from offroad_mpc.sim.runner import run_optimum, run_scheme
from offroad_mpc.sim.summary import SPEED_LIMIT_TOLERANCE

LEDGER_TOLERANCE = 1e-6
QUICK = ("open_loop_voltage", "open_loop_current", "pid_voltage", "pid_voltage_tuned", "p_current")


@st.composite
def scenarios(draw) -> Scenario:
    """A robot within plausible ranges of a small electric robot, a ditch, a duration."""
    robot = RobotParams(
        mass_kg=draw(st.floats(2.0, 20.0)),
        rolling_resistance=draw(st.floats(0.005, 0.08)),
        gearbox_efficiency=draw(st.floats(0.6, 0.95)),
        armature_inductance_H=draw(st.floats(2e-4, 3e-3)),
        armature_resistance_ohm=draw(st.floats(0.5, 4.0)),
        torque_constant_Nm_per_A=draw(st.floats(0.01, 0.03)),
    )
    terrain = TerrainSpec(downhill_deg=draw(st.floats(-47.0, 0.0)), uphill_deg=draw(st.floats(0.0, 15.0)))
    duration = 0.02 * draw(st.integers(200, 700))
    simulation = SimulationSettings(duration_s=duration, speed_limit_mps=draw(st.floats(1.0, 4.0)))
    return Scenario(robot=robot, terrain=terrain, simulation=simulation)


def _finite_or_none(value) -> bool:
    return value is None or (isinstance(value, (int, float)) and math.isfinite(value))


def check_record(record: dict, simulation: SimulationSettings, simulated: bool) -> None:
    """The record is strict JSON and its flags agree with its numbers."""
    strict_json(record)  # raises on NaN or infinity anywhere
    crossed = record["crossed"]
    assert (record["crossing_time_s"] is not None) == crossed
    assert (record["energy_drawn_to_cross_J"] is not None) == crossed
    assert (record["reason"] is None) == crossed, record["reason"]
    limit = simulation.speed_limit_mps
    broken = record["max_speed_mps"] > limit * (1 + SPEED_LIMIT_TOLERANCE)
    assert record["speed_limit_broken"] == broken
    assert record["practicable"] == (crossed and not record["stalled"] and not broken)
    steps = (record.get("controller") or {}).get("infeasible_steps") or 0
    assert record["plans_infeasible"] == (steps > 0)
    if simulated:
        assert record["stalled"] == (record["longest_stall_s"] > simulation.stall_duration_s)
        assert record["slip_warning"] == (record["slip_time_s"] > 0)
        assert _finite_or_none(record["energy_balance_residual"])
        for key in ("energy_J", "energy_drawn_J", "peak_power_W", "max_speed_mps", "final_position_m"):
            assert _finite_or_none(record[key]) and record[key] is not None, key
    if crossed:
        assert record["crossing_time_s"] <= simulation.window + 1e-9


@settings(max_examples=20, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(scenario=scenarios(), scheme=st.sampled_from(QUICK))
def test_a_random_scenario_gives_a_consistent_record(scenario, scheme):
    check_record(run_scheme(scenario, scheme).summary.to_record(), scenario.simulation, simulated=True)


@settings(max_examples=20, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(scenario=scenarios(), scheme=st.sampled_from(QUICK))
def test_a_random_scenario_closes_its_energy_ledger(scenario, scheme):
    residual = run_scheme(scenario, scheme).summary.energy_balance_residual
    assert residual <= LEDGER_TOLERANCE, (scheme, residual)


@pytest.mark.slow
@settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(scenario=scenarios())
def test_random_scenarios_with_every_scheme_and_the_optimum(scenario):
    for scheme in SCHEMES:  # the MPCs included: their plant is the same kernel, whatever the commands
        summary = run_scheme(scenario, scheme).summary
        check_record(summary.to_record(), scenario.simulation, simulated=True)
        assert summary.energy_balance_residual <= LEDGER_TOLERANCE, (scheme, summary.energy_balance_residual)
    check_record(run_optimum(scenario)[1].to_record(), scenario.simulation, simulated=False)
