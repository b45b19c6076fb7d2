"""The terrain sensor (ray casting in the side view) and the map built from it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offroad_mpc.control.terrain_map import TerrainMap, simplify
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.core.uncertainty import TerrainMapSettings, TerrainSensorSettings
from offroad_mpc.sim.terrain_sensor import TerrainSensor, cast_rays, horizontal_position, side_view

DITCH = Terrain.ditch(-47.0, 13.0)  # 1.2 m level, 1.5 m at -47 deg, 1.1 m at 13 deg, 0.5 m level
EDGE_M = 1.2
FACE_END_X = EDGE_M + 1.5 * math.cos(math.radians(47.0))


def exact_sensor(height: float = 0.3) -> TerrainSensorSettings:
    return TerrainSensorSettings(mount_height_m=height, mount_forward_m=0.0, pitch_deg=-45.0, field_of_view_deg=60.0,
                                 resolution_deg=0.05, range_m=10.0, range_noise_m=0.0)


def face_returns(sensor: TerrainSensor, position_m: float) -> np.ndarray:
    """Side-view points of the returns that lie on the downhill face (below the edge's level)."""
    scan = sensor.scan(0.0, position_m)
    x0, z0 = horizontal_position(DITCH, position_m)
    ox, oz = sensor.settings.origin(x0, z0, 0.0)
    hit = np.isfinite(scan.ranges_m)
    x = ox + scan.ranges_m[hit] * np.cos(scan.beam_angles_rad[hit])
    z = oz + scan.ranges_m[hit] * np.sin(scan.beam_angles_rad[hit])
    on_face = (x > EDGE_M + 1e-3) & (x < FACE_END_X) & (z < -1e-3)
    return np.column_stack([x[on_face], z[on_face]])


@pytest.mark.parametrize("height", [0.2, 0.3, 0.5])
def test_ditch_edge_hides_the_face_until_the_robot_is_close(height):
    # A sensor h above level ground at distance D from an edge, in front of a face falling at angle
    # beta: the ray to a face point at depth d clears the edge iff h (D + d / tan beta) >= (h + d) D,
    # i.e. iff D <= h / tan(beta), for every depth: the whole face appears at once.
    threshold = height / math.tan(math.radians(47.0))
    sensor = TerrainSensor(DITCH, exact_sensor(height), np.random.default_rng(0))
    assert len(face_returns(sensor, EDGE_M - 1.05 * threshold)) == 0
    visible = face_returns(sensor, EDGE_M - 0.95 * threshold)
    assert len(visible) > 10
    # ... down to the bottom of the face (depth 1.5 sin 47 = 1.097 m), not only its top
    assert visible[:, 1].min() < -0.9


def test_ray_cast_matches_the_closed_form_on_level_ground():
    x, z = side_view(Terrain.from_segments([(5.0, 0.0)]))
    angles = -np.radians([10.0, 30.0, 60.0])
    ranges = cast_rays(x, z, (0.0, 0.3), angles, 10.0)
    np.testing.assert_allclose(ranges, 0.3 / np.sin(-angles), rtol=1e-12)
    assert np.isnan(cast_rays(x, z, (0.0, 0.3), np.radians([5.0]), 10.0)[0])  # looking up: nothing
    assert np.isnan(cast_rays(x, z, (0.0, 0.3), -np.radians([1.0]), 10.0)[0])  # 17 m away: beyond range


def test_mounting_bias_shifts_the_returns_as_geometry_says():
    level = Terrain.from_segments([(8.0, 0.0)])
    settings = exact_sensor().model_copy(update={"mounting_bias_deg": -1.0, "pitch_deg": -10.0,
                                                 "field_of_view_deg": 0.001, "resolution_deg": 0.01})  # one beam
    scan = TerrainSensor(level, settings, np.random.default_rng(0)).scan(0.0, 0.5)
    true_angle = math.radians(settings.pitch_deg - 1.0)
    assert scan.ranges_m[0] == pytest.approx(0.3 / math.sin(-true_angle), rel=1e-9)


def test_map_stops_at_what_it_has_not_seen_and_learns_the_ditch_near_the_edge():
    settings = TerrainSensorSettings(range_noise_m=0.0, mount_forward_m=0.0)
    sensor = TerrainSensor(DITCH, settings, np.random.default_rng(1))
    world = TerrainMap(TerrainMapSettings(), settings, extent_m=6.0)
    for position in np.arange(0.0, 0.71, 0.05):  # far from the edge (threshold 0.28 m with h = 0.3 m)
        scan = sensor.scan(0.0, position)
        world.add_scan(position, 0.0, 0.0, scan.beam_angles_rad, scan.ranges_m)
        world.add_contact(position, 0.0)
    mean, std = world.elevation()
    face = (world.centres() > EDGE_M + 0.05) & (world.centres() < FACE_END_X - 0.3)
    assert np.all(np.isnan(mean[face])) and np.all(np.isinf(std[face]))  # unknown, not level
    road = world.road(0.7, 0.7, DITCH.finish_m)
    assert road.known_until_m == pytest.approx(EDGE_M, abs=0.03)
    for position in np.arange(0.75, 1.05, 0.05):  # within 0.28 m of the edge: the face is seen
        scan = sensor.scan(0.0, position)
        world.add_scan(position, 0.0, 0.0, scan.beam_angles_rad, scan.ranges_m)
    road = world.road(1.0, 1.0, DITCH.finish_m)
    assert road.known_until_m > EDGE_M + 1.0
    # the mapped face is the true one: elevation at 0.5 m down the face
    assert road.terrain.elevation_at(EDGE_M + 0.5) == pytest.approx(DITCH.elevation_at(EDGE_M + 0.5), abs=0.02)
    assert math.degrees(road.terrain.slope_at(EDGE_M + 0.7)) == pytest.approx(-47.0, abs=1.5)


def test_fused_cells_average_the_range_noise():
    settings = TerrainSensorSettings(range_noise_m=0.01, mounting_bias_std_deg=0.0)
    level = Terrain.from_segments([(6.0, 0.0)])
    sensor = TerrainSensor(level, settings, np.random.default_rng(2))
    world = TerrainMap(TerrainMapSettings(), settings, extent_m=7.0)
    for _ in range(200):
        scan = sensor.scan(0.0, 0.0)
        world.add_scan(0.0, 0.0, 0.0, scan.beam_angles_rad, scan.ranges_m)
    mean, std = world.elevation()
    # cells with many returns (a cell at the end of a beam's spread catches only its noise's tail)
    seen = world.returns >= 50
    assert seen.sum() > 50
    # each return's elevation error is the range error times sin(theta); a cell at the end of a beam's
    # spread collects the tail of that error (the return slid along the ray into it), so fusion
    # cannot remove it there: every cell stays within 3 single-return deviations, the bulk far closer
    single = 0.01 * np.sin(np.arctan2(0.3, world.centres()[seen]))
    assert np.all(np.abs(mean[seen]) < 3 * single)
    assert np.median(np.abs(mean[seen])) < 0.2 * np.median(single)
    assert np.all(std[seen] <= 0.01 / np.sqrt(world.returns[seen]) + 1e-12)


def test_simplify_keeps_corners_and_drops_noise():
    x = np.linspace(0, 2, 201)
    z = np.where(x < 1, 0.0, -(x - 1)) + np.random.default_rng(3).normal(0, 1e-3, len(x))
    kept = simplify(x, z, np.full(len(x), 5e-3))
    assert len(kept) <= 6
    assert np.min(np.abs(x[kept] - 1.0)) < 0.03
