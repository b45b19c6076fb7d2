"""Terrain profiles along the path: slope alpha(x) and elevation z(x).

A profile is a chain of straight segments, each with a path length (measured along the surface,
which is what the wheels roll over) and a slope angle. The slope is piecewise constant and
right-continuous (at an edge the robot sees the segment that starts there); before the start and
beyond the end the road is level. The end of the profile is the finish line. Every segment carries a ground type
(:mod:`offroad_mpc.core.grounds`; default ``rigid``, the thesis's no-slip contact); the level road
before the start has the first segment's ground, the road beyond the finish the last one's.

Physical bounds (every constructor): a segment is :data:`MIN_SEGMENT_M` (0.1 mm) to
:data:`MAX_SEGMENT_M` (100 km) long, a route at most :data:`MAX_ROUTE_M` (1000 km), a slope within
+-89 deg. Elevation profiles (:meth:`Terrain.from_points`, :meth:`Terrain.from_csv`) take elevations
within +-:data:`MAX_ABS_ELEVATION_M` (every point on Earth's surface) and distances within
+-:data:`MAX_ABS_DISTANCE_M`.
"""

from __future__ import annotations

import csv
import io
import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Literal, Mapping, Sequence

import numpy as np

from offroad_mpc.core.errors import InputError
from offroad_mpc.core.grounds import RIGID, Ground, ground
from offroad_mpc.core.io import read_text

MAX_ABS_SLOPE_DEG = 89.0
"""Steeper segments are refused: the model (no tipping, no wall driving) is meaningless there."""

MIN_SEGMENT_M = 1e-4
"""Shortest segment [m] (0.1 mm: far below a wheel's contact patch; shorter ones are noise or a unit error)."""

MAX_SEGMENT_M = 1e5
"""Longest segment [m] (100 km)."""

MAX_ROUTE_M = 1e6
"""Longest route [m] (1000 km: beyond any battery of this robot class; longer is a unit error)."""

MAX_ABS_ELEVATION_M = 12_000.0
"""Largest absolute input elevation [m] (Earth's surface spans -11 km .. +8.8 km)."""

MAX_ABS_DISTANCE_M = 1e7
"""Largest absolute input distance (chainage) [m]."""

_BOUND_SLACK = 1e-6
"""Relative slack of the segment bounds checked on the edges (partial sums round)."""

LENGTH_UNITS: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "km": 1000.0,
    "ft": 0.3048,  # international foot
    "yd": 0.9144,
    "mi": 1609.344,  # international mile
}
"""Units accepted in CSV headers (``distance_<unit>``, ``elevation_<unit>``) and their size in metres."""

CSV_HEADER_HELP = (
    "the header must name both columns with their units: distance_<unit>,elevation_<unit> with unit one of "
    + ", ".join(LENGTH_UNITS)
    + " (e.g. distance_m,elevation_m or distance_ft,elevation_ft)"
)


@dataclass(frozen=True)
class Terrain:
    """A piecewise-straight road profile.

    Attributes
    ----------
    name
        Label used in results.
    edges_m
        Path positions of the segment edges [m], starting at 0, strictly increasing.
    slopes_rad
        Slope of each segment [rad], positive uphill; ``len(edges_m) - 1`` entries.
    grounds
        Ground of each segment (:class:`offroad_mpc.core.grounds.Ground` or a built-in ground's
        name), or one ground for all of them; default ``rigid``. The no-slip ``rigid`` ground cannot
        be mixed with slip grounds on one road (the plant is either rigid or slipping).
    """

    name: str
    edges_m: np.ndarray
    slopes_rad: np.ndarray
    grounds: tuple = None  # type: ignore[assignment]
    elevations_m: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        edges = np.asarray(self.edges_m, dtype=float)
        slopes = np.asarray(self.slopes_rad, dtype=float)
        if edges.ndim != 1 or slopes.ndim != 1 or len(edges) != len(slopes) + 1 or len(slopes) < 1:
            raise InputError("terrain: needs at least one segment (edges and slopes must match)")
        if not np.all(np.isfinite(edges)) or not np.all(np.isfinite(slopes)):
            raise InputError("terrain: edges and slopes must be finite numbers")
        lengths = np.diff(edges)
        if edges[0] != 0.0 or np.any(lengths <= 0):
            raise InputError("terrain: segment edges must start at 0 and strictly increase")
        short = lengths < MIN_SEGMENT_M * (1 - _BOUND_SLACK)
        long = lengths > MAX_SEGMENT_M * (1 + _BOUND_SLACK)
        if np.any(short | long):
            index = int(np.argmax(short | long))
            raise InputError(
                f"terrain: segment {index} is {lengths[index]:g} m long; segments must be "
                f"{MIN_SEGMENT_M:g} m .. {MAX_SEGMENT_M:g} m long"
            )
        if edges[-1] > MAX_ROUTE_M * (1 + _BOUND_SLACK):
            raise InputError(f"terrain: the route is {edges[-1]:g} m long; at most {MAX_ROUTE_M:g} m is allowed")
        if np.any(np.abs(np.degrees(slopes)) > MAX_ABS_SLOPE_DEG):
            raise InputError(
                f"terrain: slope {np.degrees(slopes).max():g} deg is out of the allowed range "
                f"[-{MAX_ABS_SLOPE_DEG:g}, {MAX_ABS_SLOPE_DEG:g}] deg"
            )
        object.__setattr__(self, "grounds", _segment_grounds(self.grounds, len(slopes)))
        object.__setattr__(self, "_rigid", all(g.rigid for g in self.grounds))
        elevations = np.concatenate([[0.0], np.cumsum(np.diff(edges) * np.sin(slopes))])
        edges.flags.writeable = False
        slopes.flags.writeable = False
        elevations.flags.writeable = False
        object.__setattr__(self, "edges_m", edges)
        object.__setattr__(self, "slopes_rad", slopes)
        object.__setattr__(self, "elevations_m", elevations)
        # level road before the start and from the finish on, for a single-lookup slope_at
        padded = np.concatenate([[0.0], slopes, [0.0]])
        padded.flags.writeable = False
        object.__setattr__(self, "_padded_slopes", padded)

    # ------------------------------------------------------------------ grounds
    @property
    def rigid(self) -> bool:
        """Whether every segment is the no-slip ``rigid`` ground."""
        return self._rigid

    @property
    def ground_names(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.grounds)

    def padded_grounds(self) -> tuple[Ground, ...]:
        """The grounds indexed like :meth:`slope_table`'s table: before the start, each segment,
        from the finish on."""
        return (self.grounds[0], *self.grounds, self.grounds[-1])

    def ground_at(self, position_m: float) -> Ground:
        """The ground at a path position (before the start: the first segment's; from the finish
        on: the last one's)."""
        return self.padded_grounds()[int(np.searchsorted(self.edges_m, float(position_m), side="right"))]

    def with_grounds(self, grounds: "Ground | str | Sequence[Ground | str]", name: str | None = None) -> "Terrain":
        """The same profile on other grounds (one for all segments, or one per segment)."""
        return Terrain(name or self.name, self.edges_m, self.slopes_rad, grounds)

    # ------------------------------------------------------------------ lookups
    @property
    def finish_m(self) -> float:
        """Path position of the finish line (end of the profile) [m]."""
        return float(self.edges_m[-1])

    @property
    def segments(self) -> list[tuple[float, float]]:
        """The profile as ``(length_m, slope_deg)`` pairs."""
        return [
            (float(length), float(np.degrees(slope)))
            for length, slope in zip(np.diff(self.edges_m), self.slopes_rad)
        ]

    def segment_index(self, position_m: np.ndarray | float) -> np.ndarray:
        """Index of the segment at each position; -1 before the start, n beyond the end."""
        index = np.searchsorted(self.edges_m, position_m, side="right") - 1
        return np.where(np.asarray(position_m) >= self.finish_m, len(self.slopes_rad), index)

    def slope_at(self, position_m: np.ndarray | float) -> np.ndarray | float:
        """Slope alpha(x) [rad]; level before 0 and from the finish line on."""
        position = np.asarray(position_m, dtype=float)
        # searchsorted(side="right") is 0 before the start, i + 1 in segment i, n + 1 from the finish
        slope = self._padded_slopes[np.searchsorted(self.edges_m, position, side="right")]
        return float(slope) if slope.ndim == 0 else slope

    def slope_table(self) -> tuple[np.ndarray, np.ndarray]:
        """``(edges, table)`` with ``slope_at(x) = table[searchsorted(edges, x, side="right")]``
        (read-only; for compiled lookups)."""
        return self.edges_m, self._padded_slopes

    def elevation_at(self, position_m: np.ndarray | float) -> np.ndarray | float:
        """Elevation z(x) [m] relative to the start, continuous, level outside the profile."""
        position = np.clip(np.asarray(position_m, dtype=float), 0.0, self.finish_m)
        elevation = np.interp(position, self.edges_m, self.elevations_m)
        return float(elevation) if elevation.ndim == 0 else elevation

    def describe(self) -> str:
        """One line such as ``ditch: 1.2 m @ 0 deg, 1.5 m @ -47 deg, ...``; a profile of more than
        eight segments is summarised (count, slope range)."""
        if len(self.slopes_rad) > 8:
            degrees = np.degrees(self.slopes_rad)
            grounds = ", ".join(dict.fromkeys(self.ground_names))
            return (
                f"{self.name}: {len(degrees)} segments, slopes {degrees.min():.3g} .. {degrees.max():.3g} deg "
                f"(finish at {self.finish_m:g} m){'' if self.rigid else ' on ' + grounds}"
            )
        if len(set(self.ground_names)) == 1:
            parts = ", ".join(f"{length:g} m @ {angle:g} deg" for length, angle in self.segments)
            on = "" if self.rigid else f" on {self.ground_names[0]}"
        else:
            parts = ", ".join(f"{length:g} m @ {angle:g} deg {ground}"
                              for (length, angle), ground in zip(self.segments, self.ground_names))
            on = ""
        return f"{self.name}: {parts}{on} (finish at {self.finish_m:g} m)"

    def to_dict(self) -> dict[str, object]:
        """Plain-data description for ``summary.json``."""
        return {
            "name": self.name,
            "segments": [{"length_m": length, "slope_deg": angle, "ground": ground}
                         for (length, angle), ground in zip(self.segments, self.ground_names)],
            "finish_m": self.finish_m,
            "grounds": {g.name: g.to_dict() for g in self.grounds},
        }

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_segments(cls, segments: Iterable[Sequence[float]], name: str = "segments",
                      ground: "Ground | str | None" = None) -> "Terrain":
        """Build a profile from ``(length_m, slope_deg)`` pairs, or ``(length_m, slope_deg, ground)``
        triples; a segment without a ground of its own gets ``ground`` (default ``rigid``).

        Raises
        ------
        InputError
            If a length is not a finite number within ``[MIN_SEGMENT_M, MAX_SEGMENT_M]``, an
            angle is outside +-89 deg or a ground is unknown.
        """
        rows = list(segments)
        if not rows:
            raise InputError("terrain.segments: at least one segment is required")
        default = RIGID if ground is None else ground
        grounds = []
        for number, row in enumerate(rows):
            if isinstance(row, (list, tuple)) and len(row) == 3:
                grounds.append(row[2] if isinstance(row[2], Ground) else _ground_named(row[2], f"terrain.segments[{number}].ground"))
                rows[number] = tuple(row[:2])
            else:
                grounds.append(default)
        try:
            table = np.array(rows, dtype=float)
            if table.ndim != 2 or table.shape[1] != 2:
                raise ValueError
        except (TypeError, ValueError):
            table = None
        if table is None:
            for number, segment in enumerate(rows):
                try:
                    _length, _angle = (float(value) for value in segment)
                except (TypeError, ValueError):
                    raise InputError(
                        f"terrain.segments[{number}] = {segment!r} is invalid: expected (length_m, slope_deg)"
                    ) from None
            raise InputError("terrain.segments: expected a list of (length_m, slope_deg) pairs")
        lengths, angles = table[:, 0], table[:, 1]
        bad_length = ~np.isfinite(lengths) | (lengths <= 0)
        if np.any(bad_length):
            number = int(np.argmax(bad_length))
            raise InputError(
                f"terrain.segments[{number}].length_m = {float(lengths[number])!r} is invalid: must be finite and > 0"
            )
        out_of_range = (lengths < MIN_SEGMENT_M) | (lengths > MAX_SEGMENT_M)
        if np.any(out_of_range):
            number = int(np.argmax(out_of_range))
            raise InputError(
                f"terrain.segments[{number}].length_m = {float(lengths[number])!r} is invalid "
                f"(allowed range [{MIN_SEGMENT_M:g}, {MAX_SEGMENT_M:g}] m)"
            )
        bad_angle = ~np.isfinite(angles) | (np.abs(angles) > MAX_ABS_SLOPE_DEG)
        if np.any(bad_angle):
            number = int(np.argmax(bad_angle))
            raise InputError(
                f"terrain.segments[{number}].slope_deg = {float(angles[number])!r} is invalid "
                f"(allowed range [-{MAX_ABS_SLOPE_DEG:g}, {MAX_ABS_SLOPE_DEG:g}])"
            )
        # correctly rounded partial sums, so that 1.2 + 1.5 + 1.1 is the double nearest 3.8
        edges = np.concatenate([[0.0], _exact_partial_sums(lengths.tolist())])
        return cls(name=name, edges_m=edges, slopes_rad=np.radians(angles), grounds=tuple(grounds))

    @classmethod
    def ditch(
        cls,
        downhill_deg: float = -47.0,
        uphill_deg: float = 13.0,
        lengths_m: tuple[float, float, float, float] = (1.2, 1.5, 1.1, 0.5),
        name: str | None = None,
        ground: "Ground | str | None" = None,
    ) -> "Terrain":
        """The thesis ditch (section 2.1.1): level, downhill, uphill, level, on one ground
        (default ``rigid``).

        The parametric study (thesis 5.3) keeps the lengths and varies the angles,
        downhill in [-47, 0] deg and uphill in [0, 13] deg.
        """
        if not -MAX_ABS_SLOPE_DEG <= downhill_deg <= 0:
            raise InputError(f"downhill_deg = {downhill_deg!r} is invalid (allowed range [-89, 0])")
        if not 0 <= uphill_deg <= MAX_ABS_SLOPE_DEG:
            raise InputError(f"uphill_deg = {uphill_deg!r} is invalid (allowed range [0, 89])")
        label = name or (
            "ditch" if (downhill_deg, uphill_deg) == (-47.0, 13.0) else f"ditch({downhill_deg:g},{uphill_deg:g})"
        )
        level_in, down, up, level_out = lengths_m
        return cls.from_segments(
            [(level_in, 0.0), (down, downhill_deg), (up, uphill_deg), (level_out, 0.0)], name=label, ground=ground
        )

    @classmethod
    def from_points(
        cls,
        distance_m: Sequence[float] | np.ndarray,
        elevation_m: Sequence[float] | np.ndarray,
        distance: Literal["horizontal", "path"] = "horizontal",
        name: str = "points",
    ) -> "Terrain":
        """Build a profile through surveyed points ``(distance, elevation)`` (vectorised).

        Parameters
        ----------
        distance_m
            Distance of each point from any origin [m], strictly increasing, within
            +-:data:`MAX_ABS_DISTANCE_M`.
        elevation_m
            Elevation of each point [m], within +-:data:`MAX_ABS_ELEVATION_M`.
        distance
            ``"horizontal"`` (surveyed horizontal distance: the path length of each piece is its
            hypotenuse) or ``"path"`` (distance measured along the surface).
        name
            Label used in results.

        Returns
        -------
        Terrain
            One straight segment between consecutive points; the first point is at path position 0.

        Raises
        ------
        InputError
            Fewer than two points, non-finite or out-of-range values, distances that do not
            strictly increase, a piece steeper than 89 deg, a segment outside
            ``[MIN_SEGMENT_M, MAX_SEGMENT_M]`` or a route longer than :data:`MAX_ROUTE_M`; the
            message names the point (``terrain.points[i]``).
        """
        return _profile_from_points(
            np.asarray(distance_m, dtype=float),
            np.asarray(elevation_m, dtype=float),
            distance,
            name,
            lambda index: f"terrain.points[{index}]",
            "terrain.points",
        )

    @classmethod
    def from_csv(
        cls, path: str | Path, distance: Literal["horizontal", "path"] = "horizontal", name: str | None = None
    ) -> "Terrain":
        """Read a profile from a CSV file of distances and elevations (vectorised reader).

        The file is UTF-8 (with or without a byte-order mark). Lines that are empty or start with
        ``#`` are skipped. The first other line is the header and must name both columns with their
        units, ``distance_<unit>`` and ``elevation_<unit>`` in any order (unit: m, cm, mm, km, ft, yd,
        mi; values are converted to metres); further columns are ignored. A million rows read in
        well under a second.

        Parameters
        ----------
        path
            CSV file.
        distance
            ``"horizontal"`` (default: surveyed horizontal distance, the path length of each piece
            is its hypotenuse) or ``"path"`` (distance measured along the surface).
        name
            Label (default: the file's stem).

        Raises
        ------
        InputError
            Unreadable file, not UTF-8, a missing or unit-less header (``x,y``), an unknown unit,
            fewer than two points, non-numeric or non-finite values, distances that do not strictly
            increase, or values out of the bounds of :meth:`from_points` (line numbers are given).
        """
        file = Path(path)
        where = f"terrain csv {file}"
        if distance not in ("horizontal", "path"):
            raise InputError(f"terrain.distance = {distance!r} is invalid: use 'horizontal' or 'path'")
        text = read_text(file, where)
        header_line, header_end, columns, scales, ground_column = _csv_header(text, where)
        body = text[header_end:]
        table, line_of = _read_numeric_columns(body, columns, where, first_line=header_line + 1)
        distances = table[:, 0] * scales[0]
        elevations = table[:, 1] * scales[1]
        profile = _profile_from_points(
            distances, elevations, distance, name or file.stem, lambda row: f"{where}: line {line_of(row)}", where
        )
        if ground_column is None:
            return profile
        # the ground named on a row applies to the piece from that point to the next
        rows = [line for line in body.splitlines() if not _skippable(line)]
        grounds = []
        for row, line in enumerate(rows[:-1]):
            cells = next(csv.reader([line]), [])
            value = cells[ground_column].strip() if len(cells) > ground_column else ""
            grounds.append(_ground_named(value, f"{where}: line {line_of(row)}: ground"))
        return profile.with_grounds(grounds)


def _ground_named(value: object, field_name: str) -> Ground:
    """A built-in ground by name; an unknown one is an InputError naming ``field_name``."""
    try:
        return ground(str(value))
    except InputError as error:
        raise InputError(f"{field_name}: {error}") from None


def _segment_grounds(grounds: object, count: int) -> tuple[Ground, ...]:
    """One :class:`Ground` per segment from None (rigid), one ground or name, or a sequence."""
    if grounds is None:
        grounds = RIGID
    if isinstance(grounds, (str, Ground)):
        single = grounds if isinstance(grounds, Ground) else _ground_named(grounds, "terrain.ground")
        resolved = (single,) * count
    else:
        items = list(grounds)
        if len(items) != count:
            raise InputError(f"terrain.grounds: {len(items)} grounds for {count} segments (one per segment)")
        resolved = tuple(item if isinstance(item, Ground) else _ground_named(item, f"terrain.grounds[{k}]")
                         for k, item in enumerate(items))
    kinds = {g.rigid for g in resolved}
    if len(kinds) > 1:
        slip = next(k for k, g in enumerate(resolved) if not g.rigid)
        raise InputError(
            f"terrain.grounds: the no-slip ground 'rigid' cannot be mixed with slip grounds on one road "
            f"(segment {slip} is {resolved[slip].name!r}); use slip grounds throughout"
        )
    return resolved


def _exact_partial_sums(values: list[float]) -> list[float]:
    """Correctly rounded running sums of ``values`` in O(n) (Shewchuk's exact partials, as math.fsum)."""
    partials: list[float] = []
    sums: list[float] = []
    for value in values:
        x = value
        kept = 0
        for y in partials:
            if abs(x) < abs(y):
                x, y = y, x
            high = x + y
            low = y - (high - x)
            if low:
                partials[kept] = low
                kept += 1
            x = high
        partials[kept:] = [x]
        sums.append(math.fsum(partials))
    return sums


def _profile_from_points(
    distances: np.ndarray,
    elevations: np.ndarray,
    distance: str,
    name: str,
    point: Callable[[int], str],
    what: str,
) -> Terrain:
    """Validate points and build the segment chain, vectorised; ``point(i)`` names point ``i`` in errors."""
    if distance not in ("horizontal", "path"):
        raise InputError(f"terrain.distance = {distance!r} is invalid: use 'horizontal' or 'path'")
    if distances.ndim != 1 or elevations.ndim != 1 or distances.shape != elevations.shape:
        raise InputError(f"{what}: distances and elevations must be two 1-D sequences of equal length")
    if len(distances) < 2:
        raise InputError(f"{what}: at least two points are required, found {len(distances)}")
    finite = np.isfinite(distances) & np.isfinite(elevations)
    if not np.all(finite):
        index = int(np.argmin(finite))
        raise InputError(
            f"{point(index)}: values must be finite, got ({float(distances[index])!r}, {float(elevations[index])!r})"
        )
    far = np.abs(distances) > MAX_ABS_DISTANCE_M
    if np.any(far):
        index = int(np.argmax(far))
        raise InputError(
            f"{point(index)}: distance {distances[index]:g} m is out of range "
            f"(allowed [-{MAX_ABS_DISTANCE_M:g}, {MAX_ABS_DISTANCE_M:g}] m)"
        )
    high = np.abs(elevations) > MAX_ABS_ELEVATION_M
    if np.any(high):
        index = int(np.argmax(high))
        raise InputError(
            f"{point(index)}: elevation {elevations[index]:g} m is out of range "
            f"(allowed [-{MAX_ABS_ELEVATION_M:g}, {MAX_ABS_ELEVATION_M:g}] m)"
        )
    step = np.diff(distances)
    rise = np.diff(elevations)
    backwards = step <= 0
    if np.any(backwards):
        index = int(np.argmax(backwards)) + 1
        raise InputError(
            f"{point(index)}: distance {distances[index]:g} m does not increase (previous {distances[index - 1]:g} m)"
        )
    limit = math.radians(MAX_ABS_SLOPE_DEG)
    if distance == "horizontal":
        lengths = np.hypot(step, rise)
        slopes = np.arctan2(rise, step)
    else:
        wall = np.abs(rise) >= step
        if np.any(wall):
            index = int(np.argmax(wall)) + 1
            raise InputError(f"{point(index)}: elevation change exceeds the path distance from the previous point")
        lengths = step
        slopes = np.arcsin(rise / step)
    steep = np.abs(slopes) > limit
    if np.any(steep):
        index = int(np.argmax(steep))
        raise InputError(
            f"{point(index + 1)}: slope_deg = {math.degrees(slopes[index]):.6g} from the previous point is invalid "
            f"(allowed range [-{MAX_ABS_SLOPE_DEG:g}, {MAX_ABS_SLOPE_DEG:g}])"
        )
    out = (lengths < MIN_SEGMENT_M) | (lengths > MAX_SEGMENT_M)
    if np.any(out):
        index = int(np.argmax(out))
        raise InputError(
            f"{point(index + 1)}: the segment from the previous point is {lengths[index]:g} m long "
            f"(allowed {MIN_SEGMENT_M:g} m .. {MAX_SEGMENT_M:g} m)"
        )
    if distance == "path":
        edges = distances - distances[0]
    else:
        edges = np.concatenate([[0.0], np.cumsum(lengths)])
    if edges[-1] > MAX_ROUTE_M:
        raise InputError(f"{what}: the route is {edges[-1]:g} m long; at most {MAX_ROUTE_M:g} m is allowed")
    return Terrain(name=name, edges_m=edges, slopes_rad=slopes)


_HEADER_CELL = re.compile(r"^(distance|elevation)_([a-z]+)$")


def _skippable(line: str) -> bool:
    stripped = line.strip()
    return not stripped or stripped.startswith("#")


def _csv_header(text: str, where: str) -> tuple[int, int, tuple[int, int], tuple[float, float], int | None]:
    """Find and check the header: ``(line number, end offset, (distance column, elevation column),
    (distance scale, elevation scale) to metres, ground column or None)``."""
    offset = 0
    line_number = 0
    while offset < len(text):
        end = text.find("\n", offset)
        end = len(text) if end < 0 else end + 1
        line_number += 1
        line = text[offset:end]
        offset = end
        if _skippable(line):
            continue
        cells = [cell.strip().lower() for cell in next(csv.reader([line.rstrip("\r\n")]), [])]
        found: dict[str, tuple[int, str]] = {}
        for index, cell in enumerate(cells):
            match = _HEADER_CELL.match(cell)
            if match:
                if match[1] in found:
                    raise InputError(f"{where}: line {line_number}: two {match[1]} columns in the header")
                found[match[1]] = (index, match[2])
        if _all_numbers(cells):
            raise InputError(f"{where}: line {line_number}: no header; {CSV_HEADER_HELP}")
        if set(found) != {"distance", "elevation"}:
            shown = ",".join(cells)
            raise InputError(f"{where}: line {line_number}: header {shown!r} is not accepted; {CSV_HEADER_HELP}")
        for quantity, (_, unit) in found.items():
            if unit not in LENGTH_UNITS:
                raise InputError(
                    f"{where}: line {line_number}: unit {unit!r} of {quantity}_{unit} is unknown; {CSV_HEADER_HELP}"
                )
        columns = (found["distance"][0], found["elevation"][0])
        scales = (LENGTH_UNITS[found["distance"][1]], LENGTH_UNITS[found["elevation"][1]])
        ground_column = cells.index("ground") if "ground" in cells else None
        return line_number, offset, columns, scales, ground_column
    raise InputError(f"{where}: at least two points are required, found 0 (the file is empty)")


def _all_numbers(cells: list[str]) -> bool:
    try:
        [float(cell) for cell in cells]
    except ValueError:
        return False
    return bool(cells)


def _read_numeric_columns(
    body: str, columns: tuple[int, int], where: str, first_line: int
) -> tuple[np.ndarray, Callable[[int], int]]:
    """The two named columns of the data lines as an ``(n, 2)`` array and a map from row to file line.

    The C parser of :func:`numpy.loadtxt` reads the whole body at once; only when it fails (a
    blank-looking line of spaces, a bad value) are the lines looked at one by one, to skip blank
    lines and to name the first bad line.
    """
    width = max(columns) + 1
    order = [0, 1] if columns[0] < columns[1] else [1, 0]

    def load(source: object) -> np.ndarray:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data"
            table = np.loadtxt(
                source, delimiter=",", usecols=sorted(columns), ndmin=2, dtype=float, quotechar='"', comments="#"
            )
        return table[:, order] if len(table) else np.empty((0, 2))

    try:
        table = load(io.StringIO(body))
    except ValueError:
        table = None
    if table is not None:
        lines_total = body.count("\n") + (0 if body.endswith("\n") or not body else 1)
        if lines_total == len(table):
            return table, lambda row: first_line + row
    # slow path: number the lines that carry data, then read them (or name the first bad one)
    numbered = [(first_line + k, line) for k, line in enumerate(body.splitlines()) if not _skippable(line)]
    try:
        table = load([line for _, line in numbered])
    except ValueError:
        for line_number, line in numbered:
            cells = next(csv.reader([line]), [])
            if len(cells) < width:
                expected = "two columns" if width == 2 else f"{width} columns"
                raise InputError(
                    f"{where}: line {line_number}: expected {expected} (distance, elevation), found {len(cells)}"
                ) from None
            values = [cells[c].strip() for c in columns]
            try:
                [float(value) for value in values]
            except ValueError:
                raise InputError(f"{where}: line {line_number}: {values!r} are not numbers") from None
        raise InputError(f"{where}: the data lines cannot be read as numbers") from None
    line_numbers = [line_number for line_number, _ in numbered]
    return table, lambda row: line_numbers[row]


NAMED_TERRAINS: dict[str, tuple[tuple[float, float], ...]] = {
    # thesis 2.1.1, Figure 2-2
    "ditch": ((1.2, 0.0), (1.5, -47.0), (1.1, 13.0), (0.5, 0.0)),
    # thesis 3.2.1, Figure 3-1: 1.2 m level, 2.75 m at -30, 2.75 m at +30, 0.5 m level (7.2 m)
    "ramp-30": ((1.2, 0.0), (2.75, -30.0), (2.75, 30.0), (0.5, 0.0)),
    # thesis 3.2.1, Figure 3-2: 1.5 m at -47 then 2.75 m at +13; the level approach and exit are
    # taken from the 30 deg rig (the text gives no others)
    "ramp-47-13": ((1.2, 0.0), (1.5, -47.0), (2.75, 13.0), (0.5, 0.0)),
}


RIGS: dict[str, dict[str, object]] = {
    # thesis 3.3: "The robot is released to move downhill for a distance of 1.5 m, and then it goes
    # uphill for a distance of 1.1 m", on the 47/13 set-up, at duty cycle 0.6, driven in reverse
    # (caster in front) so that it does not pitch over
    "rig-47-13": {"segments": ((1.5, -47.0), (1.1, 13.0)), "duty_cycle": 0.6, "reverse": True},
    # the 30 deg set-up of Figure 3-1 from the top of its downhill (no experiment reported on it)
    "rig-30": {"segments": ((2.75, -30.0), (2.75, 30.0)), "duty_cycle": 0.6, "reverse": True},
}
"""The experiments' runs: the measured stretch of each ramp, the duty cycle, reverse driving. Driving
in reverse changes only the signs of the motor signals in this straight-line model, not the
physics; it is recorded with the results."""

RIG_GROUND = "rig"
"""The ground option that puts the thesis's own surfaces on its ramps (``ramp-47-13:rig``)."""

RIG_GROUNDS: dict[str, tuple[str, ...]] = {
    # thesis 3.2.1: the wooden rigs; "the uphill part was sprayed with an adhesive" (the 47/13 set-up)
    "ramp-30": ("ramp_uncoated",) * 4,
    "ramp-47-13": ("ramp_uncoated", "ramp_uncoated", "ramp_coated", "ramp_uncoated"),
    "rig-47-13": ("ramp_uncoated", "ramp_coated"),
    "rig-30": ("ramp_uncoated", "ramp_uncoated"),
}
"""The surfaces of the thesis's rigs, segment by segment (used with the ground option ``rig``)."""


def named_terrain(name: str, ground: "Ground | str | None" = None) -> Terrain:
    """One of :data:`NAMED_TERRAINS` or a rig of :data:`RIGS`, on ``ground`` (default ``rigid``;
    ``"rig"``: the thesis's wooden surfaces of :data:`RIG_GROUNDS`)."""
    if name not in RIGS and name not in NAMED_TERRAINS:
        raise InputError(f"terrain = {name!r} is unknown; choose one of {', '.join([*NAMED_TERRAINS, *RIGS])}")
    segments = RIGS[name]["segments"] if name in RIGS else NAMED_TERRAINS[name]
    if ground == RIG_GROUND:
        if name not in RIG_GROUNDS:
            raise InputError(f"terrain = {name!r}: the ground 'rig' applies to the thesis's rigs only "
                             f"({', '.join(RIG_GROUNDS)})")
        return Terrain.from_segments(segments, name=f"{name} (rig surfaces)").with_grounds(RIG_GROUNDS[name])
    terrain = Terrain.from_segments(segments, name=name, ground=ground)
    return terrain if terrain.rigid else terrain.with_grounds(terrain.grounds, name=f"{name} on {terrain.ground_names[0]}")


def parse_terrain(spec: str, grounds: "Mapping[str, Ground] | None" = None) -> Terrain:
    """Parse a command-line terrain: a name, ``ditch:DOWN,UP`` (degrees) or a CSV path, each
    optionally followed by ``:GROUND`` (``ditch:-47,13:gravel``, ``ditch:gravel``,
    ``ramp-47-13:rig``, ``profile.csv:grass``); ``grounds``: the table the ground is looked up in
    (default: the built-in grounds)."""
    text = spec.strip()
    head, _, rest = text.partition(":")
    if head == "ditch" and rest:
        angles, _, ground_name = rest.partition(":")
        if "," not in angles:  # ditch:GROUND
            angles, ground_name = "", angles
    elif text.lower().endswith(".csv"):
        return Terrain.from_csv(text)
    else:
        base, _, ground_name = text.rpartition(":") if ":" in text else (text, "", "")
        angles = None
        if base.lower().endswith(".csv"):
            terrain = Terrain.from_csv(base)
            return terrain.with_grounds(_lookup(ground_name, grounds), name=f"{terrain.name} on {ground_name}")
        if ground_name == RIG_GROUND:
            return named_terrain(base, RIG_GROUND)
        if ground_name:
            return named_terrain(base, _lookup(ground_name, grounds))
        return named_terrain(text)
    on = _lookup(ground_name, grounds) if ground_name else None
    if angles:
        try:
            down, up = (float(value) for value in angles.split(","))
        except ValueError:
            raise InputError(f"terrain = {spec!r} is invalid: use ditch:DOWNHILL_DEG,UPHILL_DEG[:GROUND]") from None
        terrain = Terrain.ditch(down, up, ground=on)
    else:
        terrain = Terrain.ditch(ground=on)
    return terrain if terrain.rigid else terrain.with_grounds(terrain.grounds, name=f"{terrain.name} on {on.name}")


def _lookup(name: str, grounds: "Mapping[str, Ground] | None") -> Ground:
    try:
        return ground(name, grounds)
    except InputError as error:
        raise InputError(f"terrain: {error}") from None
