"""The corpus of irregular profiles (issue 13 item 5): size, classes, variants, reproducibility,
bounds, windows, and the physics claims of its classes on a small sample."""

import math

import numpy as np
import pytest

from offroad_mpc.core.errors import InputError
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.scenario import Scenario, TerrainSpec
from offroad_mpc.core.terrain_generators import robot_terrain, segments_elevation
from offroad_mpc.sim.runner import run_scheme
from offroad_mpc.studies.corpus import (
    CLASSES,
    corpus,
    crossing_window_s,
    generate,
    sample,
    statistics,
    steady_speed_mps,
)


@pytest.fixture(scope="module")
def entries():
    return corpus(seed=0)


def test_corpus_size_classes_and_variants(entries):
    assert len(entries) >= 40
    assert len({e.id for e in entries}) == len(entries)
    counts = statistics(entries)
    assert set(counts) == set(CLASSES) and all(row["entries"] >= 4 for row in counts.values())
    required = {"double-dip", "staircase-up", "staircase-down", "bumps", "holes", "downhill-climb", "momentum-climb",
                "drop-long-climb", "rolling-C", "rolling-D", "ditch"}
    assert required <= set(CLASSES)
    masses = {e.robot().mass_kg for e in entries}
    rolling = {e.robot().rolling_resistance for e in entries}
    assert masses == {5.0, 6.5, 8.0} and rolling == {0.02, 0.04}


def test_profiles_are_within_the_corpus_bounds(entries):
    for e in entries:
        slopes = np.degrees(e.terrain.slopes_rad)
        assert 3.0 <= e.terrain.finish_m <= 30.0, e.id
        assert np.abs(slopes).max() <= 60.0, e.id
        assert e.terrain.slope_at(0.5) == 0.0  # level approach
        assert e.window_s == e.duration_s
        assert e.terrain.finish_m / e.window_s <= 0.3 and e.window_s <= 3600.0, e.id


def test_same_seed_same_corpus_bit_for_bit(entries):
    again = corpus(seed=0)
    assert [e.id for e in again] == [e.id for e in entries]
    for a, b in zip(entries, again):
        assert a.terrain.edges_m.tobytes() == b.terrain.edges_m.tobytes()
        assert a.terrain.slopes_rad.tobytes() == b.terrain.slopes_rad.tobytes()
    other = corpus(seed=1)
    assert any(a.terrain.slopes_rad.shape != b.terrain.slopes_rad.shape or not np.array_equal(a.terrain.slopes_rad, b.terrain.slopes_rad)
               for a, b in zip(entries, other))
    # an entry's seed regenerates its profile
    entry = entries[17]
    terrain, parameters = generate(entry.terrain_class, entry.seed)
    assert terrain.slopes_rad.tobytes() == entry.terrain.slopes_rad.tobytes() and parameters == entry.parameters


def test_class_specific_geometry(entries):
    by_class = {}
    for e in entries:
        by_class.setdefault(e.terrain_class, []).append(e)
    for e in by_class["downhill-climb"]:
        assert np.degrees(e.terrain.slopes_rad).max() == pytest.approx(10.0, abs=1e-6)
        assert 8.0 <= e.parameters["downhill_m"] and -5.0 <= e.parameters["downhill_deg"] <= -2.0
    for e in by_class["momentum-climb"]:
        assert np.degrees(e.terrain.slopes_rad).max() > 12.05  # steeper than the stall gradeability
    for e in by_class["drop-long-climb"]:
        assert 10.5 <= e.parameters["climb_deg"] <= 11.5 and e.parameters["climb_m"] >= 3.0
        assert np.degrees(e.terrain.slopes_rad).min() <= -30.0 + 1e-6
    for e in by_class["staircase-up"]:
        assert np.all(np.diff(e.terrain.elevations_m) >= -1e-12)
    for e in by_class["staircase-down"]:
        assert np.all(np.diff(e.terrain.elevations_m) <= 1e-12)


def test_entry_scenario_rebuilds_the_profile_and_the_robot(entries):
    entry = next(e for e in entries if e.robot_changes == {"mass_kg": 8.0})
    scenario = entry.scenario()
    road = scenario.build_terrain()
    assert road.name == entry.id
    assert np.allclose(road.edges_m, entry.terrain.edges_m, rtol=0, atol=1e-12)
    assert np.allclose(road.slopes_rad, entry.terrain.slopes_rad, rtol=0, atol=1e-14)
    assert scenario.robot.mass_kg == 8.0 and scenario.simulation.window == entry.window_s
    # worker processes rebuild the scenario from plain data
    assert Scenario.create(**scenario.to_data()).build_terrain().finish_m == pytest.approx(entry.terrain.finish_m)


def test_sample_spreads_over_classes():
    picked = sample(6)
    assert len(picked) == 6 and len({e.terrain_class for e in picked}) == 6
    assert all(e.robot_changes == {} for e in picked)
    assert [e.id for e in sample(6)] == [e.id for e in picked]
    with pytest.raises(InputError, match=r"n = 0 is invalid \(allowed range \[1, 48\]\)"):
        sample(0)


def test_steady_speed_matches_the_closed_form():
    # (2-1), (2-2) at rest with V_brush = 0.02 V: w = (0.98 V - R T / K) / (K + R b / K),
    # T = (r m g / 2) (f cos a + sin a) / (i eta); v = r w / i
    p = RobotParams()
    for degrees in (0.0, 5.0, 10.0, 12.0):
        a = math.radians(degrees)
        torque = p.wheel_radius_m * p.mass_kg * p.gravity_mps2 / 2 * (p.rolling_resistance * math.cos(a) + math.sin(a))
        torque /= p.gear_ratio * p.gearbox_efficiency
        K, R, b = p.torque_constant_Nm_per_A, p.armature_resistance_ohm, p.damping_Nm_s_per_rad
        w = (0.98 * p.voltage_limit_V - R * torque / K) / (K + R * b / K)
        assert steady_speed_mps(p, np.array([a]))[0] == pytest.approx(p.wheel_radius_m * w / p.gear_ratio, rel=1e-9)
    # the design notes: about 1.6 m/s on the level, stall gradeability 12.05 deg at 4.3 V
    assert steady_speed_mps(p, np.array([0.0]))[0] == pytest.approx(1.64, abs=0.01)
    assert steady_speed_mps(p, np.radians([12.0, 12.1])).tolist()[1] == 0.0
    assert steady_speed_mps(p, np.radians([12.0]))[0] > 0.0


def test_window_is_generous_for_a_slow_climb():
    # 5 m at 11 deg: steady speed at 4.3 V is a few cm/s, far below the 0.3 m/s default
    p = RobotParams()
    x, z = segments_elevation([(1.0, 0.0), (5.0, 11.0), (0.5, 0.0)])
    terrain = robot_terrain(x, z, "slow", p.wheelbase_m, p.wheel_radius_m)
    speed = steady_speed_mps(p, np.radians([11.0]))[0]
    assert crossing_window_s(terrain, p) >= 1.5 * 5.0 / speed > terrain.finish_m / 0.3


def open_loop(terrain, robot, window):
    scenario = Scenario().with_changes(robot=robot, terrain=TerrainSpec(segments=terrain.segments),
                                       simulation={"duration_s": window})
    return run_scheme(scenario, "open_loop_voltage").summary


def test_momentum_climb_needs_the_drop(entries):
    # the claim of the class: 4.3 V carries the robot over the climb after the drop, and the same
    # climb after a level approach only stalls (the rise is above what 1.6 m/s carries)
    p = RobotParams()
    for e in [e for e in entries if e.terrain_class == "momentum-climb" and e.robot_changes == {}]:
        crossed = open_loop(e.terrain, e.robot(), e.window_s)
        assert crossed.crossed and crossed.crossing_time_s < e.window_s, e.id
        x, z = segments_elevation([(1.0, 0.0), (e.parameters["climb_m"], e.parameters["climb_deg"]), (0.5, 0.0)])
        level = robot_terrain(x, z, "level approach", p.wheelbase_m, p.wheel_radius_m)
        stalled = open_loop(level, e.robot(), e.window_s)
        assert not stalled.crossed and stalled.stalled, e.id


def test_long_climb_near_the_stall_limit_is_crossed_in_its_window(entries):
    e = next(e for e in entries if e.terrain_class == "drop-long-climb" and e.robot_changes == {})
    summary = open_loop(e.terrain, e.robot(), e.window_s)
    assert summary.crossed and summary.crossing_time_s < e.window_s
