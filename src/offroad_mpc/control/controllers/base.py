"""The interface between the simulator and every controller.

The simulator calls :meth:`Controller.step` once per controller period with what a real drive
would have (the measurement) and the road map ahead (the preview), and holds the returned command
on the converter until the next call. Controllers never integrate the plant.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from offroad_mpc.core.terrain import Terrain
from offroad_mpc.physics.plant import Converter


@dataclass(frozen=True)
class Measurement:
    """What the drive measures at a control instant (per motor; both motors are identical)."""

    time_s: float
    position_m: float
    motor_speed_rad_s: float
    armature_current_A: float
    armature_voltage_V: float
    ground_speed_mps: float
    pitch_rad: float | None = None
    """Body pitch from an inclinometer where the drive has one (the simulator's perfect
    measurement has none; the uncertain world's does)."""


@dataclass(frozen=True)
class Preview:
    """The road map as the controller knows it: the profile, not the simulation's future.

    In the thesis's time-indexed reproduction mode the road is a function of time; the preview
    then reports the slope the robot will see at future times, as the Simulink model did.

    A road mapped while moving (:mod:`offroad_mpc.control.terrain_map`) is known only up to
    ``known_until_m``; beyond it ``terrain`` is continued level so that it is a whole road, and a
    controller that can tell must not rely on it. The true road is known everywhere (``inf``).
    """

    terrain: Terrain
    road_indexing: str = "position"
    nominal_speed_mps: float = 0.0
    known_until_m: float = math.inf

    def slope_at_positions(self, positions_m: np.ndarray) -> np.ndarray:
        """Slope [rad] at path positions (position-indexed road)."""
        return np.asarray(self.terrain.slope_at(np.asarray(positions_m, dtype=float)), dtype=float)

    def slope_at_times(self, times_s: np.ndarray) -> np.ndarray:
        """Slope [rad] the robot sees at absolute times in the time-indexed mode."""
        return self.slope_at_positions(self.nominal_speed_mps * np.asarray(times_s, dtype=float))

    def terrain_as_planned(self, time_s: float, position_m: float, speed_mps: float) -> Terrain:
        """Time-indexed mode: the road as a planner over position sees it, if the robot goes on at
        ``speed_mps`` from ``position_m`` at ``time_s``: the slope at a planned position ``x`` is the
        one the robot meets at the time it gets there, ``alpha(v_nom (t + (x - x_now) / speed))``.
        The finish is where the profile's end falls; what lies behind the robot is level."""
        scale = speed_mps / self.nominal_speed_mps
        mapped = position_m + (self.terrain.edges_m - self.nominal_speed_mps * time_s) * scale
        nodes = np.concatenate([[0.0], mapped[mapped > position_m + 1e-9]])
        if len(nodes) < 2:
            return Terrain.from_segments([(position_m + 1e-3, 0.0)], name=f"{self.terrain.name} (passed)")
        middle = 0.5 * (nodes[1:] + nodes[:-1])
        slopes = self.terrain.slope_at(self.nominal_speed_mps * time_s + (middle - position_m) / scale)
        return Terrain(f"{self.terrain.name} (time-indexed)", nodes, np.asarray(slopes, dtype=float))

    @property
    def finish_m(self) -> float:
        return self.terrain.finish_m


class Controller(ABC):
    """A drive controller.

    Attributes
    ----------
    name
        Scheme name used in results (``pid_voltage``, ...).
    manipulated_variable
        The converter it commands: voltage (V) or current (A).
    period_s
        Its own sample time [s]; the command is held in between.
    uses_preview
        Whether it reads the road ahead from the preview.
    """

    name: str
    manipulated_variable: Converter
    period_s: float
    uses_preview: bool = False
    """Whether it reads the road ahead (a sensed world builds a map only for those that do)."""

    def reset(self) -> None:
        """Forget internal state before a new run."""

    @abstractmethod
    def step(self, measurement: Measurement, preview: Preview) -> float:
        """Return the converter command (V or A) for the coming period."""

    def describe(self) -> dict[str, object]:
        """Settings for the results file."""
        return {"period_s": self.period_s}


class ControllerWrapper(Controller):
    """A controller around another one (what the wrapper adds is its own): it takes the inner
    controller's name, converter, period and use of the preview; ``describe`` starts from the inner's."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.name = inner.name
        self.manipulated_variable = inner.manipulated_variable
        self.period_s = inner.period_s
        self.uses_preview = inner.uses_preview

    def describe(self) -> dict[str, object]:
        return dict(self.inner.describe())
