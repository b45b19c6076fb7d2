"""Figures of long and real routes (issue 18, item 5): the route profile with speed, power and energy
drawn along the position (route.png and the "Along the road" panel of report.html), and the map of a
DEM route (route_map.png and the map panel): they render, are not blank, and every axis is titled
with its unit; the map's path and distances are the route's (checked against pyproj's geodesics)."""

import base64
import io
import json

import matplotlib.figure
import matplotlib.image
import numpy as np
import pytest

from offroad_mpc.core.geodata import JACKSBORO_ROUTE, jacksboro
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.report.render import ROUTE_FIGURE_MIN_M, is_route, render_run_figures, route_map_of
from offroad_mpc.report.route_map import PATH_POINTS, hillshade
from offroad_mpc.report.run_report import run_report
from offroad_mpc.sim.runner import run_schemes


def short(scenario: Scenario, seconds: float) -> Scenario:
    return scenario.with_changes(simulation={**scenario.simulation.model_dump(), "duration_s": seconds, "window_s": seconds})


@pytest.fixture(scope="module")
def dem_run():
    """Four seconds of PID-V on the shipped Jacksboro DEM route (a 20 m model of a 4 km route)."""
    scenario = short(Scenario().with_changes(terrain={"name": "dem:jacksboro"}), 4.0)
    road = scenario.build_terrain()
    results = run_schemes(scenario, ["pid_voltage"])
    return scenario, road, results


class Labels:
    """Records every axis label of the matplotlib figures saved while it is installed."""

    def __init__(self, monkeypatch):
        self.figures = {}
        original = matplotlib.figure.Figure.savefig

        def savefig(figure, path, *args, **kwargs):
            self.figures[str(path).rsplit("/", 1)[-1]] = [
                (axis.get_xlabel(), axis.get_ylabel(), axis.get_label()) for axis in figure.axes]
            return original(figure, path, *args, **kwargs)

        monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)


def not_blank(path) -> None:
    image = matplotlib.image.imread(path)[..., :3]
    assert image.shape[0] > 300 and image.shape[1] > 300
    assert np.std(image) > 0.05, path  # drawn, not a blank page
    assert np.mean(np.all(image > 0.98, axis=-1)) < 0.9, path


def test_route_map_is_the_route(dem_run):
    scenario, road, _ = dem_run
    route = route_map_of(scenario, road)
    assert route is not None and route.geographic
    # the path runs from the first vertex to the last, inside the drawn extent
    assert (route.path_x[0], route.path_y[0]) == pytest.approx(JACKSBORO_ROUTE[0], abs=1e-12)
    assert (route.path_x[-1], route.path_y[-1]) == pytest.approx(JACKSBORO_ROUTE[-1], abs=1e-12)
    west, east, south, north = route.extent
    assert west < route.path_x.min() and route.path_x.max() < east and south < route.path_y.min() and route.path_y.max() < north
    # the ground length against Karney's geodesic (pyproj); the straight line in longitude and latitude
    # differs from the geodesic by far less than 0.1 % over 4 km
    pyproj = pytest.importorskip("pyproj")
    (lon0, lat0), (lon1, lat1) = JACKSBORO_ROUTE
    geodesic = pyproj.Geod(ellps="WGS84").inv(lon0, lat0, lon1, lat1)[2]
    assert route.real_length_m == pytest.approx(geodesic, rel=1e-3)
    assert route.model_scale * route.real_length_m == pytest.approx(road.finish_m, rel=1e-12)
    # the distances along the path increase evenly (display points every length / (PATH_POINTS - 1))
    steps = np.diff(route.path_distance_m)
    assert len(route.path_x) == PATH_POINTS and np.allclose(steps, steps.mean(), rtol=1e-3)
    # the elevation along the path is the raster's: between the lowest and highest cell it crosses
    raster = jacksboro()
    assert route.path_elevation_m == pytest.approx(raster.sample(route.path_x, route.path_y))
    # the hillshade image is the crop, RGB in [0, 1]
    rgb, norm = hillshade(route)
    assert rgb.shape == (*route.elevation_m.shape, 3) and 0.0 <= rgb.min() and rgb.max() <= 1.0
    assert norm.vmin == np.nanmin(route.elevation_m) and norm.vmax == np.nanmax(route.elevation_m)
    assert route.at_road_position(0.0) == pytest.approx(JACKSBORO_ROUTE[0])
    assert route.at_road_position(road.finish_m) == pytest.approx(JACKSBORO_ROUTE[-1])


def test_route_pngs_render_with_units(dem_run, tmp_path, monkeypatch):
    scenario, road, results = dem_run
    labels = Labels(monkeypatch)
    assert is_route(scenario, road)
    paths = render_run_figures(results, road, scenario, tmp_path, per_run=False, route=route_map_of(scenario, road))
    assert {p.name for p in paths} == {"comparison.png", "route.png", "route_map.png"}
    for path in paths:
        not_blank(path)
    profile = labels.figures["route.png"]
    assert [y for _, y, _ in profile] == ["elevation [m]", "speed [m/s]", "electrical power, both motors [W]", "energy drawn [J]"]
    assert profile[-1][0] == "position along the road [m]"
    axes = labels.figures["route_map.png"]
    assert axes[0][:2] == ("longitude [deg]", "latitude [deg]")
    assert axes[1][1] == "elevation [m]"  # the colour bar


def test_long_synthetic_route_gets_the_profile_but_no_map(tmp_path, monkeypatch):
    # a 60 m road of segments: route.png (long), no map (no raster)
    scenario = short(Scenario().with_changes(terrain={"segments": [[20.0, 0.0], [20.0, 2.0], [20.0, -2.0]]}), 2.0)
    road = scenario.build_terrain()
    assert road.finish_m >= ROUTE_FIGURE_MIN_M and route_map_of(scenario, road) is None
    results = run_schemes(scenario, ["open_loop_voltage"])
    paths = render_run_figures(results, road, scenario, tmp_path, per_run=False)
    assert "route.png" in {p.name for p in paths} and "route_map.png" not in {p.name for p in paths}
    # the default ditch is neither long nor from data
    assert not is_route(Scenario(), Scenario().build_terrain())


def test_report_html_of_a_dem_route(dem_run):
    scenario, road, results = dem_run
    route = route_map_of(scenario, road)
    document = json.loads(json.dumps({"scenario": scenario.to_dict(road), "runs": [r.summary.to_record() for r in results]}))
    text, figures = run_report(document, results, road, route=route)
    profile, route_figure = figures[0], figures[1]
    # the road panel: elevation, speed, power and energy drawn against position, each with its unit
    assert [profile.layout[f"yaxis{i if i > 1 else ''}"].title.text for i in range(1, 5)] == [
        "elevation [m]", "speed [m/s]", "power [W]", "energy drawn [J]"]
    energy = next(t for t in profile.data if t.yaxis == "y4")
    assert max(energy.y) == pytest.approx(results[0].signals["energy_drawn_J"].max(), rel=1e-6)
    assert len(energy.y) <= 1402  # decimated for display
    # the road's 2000 segments: no slope label each, and summarised in the scenario tables
    assert len(document["scenario"]["terrain"]["segments"]) > 1000 and len(profile.layout.annotations) < 10
    assert "segments (listed in summary.json)" in text and len(text) < 3_000_000
    # the map: the hillshade as an embedded PNG of the crop's size, the path, axis titles with units
    image = route_figure.layout.images[0]
    assert image.source.startswith("data:image/png;base64,")
    png = matplotlib.image.imread(io.BytesIO(base64.b64decode(image.source.split(",", 1)[1])), format="png")
    assert png.shape[:2] == route.elevation_m.shape
    path = next(t for t in route_figure.data if (t.name or "").startswith("route ("))
    assert (path.x[0], path.y[0]) == pytest.approx(JACKSBORO_ROUTE[0]) and (path.x[-1], path.y[-1]) == pytest.approx(JACKSBORO_ROUTE[-1])
    assert route_figure.layout.xaxis.title.text == "longitude [deg]" and route_figure.layout.yaxis.title.text == "latitude [deg]"
    assert path.marker.colorbar.title.text == "elevation [m]"
    assert 'id="plot-map"' in text and text.index('id="summary-table"') < text.index('id="plot-map"')
    # the run that stopped short is marked where it stopped
    assert not results[0].summary.crossed
    assert any((t.name or "").startswith("pid_voltage stops") for t in route_figure.data)


def test_route_map_of_a_projected_geotiff_with_a_wgs84_route(tmp_path, monkeypatch):
    rasterio = pytest.importorskip("rasterio")
    pyproj = pytest.importorskip("pyproj")
    from test_geodata import plane_raster, write_geotiff

    # the plane z = 100 + 0.05 x - 0.02 y on a 2 m UTM grid, a route given in WGS84 (GeoJSON's CRS)
    file = write_geotiff(tmp_path / "plane.tif", rasterio, crs="EPSG:32616")
    utm = np.array([(500_010.0, 4_000_100.0), (500_085.0, 4_000_015.0)])
    lon, lat = pyproj.Transformer.from_crs("EPSG:32616", "EPSG:4326", always_xy=True).transform(utm[:, 0], utm[:, 1])
    route_file = tmp_path / "route.geojson"
    route_file.write_text(json.dumps({"type": "LineString", "coordinates": np.column_stack([lon, lat]).tolist()}))
    scenario = Scenario().with_changes(terrain={"dem": str(file), "route": str(route_file), "length_m": 10.0})
    road = scenario.build_terrain()
    route = route_map_of(scenario, road)
    assert not route.geographic and route.axis_titles() == ("easting [m]", "northing [m]") and route.aspect == 1.0
    assert (route.path_x[0], route.path_y[0]) == pytest.approx(tuple(utm[0]), abs=1e-6)
    assert (route.path_x[-1], route.path_y[-1]) == pytest.approx(tuple(utm[1]), abs=1e-6)
    _, plane = plane_raster()
    assert route.path_elevation_m == pytest.approx(plane(route.path_x, route.path_y), abs=1e-9)
    # the ground length is the geodesic's (the grid distance differs by UTM's scale factor 0.9996)
    geodesic = pyproj.Geod(ellps="WGS84").inv(lon[0], lat[0], lon[1], lat[1])[2]
    assert route.real_length_m == pytest.approx(geodesic, rel=1e-6)
    assert route.model_scale == pytest.approx(road.finish_m / geodesic, rel=1e-12)
    assert route.cell_m == (2.0, 2.0)  # the hillshade's cells on the ground (2 m UTM cells, stride 1)
    labels = Labels(monkeypatch)
    results = run_schemes(short(scenario, 1.0), ["open_loop_voltage"])
    paths = render_run_figures(results, road, short(scenario, 1.0), tmp_path, per_run=False, route=route)
    assert "route_map.png" in {p.name for p in paths}
    assert labels.figures["route_map.png"][0][:2] == ("easting [m]", "northing [m]")
    not_blank(tmp_path / "route_map.png")
