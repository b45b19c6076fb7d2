"""Named long routes (seeded, reproducible) and the features a route's sections are cut at.

``route:iso-c-ditches[,length=1000][,seed=1]``: ISO 8608 class C roughness (:func:`iso8608_elevation`,
the geometric mean of the class) over ``length`` metres of horizontal distance (default 1 km), with
three ditches at a quarter, a half and three quarters of the way; each ditch is a drop and a
climb (:data:`ROUTE_DITCHES`), the roughness runs over them too. The first metre is level (the
robot starts from rest on it). The profile is smoothed as the robot sees it
(:func:`robot_terrain`) on a 2 cm grid.

Features (:func:`find_features`): stretches where the slope the robot feels is steeper than
``slope_deg`` (default :data:`FEATURE_SLOPE_DEG`), stretches closer than ``merge_m`` joined into
one. On the class C route the roughness alone stays below about 3.4 deg over 1 km (three seeds),
so the features are the ditches. A route's sections (:func:`route_sections`) are the features and
the stretches between them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from offroad_mpc.core.errors import InputError
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.core.terrain_generators import iso8608_elevation, robot_terrain

ROUTE_SPACING_M = 0.02
"""Grid of a named route's elevation profile [m] (resolves ISO 8608's band up to 2.83 cycles/m)."""

ROUTE_APPROACH_M = 1.0
"""Level stretch at the start of a named route [m]."""

ROUTE_DITCHES: tuple[tuple[float, float, float, float], ...] = (
    (1.5, -47.0, 1.1, 13.0),  # the thesis ditch's drop and climb (section 2.1.1)
    (1.0, -30.0, 1.5, 13.0),
    (1.5, -20.0, 2.0, 10.0),
)
"""Ditches of ``iso-c-ditches``: (drop length [m], drop slope [deg], climb length [m], climb slope
[deg]), path lengths as in :meth:`Terrain.from_segments`; the 13 deg climbs are beyond the X80's
stall gradeability at its voltage limit (about 12 deg), so a ditch is crossed with the momentum of
its drop."""

ROUTES = ("iso-c-ditches",)
"""Names of the named routes."""

DEFAULT_ROUTE_LENGTH_M = 1000.0
"""Length of a named route unless given [m]."""

FEATURE_SLOPE_DEG = 5.0
"""A feature is where the robot feels a slope steeper than this [deg]."""

FEATURE_MERGE_M = 2.0
"""Steep stretches closer than this are one feature [m]."""


def route_elevation(name: str, length_m: float = DEFAULT_ROUTE_LENGTH_M, seed: int = 1
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The raw elevation profile of a named route: horizontal grid [m] and elevation [m].

    Raises
    ------
    InputError
        An unknown name, or a length the ditches do not fit in (at least 20 m).
    """
    if name not in ROUTES:
        raise InputError(f"route = {name!r} is unknown; choose from {', '.join(ROUTES)}")
    if not (math.isfinite(length_m) and 20.0 <= length_m <= 1e5):
        raise InputError(f"route {name}: length = {length_m!r} is invalid (allowed range [20, 100000] m)")
    x, z = iso8608_elevation("C", length_m, seed, spacing_m=ROUTE_SPACING_M)
    z = np.where(x < ROUTE_APPROACH_M, z[np.searchsorted(x, ROUTE_APPROACH_M)], z)
    macro = np.zeros_like(x)
    for fraction, (drop_m, drop_deg, climb_m, climb_deg) in zip((0.25, 0.5, 0.75), ROUTE_DITCHES):
        start = fraction * length_m
        run = [drop_m * math.cos(math.radians(drop_deg)), climb_m * math.cos(math.radians(climb_deg))]
        rise = [drop_m * math.sin(math.radians(drop_deg)), climb_m * math.sin(math.radians(climb_deg))]
        corners_x = [start, start + run[0], start + run[0] + run[1]]
        corners_z = [0.0, rise[0], rise[0] + rise[1]]
        macro += np.interp(x, corners_x, corners_z, left=0.0, right=corners_z[-1])
    return x, z + macro


def route_terrain(name: str, length_m: float | None = None, seed: int | None = None, wheelbase_m: float = 0.25,
                  wheel_radius_m: float = 0.089, label: str | None = None) -> Terrain:
    """A named route as the robot of the given wheel base and wheel radius sees it."""
    length = DEFAULT_ROUTE_LENGTH_M if length_m is None else float(length_m)
    chosen = 1 if seed is None else int(seed)
    x, z = route_elevation(name, length, chosen)
    return robot_terrain(x, z, label or f"route:{name}", wheelbase_m, wheel_radius_m)


@dataclass(frozen=True)
class Section:
    """A stretch of a route: a feature (steep ground) or the benign ground between features.

    Attributes
    ----------
    start_m, end_m
        Path positions [m].
    kind
        ``"feature"`` or ``"benign"``.
    index
        Order along the route (0 first).
    steepest_deg
        Largest slope magnitude the robot feels on it [deg].
    rise_m
        Elevation at the end minus at the start [m].
    """

    start_m: float
    end_m: float
    kind: Literal["feature", "benign"]
    index: int
    steepest_deg: float
    rise_m: float

    @property
    def label(self) -> str:
        return f"{self.kind} {self.index}"


def find_features(terrain: Terrain, slope_deg: float = FEATURE_SLOPE_DEG, merge_m: float = FEATURE_MERGE_M
                  ) -> list[tuple[float, float]]:
    """``(start_m, end_m)`` of the stretches steeper than ``slope_deg``, joined where closer than ``merge_m``.

    Raises
    ------
    InputError
        A threshold outside (0, 89] deg or a negative merge distance.
    """
    if not (math.isfinite(slope_deg) and 0 < slope_deg <= 89):
        raise InputError(f"feature slope_deg = {slope_deg!r} is invalid (allowed range (0, 89] deg)")
    if not (math.isfinite(merge_m) and merge_m >= 0):
        raise InputError(f"feature merge_m = {merge_m!r} is invalid (allowed range >= 0 m)")
    steep = np.abs(terrain.slopes_rad) > math.radians(slope_deg)
    if not steep.any():
        return []
    padded = np.concatenate([[False], steep, [False]])
    changes = np.flatnonzero(np.diff(padded.astype(np.int8)))
    starts, ends = terrain.edges_m[changes[0::2]], terrain.edges_m[changes[1::2]]
    merged: list[list[float]] = [[float(starts[0]), float(ends[0])]]
    for start, end in zip(starts[1:], ends[1:]):
        if start - merged[-1][1] < merge_m:
            merged[-1][1] = float(end)
        else:
            merged.append([float(start), float(end)])
    return [(a, b) for a, b in merged]


def route_sections(terrain: Terrain, slope_deg: float = FEATURE_SLOPE_DEG, merge_m: float = FEATURE_MERGE_M
                   ) -> list[Section]:
    """The route cut into features and the benign stretches between them, start to finish."""
    features = find_features(terrain, slope_deg, merge_m)
    cuts: list[tuple[float, float, Literal["feature", "benign"]]] = []
    position = 0.0
    for start, end in features:
        if start > position + 1e-9:
            cuts.append((position, start, "benign"))
        cuts.append((start, end, "feature"))
        position = end
    if terrain.finish_m > position + 1e-9:
        cuts.append((position, terrain.finish_m, "benign"))
    sections = []
    counts = {"feature": 0, "benign": 0}
    for start, end, kind in cuts:
        inside = (terrain.edges_m[:-1] < end) & (terrain.edges_m[1:] > start)
        steepest = float(np.degrees(np.max(np.abs(terrain.slopes_rad[inside])))) if inside.any() else 0.0
        rise = float(terrain.elevation_at(end) - terrain.elevation_at(start))
        sections.append(Section(start, end, kind, counts[kind], steepest, rise))
        counts[kind] += 1
    return sections


__all__ = ["DEFAULT_ROUTE_LENGTH_M", "FEATURE_MERGE_M", "FEATURE_SLOPE_DEG", "ROUTES", "ROUTE_DITCHES", "Section",
           "find_features", "route_elevation", "route_sections", "route_terrain"]
