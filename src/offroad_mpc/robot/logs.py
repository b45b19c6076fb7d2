"""Robot logs: import with a column/unit mapping and validation, a sensor model, synthetic logs.

A log has, per sample: time, the voltage applied to the motors, the armature current, the motor
(or wheel) speed and the travelled distance. Column names and units are mapped by a
:class:`LogMapping` (a ``[log]`` table in TOML). Synthetic logs are made by simulating the plant
and passing the signals through a :class:`SensorModel` (unidirectional current sensor as on the
thesis's robot, encoder quantisation, noise); they are labelled synthetic in the file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from offroad_mpc.core.errors import InputError
from offroad_mpc.core.io import atomic_write_text, load_toml_model, read_text
from offroad_mpc.core.settings import Settings

TIME_UNITS = {"s": 1.0, "ms": 1e-3}
CURRENT_UNITS = {"A": 1.0, "mA": 1e-3}
VOLTAGE_UNITS = {"V": 1.0, "mV": 1e-3}
SPEED_UNITS = {"rad/s": 1.0, "rpm": 2 * np.pi / 60}
DISTANCE_UNITS = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}


class LogMapping(Settings):
    """Which column holds what, in which unit."""


    time: str = "time_s"
    voltage: str = "voltage_V"
    current: str = "current_A"
    speed: str = "motor_speed_rad_s"
    distance: str = "distance_m"
    time_unit: Literal["s", "ms"] = "s"
    voltage_unit: Literal["V", "mV"] = "V"
    current_unit: Literal["A", "mA"] = "A"
    speed_unit: Literal["rad/s", "rpm"] = "rad/s"
    speed_of: Literal["motor", "wheel"] = "motor"
    distance_unit: Literal["m", "mm", "cm"] = "m"
    max_gap_factor: float = Field(5.0, gt=1, le=1000, description="a step longer than this times the median step is a gap")

    @classmethod
    def load(cls, path: str | Path | None) -> "LogMapping":
        if path is None:
            return cls()
        return load_toml_model(cls, path, "log mapping", section="log")


@dataclass(frozen=True)
class RobotLog:
    """A log in SI units (per motor: both motors are assumed equal, as in the plant)."""

    time_s: np.ndarray
    voltage_V: np.ndarray
    current_A: np.ndarray
    motor_speed_rad_s: np.ndarray
    distance_m: np.ndarray
    synthetic: bool = False
    source: str = ""

    def __len__(self) -> int:
        return len(self.time_s)


def read_log(path: str | Path, mapping: LogMapping | None = None, gear_ratio: float = 12.5) -> RobotLog:
    """Read and validate a CSV log (UTF-8, with or without a byte-order mark).

    Lines starting with ``#`` before the header are comments (a synthetic log says so in the
    first); the header names the columns of the mapping.

    Raises
    ------
    InputError
        Missing file, another encoding, missing columns, empty log, non-numeric or non-finite
        values (with the row), time not increasing, gaps in time.
    """
    m = mapping or LogMapping()
    file = Path(path)
    text = read_text(file, f"log {file}")
    lines = text.splitlines()
    header_row = next((number for number, line in enumerate(lines) if not line.startswith("#")), len(lines))
    header_line = lines[header_row] if header_row < len(lines) else ""
    if not header_line.strip():
        raise InputError(f"log {file}: empty file (no header row)")
    header = [h.strip() for h in header_line.strip().split(",")]
    wanted = {"time": m.time, "voltage": m.voltage, "current": m.current, "speed": m.speed, "distance": m.distance}
    missing = [f"{role} ({name!r})" for role, name in wanted.items() if name not in header]
    if missing:
        raise InputError(f"log {file}: missing column(s) {', '.join(missing)}; found {header}")
    columns = [header.index(name) for name in wanted.values()]
    try:
        data = np.loadtxt(lines[header_row + 1:], delimiter=",", comments="#", usecols=columns, ndmin=2)
    except (ValueError, IndexError) as error:
        raise InputError(f"log {file}: non-numeric value or missing column ({str(error).splitlines()[0]})") from None
    if data.shape[0] < 2:
        raise InputError(f"log {file}: needs at least two samples, found {data.shape[0]}")
    bad = ~np.isfinite(data)
    if bad.any():
        row, column = np.argwhere(bad)[0]
        raise InputError(f"log {file}: non-finite value in column {list(wanted.values())[column]!r} at data row {row + 1}")
    time = data[:, 0] * TIME_UNITS[m.time_unit]
    steps = np.diff(time)
    if np.any(steps <= 0):
        row = int(np.argmax(steps <= 0)) + 2
        raise InputError(f"log {file}: time does not increase at data row {row}")
    median = float(np.median(steps))
    if np.any(steps > m.max_gap_factor * median):
        row = int(np.argmax(steps > m.max_gap_factor * median)) + 2
        raise InputError(f"log {file}: gap of {steps[row - 2]:.3g} s at data row {row} (median step {median:.3g} s)")
    speed = data[:, 3] * SPEED_UNITS[m.speed_unit] * (gear_ratio if m.speed_of == "wheel" else 1.0)
    synthetic = bool(lines) and "synthetic" in lines[0].lower()
    return RobotLog(time, data[:, 1] * VOLTAGE_UNITS[m.voltage_unit], data[:, 2] * CURRENT_UNITS[m.current_unit],
                    speed, data[:, 4] * DISTANCE_UNITS[m.distance_unit], synthetic, str(file))


@dataclass(frozen=True)
class SensorModel:
    """What the robot's sensors make of the true signals.

    ``unidirectional_current``: the X80's current sensor reads negative current as zero
    (thesis 4.2). Encoders quantise distance (and the speed derived from it over ``speed_window``
    counts) to ``encoder_resolution_m``. Gaussian noise of the given standard deviations.
    """

    unidirectional_current: bool = True
    encoder_resolution_m: float = 5e-4
    current_noise_A: float = 0.01
    voltage_noise_V: float = 0.01
    speed_noise_rad_s: float = 0.2
    sample_period_s: float = 0.01

    def measure(self, log: RobotLog, seed: int = 0) -> RobotLog:
        rng = np.random.default_rng(seed)
        current = log.current_A + rng.normal(0.0, self.current_noise_A, len(log))
        if self.unidirectional_current:
            current = np.maximum(current, 0.0)
        distance = np.floor(log.distance_m / self.encoder_resolution_m) * self.encoder_resolution_m
        return RobotLog(
            log.time_s,
            log.voltage_V + rng.normal(0.0, self.voltage_noise_V, len(log)),
            current,
            log.motor_speed_rad_s + rng.normal(0.0, self.speed_noise_rad_s, len(log)),
            distance,
            synthetic=True,
            source=log.source,
        )


def log_from_trajectory(trajectory, sample_period_s: float = 0.01) -> RobotLog:
    """The true signals of a simulated run, sampled every ``sample_period_s``."""
    t = trajectory.time_s
    grid = np.arange(0.0, t[-1] + 1e-12, sample_period_s)
    index = np.clip(np.searchsorted(t, grid - 1e-12), 0, len(t) - 1)
    return RobotLog(
        t[index],
        trajectory.column("armature_voltage_V")[index],
        trajectory.column("armature_current_A")[index],
        trajectory.column("motor_speed_rad_s")[index],
        trajectory.column("position_m")[index],
        synthetic=True,
        source=f"simulated {trajectory.controller_name}",
    )


def write_log(log: RobotLog, path: Path, note: str = "") -> Path:
    """CSV in the default mapping; synthetic logs say so in their first line."""
    lines = []
    if log.synthetic:
        lines.append(f"# SYNTHETIC log made by offroad-mpc from a simulation, not a measurement. {note}".rstrip())
    lines.append("time_s,voltage_V,current_A,motor_speed_rad_s,distance_m")
    lines += [f"{a:.6f},{b:.6g},{c:.6g},{d:.6g},{e:.7g}" for a, b, c, d, e in
              zip(log.time_s, log.voltage_V, log.current_A, log.motor_speed_rad_s, log.distance_m)]
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
