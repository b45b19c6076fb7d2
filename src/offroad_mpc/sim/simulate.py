"""The closed loop: one simulator for every controller."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Literal

import numpy as np

from offroad_mpc.control.controllers.base import Controller, Measurement, Preview
from offroad_mpc.core.errors import InputError
from offroad_mpc.physics.log_layout import (
    ENERGY_TERMS,
    LOG_COLUMNS,
    SATURATED,
    TIME,
    VOLTAGE,
)
from offroad_mpc.physics.plant import Converter, Plant


class ControllerError(RuntimeError):
    """A controller returned an unusable command (NaN or infinite)."""


LogRows = Literal["substep", "period"]
"""Rows of a run's log: one per integration sub-step (full resolution), or one per control period."""


@dataclass
class Trajectory:
    """Record of one run: one row per integration sub-step (``log_rows = "substep"``) or per
    control period (``"period"``), plus the initial row.

    ``log`` has the :data:`offroad_mpc.physics.log_layout.LOG_COLUMNS` columns for one motor; ``command`` is the
    controller output held over each row's interval. In a per-period log every row is the state at
    the end of its period, the cumulative energies are exact there, and the ``saturated`` column is
    the fraction of the period spent at a converter limit (so ``sum(saturated * dt)`` is the
    saturated time either way).
    """

    plant: Plant
    controller_name: str
    manipulated_variable: Converter
    log: np.ndarray
    command: np.ndarray
    controller_settings: dict[str, Any] = field(default_factory=dict)
    log_rows: LogRows = "substep"
    compute_s: float = 0.0
    """Wall time spent in the controller's steps [s] (a measurement: not part of the run's summary)."""

    def column(self, name: str) -> np.ndarray:
        return self.log[:, LOG_COLUMNS.index(name)]

    @property
    def time_s(self) -> np.ndarray:
        return self.log[:, TIME]


def simulate(
    plant: Plant,
    controller: Controller,
    duration_s: float,
    progress: Callable[[float], None] | None = None,
    log_rows: LogRows = "substep",
    log_every_s: float | None = None,
) -> Trajectory:
    """Run ``controller`` on ``plant`` from rest at the start of the road for ``duration_s``.

    The controller is called every ``controller.period_s`` with the measurement at that instant
    and the road map; its command is held on the converter in between; the wall time spent in its
    steps is the trajectory's ``compute_s`` [s]. ``log_rows = "period"``
    keeps one log row per control period, or per ``log_every_s`` (rounded to whole periods) where
    that is longer (memory and the later signal computations fall by the number of sub-steps per
    row; the integration is the same; ``saturated`` is then the fraction of the row's interval).

    Raises
    ------
    InputError
        If the duration or the controller period does not fit the integration step.
    ControllerError
        If the controller returns a non-finite command.
    """
    if not (np.isfinite(duration_s) and 0 < duration_s <= 3600):
        raise InputError(f"duration_s = {duration_s!r} is invalid (allowed range (0, 3600] s)")
    substeps = plant.substeps(controller.period_s)
    periods = int(round(duration_s / controller.period_s))
    if periods < 1 or abs(periods * controller.period_s - duration_s) > 1e-9 * duration_s:
        raise InputError(
            f"duration_s = {duration_s:g} is not a whole number of {controller.name} periods "
            f"({controller.period_s:g} s)"
        )
    if log_rows not in ("substep", "period"):
        raise InputError(f"log_rows = {log_rows!r} is invalid: use 'substep' or 'period'")
    per_period = log_rows == "period"
    stride = max(1, int(round((log_every_s or 0.0) / controller.period_s))) if per_period else 1
    rows = (math.ceil(periods / stride) if per_period else periods * substeps) + 1
    log = plant.new_log(rows)
    scratch = plant.new_log(substeps + 1) if per_period else log
    saturated_s = 0.0
    command = np.zeros(rows)
    plant.initial_log_row(log)
    state = plant.new_state()
    energies = np.zeros(len(ENERGY_TERMS))
    preview = Preview(plant.terrain, plant.road_indexing, plant.nominal_speed_mps)
    controller.reset()
    voltage = 0.0
    every = max(1, periods // 50)
    compute_s = 0.0
    for k in range(periods):
        time_s = k * controller.period_s
        measurement = Measurement(
            time_s=time_s,
            position_m=float(state[0]),
            motor_speed_rad_s=float(state[1]),
            armature_current_A=float(state[2]),
            armature_voltage_V=voltage,
            ground_speed_mps=float(state[3]),
        )
        started = time.perf_counter()
        value = controller.step(measurement, preview)
        compute_s += time.perf_counter() - started
        if not math.isfinite(value):
            raise ControllerError(f"{controller.name} returned a non-finite command {value!r} at t = {time_s:g} s")
        if per_period:
            saturated_s += plant.advance(state, time_s, controller.manipulated_variable, float(value), substeps, scratch,
                                         1, energies)
            voltage = float(scratch[substeps, VOLTAGE])
            if (k + 1) % stride == 0 or k == periods - 1:
                row = 1 + k // stride
                log[row] = scratch[substeps]
                log[row, SATURATED] = saturated_s / (scratch[substeps, TIME] - log[row - 1, TIME])
                command[row] = value
                saturated_s = 0.0
        else:
            row = 1 + k * substeps
            plant.advance(state, time_s, controller.manipulated_variable, float(value), substeps, log, row, energies)
            command[row : row + substeps] = value
            voltage = float(log[row + substeps - 1, VOLTAGE])
        if progress is not None and (k % every == 0 or k == periods - 1):
            progress((k + 1) / periods)
    command[0] = command[1] if rows > 1 else 0.0
    log[0, VOLTAGE] = log[1, VOLTAGE] if rows > 1 else 0.0
    return Trajectory(
        plant=plant,
        controller_name=controller.name,
        manipulated_variable=controller.manipulated_variable,
        log=log,
        command=command,
        controller_settings=controller.describe(),
        compute_s=compute_s,
        log_rows=log_rows,
    )
