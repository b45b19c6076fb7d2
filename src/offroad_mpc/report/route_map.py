"""A route over an elevation raster, ready to draw: the raster around the route (decimated for
display) as a hillshade, and the path with its real distance, its elevation and the position the
robot-scale road gives each point. Drawn by :func:`offroad_mpc.report.figures.route_map_figure`
(PNG) and in ``report.html`` (:mod:`offroad_mpc.report.run_report`).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import matplotlib.colors
import matplotlib.image
import numpy as np
from matplotlib.colors import LightSource, Normalize

from offroad_mpc.core.geodata import ElevationRaster, ellipsoid_piece_lengths, route_profile, to_raster_crs
from offroad_mpc.core.scenario import TerrainSpec
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.core.terrain_spec import dem_route

MAP_CELLS = 600
"""Most raster cells drawn along either side of the map (a larger crop is strided)."""

PATH_POINTS = 400
"""Points drawn along the path (hover read-outs and the elevation colours)."""

MAP_COLOURS = "gist_earth"
"""matplotlib colour map of the elevations under the hillshade."""


@dataclass(frozen=True)
class RouteMap:
    """A DEM route for display.

    Attributes
    ----------
    name
        The raster's name.
    elevation_m
        ``(rows, columns)`` elevations around the route, row 0 north, strided to at most
        :data:`MAP_CELLS` a side [m]; NaN without data.
    extent
        ``(west, east, south, north)`` of the drawn cells' outer edges, in the raster's CRS units.
    cell_m
        ``(east-west, north-south)`` size of a drawn cell on the ground [m] (for the hillshade).
    stride
        Raster cells per drawn cell along each side.
    geographic
        Coordinates are longitude and latitude [deg] (else projected, in ``unit``).
    unit
        The name of the projected CRS's unit (``m``), ``deg`` on a geographic CRS.
    crs
        The raster's CRS.
    path_x, path_y
        :data:`PATH_POINTS` points along the route in the raster's CRS.
    path_distance_m
        Their distance along the route on the ground [m].
    path_elevation_m
        Their elevation (bilinear) [m].
    model_scale
        Robot-scale road length over the real route's (the road position of a point is
        ``model_scale * path_distance_m``).
    """

    name: str
    elevation_m: np.ndarray
    extent: tuple[float, float, float, float]
    cell_m: tuple[float, float]
    stride: int
    geographic: bool
    unit: str
    crs: str | None
    path_x: np.ndarray
    path_y: np.ndarray
    path_distance_m: np.ndarray
    path_elevation_m: np.ndarray
    model_scale: float

    @property
    def real_length_m(self) -> float:
        """The route's length on the ground [m]."""
        return float(self.path_distance_m[-1])

    @property
    def aspect(self) -> float:
        """Display units of y per unit of x for a true-to-scale map (1/cos(latitude) on a geographic CRS)."""
        if not self.geographic:
            return 1.0
        return 1.0 / math.cos(math.radians(0.5 * (self.extent[2] + self.extent[3])))

    def at_road_position(self, position_m: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """The map coordinates of robot-scale road positions [m] (clipped to the route)."""
        distance = np.clip(np.asarray(position_m, dtype=float) / self.model_scale, 0.0, self.real_length_m)
        return np.interp(distance, self.path_distance_m, self.path_x), np.interp(distance, self.path_distance_m, self.path_y)

    def axis_titles(self) -> tuple[str, str]:
        """Axis titles with units."""
        if self.geographic:
            return "longitude [deg]", "latitude [deg]"
        return f"easting [{self.unit}]", f"northing [{self.unit}]"


def route_map(spec: TerrainSpec, base_directory: Path | None, road: Terrain) -> RouteMap | None:
    """The map of a ``dem`` road (``None`` for other roads, or a raster that is not north-up).

    Parameters
    ----------
    spec : TerrainSpec
        The scenario's terrain.
    base_directory : pathlib.Path, optional
        Where relative raster and route files are found (the scenario file's directory).
    road : Terrain
        The robot-scale road built from ``spec`` (its length fixes :attr:`RouteMap.model_scale`).
    """
    fields = spec.source_fields()
    if fields is None or fields.get("dem") is None:
        return None
    source = dem_route(fields, base_directory)
    raster = source.raster
    a, b, _, d, e, _ = raster.transform
    if b != 0.0 or d != 0.0 or a <= 0.0 or e >= 0.0:
        return None
    vertices = to_raster_crs(np.asarray(source.vertices, dtype=float), source.route_crs, raster)
    distance, _ = route_profile(raster, vertices)
    x, y = densify(vertices, PATH_POINTS, raster)
    steps = _piece_lengths_for_display(raster, x, y)
    along = np.concatenate([[0.0], np.cumsum(steps)])
    along *= distance[-1] / along[-1]  # the ground distance of route_profile (geodesic on projected CRSs too)
    crop, extent, stride = _crop(raster, vertices)
    cell_east = ellipsoid_piece_lengths(np.array([extent[0], extent[0] + a * stride]), np.array([extent[2]] * 2), raster.ellipsoid)[0] \
        if raster.geographic else a * stride * raster.linear_unit_m
    cell_north = ellipsoid_piece_lengths(np.array([extent[0]] * 2), np.array([extent[2], extent[2] - e * stride]), raster.ellipsoid)[0] \
        if raster.geographic else -e * stride * raster.linear_unit_m
    unit = "deg" if raster.geographic else ("m" if raster.linear_unit_m == 1.0 else f"{raster.linear_unit_m:g} m")
    return RouteMap(raster.name, crop, extent, (float(cell_east), float(cell_north)), stride, raster.geographic, unit,
                    raster.crs, x, y, along, raster.sample(x, y), road.finish_m / float(distance[-1]))


def densify(vertices: np.ndarray, count: int, raster: ElevationRaster) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points along the polyline ``vertices`` (straight in the raster's coordinates), evenly
    spaced in ground distance to display accuracy."""
    legs = _piece_lengths_for_display(raster, vertices[:, 0], vertices[:, 1])
    at = np.concatenate([[0.0], np.cumsum(legs)])
    target = np.linspace(0.0, at[-1], count)
    return np.interp(target, at, vertices[:, 0]), np.interp(target, at, vertices[:, 1])


def _piece_lengths_for_display(raster: ElevationRaster, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    if raster.geographic:
        return ellipsoid_piece_lengths(x, y, raster.ellipsoid)
    return np.hypot(np.diff(x), np.diff(y)) * raster.linear_unit_m


def _crop(raster: ElevationRaster, vertices: np.ndarray) -> tuple[np.ndarray, tuple[float, float, float, float], int]:
    """The raster cells around the route (the route's box widened by half its size, at least
    twenty cells each way), strided to at most :data:`MAP_CELLS` a side, and the outer edges drawn."""
    a, _, c, _, e, f = raster.transform
    rows, columns = raster.elevation_m.shape
    column, row = raster.cell_position(vertices[:, 0], vertices[:, 1])
    pad = max(20.0, 0.5 * max(np.ptp(column), np.ptp(row)))
    k0, k1 = int(max(0, math.floor(column.min() - pad))), int(min(columns, math.ceil(column.max() + pad) + 1))
    r0, r1 = int(max(0, math.floor(row.min() - pad))), int(min(rows, math.ceil(row.max() + pad) + 1))
    stride = max(1, math.ceil(max(k1 - k0, r1 - r0) / MAP_CELLS))
    crop = raster.elevation_m[r0:r1:stride, k0:k1:stride]
    # drawn cell j is centred on raster cell k0 + stride j and is stride cells wide
    west = c + a * (k0 + 0.5 - 0.5 * stride)
    east = c + a * (k0 + 0.5 + stride * (crop.shape[1] - 1) + 0.5 * stride)
    north = f + e * (r0 + 0.5 - 0.5 * stride)
    south = f + e * (r0 + 0.5 + stride * (crop.shape[0] - 1) + 0.5 * stride)
    return np.array(crop, dtype=float), (west, east, south, north), stride


def hillshade(route: RouteMap, vertical_exaggeration: float = 1.0) -> tuple[np.ndarray, Normalize]:
    """RGB image ``(rows, columns, 3)`` in [0, 1] of the elevations coloured by :data:`MAP_COLOURS`
    and shaded by a light from the north-west, 45 deg up (matplotlib ``LightSource``); cells without
    data grey. Returns the image and the colour scale of the elevations."""
    z = route.elevation_m
    missing = ~np.isfinite(z)
    low, high = (float(np.nanmin(z)), float(np.nanmax(z))) if not np.all(missing) else (0.0, 1.0)
    norm = Normalize(low, high if high > low else low + 1.0)
    filled = np.where(missing, low, z)
    light = LightSource(azdeg=315, altdeg=45)
    rgb = light.shade(filled, cmap=matplotlib.colormaps[MAP_COLOURS], norm=norm, blend_mode="soft",
                      vert_exag=vertical_exaggeration, dx=route.cell_m[0], dy=route.cell_m[1])[..., :3]
    rgb[missing] = 0.75
    return rgb, norm


def png_bytes(rgb: np.ndarray) -> bytes:
    """An RGB image as PNG bytes (matplotlib's writer)."""
    buffer = io.BytesIO()
    matplotlib.image.imsave(buffer, np.clip(rgb, 0.0, 1.0), format="png")
    return buffer.getvalue()


def colour_scale(steps: int = 11) -> list[list[float | str]]:
    """:data:`MAP_COLOURS` as a plotly colour scale (``steps`` stops)."""
    cmap = matplotlib.colormaps[MAP_COLOURS]
    return [[float(t), matplotlib.colors.to_hex(cmap(float(t)))] for t in np.linspace(0.0, 1.0, steps)]
