"""The robot's elevation map, built while moving from its range sensor's returns.

The map is a row of cells of horizontal distance in the robot's own frame (dead reckoning: the
encoder's travelled distance with the nominal wheel radius, resolved by the body pitch). Each
return is placed with the pose the robot believes and the beam angle it believes (the mounting bias
is unknown), and fused into its cell by inverse-variance weighting of the range noise's effect on
elevation, ``(sigma_r sin(theta))^2``. The mounting error does not average out: a cell's standard
deviation adds ``r_min sigma_bias`` (``r_min``: the nearest range it was seen from). A cell never
seen is **unknown** (NaN, infinite deviation), not level.

The road given to the controllers (:meth:`TerrainMap.road`) is the seen cells from a little behind
the robot up to the first unseen stretch longer than ``max_gap_m`` (shorter ones interpolated), as
a piecewise-straight profile simplified (Douglas-Peucker) to within ``simplify_sigmas`` of every
cell's deviation, placed so that the robot's believed path position lies on its believed
horizontal position. Beyond the known end the profile is continued level to the finish so that it
is a complete road, and ``known_until_m`` says where knowledge stops: a controller that plans must
not rely on what lies beyond it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offroad_mpc.core.terrain import Terrain
from offroad_mpc.core.uncertainty import TerrainMapSettings, TerrainSensorSettings

BEHIND_M = 0.5
"""Stretch behind the robot kept in the published road [m] (re-plans start on the grid node behind it)."""

CHANGE_HORIZON_M = 1.5
"""A change of the mapped elevations counts for re-publishing up to this far ahead of the robot [m]
(farther ones are re-measured from closer before they matter)."""


@dataclass(frozen=True)
class MappedRoad:
    """A published map: the road to plan on and where what is known ends (path positions)."""

    terrain: Terrain
    known_until_m: float
    known_from_m: float


def simplify(x: np.ndarray, z: np.ndarray, tolerance: np.ndarray) -> np.ndarray:
    """Indices of the vertices Douglas-Peucker keeps: every point within its own ``tolerance`` of
    the chord between kept neighbours (vertical distance; the first and last always kept)."""
    keep = np.zeros(len(x), dtype=bool)
    keep[[0, -1]] = True
    stack = [(0, len(x) - 1)]
    while stack:
        first, last = stack.pop()
        if last - first < 2:
            continue
        inner = slice(first + 1, last)
        chord = z[first] + (z[last] - z[first]) * (x[inner] - x[first]) / (x[last] - x[first])
        excess = np.abs(z[inner] - chord) / tolerance[inner]
        worst = int(np.argmax(excess))
        if excess[worst] > 1.0:
            split = first + 1 + worst
            keep[split] = True
            stack.extend([(first, split), (split, last)])
    return np.flatnonzero(keep)


class TerrainMap:
    """Cells of horizontal distance from ``-1 m`` to ``extent_m``, fused from returns."""

    def __init__(self, settings: TerrainMapSettings, sensor: TerrainSensorSettings, extent_m: float) -> None:
        self.settings = settings
        self.sensor = sensor
        self.cell = settings.cell_m
        self.start_x = -1.0
        count = int(math.ceil((extent_m - self.start_x) / self.cell)) + 1
        self.weight = np.zeros(count)  # sum of 1 / variance of the random part
        self.weighted = np.zeros(count)  # sum of elevation / variance
        self.nearest = np.full(count, np.inf)  # nearest range a cell was seen from [m]
        self.returns = np.zeros(count, dtype=int)
        self.bias_std = math.radians(sensor.mounting_bias_std_deg)
        self.published: MappedRoad | None = None
        self.published_at = -math.inf

    # ------------------------------------------------------------------ fusion
    def cell_of(self, x_m: np.ndarray) -> np.ndarray:
        return np.floor((np.asarray(x_m) - self.start_x) / self.cell).astype(int)

    def centres(self) -> np.ndarray:
        return self.start_x + (np.arange(len(self.weight)) + 0.5) * self.cell

    def add_points(self, x_m: np.ndarray, z_m: np.ndarray, variance_m2: np.ndarray, range_m: np.ndarray) -> None:
        """Fuse elevations ``z_m`` at ``x_m`` with random variances and the ranges they were seen from."""
        index = self.cell_of(x_m)
        inside = (index >= 0) & (index < len(self.weight))
        index, z, variance, distance = index[inside], z_m[inside], variance_m2[inside], range_m[inside]
        np.add.at(self.weight, index, 1.0 / variance)
        np.add.at(self.weighted, index, z / variance)
        np.minimum.at(self.nearest, index, distance)
        np.add.at(self.returns, index, 1)

    def add_scan(self, contact_x_m: float, contact_z_m: float, pitch_rad: float, beam_angles_rad: np.ndarray,
                 ranges_m: np.ndarray) -> None:
        """Fuse one scan taken from the believed pose (contact point and body pitch)."""
        hit = np.isfinite(ranges_m)
        if not hit.any():
            return
        ox, oz = self.sensor.origin(contact_x_m, contact_z_m, pitch_rad)
        theta = pitch_rad + beam_angles_rad[hit]
        r = ranges_m[hit]
        sigma = max(self.sensor.range_noise_m, 1e-4)  # a noiseless sensor still quantises; keeps weights finite
        self.add_points(ox + r * np.cos(theta), oz + r * np.sin(theta), (sigma * np.sin(theta)) ** 2 + 1e-8, r)

    def add_contact(self, contact_x_m: float, contact_z_m: float) -> None:
        """The ground under the drive wheels is known to them (deviation 1 mm). Only there: the body
        pitches with the slope under the drive axle, so nothing ahead of it is known from contact."""
        self.add_points(np.array([contact_x_m]), np.array([contact_z_m]), np.full(1, 1e-6), np.zeros(1))

    # ------------------------------------------------------------------ estimate
    def elevation(self) -> tuple[np.ndarray, np.ndarray]:
        """Each cell's elevation estimate and standard deviation [m] (NaN and inf: never seen)."""
        seen = self.weight > 0
        mean = np.full(len(self.weight), np.nan)
        std = np.full(len(self.weight), np.inf)
        mean[seen] = self.weighted[seen] / self.weight[seen]
        std[seen] = np.sqrt(1.0 / self.weight[seen] + (self.nearest[seen] * self.bias_std) ** 2)
        return mean, std

    def road(self, contact_x_m: float, position_m: float, finish_m: float) -> MappedRoad | None:
        """The road to plan on from the robot at believed horizontal position ``contact_x_m`` and path
        position ``position_m`` (None where nothing around the robot is known)."""
        mean, std = self.elevation()
        seen = np.flatnonzero(np.isfinite(mean))
        here = int(self.cell_of(contact_x_m))
        back = int(self.cell_of(contact_x_m - BEHIND_M))
        seen = seen[seen >= back]
        if len(seen) < 2:
            return None
        max_gap = max(1, int(round(self.settings.max_gap_m / self.cell)))
        # the known stretch: from the robot on, cells no further apart than the longest bridged gap
        ahead = seen[seen >= here] if (seen >= here).any() else seen[-1:]
        breaks = np.flatnonzero(np.diff(ahead) > max_gap + 1)
        last = ahead[breaks[0]] if len(breaks) else ahead[-1]
        behind = seen[seen < here]
        if len(behind):
            gaps = np.flatnonzero(np.diff(np.concatenate([behind, ahead[:1]])) > max_gap + 1)
            behind = behind[gaps[-1] + 1:] if len(gaps) else behind
        cells = np.concatenate([behind, ahead[ahead <= last]])
        if len(cells) < 2:
            return None
        x, z, sigma = self.centres()[cells], mean[cells], std[cells]
        kept = simplify(x, z, np.maximum(self.settings.simplify_sigmas * sigma, 1e-4))
        x, z = x[kept], z[kept]
        path = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(z)))])
        offset = position_m - float(np.interp(contact_x_m, x, path, left=path[0] - (x[0] - contact_x_m),
                                              right=path[-1] + contact_x_m - x[-1]))
        nodes = path + offset
        slopes = np.arcsin(np.clip(np.diff(z) / np.maximum(np.diff(path), 1e-12), -1.0, 1.0))
        known_from, known_until = float(nodes[0]), float(nodes[-1])
        # a complete road on [0, finish]: level before what is kept, the kept profile, level after
        edges, table = [0.0], []
        for a, b, slope in zip(nodes[:-1], nodes[1:], slopes):
            a, b = max(a, 0.0), min(b, finish_m)
            if b - a < 1e-4:
                continue
            if a - edges[-1] >= 1e-4:
                edges.append(a)
                table.append(0.0)
            edges.append(b)
            table.append(float(slope))
        if finish_m - edges[-1] >= 1e-4:
            edges.append(finish_m)
            table.append(0.0)
        elif edges[-1] != finish_m:
            edges[-1] = finish_m
        if len(table) == 0:
            edges, table = [0.0, finish_m], [0.0]
        terrain = Terrain("map", np.asarray(edges), np.asarray(table))
        return MappedRoad(terrain, min(max(known_until, 0.0), finish_m), max(known_from, 0.0))

    def publish(self, contact_x_m: float, position_m: float, finish_m: float) -> MappedRoad | None:
        """A new road for the controllers if the map changed enough since the last one (the known end
        moved ``publish_distance_m`` on, or the finish moved ``publish_change_m``, or an elevation up to
        :data:`CHANGE_HORIZON_M` ahead moved ``publish_change_m`` and the robot has driven half of
        ``publish_distance_m`` since the last one: re-anchoring a noisy profile at the robot moves a
        steep face's elevations by centimetres every scan), else None."""
        candidate = self.road(contact_x_m, position_m, finish_m)
        if candidate is None:
            return None
        old = self.published
        if old is not None:
            grew = candidate.known_until_m - old.known_until_m >= self.settings.publish_distance_m
            overlap_end = min(candidate.known_until_m, old.known_until_m, position_m + CHANGE_HORIZON_M)
            changed = False
            if overlap_end > position_m and position_m - self.published_at >= 0.5 * self.settings.publish_distance_m:
                probe = np.linspace(position_m, overlap_end, max(2, int((overlap_end - position_m) / 0.05) + 1))
                new = np.asarray(candidate.terrain.elevation_at(probe)) - candidate.terrain.elevation_at(position_m)
                before = np.asarray(old.terrain.elevation_at(probe)) - old.terrain.elevation_at(position_m)
                changed = bool(np.max(np.abs(new - before)) > self.settings.publish_change_m)
            finished = (candidate.known_until_m >= finish_m - 1e-9
                        and old.known_until_m < old.terrain.finish_m - 1e-9)
            moved = abs(candidate.terrain.finish_m - old.terrain.finish_m) > self.settings.publish_change_m
            if not (grew or changed or finished or moved):
                return None
        self.published, self.published_at = candidate, position_m
        return candidate
