"""Long routes (issue 18 items 3 and 4): the named seeded route, the whole-route optimum in bounded
memory, the economic MPC's window-bounded terminal cost, per-period logs, per-section summaries and
the supervisory scheme. The 1 km measurements are benchmarks/long_route.py's; here small versions."""

from pathlib import Path

import numpy as np
import pytest

from offroad_mpc.control.controllers.economic_mpc import LEVEL_CAP_M
from offroad_mpc.control.controllers.schemes import build_controller
from offroad_mpc.control.planning.route_dp import route_crossing
from offroad_mpc.control.planning.spatial_dp import Road, SpatialPlanner, optimal_crossing
from offroad_mpc.core.errors import InputError
from offroad_mpc.core.routes import ROUTE_DITCHES, find_features, route_sections, route_terrain
from offroad_mpc.core.scenario import Scenario, TerrainSpec
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.physics.log_layout import SATURATED
from offroad_mpc.physics.plant import build_plant
from offroad_mpc.sim.runner import run_scheme
from offroad_mpc.sim.simulate import simulate
from offroad_mpc.sim.summary import summarize

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "route_1km.toml"

SHORT = 40.0
"""A short version of the named route (its three ditches at 10, 20 and 30 m)."""


@pytest.fixture(scope="module")
def short_scenario():
    """The shipped 1 km scenario's settings on a 40 m version of its route."""
    scenario = Scenario.load(SCENARIO)
    return scenario.with_changes(terrain=TerrainSpec(route_name="iso-c-ditches", length_m=SHORT, seed=1),
                                 simulation={**scenario.simulation.model_dump(), "duration_s": 40.0})


def test_named_route_is_seeded_and_has_three_ditches():
    first, again, other = (route_terrain("iso-c-ditches", 100.0, seed) for seed in (1, 1, 2))
    assert np.array_equal(first.edges_m, again.edges_m) and np.array_equal(first.slopes_rad, again.slopes_rad)
    assert not np.array_equal(first.slopes_rad[:1000], other.slopes_rad[:1000])
    features = find_features(first)
    assert len(features) == 3
    for (start, end), fraction, (drop_m, _, climb_m, _) in zip(features, (0.25, 0.5, 0.75), ROUTE_DITCHES):
        # placed at fractions of the horizontal length; path positions are longer by the ditches before
        assert start == pytest.approx(fraction * 100.0, abs=1.0)
        assert end - start == pytest.approx(drop_m + climb_m, abs=0.3)  # the wheel base smooths the rims
    sections = route_sections(first)
    assert [s.kind for s in sections] == ["benign", "feature"] * 3 + ["benign"]
    assert sections[0].start_m == 0.0 and sections[-1].end_m == first.finish_m
    assert all(a.end_m == b.start_m for a, b in zip(sections, sections[1:]))
    spec = TerrainSpec(name="route:iso-c-ditches,length=100,seed=1").build()
    assert np.array_equal(spec.slopes_rad, first.slopes_rad)


@pytest.mark.parametrize("spec, match", [
    ("route:nope", "route = 'nope' is unknown"),
    ("route:iso-c-ditches,length=5", r"length = 5.0 is invalid \(allowed range \[20, 100000\] m\)"),
    ("route:iso-c-ditches,seed=-1", "seed"),
])
def test_bad_routes_are_one_line(spec, match):
    with pytest.raises(InputError, match=match) as error:
        TerrainSpec(name=spec).build()
    assert "\n" not in str(error.value)


def test_route_optimum_in_windows_is_the_whole_route_program_bit_for_bit(params):
    terrain = route_terrain("iso-c-ditches", SHORT, 1)
    planner = SpatialPlanner(params, "energy_drawn", 3.0, 0.05, 0.04)
    whole = optimal_crossing(params, terrain, 1e5, "energy_drawn", 3.0, 0.05, 0.04, run_ups_m=())
    budget = 2e5  # three windows
    windowed, solve = route_crossing(planner, terrain, 1e5, memory_budget_bytes=budget)
    assert len(solve.cuts_m) == 4 and solve.peak_values_bytes <= budget < solve.whole_values_bytes
    assert np.array_equal(windowed.position_m, whole.position_m)
    assert np.array_equal(windowed.speed_mps, whole.speed_mps)
    assert np.array_equal(windowed.voltage_V, whole.voltage_V)
    assert windowed.energy_drawn_J == whole.energy_drawn_J
    # the deadline: a window the free optimum misses is met by the least time multiplier
    tight = 0.97 * whole.crossing_time_s
    faster, _ = route_crossing(planner, terrain, tight, memory_budget_bytes=budget)
    reference = optimal_crossing(params, terrain, tight, "energy_drawn", 3.0, 0.05, 0.04, run_ups_m=())
    assert faster.feasible and faster.crossing_time_s <= tight * (1 + 1e-9) and faster.time_multiplier > 0
    assert faster.energy_drawn_J == pytest.approx(reference.energy_drawn_J, rel=2e-3)


def test_level_terminal_cap_is_within_a_joule_of_a_longer_road(params):
    """The cap of the economic MPC's level-road terminal: relative cost-to-go of the cap against
    twice the cap (what the extrapolation assumes)."""
    planner = SpatialPlanner(params, "energy_drawn", 2.98, 0.05, 0.04)

    def relative(length):
        values = planner.values(Road.of(Terrain.from_segments([(length, 0.0)]), 0.0, length, 0.05)).values[0]
        return values - values.min()

    assert np.max(np.abs(relative(LEVEL_CAP_M) - relative(2 * LEVEL_CAP_M))) < 0.2


def test_economic_mpc_terminal_is_bounded_by_the_cap_not_the_route(short_scenario):
    for length in (SHORT, 1000.0):
        scenario = short_scenario.with_changes(terrain=TerrainSpec(route_name="iso-c-ditches", length_m=length, seed=1))
        controller = build_controller("economic_mpc", scenario)
        simulate(build_plant(scenario), controller, 1.0, log_rows="period")
        settings = controller.describe()
        assert settings["replans"] > 1
        assert settings["terminal_level_road_m"] == pytest.approx(min(length, LEVEL_CAP_M), abs=0.1)


def test_per_period_log_keeps_the_energies_and_the_summary(short_scenario):
    scenario = short_scenario.with_changes(simulation={"duration_s": 6.0, "log_rows": "substep"})
    full = run_scheme(scenario, "open_loop_voltage")
    thin = run_scheme(scenario.with_changes(simulation={"duration_s": 6.0, "log_rows": "period"}), "open_loop_voltage")
    substeps = build_plant(scenario).substeps(scenario.simulation.control_period_s)
    assert len(full.trajectory.log) == (len(thin.trajectory.log) - 1) * substeps + 1
    # the same integration: the period ends of the full log, the saturated column as a fraction
    others = [k for k in range(full.trajectory.log.shape[1]) if k != SATURATED]
    assert np.array_equal(thin.trajectory.log[1:, others], full.trajectory.log[substeps::substeps, others])
    a, b = full.summary, thin.summary
    assert b.energy_drawn_J == a.energy_drawn_J and b.energy_J == a.energy_J
    assert b.saturation_time_s == pytest.approx(a.saturation_time_s, abs=1e-9) and a.saturation_time_s > 1.0
    assert b.final_position_m == a.final_position_m
    assert b.energy_balance_residual < 5e-3
    # rows every 0.1 s (five periods): the same ends, saturated time kept
    sparse = simulate(build_plant(scenario), build_controller("open_loop_voltage", scenario), 6.0, log_rows="period",
                      log_every_s=0.1)
    assert len(sparse.log) == 61 and np.array_equal(sparse.log[-1, others], full.trajectory.log[-1, others])
    assert summarize(sparse, scenario.simulation).saturation_time_s == pytest.approx(a.saturation_time_s, abs=1e-9)


def test_sections_add_up_to_the_crossing(short_scenario):
    result = run_scheme(short_scenario, "open_loop_voltage")  # full voltage: crosses, and cheaply simulated
    summary = result.summary
    assert summary.crossed
    kinds = [row["kind"] for row in summary.sections]
    assert kinds.count("feature") == 3 and all(row["crossed"] for row in summary.sections)
    assert sum(row["energy_drawn_J"] for row in summary.sections) == pytest.approx(summary.energy_drawn_to_cross_J, rel=1e-9)
    assert sum(row["duration_s"] for row in summary.sections) == pytest.approx(summary.crossing_time_s, rel=1e-9)


def test_supervisory_switches_without_a_voltage_jump(short_scenario):
    # every 1 ms period logged (the runner logs one row per 20 ms control period)
    trajectory = simulate(build_plant(short_scenario), build_controller("supervisory", short_scenario),
                          short_scenario.simulation.duration_s, log_rows="period")
    summary = summarize(trajectory, short_scenario.simulation)
    settings = summary.controller
    assert summary.crossed and summary.practicable
    # hand-over before each ditch and the finish, hand-back after each ditch
    assert settings["switches"] >= 4
    command = trajectory.command
    time_s = trajectory.time_s
    bound = settings["transfer_rate_V_per_s"] * settings["period_s"]
    for switch in settings["switch_times_s"]:
        row = int(np.searchsorted(time_s, switch + 1e-9))  # the command of the period that starts at the switch
        assert abs(command[row] - command[row - 1]) <= bound + 1e-12
    # against the jump the economic MPC alone would have made at a hand-over (without the transfer)
    economic = settings["economic_mpc"]
    assert economic["replans"] > 0
    assert settings["speed_loop_steps"] > 0 and settings["economic_steps"] > 0


@pytest.mark.slow
def test_the_1km_route_economic_mpc_and_supervisory_against_the_optimum():
    """The issue's measurement on the shipped 1 km scenario (benchmarks/long_route.py prints it)."""
    scenario = Scenario.load(SCENARIO)
    terrain = scenario.build_terrain()
    planner = SpatialPlanner(scenario.robot, "energy_drawn", scenario.simulation.speed_limit_mps,
                             scenario.planning.dx_m, scenario.planning.dv_mps)
    optimum, _ = route_crossing(planner, terrain, scenario.simulation.window)
    alone_run, supervised_run = run_scheme(scenario, "economic_mpc"), run_scheme(scenario, "supervisory")
    alone, supervised = alone_run.summary, supervised_run.summary
    assert alone.practicable and supervised.practicable
    assert alone.energy_drawn_to_cross_J <= 1.03 * optimum.energy_drawn_J
    assert all(row["crossed"] for row in alone.sections)
    assert supervised_run.trajectory.compute_s <= 0.3 * alone_run.trajectory.compute_s
    assert supervised.energy_drawn_to_cross_J <= 1.02 * alone.energy_drawn_to_cross_J


def test_economic_mpc_replans_on_events_near_features_as_before(short_scenario):
    """Re-planning on events: on benign road the stored plan is followed until its look-ahead runs
    short (or the robot leaves its tube); a feature or the finish in view re-plans as before. The
    crossing keeps the limit and draws no more than 0.5 % over the plan re-made every 0.25 m."""
    every = short_scenario.with_changes(schemes={**short_scenario.schemes, "economic_mpc": {
        **short_scenario.schemes["economic_mpc"], "lookahead_min_m": None}})
    events = short_scenario.with_changes(schemes={**short_scenario.schemes, "economic_mpc": {
        **short_scenario.schemes["economic_mpc"], "lookahead_min_m": 1.0}})
    before, after = run_scheme(every, "economic_mpc").summary, run_scheme(events, "economic_mpc").summary
    assert before.crossed and after.crossed and after.practicable
    assert all(row["crossed"] for row in after.sections)
    settings = after.controller
    assert settings["lookahead_replans"] > 0
    assert settings["replans"] < 0.8 * before.controller["replans"]
    assert after.energy_drawn_to_cross_J <= 1.005 * before.energy_drawn_to_cross_J


def test_cached_step_rows_give_the_planners_own_control(params):
    """The economic MPC's per-step ground rows and loads (kept per value function) are the ones the
    planner computes from the step's slope and ground: the same control, bit for bit."""
    terrain = route_terrain("iso-c-ditches", 30.0, seed=2)
    planner = SpatialPlanner(params, "energy_drawn", 2.95, 0.05, 0.04)
    road = Road.of(terrain, 4.0, 8.7, planner.dx)
    value = planner.values(road)
    rolling, rows = planner.ground_rows(road)
    peaks, _ = road.grounds()
    for j in range(1, len(road.slope_rad), 7):
        step = j - 1
        load = planner.step_limits(road.slope_rad[step], peaks[step], rolling[step])[0]
        for speed in (0.3, 1.6, 2.4):
            assert planner.best_control_on(value, j, load, rows[step], 0.03, speed) == planner.best_control(
                value, j, road.slope_rad[step], 0.03, speed, peaks[step], rolling[step])
