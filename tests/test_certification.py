"""The certified optimum on stepped and long corpus profiles (issue 13 item 2): the collocation of
the full model solves where it used to hit IPOPT's iteration limit, agrees with the dynamic program
within 1 %, and the plan tracked in the full plant (an independent integrator of the plant's
equations, a demonstrated crossing) is within 2 % of the DP's energy."""

import numpy as np
import pytest

from offroad_mpc.sim.optimum import certified_optimum
from offroad_mpc.studies.corpus import corpus


@pytest.fixture(scope="module")
def entries():
    return {entry.id: entry for entry in corpus(seed=0)}


def check_certified(entry) -> None:
    scenario = entry.scenario()
    result = certified_optimum(scenario)
    o = result.summary.optimum
    colloc = result.collocation
    assert result.plan.feasible and colloc is not None
    assert colloc.success, colloc.status
    assert o["gap_collocation_dp_relative"] <= 0.01
    assert o["gap_tracked_dp_relative"] <= 0.02
    # the optimum does not depend on the smoothing of |V| and clip (re-solved with it / 10)
    levels = [level["energy_drawn_J"] for level in colloc.refined]
    assert len(levels) == 2 and abs(levels[1] - levels[0]) <= 1e-4 * levels[0]
    # within the limits of the full model
    robot = scenario.robot
    assert np.max(np.abs(colloc.voltage_V)) <= robot.voltage_limit_V * (1 + 1e-6)
    assert np.max(np.abs(colloc.current_A)) <= robot.current_limit_A * (1 + 1e-6)
    assert colloc.max_speed_mps <= scenario.simulation.speed_limit_mps * (1 + 1e-6)
    assert colloc.crossing_time_s <= scenario.simulation.window * (1 + 1e-9)


def test_stepped_profile_is_certified(entries):
    # staircase-down-1-nominal: six steps down; IPOPT stopped at its 1000-iteration limit before
    # the collocation was scaled and warm-started (now about 70 iterations)
    check_certified(entries["staircase-down-1-nominal"])


@pytest.mark.slow
@pytest.mark.parametrize("case", ["momentum-climb-2-m6.5", "bumps-1-nominal", "downhill-climb-1-nominal",
                                  "rolling-C-1-nominal", "rolling-D-2-m6.5"])
def test_long_and_stepped_profiles_are_certified(entries, case):
    check_certified(entries[case])
