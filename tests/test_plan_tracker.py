"""The plan tracker (a demonstrated crossing of the DP's plan in the full plant) and the held
command it shares with the economic MPC (control/planning/held_command.py): the command held for
a 20 ms control period spans several grid steps at speed; checked at every node it passes, the
tracked crossing keeps the speed limit down a steep drop, and a robot stuck at a step's edge
where the plan coasts breaks away (issue 13: corpus cases ditch-1-nominal, staircase-down-2-f0.04)."""

import math

import numpy as np
import pytest

from offroad_mpc.control.controllers.plan_tracker import PlanTracker
from offroad_mpc.control.planning import transitions as tr
from offroad_mpc.control.planning.held_command import keep_in_interval
from offroad_mpc.control.planning.spatial_dp import Road, SpatialPlanner, optimal_crossing
from offroad_mpc.core.errors import InputError
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.physics.plant import build_plant
from offroad_mpc.sim.metrics import signals
from offroad_mpc.sim.optimum import certified_optimum, settings_of
from offroad_mpc.sim.simulate import simulate
from offroad_mpc.sim.summary import summarize
from offroad_mpc.studies.corpus import corpus


@pytest.fixture(scope="module")
def entries():
    return {entry.id: entry for entry in corpus(seed=0)}


def plan_and_track(entry, with_road: bool):
    """The DP plan on the scenario's planning grid, tracked with or without the held-command check."""
    scenario = entry.scenario()
    road = scenario.build_terrain()
    sim = scenario.simulation
    plan = optimal_crossing(scenario.robot, road, window_s=sim.window, objective="energy_drawn",
                            speed_limit_mps=sim.speed_limit_mps, dx_m=scenario.planning.dx_m,
                            dv_mps=scenario.planning.dv_mps)
    extra = {}
    if with_road:
        extra = dict(road=Road.on_nodes(road, plan.position_m), speed_limit_mps=sim.speed_limit_mps,
                     speed_margin_mps=settings_of(scenario).tracking_speed_margin_mps,
                     low_speed_mps=plan.low_speed_mps, high_speed_mps=plan.high_speed_mps)
    tracker = PlanTracker("tracked", scenario.robot, plan.position_m, plan.speed_mps, plan.voltage_V, plan.current_A,
                          sim.control_period_s, **extra)
    trajectory = simulate(build_plant(scenario, road), tracker, sim.duration_s, log_rows="period")
    return plan, summarize(trajectory, sim, signals(trajectory)), tracker


def test_tracked_plan_keeps_the_speed_limit_down_a_steep_drop(entries):
    # ditch-1-nominal: -43 deg drop, the plan rides the 3 m/s limit into the kink at its foot;
    # the command chosen at the period's start (regenerating) was held over the next steps' hard
    # braking: 3.017 m/s. Checked at every node the period passes it keeps the limit.
    entry = entries["ditch-1-nominal"]
    plan, before, _ = plan_and_track(entry, with_road=False)
    limit = entry.scenario().simulation.speed_limit_mps
    assert before.crossed and before.max_speed_mps > limit + 0.01
    plan, after, tracker = plan_and_track(entry, with_road=True)
    assert after.crossed and not after.speed_limit_broken
    assert after.max_speed_mps <= limit
    assert tracker.describe()["tube_corrections"] >= 1
    # the demonstrated crossing is an upper bound within 2 % of the DP (measured 0.09 %)
    assert plan.energy_drawn_J <= after.energy_drawn_to_cross_J <= 1.02 * plan.energy_drawn_J


def test_stuck_tracker_breaks_away_at_a_step_edge(entries):
    # staircase-down-2-f0.04: the plan creeps to a step's edge over a 3 cm step whose mean slope
    # (-2.2 deg) lets it coast, while under the wheels (-1.2 deg, rolling resistance 0.04) it
    # needs 0.23 A: the robot stopped there (top speed 0.74 m/s, no crossing)
    entry = entries["staircase-down-2-f0.04"]
    _, before, _ = plan_and_track(entry, with_road=False)
    assert not before.crossed
    plan, after, tracker = plan_and_track(entry, with_road=True)
    assert after.crossed and not after.speed_limit_broken
    assert tracker.breakaways >= 1
    # breaking away costs what the plan's coasting did not (3.1 % over the DP; the collocation's
    # plan tracked certifies this case: 1.6 %, test_the_four_cases_are_certified)
    assert after.energy_drawn_to_cross_J <= 1.05 * plan.energy_drawn_J


def test_road_on_a_plans_nodes_is_the_planning_road(entries):
    terrain = entries["rough-ditch-2-m6.5"].terrain
    planned = Road.of(terrain, 0.0, terrain.finish_m, 0.02)
    again = Road.on_nodes(terrain, planned.position_m)
    assert np.array_equal(again.slope_rad, planned.slope_rad)
    assert np.array_equal(again.elevation_m, planned.elevation_m)
    with pytest.raises(InputError, match="increasing"):
        Road.on_nodes(terrain, np.array([0.0, 0.0, 0.1]))


def test_held_current_is_replaced_by_the_one_ending_on_the_boundary():
    params = RobotParams()
    planner = SpatialPlanner(params, "energy_drawn", 3.0, 0.02, 0.02)
    constants = tr.robot_constants(params)
    slope = math.radians(-20.0)
    road = Road.of(Terrain.from_segments([(2.0, -20.0)]), 0.0, 2.0, 0.02)
    n = len(road.position_m)
    low, high = np.zeros(n), np.full(n, 2.99)
    x, v, period = 0.5, 2.98, 0.02
    ground = (np.inf, np.nan, None)
    # coasting down 20 deg for a period gains speed past 2.99 m/s
    load = tr.load_torque(constants, slope)
    reach = v * period
    assert tr.transition(constants, load, reach, v, 0.0)[0] > 2.99
    kept = keep_in_interval(planner, constants, road, low, high, x, v, 0.0, ground, period)
    assert kept is not None and kept < 0.0
    # the kept current ends no stretch above the boundary, the most restrictive one on it (to the
    # accuracy of the quasi-static inverse, transitions.current_for_end_speed: 0.07 mm/s here)
    ends = [e for e in road.position_m if x < e <= x + reach] + [x + reach]
    after = [tr.transition(constants, load, e - x, v, kept)[0] for e in ends]
    assert 2.99 - 1e-4 <= max(after) <= 2.99 + 1e-9
    # a current that keeps the interval is left alone
    assert keep_in_interval(planner, constants, road, low, high, x, v, kept - 0.5, ground, period) is None
    # slow enough that the period ends before the next node: the step itself is the check
    assert keep_in_interval(planner, constants, road, low, high, x, 0.1, 0.0, ground, period) is None


def test_tracker_rejects_a_road_off_the_plan():
    params = RobotParams()
    terrain = Terrain.from_segments([(1.0, 0.0)])
    nodes = np.linspace(0.0, 1.0, 11)
    with pytest.raises(InputError, match="road's nodes"):
        PlanTracker("t", params, nodes, np.ones(11), np.ones(10), np.ones(10), 0.02,
                    road=Road.on_nodes(terrain, nodes[:-1]), speed_limit_mps=3.0)
    with pytest.raises(InputError, match="speed_limit_mps"):
        PlanTracker("t", params, nodes, np.ones(11), np.ones(10), np.ones(10), 0.02,
                    road=Road.on_nodes(terrain, nodes))


@pytest.mark.slow
@pytest.mark.parametrize("case", ["staircase-down-2-f0.04", "ditch-1-m8", "ditch-1-nominal", "rough-ditch-2-m6.5"])
def test_the_four_cases_are_certified(entries, case):
    # the corpus's four crossings that the tracked plans failed to certify (issue 13)
    result = certified_optimum(entries[case].scenario())
    o = result.summary.optimum
    assert o["certified"], o
    assert o["gap_tracked_dp_relative"] <= 0.02
    limit = entries[case].scenario().simulation.speed_limit_mps
    assert any(t["crossed"] and t["max_speed_mps"] <= limit for t in o["tracked"].values())
