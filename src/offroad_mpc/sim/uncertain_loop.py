"""The uncertain world around a controller: what its sensors tell it and how late its commands act.

:class:`SensedLoop` sits between the simulator and a controller, as the drive's electronics do. From
the true state it makes the measurement a real drive has:

* **encoder**: the wheel angle (true path position over the TRUE wheel radius: no slip) quantised
  to ``encoder_counts_per_wheel_rev``; position = counts x the NOMINAL radius (a wrong radius is an
  odometry scale error); speed = counts over the last ``speed_window_s`` over that window;
* **current**: the true current plus Gaussian noise;
* **pose**: the body pitch from an inclinometer (taken as exact: the slope under the drive axle)
  and dead reckoning of the side-view position from the encoder distance and that pitch;
* **road**: with ``sensor.preview = "sensed"``, terrain-aware controllers see only the map built
  from the range sensor's scans (:class:`offroad_mpc.sim.terrain_sensor.TerrainSensor`,
  :class:`offroad_mpc.control.terrain_map.TerrainMap`), published when it changed enough;
  ``"perfect"`` gives them the true road, in the robot's odometry frame (a perfect map registered
  by the odometry: with a wrong wheel radius the true road itself would put every edge, and the
  finish, where the robot's odometry does not);
* **finish**: the finish line is a place in the world (a marker), not a distance: once it is
  within the sensor's range its believed position is the believed own position plus its measured
  range (range noise added), averaged over the sightings since the robot last moved
  :data:`FINISH_REFRESH_M` (the odometry drifts), plus :data:`FINISH_OVERRUN_M`; before, the nominal
  distance. With a wrong wheel radius the odometry
  alone would call the crossing done short of the line (by 5 % of 4.3 m at the spread's edge);

and it delays the controller's command by ``command_delay_periods`` scenario control periods (for a
controller of another period, the same time rounded to its periods). The plant and its integration
are untouched: this is a wrapper, not a second kernel.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from offroad_mpc.control.controllers.base import Controller, ControllerWrapper, Measurement, Preview
from offroad_mpc.control.terrain_map import TerrainMap
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.core.uncertainty import UncertaintySettings
from offroad_mpc.sim.terrain_sensor import TerrainSensor


FINISH_REFRESH_M = 0.5
"""The finish marker's sightings are averaged over this much travel [m]."""

FINISH_OVERRUN_M = 0.05
"""The robot aims this far past the line it ranged (the sighting's odometry and noise are a few
centimetres: a robot aiming at the line itself stopped 2 cm short of it in the reference campaign) [m]."""


class SensedLoop(ControllerWrapper):
    """``inner`` driving the ``true`` robot while believing it is ``nominal`` (see the module docstring).

    Parameters
    ----------
    inner
        The controller.
    true_robot, nominal_robot
        The plant's parameters and the ones the controller (and its odometry) assume.
    settings
        Sensor, map and measurement settings.
    control_period_s
        The scenario's control period: the unit of the command delay [s].
    seed
        Seed of the sensor's range noise and the current noise.
    """

    def __init__(self, inner: Controller, true_robot: RobotParams, nominal_robot: RobotParams,
                 settings: UncertaintySettings, control_period_s: float, seed: int = 0) -> None:
        super().__init__(inner)
        self.true_robot = true_robot
        self.nominal = nominal_robot
        self.settings = settings
        self.seed = int(seed)
        m = settings.measurement
        self.delay = int(round(m.command_delay_periods * control_period_s / self.period_s))
        counts = m.encoder_counts_per_wheel_rev
        self.angle_step = None if counts is None else 2 * math.pi / counts
        self.window = max(1, int(round(m.speed_window_s / self.period_s)))
        self.scan_every = max(1, int(round(1.0 / (settings.sensor.update_hz * self.period_s))))
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.inner.reset()
        self.commands: deque[float] = deque([0.0] * self.delay)
        self.positions: deque[float] = deque(maxlen=self.window + 1)
        self.sensor: TerrainSensor | None = None
        self.map: TerrainMap | None = None
        self.preview: Preview | None = None
        self.believed_x = 0.0
        self.believed_z = 0.0
        self.last_position = 0.0
        self.finish_m: float | None = None
        self.sightings: list[float] = []
        self.sightings_from = 0.0
        self.steps = 0
        self.scans = 0
        self.publications = 0

    def measure(self, true: Measurement, terrain: Terrain) -> Measurement:
        """The measurement the drive has in the true state ``true``."""
        angle = true.position_m / self.true_robot.wheel_radius_m
        if self.angle_step is not None:
            angle = math.floor(angle / self.angle_step + 1e-9) * self.angle_step
        position = angle * self.nominal.wheel_radius_m
        self.positions.append(position)
        span = (len(self.positions) - 1) * self.period_s
        speed = (self.positions[-1] - self.positions[0]) / span if span > 0 else 0.0
        noise = self.settings.measurement.current_noise_A
        current = true.armature_current_A + (self.rng.normal(0.0, noise) if noise > 0 else 0.0)
        pitch = float(terrain.slope_at(true.position_m))
        travelled = position - self.last_position
        self.believed_x += travelled * math.cos(pitch)
        self.believed_z += travelled * math.sin(pitch)
        self.last_position = position
        return Measurement(time_s=true.time_s, position_m=position,
                           motor_speed_rad_s=self.nominal.motor_speed_rad_s(speed), armature_current_A=current,
                           armature_voltage_V=true.armature_voltage_V, ground_speed_mps=speed, pitch_rad=pitch)

    def sensed_preview(self, true: Measurement, sensed: Measurement, terrain: Terrain) -> Preview:
        """The map's road (scanning when due)."""
        if self.sensor is None:
            self.sensor = TerrainSensor(terrain, self.settings.sensor, np.random.default_rng(self.seed + 1))
            self.map = TerrainMap(self.settings.map, self.settings.sensor,
                                  extent_m=terrain.finish_m + self.settings.sensor.range_m + 2.0)
        if self.steps % self.scan_every == 0:
            pitch = float(terrain.slope_at(true.position_m))
            scan = self.sensor.scan(true.time_s, true.position_m)
            self.map.add_scan(self.believed_x, self.believed_z, pitch, scan.beam_angles_rad, scan.ranges_m)
            self.map.add_contact(self.believed_x, self.believed_z)
            self.scans += 1
            ahead = terrain.finish_m - true.position_m
            if self.finish_m is None:
                self.finish_m = terrain.finish_m
            if 0.0 <= ahead <= self.settings.sensor.range_m:
                sighting = sensed.position_m + ahead + self.sensor.rng.normal(0.0, self.settings.sensor.range_noise_m)
                if not self.sightings or sensed.position_m - self.sightings_from > FINISH_REFRESH_M:
                    self.sightings, self.sightings_from = [], sensed.position_m
                self.sightings.append(sighting)
                self.finish_m = float(np.mean(self.sightings)) + FINISH_OVERRUN_M
            # past the finish there is nothing left to plan: the last map stays
            road = None if sensed.position_m >= self.finish_m else self.map.publish(
                self.believed_x, sensed.position_m, self.finish_m)
            if road is not None:
                self.preview = Preview(road.terrain, known_until_m=road.known_until_m)
                self.publications += 1
        if self.preview is None:  # nothing known yet: a road known only where the robot stands
            self.preview = Preview(Terrain.from_segments([(self.finish_m or terrain.finish_m, 0.0)], name="unknown"),
                                   known_until_m=sensed.position_m)
        return self.preview

    def perfect_preview(self, preview: Preview) -> Preview:
        """The true road in the robot's odometry frame (lengths times nominal over true wheel radius):
        a perfect map, registered where the robot's own odometry puts it."""
        if self.preview is None:
            scale = self.nominal.wheel_radius_m / self.true_robot.wheel_radius_m
            terrain = preview.terrain
            self.preview = Preview(Terrain(terrain.name, terrain.edges_m * scale, terrain.slopes_rad),
                                   preview.road_indexing, preview.nominal_speed_mps)
        return self.preview

    def step(self, measurement: Measurement, preview: Preview) -> float:
        sensed = self.measure(measurement, preview.terrain)
        seen = preview
        if self.uses_preview and self.settings.sensor.preview == "sensed":
            seen = self.sensed_preview(measurement, sensed, preview.terrain)
        elif self.uses_preview:
            seen = self.perfect_preview(preview)
        self.steps += 1
        command = self.inner.step(sensed, seen)
        if not self.delay:
            return command
        self.commands.append(command)
        return self.commands.popleft()

    def describe(self) -> dict[str, Any]:
        out = super().describe()
        out["uncertainty"] = {
            "preview": self.settings.sensor.preview if self.uses_preview else "not used",
            "scans": self.scans,
            "map_publications": self.publications,
            "command_delay_periods_own": self.delay,
            "encoder_counts_per_wheel_rev": self.settings.measurement.encoder_counts_per_wheel_rev,
            "current_noise_A": self.settings.measurement.current_noise_A,
        }
        return out
