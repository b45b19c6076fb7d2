"""The uncertain world's settings: what the robot senses, how its model is wrong, what is drawn.

Four settings models (each default once, here):

* :class:`TerrainSensorSettings`: a forward-looking range sensor in the side view (mount, beams,
  range, rate, noise, a mounting bias the robot does not know).
* :class:`TerrainMapSettings`: how the returns are fused into the elevation map the controllers
  plan on.
* :class:`MeasurementSettings`: encoder quantisation, current-sensor noise, command delay.
* :class:`ParameterSpread`: the distributions the true robot's parameters are drawn from, about
  the nominal robot the controllers keep.

:func:`draw_robot` draws one true robot. Values not given by the thesis are stated assumptions.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from offroad_mpc.core.params import RobotParams


class _Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class TerrainSensorSettings(_Settings):
    """A planar scanning range finder looking ahead and down, fixed to the body (it pitches with it).

    Beams are spread evenly over ``field_of_view_deg`` about the axis pitched ``pitch_deg`` from the
    body's forward direction (negative: down). The defaults are assumptions of a small 2D lidar
    (range and noise as the uncertainty study's targets state: 3 m, 1 cm).
    """

    preview: Literal["perfect", "sensed"] = Field(
        "sensed", description="perfect: every controller sees the true road; sensed: the map built while moving")
    mount_height_m: float = Field(0.3, gt=0, le=5, description="sensor origin above the ground contact, normal to the body")
    mount_forward_m: float = Field(0.0, ge=-2, le=2, description="sensor origin ahead of the drive axle along the body")
    pitch_deg: float = Field(-30.0, ge=-89, le=45, description="beam-fan axis from the body's forward direction")
    field_of_view_deg: float = Field(
        60.0, gt=0, le=180, description="a face steeper than the lowest beam is never seen before the robot tilts onto it")
    resolution_deg: float = Field(0.5, gt=0, le=10, description="angle between neighbouring beams")
    range_m: float = Field(3.0, gt=0, le=100, description="farthest return")
    update_hz: float = Field(10.0, gt=0, le=1000, description="scans per second")
    range_noise_m: float = Field(0.01, ge=0, le=1, description="standard deviation of each return's range")
    mounting_bias_deg: float = Field(0.0, ge=-10, le=10, description="true pitch error of the mount (unknown to the robot)")
    mounting_bias_std_deg: float = Field(
        0.25, ge=0, le=10, description="what the robot assumes about its mounting error (enters the map's uncertainty)")

    @property
    def beam_angles_rad(self) -> np.ndarray:
        """Beam directions relative to the body's forward axis [rad], lowest first."""
        count = max(1, int(math.floor(self.field_of_view_deg / self.resolution_deg + 1e-9)) + 1)
        half = 0.5 * (count - 1) * self.resolution_deg
        return np.radians(self.pitch_deg + np.linspace(-half, half, count))

    def origin(self, contact_x_m: float, contact_z_m: float, pitch_rad: float) -> tuple[float, float]:
        """Side-view position ``(X, Z)`` of the sensor on a body with this contact point and pitch [m]."""
        c, s = math.cos(pitch_rad), math.sin(pitch_rad)
        a, h = self.mount_forward_m, self.mount_height_m
        return contact_x_m + a * c - h * s, contact_z_m + a * s + h * c


class TerrainMapSettings(_Settings):
    """The elevation map: cells of horizontal distance, fused returns, what is published."""

    cell_m: float = Field(0.02, gt=0, le=1, description="horizontal cell size")
    max_gap_m: float = Field(
        0.3, ge=0, le=10,
        description="unseen stretches up to this long between seen cells are interpolated; longer ones are unknown")
    simplify_sigmas: float = Field(
        3.0, ge=0, le=100, description="profile simplified to within this many standard deviations of the fused cells")
    publish_distance_m: float = Field(
        0.5, gt=0, le=100, description="a new map is given to the controllers when the known road grew this much")
    publish_change_m: float = Field(
        0.03, gt=0, le=10, description="... or when a mapped elevation ahead moved by more than this")


class MeasurementSettings(_Settings):
    """What the drive's sensors and actuator path add to the perfect measurement."""

    encoder_counts_per_wheel_rev: int | None = Field(
        1200, ge=1, le=10**7, description="quantisation of the wheel angle (assumed; None: exact)")
    speed_window_s: float = Field(0.02, gt=0, le=1, description="speed = counts over this window / its length")
    current_noise_A: float = Field(0.02, ge=0, le=10, description="standard deviation of the current sensor")
    command_delay_periods: int = Field(
        0, ge=0, le=100,
        description="commands reach the converter this many scenario control periods (simulation.control_period_s) late")


class ParameterSpread(_Settings):
    """Half-widths of the uniform distributions of the true robot about the nominal one (relative).

    The uncertainty study's reference case: mass and rolling resistance +-20 %, the others +-5 %.
    """

    distribution: Literal["uniform", "normal"] = Field(
        "uniform", description="normal: the half-width is two standard deviations (truncated there)")
    mass: float = Field(0.2, ge=0, lt=1, description="gross mass (payload)")
    rolling_resistance: float = Field(0.2, ge=0, lt=1)
    armature_resistance: float = Field(0.05, ge=0, lt=1)
    torque_constant: float = Field(0.05, ge=0, lt=1)
    gearbox_efficiency: float = Field(0.05, ge=0, lt=1, description="relative; the drawn efficiency is capped at 1")
    wheel_radius: float = Field(0.05, ge=0, lt=1)

    def scaled(self, factor: float) -> "ParameterSpread":
        """Every half-width times ``factor`` (an uncertainty level)."""
        fields = ("mass", "rolling_resistance", "armature_resistance", "torque_constant", "gearbox_efficiency",
                  "wheel_radius")
        return self.model_copy(update={name: min(0.95, getattr(self, name) * factor) for name in fields})

    def standard_deviation(self, name: str) -> float:
        """Relative standard deviation of one parameter's distribution."""
        half = float(getattr(self, name))
        return half / math.sqrt(3.0) if self.distribution == "uniform" else half / 2.0


class UncertaintySettings(_Settings):
    """Everything uncertain about one run."""

    sensor: TerrainSensorSettings = Field(default_factory=TerrainSensorSettings)
    map: TerrainMapSettings = Field(default_factory=TerrainMapSettings)
    measurement: MeasurementSettings = Field(default_factory=MeasurementSettings)
    spread: ParameterSpread = Field(default_factory=ParameterSpread)
    estimation: bool = Field(True, description="the model-based controllers estimate the load online and plan with it")

    @model_validator(mode="after")
    def _scan_covers_road(self) -> "UncertaintySettings":
        lowest = float(np.degrees(self.sensor.beam_angles_rad[0]))
        if lowest > -1.0:
            raise ValueError(f"sensor: the lowest beam points {lowest:g} deg from the body axis; it must look "
                             "down (below -1 deg) to see the road")
        return self


RELATIVE_DRAWS: dict[str, str] = {
    "mass": "mass_kg",
    "rolling_resistance": "rolling_resistance",
    "armature_resistance": "armature_resistance_ohm",
    "torque_constant": "torque_constant_Nm_per_A",
    "gearbox_efficiency": "gearbox_efficiency",
    "wheel_radius": "wheel_radius_m",
}
"""Spread name -> :class:`RobotParams` field it scales."""


def draw_robot(nominal: RobotParams, spread: ParameterSpread, rng: np.random.Generator) -> RobotParams:
    """One true robot: each parameter of :data:`RELATIVE_DRAWS` times ``1 + e``, ``e`` drawn from
    the spread's distribution (independently, in the order of :data:`RELATIVE_DRAWS`)."""
    changes = {}
    for name, field in RELATIVE_DRAWS.items():
        half = float(getattr(spread, name))
        if spread.distribution == "uniform":
            e = rng.uniform(-half, half)
        else:
            e = float(np.clip(rng.normal(0.0, half / 2.0), -half, half))
        changes[field] = getattr(nominal, field) * (1.0 + e)
    changes["gearbox_efficiency"] = min(1.0, changes["gearbox_efficiency"])
    return nominal.replace(**changes)
