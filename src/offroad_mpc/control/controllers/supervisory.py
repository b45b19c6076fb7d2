"""Supervisory control (thesis 6.2, Figure 6-1): a cheap speed loop where the terrain ahead is
benign, the economic MPC where a feature ahead makes prediction pay.

**Rule.** The features are the stretches of the previewed road steeper than ``feature_slope_deg``
(:func:`offroad_mpc.core.routes.find_features`), and the finish (where the economic MPC's plan
coasts in, which a speed loop cannot). The economic MPC drives from the moment a feature's start
is within ``lead_m`` ahead (default: the economic MPC's preview distance, so it plans the whole
approach it would have planned alone) until the robot is ``exit_m`` past the feature's end; the
speed loop drives everywhere else.

**Speed loop.** The tuned PID (``pid_voltage_tuned``: its gains, clamping anti-windup, at its own
1 ms period, which is the supervisor's period; the economic MPC is stepped every
``economic.period_s`` and its command held in between), its reference the speed the economic
MPC's planner cruises at on long level road (:meth:`EconomicMPC.cruise_speed_mps`): on benign
ground both controllers aim at the same speed.

**Bumpless transfer.** At a hand-over to the speed loop its state is set so that its output is the
last voltage applied (:meth:`SpeedPID.track`). After any switch the applied voltage moves towards
the new controller's command at most at ``transfer_rate_V_per_s`` until it has caught up, so no
switch makes the voltage jump by more than ``transfer_rate_V_per_s`` x the period. The economic
MPC re-plans from the measured state when it takes over (:meth:`EconomicMPC.engage`: its time
multiplier and its level-road terminal costs are kept).
"""

from __future__ import annotations

import time

from offroad_mpc.control.controllers.base import Controller, Measurement, Preview
from offroad_mpc.control.controllers.economic_mpc import EconomicMPC
from offroad_mpc.control.controllers.pid import SpeedPID
from offroad_mpc.core.errors import InputError
from offroad_mpc.core.routes import find_features
from offroad_mpc.physics.plant import Converter

SPEED_LOOP = "speed_loop"
ECONOMIC = "economic_mpc"


class Supervisory(Controller):
    """``supervisory``: the speed loop on benign ground, the economic MPC near features (module doc).

    Parameters
    ----------
    speed_loop
        The speed PID (voltage output); its period is the supervisor's, a whole fraction of the
        economic MPC's.
    economic
        The economic MPC.
    feature_slope_deg, merge_m
        What a feature is (:func:`find_features`) [deg, m].
    lead_m
        Hand over to the economic MPC this far before a feature [m] (None: its preview distance).
    exit_m
        Hand back this far past a feature's end [m].
    transfer_rate_V_per_s
        Fastest change of the applied voltage after a switch [V/s].
    """

    name = "supervisory"
    manipulated_variable = Converter.VOLTAGE

    def __init__(self, speed_loop: SpeedPID, economic: EconomicMPC, feature_slope_deg: float, merge_m: float,
                 lead_m: float | None, exit_m: float, transfer_rate_V_per_s: float, name: str | None = None) -> None:
        if speed_loop.manipulated_variable is not Converter.VOLTAGE:
            raise InputError("supervisory: the speed loop must command the voltage")
        ratio = economic.period_s / speed_loop.period_s
        if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise InputError(f"supervisory: the economic MPC's period ({economic.period_s:g} s) must be a whole multiple "
                             f"of the speed loop's ({speed_loop.period_s:g} s)")
        for label, value in (("exit_m", exit_m), ("transfer_rate_V_per_s", transfer_rate_V_per_s)):
            if not value >= 0:
                raise InputError(f"supervisory.{label} = {value!r} is invalid (allowed range >= 0)")
        if lead_m is not None and not lead_m >= 0:
            raise InputError(f"supervisory.lead_m = {lead_m!r} is invalid (allowed range >= 0 m)")
        self.speed_loop = speed_loop
        self.economic = economic
        self.period_s = speed_loop.period_s
        self.economic_every = int(round(ratio))
        self.feature_slope_deg = float(feature_slope_deg)
        self.merge_m = float(merge_m)
        self.lead_m = economic.preview_distance_m if lead_m is None else float(lead_m)
        self.exit_m = float(exit_m)
        self.transfer_rate_V_per_s = float(transfer_rate_V_per_s)
        if name:
            self.name = name
        self.reset()

    def reset(self) -> None:
        self.speed_loop.reset()
        self.economic.reset()
        self.mode = SPEED_LOOP
        self.switches = 0
        self.switch_times_s: list[float] = []
        self.economic_steps = 0
        self.speed_loop_steps = 0
        self.compute_s = {SPEED_LOOP: 0.0, ECONOMIC: 0.0}
        self._zones: list[tuple[float, float]] | None = None
        self._benign: tuple[float, float] | None = None
        self._road_key: object = None
        self._applied = 0.0
        self._transferring = False
        self._economic_due = 0
        self._economic_command = 0.0

    def _prepare(self, preview: Preview) -> None:
        """Features of the previewed road, the finish, and the speed loop's reference."""
        started = time.perf_counter()
        terrain = preview.terrain
        features = find_features(terrain, self.feature_slope_deg, self.merge_m)
        self._zones = [(start - self.lead_m, end + self.exit_m) for start, end in features]
        self._zones.append((terrain.finish_m - self.lead_m, float("inf")))
        self._benign = None
        cruise = self.economic.cruise_speed_mps()
        self.speed_loop.reference_rad_s = self.economic.params.motor_speed_rad_s(cruise)
        self._road_key = id(terrain)
        self.compute_s[ECONOMIC] += time.perf_counter() - started

    def wanted(self, position_m: float) -> str:
        """The controller the rule picks at ``position_m``."""
        if self._benign is not None and self._benign[0] <= position_m < self._benign[1]:
            return SPEED_LOOP  # still between the same two zones (the common case: no search)
        for a, b in self._zones or ():
            if a <= position_m < b:
                return ECONOMIC
        # the stretch between zones that holds position_m, kept for the next periods
        low = max((b for _, b in self._zones or () if b <= position_m), default=-float("inf"))
        high = min((a for a, _ in self._zones or () if a > position_m), default=float("inf"))
        self._benign = (low, high)
        return SPEED_LOOP

    def step(self, measurement: Measurement, preview: Preview) -> float:
        if self._zones is None or id(preview.terrain) != self._road_key:
            self._prepare(preview)
        wanted = self.wanted(measurement.position_m)
        if wanted != self.mode:
            self.switches += 1
            self.switch_times_s.append(measurement.time_s)
            self._transferring = True
            if wanted == SPEED_LOOP:
                self.speed_loop.track(self._applied, self.speed_loop.reference_rad_s - measurement.motor_speed_rad_s)
            else:
                self.economic.engage()
                self._economic_due = 0
            self.mode = wanted
        started = time.perf_counter()
        if self.mode == ECONOMIC:
            if self._economic_due <= 0:  # the economic MPC at its own period, its command held between
                self._economic_command = self.economic.step(measurement, preview)
                self._economic_due = self.economic_every
                self.economic_steps += 1
            self._economic_due -= 1
            command = self._economic_command
        else:
            command = self.speed_loop.step(measurement, preview)
            self.speed_loop_steps += 1
        self.compute_s[self.mode] += time.perf_counter() - started
        if self._transferring:
            step = self.transfer_rate_V_per_s * self.period_s
            low, high = self._applied - step, self._applied + step
            self._transferring = not low <= command <= high
            command = min(max(command, low), high)
        self._applied = float(command)
        return self._applied

    def describe(self) -> dict[str, object]:
        return {
            "period_s": self.period_s,
            "rule": (f"economic MPC from {self.lead_m:g} m before a stretch steeper than {self.feature_slope_deg:g} deg "
                     f"(joined within {self.merge_m:g} m) to {self.exit_m:g} m past it, and over the last "
                     f"{self.lead_m:g} m; the speed loop elsewhere"),
            "speed_reference_mps": self.speed_loop.reference_rad_s / self.economic.params.gear_ratio
            * self.economic.params.wheel_radius_m,
            "transfer_rate_V_per_s": self.transfer_rate_V_per_s,
            "economic_every_steps": self.economic_every,
            "switches": self.switches,
            "switch_times_s": list(self.switch_times_s),
            "economic_steps": self.economic_steps,
            "speed_loop_steps": self.speed_loop_steps,
            "economic_replans": self.economic.replans,
            "compute_economic_s": self.compute_s[ECONOMIC],
            "compute_speed_loop_s": self.compute_s[SPEED_LOOP],
            "speed_loop": self.speed_loop.describe(),
            "economic_mpc": self.economic.describe(),
        }


__all__ = ["ECONOMIC", "SPEED_LOOP", "Supervisory"]
