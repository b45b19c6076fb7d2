"""``--terrain`` strings for the generated and real-data sources, and the profiles they build.

Forms (options after the first comma, ``key=value``, in any order)::

    dem:jacksboro                                   the USGS DEM matplotlib ships, default route, 20 m model
    dem:jacksboro,route=-84.30 36.60;-84.20 36.65    vertices "x y;x y;..." in the raster's CRS
    dem:PATH.tif,route=PATH.geojson[,length=20][,vertical_scale=0.5][,max_slope=10][,spacing=5]
    gpx:PATH.gpx[,smoothing=20][,length=30][,max_slope=10]
    iso8608:C[,length=20][,seed=3]                  level approach, ISO 8608 class C roughness

Keys: ``route`` (alias ``path``), ``crs`` (of the route; default the raster's, WGS84 for GeoJSON),
``length`` [m], ``scale`` (a factor or ``1:200``), ``vertical_scale``, ``max_slope`` [deg],
``spacing`` [m] (DEM sampling), ``smoothing`` [m] (GPS), ``seed``. The same keys, with their units
(``length_m``, ``max_slope_deg``, ``spacing_m``, ``gps_smoothing_m``, ``route_crs``), are the
``[terrain]`` table's (:class:`offroad_mpc.core.scenario.TerrainSpec`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from offroad_mpc.core.errors import InputError
from offroad_mpc.core.geodata import (
    GPS_SMOOTHING_M,
    JACKSBORO_LENGTH_M,
    JACKSBORO_ROUTE,
    ElevationRaster,
    RouteScaling,
    dem_terrain,
    gpx_terrain,
    jacksboro,
    read_geotiff,
    read_route_geojson,
)
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.core.terrain_generators import iso8608_class, iso8608_elevation, robot_terrain

SOURCE_PREFIXES = ("dem:", "gpx:", "iso8608:")
"""Prefixes of the terrain strings this module parses."""

_KEYS = {
    "route": "route", "path": "route", "crs": "route_crs", "route_crs": "route_crs",
    "length": "length_m", "length_m": "length_m", "scale": "scale", "vertical_scale": "vertical_scale",
    "max_slope": "max_slope_deg", "max_slope_deg": "max_slope_deg", "spacing": "spacing_m", "spacing_m": "spacing_m",
    "smoothing": "gps_smoothing_m", "gps_smoothing_m": "gps_smoothing_m", "seed": "seed",
}
_NUMBERS = {"length_m", "scale", "vertical_scale", "max_slope_deg", "spacing_m", "gps_smoothing_m"}

ISO8608_APPROACH_M = 1.0
"""Level approach of an ``iso8608:`` profile before its roughness starts [m]."""


def is_source_spec(text: str) -> bool:
    """Whether ``text`` is one of this module's terrain strings."""
    return text.strip().lower().startswith(SOURCE_PREFIXES)


def parse_source(spec: str) -> dict[str, Any]:
    """The ``[terrain]`` table fields of a ``dem:``, ``gpx:`` or ``iso8608:`` string.

    Raises
    ------
    InputError
        An unknown prefix or key, a missing value, or a number that is not one.
    """
    text = spec.strip()
    prefix, _, rest = text.partition(":")
    kind = prefix.lower()
    if kind not in ("dem", "gpx", "iso8608"):
        raise InputError(f"terrain = {spec!r} is invalid: use one of {', '.join(SOURCE_PREFIXES)}")
    source, *options = [part.strip() for part in rest.split(",")]
    if not source:
        raise InputError(f"terrain = {spec!r} is invalid: {kind}: needs a source (e.g. {kind}:{_EXAMPLE[kind]})")
    fields: dict[str, Any] = {kind: source}
    for option in options:
        key, equals, value = (part.strip() for part in option.partition("="))
        if key.lower() not in _KEYS or not equals or not value:
            raise InputError(
                f"terrain = {spec!r}: option {option!r} is invalid; use key=value with key one of "
                "route, crs, length, scale, vertical_scale, max_slope, spacing, smoothing, seed"
            )
        field = _KEYS[key.lower()]
        fields[field] = _value(spec, field, value)
    return fields


_EXAMPLE = {"dem": "jacksboro", "gpx": "track.gpx", "iso8608": "C"}


def _value(spec: str, field: str, value: str) -> Any:
    try:
        if field == "route":
            if ";" in value or " " in value:
                return [tuple(float(v) for v in pair.split()) for pair in value.split(";") if pair.strip()]
            return value
        if field == "seed":
            return int(value)
        if field == "scale" and ":" in value:
            model, real = (float(v) for v in value.split(":"))
            return model / real
        if field in _NUMBERS:
            return float(value)
    except (ValueError, ZeroDivisionError):
        raise InputError(f"terrain = {spec!r}: {field} = {value!r} is not a number") from None
    return value


def _resolve(path: str, base_directory: Path | None) -> Path:
    file = Path(path).expanduser()
    return base_directory / file if base_directory is not None and not file.is_absolute() else file


@dataclass(frozen=True)
class DemRoute:
    """A route over an elevation raster as a ``dem`` source names it: the raster, the route's vertices
    (in ``route_crs``, ``None`` for the raster's) and how the route is scaled to the robot."""

    raster: ElevationRaster
    vertices: np.ndarray
    route_crs: str | None
    scaling: RouteScaling


def _scaling(fields: dict[str, Any]) -> dict[str, Any]:
    return dict(length_m=fields.get("length_m"), scale=fields.get("scale"),
                vertical_scale=1.0 if fields.get("vertical_scale") is None else fields["vertical_scale"],
                max_slope_deg=fields.get("max_slope_deg"))


def dem_route(fields: dict[str, Any], base_directory: Path | None) -> DemRoute:
    """The raster, route and scaling of a ``dem`` source (the fields of :func:`parse_source` or of a
    ``[terrain]`` table): ``jacksboro`` with its default route as a 20 m model unless told otherwise,
    or a GeoTIFF with a route (a GeoJSON file or vertices).

    Raises
    ------
    InputError
        No route over a GeoTIFF, or an unreadable raster or route.
    """
    name = str(fields["dem"])
    route = fields.get("route")
    route_crs = fields.get("route_crs")
    scaling_values = _scaling(fields)
    if name.lower() == "jacksboro":
        raster = jacksboro()
        if route is None:
            route = JACKSBORO_ROUTE
            if scaling_values["length_m"] is None and scaling_values["scale"] is None:
                scaling_values["length_m"] = JACKSBORO_LENGTH_M
    else:
        raster = read_geotiff(_resolve(name, base_directory))
    if route is None:
        raise InputError(f"terrain.route: a route is required over dem {name} (a GeoJSON LineString file or vertices)")
    if isinstance(route, str):
        vertices, file_crs = read_route_geojson(_resolve(route, base_directory))
        route_crs = route_crs or file_crs
    else:
        vertices = np.asarray(route, dtype=float)
    return DemRoute(raster, vertices, route_crs, RouteScaling(**scaling_values))


def build_source(
    fields: dict[str, Any],
    base_directory: Path | None,
    wheelbase_m: float,
    wheel_radius_m: float,
    label: str | None = None,
) -> Terrain:
    """The profile of a ``dem``, ``gpx`` or ``iso8608`` source (the fields of :func:`parse_source`
    or of a ``[terrain]`` table), smoothed for a robot of the given wheel base and wheel radius."""
    length = fields.get("length_m")
    scaling_values = _scaling(fields)
    if fields.get("dem") is not None:
        route = dem_route(fields, base_directory)
        return dem_terrain(route.raster, route.vertices, route.route_crs, route.scaling, fields.get("spacing_m"),
                           wheelbase_m, wheel_radius_m, name=label or f"dem:{route.raster.name}")
    if fields.get("gpx") is not None:
        smoothing = fields.get("gps_smoothing_m")
        path = _resolve(str(fields["gpx"]), base_directory)
        return gpx_terrain(path, GPS_SMOOTHING_M if smoothing is None else smoothing, RouteScaling(**scaling_values),
                           wheelbase_m, wheel_radius_m, name=label or f"gpx:{path.stem}")
    if fields.get("iso8608") is not None:
        letter = iso8608_class(fields["iso8608"])
        total = 20.0 if length is None else float(length)
        x, z = iso8608_elevation(letter, total, int(fields.get("seed") or 0))
        z = np.where(x < ISO8608_APPROACH_M, z[np.searchsorted(x, ISO8608_APPROACH_M)], z)
        return robot_terrain(x, z, label or f"iso8608:{letter}", wheelbase_m, wheel_radius_m)
    raise InputError("terrain: no dem, gpx or iso8608 source given")


def source_keys() -> Sequence[str]:
    """The ``[terrain]`` table keys of the sources of this module."""
    return ("dem", "gpx", "iso8608", "route", "route_crs", "length_m", "scale", "vertical_scale", "max_slope_deg",
            "spacing_m", "gps_smoothing_m", "seed")


__all__ = ["DemRoute", "SOURCE_PREFIXES", "build_source", "dem_route", "is_source_spec", "parse_source", "source_keys"]
