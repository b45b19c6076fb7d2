"""Writing results: ``summary.json``, time-series CSVs, figures, and the summary table."""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from offroad_mpc import __version__
from offroad_mpc.control.planning.spatial_dp import OptimalCrossing
from offroad_mpc.core.io import atomic_write_text, strict_json

TIME_SERIES_COLUMNS = (
    "time_s",
    "position_m",
    "speed_mps",
    "slope_deg",
    "load_torque_Nm",
    "motor_speed_rad_s",
    "output_power_per_wheel_W",
    "normalized_acceleration",
    "armature_voltage_V",
    "armature_current_A",
    "back_emf_V",
    "input_power_per_motor_W",
    "electromagnetic_torque_Nm",
    "command",
    "saturated",
    "energy_J",
    "energy_drawn_J",
)


def write_time_series(signal: Mapping[str, np.ndarray], path: Path, interval_s: float) -> Path:
    """CSV of every logged signal, resampled on a uniform time grid of ``interval_s``."""
    t = signal["time_s"]
    grid = np.arange(0.0, t[-1] + 0.5 * interval_s, interval_s)
    grid = grid[grid <= t[-1] + 1e-12]
    index = np.clip(np.searchsorted(t, grid - 1e-12), 0, len(t) - 1)
    table = np.column_stack([signal[name][index] for name in TIME_SERIES_COLUMNS])
    table[:, 0] = t[index]
    header = ",".join(TIME_SERIES_COLUMNS)
    lines = [header] + [",".join(f"{value:.7g}" for value in row) for row in table]
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def write_summary(scenario: dict[str, Any], runs: Sequence[dict[str, Any]], path: Path) -> Path:
    """The ``summary.json`` contract: ``{"scenario": ..., "runs": [...]}`` plus provenance."""
    document = {
        "scenario": scenario,
        "runs": list(runs),
        "generated": {
            "tool": "offroad-mpc",
            "version": __version__,
            "utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        },
    }
    atomic_write_text(path, strict_json(document) + "\n")
    return path


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


SUMMARY_COLUMNS: tuple[tuple[str, str], ...] = (
    ("scheme", "scheme"),
    ("manipulated_variable", "MV"),
    ("peak_power_W", "peak P [W]"),
    ("energy_J", "energy [J]"),
    ("energy_drawn_J", "drawn [J]"),
    ("practicable", "practicable"),
    ("saturation_time_s", "at limit [s]"),
    ("crossed", "crossed"),
    ("crossing_time_s", "t cross [s]"),
    ("energy_drawn_to_cross_J", "drawn to cross [J]"),
    ("energy_drawn_to_cross_over_optimum", "/ optimum"),
    ("max_speed_mps", "v max [m/s]"),
    ("final_position_m", "x end [m]"),
    ("stalled", "stalled"),
)
"""The full summary table (``offroad-mpc run --wide``): record key and column label."""

COMPACT_COLUMNS: tuple[tuple[str, str], ...] = (
    ("scheme", "scheme"),
    ("crossed", "crossed"),
    ("crossing_time_s", "t cross [s]"),
    ("energy_J", "energy [J]"),
    ("energy_drawn_J", "drawn [J]"),
    ("energy_drawn_to_cross_J", "to cross [J]"),
    ("energy_drawn_to_cross_over_optimum", "/ opt"),
    ("max_speed_mps", "v max [m/s]"),
)
"""The default table of ``offroad-mpc run``, 77 characters wide: ``to cross`` is the energy drawn to
cross, ``/ opt`` that over the optimum's; why a run did not cross is printed under the table."""


def summary_rows(runs: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str]] = SUMMARY_COLUMNS) -> list[list[str]]:
    """The summary table (Table 2-2's columns and more) as strings."""
    return [[_fmt(run.get(key)) for key, _ in columns] for run in runs]


def run_notes(runs: Sequence[dict[str, Any]], speed_limit_mps: float) -> list[str]:
    """One line per run that did not cross or raised a flag: its reason and its flags."""
    notes = []
    for run in runs:
        flags = []
        if run.get("crossed") and run.get("stalled"):
            flags.append(f"stood still for {run['longest_stall_s']:.2f} s on the way")
        if run.get("speed_limit_broken"):
            flags.append(f"above the {speed_limit_mps:g} m/s speed limit ({run['max_speed_mps']:.2f} m/s)")
        if run.get("plans_infeasible"):
            steps = (run.get("controller") or {}).get("infeasible_steps")
            flags.append(f"no admissible plan in {steps} steps" if steps else "no admissible plan in some steps")
        if run.get("deadline_relaxed"):
            flags.append("deadline dropped in some steps")
        if run.get("slip_warning"):
            flags.append(f"the wheels would slip for {run['slip_time_s']:.2f} s")
        parts = ([run["reason"]] if run.get("reason") else []) + flags
        if parts:
            notes.append(f"{run['scheme']}: " + "; ".join(parts))
    return notes


def write_optimum(optimum: OptimalCrossing, path: Path) -> Path:
    """CSV of the optimal crossing: position, speed, time and the voltage/current of each step."""
    header = "position_m,speed_mps,time_s,armature_voltage_V,armature_current_A"
    voltage = np.concatenate([optimum.voltage_V, optimum.voltage_V[-1:]]) if len(optimum.voltage_V) else np.zeros(len(optimum.position_m))
    current = np.concatenate([optimum.current_A, optimum.current_A[-1:]]) if len(optimum.current_A) else np.zeros(len(optimum.position_m))
    rows = zip(optimum.position_m, optimum.speed_mps, optimum.time_s, voltage, current)
    lines = [header] + [",".join(f"{v:.7g}" for v in row) for row in rows]
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
