"""A forward-looking range sensor on the robot, simulated by ray casting in the side view.

The true road is drawn as a polyline of horizontal distance X and elevation Z (level before the
start and after the finish). The robot stands with its drive-axle contact at path position ``s`` on
it and its body pitched by the slope there; the sensor's origin is ``mount_forward_m`` along the
body and ``mount_height_m`` normal to it. Each beam is a ray from the origin; its return is the
nearest intersection with the polyline within the range, plus Gaussian range noise. The mounting
bias tilts every true beam; the robot does not know it. What is hidden behind a crest or a ditch's
edge returns nothing from there: occlusion is geometry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from offroad_mpc.core.terrain import Terrain
from offroad_mpc.core.uncertainty import TerrainSensorSettings

LEVEL_PAD_M = 1000.0
"""Level road drawn before the start and after the finish [m]."""


def side_view(terrain: Terrain) -> tuple[np.ndarray, np.ndarray]:
    """Vertices of the road in the side view: horizontal distance and elevation [m] of every
    segment edge, with :data:`LEVEL_PAD_M` of level road before the start and after the finish."""
    horizontal = np.concatenate([[0.0], np.cumsum(np.diff(terrain.edges_m) * np.cos(terrain.slopes_rad))])
    elevation = np.asarray(terrain.elevations_m, dtype=float)
    x = np.concatenate([[-LEVEL_PAD_M], horizontal, [horizontal[-1] + LEVEL_PAD_M]])
    z = np.concatenate([[0.0], elevation, [elevation[-1]]])
    return x, z


def horizontal_position(terrain: Terrain, position_m: float) -> tuple[float, float]:
    """Side-view point ``(X, Z)`` [m] of path position ``position_m`` (level outside the profile)."""
    edges = terrain.edges_m
    horizontal = np.concatenate([[0.0], np.cumsum(np.diff(edges) * np.cos(terrain.slopes_rad))])
    if position_m <= 0.0:
        return float(position_m), 0.0
    if position_m >= terrain.finish_m:
        return float(horizontal[-1] + position_m - terrain.finish_m), float(terrain.elevations_m[-1])
    return float(np.interp(position_m, edges, horizontal)), float(terrain.elevation_at(position_m))


def cast_rays(x_m: np.ndarray, z_m: np.ndarray, origin: tuple[float, float], directions_rad: np.ndarray,
              range_m: float) -> np.ndarray:
    """Distance from ``origin`` along each direction to the first crossing of the polyline
    ``(x_m, z_m)`` within ``range_m`` [m] (NaN where none).

    Exact segment intersection: for a ray ``O + t d`` and a segment ``P + u (Q - P)``,
    ``t = ((P - O) x e) / (d x e)`` and ``u = ((P - O) x d) / (d x e)`` with ``e = Q - P`` and the
    planar cross product; a hit needs ``t > 0`` and ``0 <= u <= 1``.
    """
    ox, oz = origin
    near = np.flatnonzero((np.maximum(x_m[1:], x_m[:-1]) >= ox - range_m) & (np.minimum(x_m[1:], x_m[:-1]) <= ox + range_m))
    px, pz = x_m[near] - ox, z_m[near] - oz
    ex, ez = x_m[near + 1] - x_m[near], z_m[near + 1] - z_m[near]
    dx, dz = np.cos(directions_rad)[:, None], np.sin(directions_rad)[:, None]
    denominator = dx * ez - dz * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (px * ez - pz * ex) / denominator
        u = (px * dz - pz * dx) / denominator
    hit = (np.abs(denominator) > 1e-15) & (t > 1e-12) & (u >= -1e-12) & (u <= 1.0 + 1e-12) & (t <= range_m)
    t = np.where(hit, t, np.inf)
    first = t.min(axis=1) if t.shape[1] else np.full(len(directions_rad), np.inf)
    return np.where(np.isfinite(first), first, np.nan)


@dataclass(frozen=True)
class Scan:
    """One scan: beam directions relative to the body as the robot believes them [rad] and the
    measured ranges [m] (NaN: no return)."""

    time_s: float
    beam_angles_rad: np.ndarray
    ranges_m: np.ndarray


class TerrainSensor:
    """The sensor against the true road (``seed``: its range noise)."""

    def __init__(self, terrain: Terrain, settings: TerrainSensorSettings, rng: np.random.Generator) -> None:
        self.terrain = terrain
        self.settings = settings
        self.rng = rng
        self.x_m, self.z_m = side_view(terrain)
        self.beam_angles_rad = settings.beam_angles_rad
        self.bias_rad = float(np.radians(settings.mounting_bias_deg))

    def scan(self, time_s: float, position_m: float) -> Scan:
        """A scan from the robot at true path position ``position_m``."""
        pitch = float(self.terrain.slope_at(position_m))
        contact = horizontal_position(self.terrain, position_m)
        origin = self.settings.origin(contact[0], contact[1], pitch)
        true = cast_rays(self.x_m, self.z_m, origin, pitch + self.beam_angles_rad + self.bias_rad, self.settings.range_m)
        noise = self.rng.normal(0.0, self.settings.range_noise_m, len(true)) if self.settings.range_noise_m > 0 else 0.0
        measured = np.where(np.isfinite(true), np.maximum(true + noise, 0.0), np.nan)
        return Scan(time_s, self.beam_angles_rad, measured)
