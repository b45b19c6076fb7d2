"""A scenario: robot, terrain, simulation settings and scheme settings, loadable from TOML.

Example ``scenario.toml``::

    [robot]
    mass_kg = 6.0

    [terrain]
    name = "ditch"            # or downhill_deg/uphill_deg, segments, csv, dem (+ route), gpx, iso8608

    [simulation]
    duration_s = 14.0
    road_indexing = "position"   # "time" reproduces the thesis's time-indexed road

    [schemes.pid_voltage]
    kp = 10.0
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, model_validator

from offroad_mpc.core.errors import input_error_from_validation
from offroad_mpc.core.io import load_toml_model
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.settings import Pair, Settings, whole_multiple
from offroad_mpc.core.terrain import Terrain, named_terrain, parse_terrain
from offroad_mpc.core.terrain_spec import build_source, is_source_spec, parse_source


class TerrainSpec(Settings):
    """Which road: a named profile, a parametric ditch, a segment list, a CSV file, a route over an
    elevation raster (``dem`` + ``route``), a GPS track (``gpx``) or ISO 8608 roughness
    (``iso8608``); ``name`` also takes the ``--terrain`` strings (``dem:jacksboro``, ...)."""


    name: str | None = Field(None, description="ditch, ramp-30, ramp-47-13, ditch:DOWN,UP, dem:..., gpx:..., iso8608:...")
    downhill_deg: float | None = Field(None, ge=-89, le=0)
    uphill_deg: float | None = Field(None, ge=0, le=89)
    segments: list[Pair] | None = Field(None, description="(length_m, slope_deg) pairs")
    csv: str | None = Field(None, description="CSV with a header distance_<unit>,elevation_<unit>")
    distance: Literal["horizontal", "path"] = "horizontal"
    label: str | None = Field(None, description="name of the road in results (default: from its source)")
    dem: str | None = Field(None, description="'jacksboro' (the USGS DEM matplotlib ships) or a GeoTIFF file")
    route: str | list[Pair] | None = Field(
        None, description="the path over the DEM: a GeoJSON LineString file or [x, y] vertices")
    route_crs: str | None = Field(None, description="CRS of the route vertices (default: the raster's; GeoJSON: WGS84)")
    gpx: str | None = Field(None, description="GPS track with elevations (GPX)")
    iso8608: str | None = Field(None, description="ISO 8608 road class A-H: a rough profile of length_m")
    length_m: float | None = Field(None, gt=0, le=1e6, description="scale a real route to this length / length of an iso8608 profile")
    scale: float | None = Field(None, gt=0, le=1e3, description="or scale a real route by this factor (model / real)")
    vertical_scale: float | None = Field(None, ge=0, le=1e3, description="multiply a real route's elevations")
    max_slope_deg: float | None = Field(None, gt=0, le=60, description="reduce a real route's elevations to this steepest slope")
    spacing_m: float | None = Field(None, ge=1e-3, le=1e4, description="DEM sampling step along the route (default a quarter cell)")
    gps_smoothing_m: float | None = Field(None, ge=0, le=1000, description="Gaussian smoothing of GPS elevations (default 20 m)")
    seed: int | None = Field(None, ge=0, description="seed of a generated profile")

    @model_validator(mode="after")
    def _one_source(self) -> "TerrainSpec":
        sources = [
            self.name is not None,
            self.downhill_deg is not None or self.uphill_deg is not None,
            self.segments is not None,
            self.csv is not None,
            self.dem is not None,
            self.gpx is not None,
            self.iso8608 is not None,
        ]
        if sum(sources) > 1:
            raise ValueError("give only one of name, downhill_deg/uphill_deg, segments, csv, dem, gpx or iso8608")
        real = self.dem is not None or self.gpx is not None
        misplaced = [
            key for key, allowed in (
                ("route", self.dem is not None), ("route_crs", self.dem is not None), ("spacing_m", self.dem is not None),
                ("gps_smoothing_m", self.gpx is not None), ("scale", real), ("vertical_scale", real),
                ("max_slope_deg", real), ("length_m", real or self.iso8608 is not None), ("seed", self.iso8608 is not None),
            ) if getattr(self, key) is not None and not allowed
        ]
        if misplaced:
            raise ValueError(f"{misplaced[0]} does not apply to this terrain source")
        return self

    def source_fields(self) -> dict[str, Any] | None:
        """The fields of a sampled source (dem, gpx, iso8608), from its table keys or its ``--terrain``
        string (validated as a table); ``None`` for the other roads."""
        if self.name is not None and is_source_spec(self.name):
            try:
                spec = TerrainSpec.model_validate({**parse_source(self.name), "label": self.label})
            except ValidationError as error:
                raise input_error_from_validation(error, TerrainSpec, prefix="terrain") from None
            return spec.source_fields()
        if self.dem is not None or self.gpx is not None or self.iso8608 is not None:
            return self.model_dump(include=set(TerrainSpec.model_fields) - {"name", "label", "distance"})
        return None

    def build(self, base_directory: Path | None = None, robot: RobotParams | None = None) -> Terrain:
        """The profile; sampled sources (dem, gpx, iso8608) are smoothed for ``robot``'s wheel base
        and wheel radius (default: the X80 of Table 2-1)."""
        params = robot or RobotParams()
        fields = self.source_fields()
        if fields is not None:
            return build_source(fields, base_directory, params.wheelbase_m, params.wheel_radius_m, self.label)
        if self.segments is not None:
            return Terrain.from_segments(self.segments, name=self.label or "segments")
        if self.csv is not None:
            path = Path(self.csv)
            if base_directory is not None and not path.is_absolute():
                path = base_directory / path
            return Terrain.from_csv(path, distance=self.distance, name=self.label)
        if self.downhill_deg is not None or self.uphill_deg is not None:
            return Terrain.ditch(
                -47.0 if self.downhill_deg is None else self.downhill_deg,
                13.0 if self.uphill_deg is None else self.uphill_deg,
            )
        return parse_terrain(self.name) if self.name else named_terrain("ditch")


class SimulationSettings(Settings):
    """How long, how finely, and how a run is judged."""


    duration_s: float = Field(14.0, gt=0, le=3600, description="simulated time")
    window_s: float | None = Field(None, gt=0, le=3600, description="metrics window (default: duration)")
    road_indexing: Literal["position", "time"] = "position"
    nominal_speed_mps: float | None = Field(
        None,
        gt=0,
        le=100,
        description="time-indexed mode: speed mapping time to road position (default finish / window)",
    )
    integration_step_s: float = Field(
        2.5e-4, gt=0, le=1e-3,
        description="plant integration sub-step [s]; halved until it is at most the electrical time constant",
    )
    control_period_s: float = Field(
        0.02, gt=0, le=1,
        description="sample time of the sampled-data controllers (open loop, MPC-V, MPC-I, economic MPC) [s]",
    )
    log_interval_s: float = Field(0.005, gt=0, le=1.0, description="time step of the exported time series")
    speed_limit_mps: float = Field(3.0, gt=0, le=100, description="practicability limit on ground speed; the planners keep it")
    stall_speed_fraction: float = Field(0.01, gt=0, lt=1)
    stall_duration_s: float = Field(0.5, gt=0, le=3600)

    @model_validator(mode="after")
    def _window_inside(self) -> "SimulationSettings":
        if self.window_s is not None and self.window_s > self.duration_s:
            raise ValueError(f"window_s = {self.window_s} exceeds duration_s = {self.duration_s}")
        if not whole_multiple(self.control_period_s, self.integration_step_s):
            raise ValueError(f"control_period_s = {self.control_period_s:g} is not a whole number of integration steps "
                             f"(integration_step_s = {self.integration_step_s:g})")
        if not whole_multiple(self.duration_s, self.control_period_s):
            raise ValueError(f"duration_s = {self.duration_s:g} is not a whole number of control periods "
                             f"(control_period_s = {self.control_period_s:g})")
        return self

    @property
    def window(self) -> float:
        return self.duration_s if self.window_s is None else self.window_s


class PlanningSettings(Settings):
    """The position x speed grid of the spatial dynamic program (economic MPC and optimum)."""


    dx_m: float = Field(0.02, gt=0, le=1, description="position step")
    dv_mps: float = Field(0.02, gt=0, le=1, description="speed step")


class Scenario(Settings):
    """Everything a run needs apart from the controller."""


    robot: RobotParams = Field(default_factory=RobotParams)
    terrain: TerrainSpec = Field(default_factory=TerrainSpec)
    simulation: SimulationSettings = Field(default_factory=SimulationSettings)
    planning: PlanningSettings = Field(default_factory=PlanningSettings)
    schemes: dict[str, dict[str, Any]] = Field(default_factory=dict, description="per-scheme settings")
    base_directory: str | None = Field(None, exclude=True)

    @classmethod
    def create(cls, **values: Any) -> "Scenario":
        try:
            return cls(**values)
        except ValidationError as error:
            raise input_error_from_validation(error, cls) from None

    @classmethod
    def load(cls, path: str | Path) -> "Scenario":
        """Read a TOML scenario file; errors name the file and the field."""
        return load_toml_model(cls, path, "scenario", base_directory=str(Path(path).parent))

    def to_data(self) -> dict[str, Any]:
        """Plain data that ``Scenario.create(**data)`` turns back into this scenario (for worker processes)."""
        data = self.model_dump(exclude={"base_directory"})
        data["base_directory"] = self.base_directory
        return data

    def with_changes(self, **changes: Any) -> "Scenario":
        """A validated copy with top-level sections replaced."""
        values = {
            "robot": self.robot,
            "terrain": self.terrain,
            "simulation": self.simulation,
            "planning": self.planning,
            "schemes": self.schemes,
            "base_directory": self.base_directory,
        }
        values.update(changes)
        return Scenario.create(**values)

    def build_terrain(self) -> Terrain:
        base = Path(self.base_directory) if self.base_directory else None
        return self.terrain.build(base, self.robot)

    def nominal_speed(self, terrain: Terrain) -> float:
        """Time-indexed mode: the speed that maps time onto the road [m/s].

        Default: the profile spread over the metrics window (4.3 m / 14 s = 0.307 m/s on the
        ditch). The thesis says the crossing takes "about 14 s" (5.4) and its figures show the
        ditch in the middle of the 14 s run; the Road-data block's speed itself is not given.
        """
        if self.simulation.nominal_speed_mps is not None:
            return self.simulation.nominal_speed_mps
        return terrain.finish_m / self.simulation.window

    def to_dict(self, terrain: Terrain | None = None) -> dict[str, Any]:
        """Plain-data description for ``summary.json``."""
        road = terrain or self.build_terrain()
        simulation = self.simulation.model_dump()
        simulation["window_s"] = self.simulation.window
        if self.simulation.road_indexing == "time":
            simulation["nominal_speed_mps"] = self.nominal_speed(road)
        return {
            "robot": self.robot.model_dump(),
            "terrain": road.to_dict(),
            "simulation": simulation,
            "planning": self.planning.model_dump(),
            "schemes": self.schemes,
        }
