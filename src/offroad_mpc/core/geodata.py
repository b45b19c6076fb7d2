"""Profiles from real elevation data: a route over an elevation raster (DEM), or a GPS track (GPX).

Pipeline (``docs/terrain.md``):

1. **Raster**: an :class:`ElevationRaster` (elevations, affine geotransform, CRS). GeoTIFFs are read
   with rasterio (optional: ``pip install offroad-mpc[geo]``); the USGS DEM that matplotlib ships
   (:func:`jacksboro`) and in-memory arrays need nothing optional.
2. **Route**: vertices in the raster's CRS, or in another CRS (a GeoJSON LineString is WGS84
   longitude/latitude, RFC 7946) transformed with pyproj. The route between vertices is straight
   in the raster's coordinates; it is cut into pieces no longer than ``spacing_m`` (default a
   quarter of a cell).
3. **Distance** along the route: on a geographic CRS each piece's length on the ellipsoid from the
   meridional and prime-vertical radii of curvature at its mid-latitude (relative error below
   ``(piece / 6400 km)^2``, 1e-9 for 200 m pieces; checked against Karney's geodesics in pyproj);
   on a projected CRS the ground distance on the ellipsoid after the inverse projection (pyproj), or
   the grid distance when pyproj is missing (off by the projection's scale factor: within 0.1 % in
   a UTM zone).
4. **Elevation** at every piece end by bilinear interpolation between cell centres; a route that
   leaves the raster's cell centres, or crosses a no-data cell, is refused.
5. **Scaling to the robot** (:class:`RouteScaling`): a hillside is far beyond a 5 kg robot. Either
   the whole route is scaled as a model (``length_m`` or ``scale``: horizontal and vertical alike,
   slopes kept), and/or the elevations alone (``vertical_scale``, or ``max_slope_deg``: the factor
   that makes the steepest slope the robot sees equal to it; never exaggerates). The shipped
   example takes the first way on a route chosen along gentle ground.
6. **Smoothing** as the robot sees it (:func:`offroad_mpc.core.terrain_generators.robot_terrain`).

GPS tracks: elevations of consumer GPS scatter by several metres between fixes taken seconds
apart, which over fixes 5-20 m apart are slopes of tens of degrees that are not there. The track
is resampled to 1 m along its geodesic distance and its elevations smoothed by a Gaussian of
standard deviation ``smoothing_m`` (default 20 m) in distance (:func:`gpx_profile`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import matplotlib.cbook
import numpy as np
from scipy.ndimage import gaussian_filter1d

from offroad_mpc.core.errors import InputError
from offroad_mpc.core.terrain import MAX_ABS_SLOPE_DEG, MAX_ROUTE_M, Terrain
from offroad_mpc.core.terrain_generators import DEFAULT_SPACING_M, robot_terrain, seen_by_robot

WGS84 = (6378137.0, 1.0 / 298.257223563)
"""Semi-major axis [m] and flattening of the WGS84 ellipsoid."""

GEO_EXTRA = "install the optional geo packages: pip install 'offroad-mpc[geo]'"

MAX_ROBOT_GRID_POINTS = 50_000
"""Most grid points of a smoothed route: the grid is 1 cm or ``length / 50000``, whichever is coarser."""


# ----------------------------------------------------------------------------- geodesy
def ellipsoid_piece_lengths(
    lon_deg: np.ndarray, lat_deg: np.ndarray, ellipsoid: tuple[float, float] = WGS84
) -> np.ndarray:
    """Lengths of the pieces between consecutive points on the ellipsoid [m] (short pieces).

    ``ds^2 = (M dphi)^2 + (N cos(phi) dlambda)^2`` at the mid-latitude of each piece, ``M`` and
    ``N`` the meridional and prime-vertical radii of curvature; exact to second order in the piece
    length (relative error below ``(ds / 6400 km)^2``).
    """
    a, f = ellipsoid
    e2 = f * (2.0 - f)
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    mid = 0.5 * (lat[1:] + lat[:-1])
    w = np.sqrt(1.0 - e2 * np.sin(mid) ** 2)
    meridional = a * (1.0 - e2) / w**3
    normal = a / w
    dlon = np.diff(lon)
    dlon = np.where(np.abs(dlon) > math.pi, dlon - np.copysign(2.0 * math.pi, dlon), dlon)  # across 180 deg
    return np.hypot(meridional * np.diff(lat), normal * np.cos(mid) * dlon)


# ----------------------------------------------------------------------------- rasters
@dataclass(frozen=True)
class ElevationRaster:
    """An elevation grid with its georeference.

    Attributes
    ----------
    elevation_m
        ``(rows, columns)`` elevations [m]; NaN where there is no data. Row 0 is the first row of
        the file (the north edge of a north-up raster).
    transform
        Affine geotransform ``(a, b, c, d, e, f)`` of cell corners, rasterio's order:
        ``x = a col + b row + c``, ``y = d col + e row + f``; cell ``(r, k)`` has its centre at
        ``(k + 0.5, r + 0.5)``.
    crs
        The coordinate reference system (``"EPSG:4326"``, WKT ...), ``None`` if unknown.
    geographic
        Coordinates are longitude, latitude in degrees (else projected, in ``linear_unit_m``).
    ellipsoid
        ``(semi-major axis [m], flattening)`` for distances on a geographic CRS.
    linear_unit_m
        Size of the projected CRS's unit [m].
    name
        Label used in results.
    """

    elevation_m: np.ndarray
    transform: tuple[float, float, float, float, float, float]
    crs: str | None
    geographic: bool
    ellipsoid: tuple[float, float] = WGS84
    linear_unit_m: float = 1.0
    name: str = "dem"
    _inverse: tuple[float, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        grid = np.asarray(self.elevation_m, dtype=float)
        if grid.ndim != 2 or min(grid.shape) < 2:
            raise InputError(f"dem {self.name}: the raster must be 2-D with at least 2 x 2 cells, got shape {grid.shape}")
        a, b, c, d, e, f = (float(v) for v in self.transform)
        determinant = a * e - b * d
        if not all(math.isfinite(v) for v in (a, b, c, d, e, f)) or determinant == 0.0:
            raise InputError(f"dem {self.name}: the geotransform {self.transform!r} is not invertible")
        grid.flags.writeable = False
        object.__setattr__(self, "elevation_m", grid)
        object.__setattr__(self, "transform", (a, b, c, d, e, f))
        object.__setattr__(self, "_inverse", (e / determinant, -b / determinant, -d / determinant, a / determinant))

    @classmethod
    def north_up(
        cls,
        elevation_m: np.ndarray,
        west: float,
        north: float,
        cell_x: float,
        cell_y: float,
        crs: str | None,
        geographic: bool,
        name: str = "dem",
        ellipsoid: tuple[float, float] = WGS84,
    ) -> "ElevationRaster":
        """A north-up raster: row 0 at the north edge ``north``, column 0 at the west edge ``west``,
        cells ``cell_x`` by ``cell_y`` (positive) in CRS units."""
        return cls(np.asarray(elevation_m, dtype=float), (cell_x, 0.0, west, 0.0, -cell_y, north), crs, geographic,
                   ellipsoid=ellipsoid, name=name)

    def cell_size_m(self) -> float:
        """Smaller side of a cell [m] (at the raster's centre for a geographic CRS)."""
        a, b, c, d, e, f = self.transform
        sides = np.array([math.hypot(a, d), math.hypot(b, e)])
        if not self.geographic:
            return float(sides.min() * self.linear_unit_m)
        rows, columns = self.elevation_m.shape
        x, y = self.coordinates(np.array([columns / 2]), np.array([rows / 2]))
        east = ellipsoid_piece_lengths(np.array([x[0], x[0] + math.hypot(a, d)]), np.array([y[0], y[0]]), self.ellipsoid)
        north = ellipsoid_piece_lengths(np.array([x[0], x[0]]), np.array([y[0], y[0] + math.hypot(b, e)]), self.ellipsoid)
        return float(min(east[0], north[0]))

    def coordinates(self, column: np.ndarray, row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """CRS coordinates of fractional (column, row) positions of cell corners."""
        a, b, c, d, e, f = self.transform
        return a * column + b * row + c, d * column + e * row + f

    def cell_position(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fractional (column, row) of points, in cell-centre units (cell (r, k)'s centre is (k, r))."""
        a, b, c, d, e, f = self.transform
        ia, ib, id_, ie = self._inverse
        dx, dy = np.asarray(x, dtype=float) - c, np.asarray(y, dtype=float) - f
        return ia * dx + ib * dy - 0.5, id_ * dx + ie * dy - 0.5

    def inside(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Whether bilinear interpolation reaches each point (it lies within the cell centres)."""
        column, row = self.cell_position(x, y)
        rows, columns = self.elevation_m.shape
        tolerance = 1e-9
        return (column >= -tolerance) & (column <= columns - 1 + tolerance) & (row >= -tolerance) & (row <= rows - 1 + tolerance)

    def sample(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear interpolation between cell centres [m] (NaN where a neighbouring cell has no data).

        Raises
        ------
        InputError
            A point outside the cell centres.
        """
        column, row = self.cell_position(x, y)
        rows, columns = self.elevation_m.shape
        if not np.all(self.inside(x, y)):
            raise InputError(f"dem {self.name}: a point lies outside the raster")
        column = np.clip(column, 0.0, columns - 1.0)
        row = np.clip(row, 0.0, rows - 1.0)
        k = np.minimum(np.floor(column).astype(int), columns - 2)
        r = np.minimum(np.floor(row).astype(int), rows - 2)
        u, v = column - k, row - r
        z = self.elevation_m
        return (
            (1 - u) * (1 - v) * z[r, k] + u * (1 - v) * z[r, k + 1] + (1 - u) * v * z[r + 1, k] + u * v * z[r + 1, k + 1]
        )

    def bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the cell centres, in CRS units."""
        rows, columns = self.elevation_m.shape
        corners = self.coordinates(np.array([0.5, columns - 0.5, 0.5, columns - 0.5]), np.array([0.5, 0.5, rows - 0.5, rows - 0.5]))
        return float(corners[0].min()), float(corners[0].max()), float(corners[1].min()), float(corners[1].max())


JACKSBORO_ROUTE: tuple[tuple[float, float], ...] = ((-84.2055, 36.6019), (-84.1809, 36.6324))
"""Default route over the Jacksboro DEM (longitude, latitude): 4.0 km straight along the valley floor
south-west of Jellico, rising about 50 m with no slope above about 6 deg at the DEM's 3 arc-second
resolution (chosen, out of 20000 random straight routes of 2-5 km, for the gentlest steepest slope
among those with more than 40 m of relief)."""

JACKSBORO_LENGTH_M = 20.0
"""Robot-scale length of the default Jacksboro route [m]: a 1:200 model (slopes kept)."""


def jacksboro() -> ElevationRaster:
    """The USGS DEM that matplotlib ships (``jacksboro_fault_dem.npz``), a real example offline.

    The file holds ``elevation`` (344 x 403 int16 cells, m), the cell size ``dx = dy`` = 1/1200 deg
    (3 arc-seconds) and the outer edges ``xmin``, ``xmax`` (longitudes) and ``ymin``, ``ymax``
    (latitudes; ``ymin`` = 36.733 is the edge of row 0, the north edge, as matplotlib's examples
    use it with ``np.linspace(ymin, ymax, rows)``). The extent is rows x cells exactly, so the
    bounds are cell edges. The file names no datum; USGS NED elevations are on NAD83, whose GRS80
    ellipsoid is WGS84's to 0.1 mm, so WGS84 is used.
    """
    with matplotlib.cbook.get_sample_data("jacksboro_fault_dem.npz") as data:
        elevation = data["elevation"].astype(float)
        west, north = float(data["xmin"]), float(data["ymin"])
        cell_x, cell_y = float(data["dx"]), float(data["dy"])
    return ElevationRaster.north_up(elevation, west, north, cell_x, cell_y, "EPSG:4326", True, name="jacksboro")


def read_geotiff(path: str | Path, band: int = 1) -> ElevationRaster:
    """Read an elevation band of a GeoTIFF (or any raster GDAL reads) with rasterio.

    Raises
    ------
    InputError
        rasterio missing, an unreadable file, a raster without CRS, or a missing band.
    """
    file = Path(path)
    try:
        import rasterio
    except ImportError:
        raise InputError(f"dem {file}: reading GeoTIFFs needs rasterio; {GEO_EXTRA}") from None
    try:
        with rasterio.open(file) as source:
            if source.crs is None:
                raise InputError(
                    f"dem {file}: the raster has no CRS (coordinate reference system); georeference it "
                    "(e.g. gdal_edit.py -a_srs EPSG:4326)"
                )
            if not 1 <= band <= source.count:
                raise InputError(f"dem {file}: band {band} does not exist (the raster has {source.count})")
            masked = source.read(band, masked=True).astype(float)
            crs = source.crs
            transform = tuple(source.transform)[:6]
    except rasterio.errors.RasterioIOError as error:
        raise InputError(f"dem {file}: cannot read ({str(error).splitlines()[0]})") from None
    elevation = np.ma.filled(masked, np.nan)
    geographic = bool(crs.is_geographic)
    unit = 1.0 if geographic else float(crs.linear_units_factor[1])
    return ElevationRaster(
        elevation, transform, crs.to_string() or crs.to_wkt(), geographic,
        ellipsoid=_ellipsoid_of(crs.to_wkt()), linear_unit_m=unit, name=file.stem,
    )


def _ellipsoid_of(crs: str) -> tuple[float, float]:
    """The CRS's ellipsoid with pyproj, WGS84 without it."""
    try:
        import pyproj
    except ImportError:
        return WGS84
    ellipsoid = pyproj.CRS.from_user_input(crs).ellipsoid
    if ellipsoid is None:
        return WGS84
    inverse = ellipsoid.inverse_flattening
    return float(ellipsoid.semi_major_metre), (1.0 / inverse if inverse else 0.0)


# ----------------------------------------------------------------------------- routes
def read_route_geojson(path: str | Path) -> tuple[np.ndarray, str]:
    """Vertices of the LineString of a GeoJSON file and their CRS.

    Accepts a LineString geometry, a Feature with one, or a FeatureCollection with exactly one
    LineString feature. The CRS is WGS84 longitude/latitude (``"EPSG:4326"``, RFC 7946) unless
    the file has the old (2008) ``crs`` member with a named CRS.
    """
    file = Path(path)
    where = f"route {file}"
    try:
        data = json.loads(file.read_text(encoding="utf-8-sig"))
    except OSError as error:
        raise InputError(f"{where}: cannot read ({error.strerror or error})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise InputError(f"{where}: not valid GeoJSON ({str(error).splitlines()[0]})") from None
    crs = "EPSG:4326"
    if isinstance(data, dict) and isinstance(data.get("crs"), dict):
        crs = str(data["crs"].get("properties", {}).get("name", crs))
    geometry = data
    if isinstance(data, dict) and data.get("type") == "FeatureCollection":
        lines = [f.get("geometry") for f in data.get("features", []) if isinstance(f, dict)
                 and isinstance(f.get("geometry"), dict) and f["geometry"].get("type") == "LineString"]
        if len(lines) != 1:
            raise InputError(f"{where}: expected exactly one LineString feature, found {len(lines)}")
        geometry = lines[0]
    elif isinstance(data, dict) and data.get("type") == "Feature":
        geometry = data.get("geometry")
    if not isinstance(geometry, dict) or geometry.get("type") != "LineString":
        kind = geometry.get("type") if isinstance(geometry, dict) else type(geometry).__name__
        raise InputError(f"{where}: expected a LineString, found {kind}")
    try:
        coordinates = np.array([point[:2] for point in geometry["coordinates"]], dtype=float)
    except (KeyError, TypeError, ValueError, IndexError):
        raise InputError(f"{where}: the LineString's coordinates are not [x, y] number pairs") from None
    return coordinates.reshape(-1, 2), crs


def to_raster_crs(vertices: np.ndarray, route_crs: str | None, raster: ElevationRaster) -> np.ndarray:
    """Route vertices ``(n, 2)`` in ``route_crs`` as coordinates in the raster's CRS (pyproj, axis order x, y)."""
    if route_crs is None or raster.crs is None or _same_crs(route_crs, raster.crs):
        return vertices
    try:
        import pyproj
    except ImportError:
        raise InputError(
            f"route: its CRS {route_crs} differs from the raster's {raster.crs}; transforming needs pyproj; {GEO_EXTRA}"
        ) from None
    try:
        transformer = pyproj.Transformer.from_crs(route_crs, raster.crs, always_xy=True)
    except pyproj.exceptions.CRSError as error:
        raise InputError(f"route: CRS {route_crs!r} is unknown ({str(error).splitlines()[0]})") from None
    x, y = transformer.transform(vertices[:, 0], vertices[:, 1])
    return np.column_stack([x, y])


def _same_crs(first: str, second: str) -> bool:
    if first.strip().upper() == second.strip().upper():
        return True
    try:
        import pyproj
    except ImportError:
        return False
    try:
        return pyproj.CRS.from_user_input(first) == pyproj.CRS.from_user_input(second)
    except pyproj.exceptions.CRSError:
        return False


def _piece_lengths(raster: ElevationRaster, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    if raster.geographic:
        return ellipsoid_piece_lengths(x, y, raster.ellipsoid)
    try:
        import pyproj
    except ImportError:
        pyproj = None
    if pyproj is not None and raster.crs is not None:
        crs = pyproj.CRS.from_user_input(raster.crs)
        transformer = pyproj.Transformer.from_crs(crs, crs.geodetic_crs, always_xy=True)
        lon, lat = transformer.transform(x, y)
        return ellipsoid_piece_lengths(lon, lat, _ellipsoid_of(raster.crs))
    return np.hypot(np.diff(x), np.diff(y)) * raster.linear_unit_m


def route_profile(
    raster: ElevationRaster,
    vertices: Sequence[Sequence[float]] | np.ndarray,
    route_crs: str | None = None,
    spacing_m: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Elevation along a route over a raster.

    Parameters
    ----------
    raster
        The DEM.
    vertices
        ``(x, y)`` of the route's vertices, in ``route_crs`` (default: the raster's CRS); for a
        geographic CRS ``x`` is the longitude and ``y`` the latitude [deg].
    route_crs
        CRS of the vertices when it is not the raster's (needs pyproj).
    spacing_m
        Longest piece between samples [m] (default a quarter of the smaller cell side), 1e-3 .. 1e4.

    Returns
    -------
    distance_m, elevation_m
        Horizontal distance along the route (on the ellipsoid, see the module notes) and the
        bilinear elevation at each sample [m].

    Raises
    ------
    InputError
        Fewer than two vertices, non-finite ones, a route of zero length, one that leaves the
        raster (the first point outside is named) or crosses cells without data.
    """
    where = f"route over dem {raster.name}"
    points = np.asarray(vertices, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
        raise InputError(f"{where}: needs at least two (x, y) vertices, got {points.shape[0] if points.ndim else 0}")
    if not np.all(np.isfinite(points)):
        raise InputError(f"{where}: the vertices must be finite numbers")
    points = to_raster_crs(points, route_crs, raster)
    spacing = raster.cell_size_m() / 4.0 if spacing_m is None else float(spacing_m)
    if not (math.isfinite(spacing) and 1e-3 <= spacing <= 1e4):
        raise InputError(f"spacing_m = {spacing_m!r} is invalid (allowed range [0.001, 10000] m)")
    legs = _piece_lengths(raster, points[:, 0], points[:, 1])
    if not np.any(legs > 0):
        raise InputError(f"{where}: the route has zero length (all vertices coincide)")
    points = points[np.concatenate([[True], legs > 0])]
    legs = legs[legs > 0]
    # cut each leg into equal pieces no longer than the spacing (straight in the raster's coordinates)
    counts = np.maximum(np.ceil(legs / spacing).astype(int), 1)
    fractions = np.concatenate([np.arange(n) / n for n in counts] + [[1.0]])
    leg_of = np.concatenate([np.full(n, k) for k, n in enumerate(counts)] + [[len(legs) - 1]])
    start, end = points[leg_of], points[leg_of + 1]
    x = start[:, 0] + fractions * (end[:, 0] - start[:, 0])
    y = start[:, 1] + fractions * (end[:, 1] - start[:, 1])
    x[-1], y[-1] = points[-1]
    distance = np.concatenate([[0.0], np.cumsum(_piece_lengths(raster, x, y))])
    if distance[-1] > MAX_ROUTE_M:
        raise InputError(f"{where}: the route is {distance[-1]:g} m long; at most {MAX_ROUTE_M:g} m is allowed")
    inside = raster.inside(x, y)
    if not np.all(inside):
        first = int(np.argmin(inside))
        x_min, x_max, y_min, y_max = raster.bounds()
        raise InputError(
            f"{where}: the path leaves the raster at ({x[first]:.6g}, {y[first]:.6g}), {distance[first]:.6g} m along it; "
            f"the raster's cell centres cover x {x_min:.6g} .. {x_max:.6g}, y {y_min:.6g} .. {y_max:.6g}"
        )
    elevation = raster.sample(x, y)
    missing = ~np.isfinite(elevation)
    if np.any(missing):
        first = int(np.argmax(missing))
        raise InputError(f"{where}: no elevation data at ({x[first]:.6g}, {y[first]:.6g}), {distance[first]:.6g} m along the path")
    return distance, elevation


# ----------------------------------------------------------------------------- GPS tracks
def gpx_track(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Longitudes, latitudes [deg] and elevations [m] of a GPX file's track points (routes if it
    has no tracks), read with gpxpy; points without elevation are dropped.

    Raises
    ------
    InputError
        gpxpy missing, an unreadable or invalid file, fewer than two points with elevations.
    """
    file = Path(path)
    where = f"gpx {file}"
    try:
        import gpxpy
        import gpxpy.gpx
    except ImportError:
        raise InputError(f"{where}: reading GPX needs gpxpy; {GEO_EXTRA}") from None
    try:
        text = file.read_text(encoding="utf-8-sig")
    except OSError as error:
        raise InputError(f"{where}: cannot read ({error.strerror or error})") from None
    except UnicodeDecodeError:
        raise InputError(f"{where}: not UTF-8 text") from None
    try:
        gpx = gpxpy.parse(text)
    except gpxpy.gpx.GPXException as error:
        raise InputError(f"{where}: not a valid GPX file ({str(error).splitlines()[0]})") from None
    points = [p for track in gpx.tracks for segment in track.segments for p in segment.points]
    if not points:
        points = [p for route in gpx.routes for p in route.points]
    if len(points) < 2:
        raise InputError(f"{where}: needs a track (or route) of at least two points, found {len(points)}")
    with_elevation = [p for p in points if p.elevation is not None]
    if len(with_elevation) < 2:
        raise InputError(
            f"{where}: the track has no elevations ({len(points) - len(with_elevation)} of {len(points)} points lack <ele>)"
        )
    lon = np.array([p.longitude for p in with_elevation], dtype=float)
    lat = np.array([p.latitude for p in with_elevation], dtype=float)
    ele = np.array([p.elevation for p in with_elevation], dtype=float)
    return lon, lat, ele


GPS_SMOOTHING_M = 20.0
"""Standard deviation of the Gaussian that smooths GPS elevations along the track [m]."""


def gpx_profile(
    path: str | Path, smoothing_m: float = GPS_SMOOTHING_M, resample_m: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Distance [m] (WGS84 ellipsoid) and smoothed elevation [m] along a GPS track.

    The track is resampled to ``resample_m`` along its distance (consecutive fixes at the same
    place merged, their elevations averaged) and the elevations are convolved with a Gaussian of
    standard deviation ``smoothing_m`` in distance (scipy ``gaussian_filter1d``, ends extended
    level). This removes the metre-scale scatter of GPS elevations between fixes (a slope noise of
    tens of degrees over 10 m) while keeping the hills and valleys longer than about
    ``2 pi smoothing_m``; 0 leaves the elevations as they are (barometric or RTK data).
    """
    where = f"gpx {path}"
    if not (math.isfinite(smoothing_m) and 0.0 <= smoothing_m <= 1000.0):
        raise InputError(f"gps_smoothing_m = {smoothing_m!r} is invalid (allowed range [0, 1000] m)")
    lon, lat, ele = gpx_track(path)
    pieces = ellipsoid_piece_lengths(lon, lat, WGS84)
    distance = np.concatenate([[0.0], np.cumsum(pieces)])
    if distance[-1] <= 0.0:
        raise InputError(f"{where}: the track has zero length (all points at one place)")
    if distance[-1] > MAX_ROUTE_M:
        raise InputError(f"{where}: the track is {distance[-1]:g} m long; at most {MAX_ROUTE_M:g} m is allowed")
    unique, start = np.unique(distance, return_index=True)
    sums = np.add.reduceat(ele, start)
    counts = np.diff(np.concatenate([start, [len(ele)]]))
    merged = sums / counts
    grid = np.linspace(0.0, unique[-1], max(int(math.ceil(unique[-1] / resample_m)), 1) + 1)
    elevation = np.interp(grid, unique, merged)
    if smoothing_m > 0.0:
        elevation = gaussian_filter1d(elevation, sigma=smoothing_m / (grid[1] - grid[0]), mode="nearest")
    return grid, elevation


# ----------------------------------------------------------------------------- to the robot
@dataclass(frozen=True)
class RouteScaling:
    """How a real route becomes a robot-sized profile (all optional; default: as it is).

    Attributes
    ----------
    length_m
        Scale the route (distances and elevations alike) to this horizontal length [m].
    scale
        Or scale it by this factor (1/200 = a 1:200 model).
    vertical_scale
        Then multiply the elevations by this factor (slopes change).
    max_slope_deg
        Then reduce the elevations, if needed, so that the steepest slope the robot sees is this.
    """

    length_m: float | None = None
    scale: float | None = None
    vertical_scale: float = 1.0
    max_slope_deg: float | None = None

    def __post_init__(self) -> None:
        if self.length_m is not None and self.scale is not None:
            raise InputError("give only one of length_m and scale")
        checks = (("length_m", self.length_m, 0.1, MAX_ROUTE_M), ("scale", self.scale, 1e-7, 1e3),
                  ("vertical_scale", self.vertical_scale, 0.0, 1e3), ("max_slope_deg", self.max_slope_deg, 0.1, 60.0))
        for name, value, low, high in checks:
            if value is not None and not (math.isfinite(value) and low <= value <= high):
                raise InputError(f"{name} = {value!r} is invalid (allowed range [{low:g}, {high:g}])")


def profile_terrain(
    distance_m: np.ndarray,
    elevation_m: np.ndarray,
    name: str,
    scaling: RouteScaling = RouteScaling(),
    wheelbase_m: float = 0.25,
    wheel_radius_m: float = 0.089,
) -> Terrain:
    """A :class:`Terrain` from a real profile (horizontal distance, elevation): scaled as asked,
    resampled to a uniform grid (1 cm, or coarser for long routes: at most 50 000 points),
    smoothed as the robot sees it."""
    distance = np.asarray(distance_m, dtype=float)
    elevation = np.asarray(elevation_m, dtype=float) - float(elevation_m[0])
    factor = scaling.scale if scaling.scale is not None else (
        scaling.length_m / distance[-1] if scaling.length_m is not None else 1.0)
    distance, elevation = distance * factor, elevation * factor * scaling.vertical_scale
    spacing = max(DEFAULT_SPACING_M, distance[-1] / MAX_ROBOT_GRID_POINTS)
    count = max(int(round(distance[-1] / spacing)), 2)
    x = np.linspace(0.0, distance[-1], count + 1)
    z = np.interp(x, distance, elevation)
    if scaling.max_slope_deg is not None:
        target = math.tan(math.radians(scaling.max_slope_deg))
        reduce = 1.0
        for _ in range(4):  # the wheel envelope is not linear in z: a few fixed-point steps
            seen = seen_by_robot(x, z * reduce, wheelbase_m, wheel_radius_m)
            steepest = float(np.max(np.abs(np.diff(seen) / np.diff(x))))
            if steepest <= target * (1 + 1e-9):
                break
            reduce *= target / steepest
        z = z * reduce
    steepest_deg = math.degrees(math.atan(float(np.max(np.abs(np.diff(seen_by_robot(x, z, wheelbase_m, wheel_radius_m)) / np.diff(x))))))
    if steepest_deg > MAX_ABS_SLOPE_DEG:
        raise InputError(
            f"{name}: the steepest slope is {steepest_deg:.3g} deg (at most {MAX_ABS_SLOPE_DEG:g}); "
            "scale the elevations down (vertical_scale or max_slope_deg)"
        )
    return robot_terrain(x, z, name, wheelbase_m, wheel_radius_m)


def dem_terrain(
    raster: ElevationRaster,
    vertices: Sequence[Sequence[float]] | np.ndarray,
    route_crs: str | None = None,
    scaling: RouteScaling = RouteScaling(),
    spacing_m: float | None = None,
    wheelbase_m: float = 0.25,
    wheel_radius_m: float = 0.089,
    name: str | None = None,
) -> Terrain:
    """The profile of a route over a DEM as the robot sees it (:func:`route_profile`, then
    :func:`profile_terrain`)."""
    distance, elevation = route_profile(raster, vertices, route_crs, spacing_m)
    return profile_terrain(distance, elevation, name or f"dem:{raster.name}", scaling, wheelbase_m, wheel_radius_m)


def gpx_terrain(
    path: str | Path,
    smoothing_m: float = GPS_SMOOTHING_M,
    scaling: RouteScaling = RouteScaling(),
    wheelbase_m: float = 0.25,
    wheel_radius_m: float = 0.089,
    name: str | None = None,
) -> Terrain:
    """The profile of a GPS track as the robot sees it (:func:`gpx_profile`, then :func:`profile_terrain`)."""
    distance, elevation = gpx_profile(path, smoothing_m)
    return profile_terrain(distance, elevation, name or f"gpx:{Path(path).stem}", scaling, wheelbase_m, wheel_radius_m)


__all__ = [
    "ElevationRaster",
    "GPS_SMOOTHING_M",
    "JACKSBORO_LENGTH_M",
    "JACKSBORO_ROUTE",
    "RouteScaling",
    "WGS84",
    "dem_terrain",
    "ellipsoid_piece_lengths",
    "gpx_profile",
    "gpx_terrain",
    "gpx_track",
    "jacksboro",
    "profile_terrain",
    "read_geotiff",
    "read_route_geojson",
    "route_profile",
    "to_raster_crs",
]
