"""Distance-indexed command schedules (thesis 3.3: "the DC voltage is changed according to the
distance covered, measured by the encoders").

A :class:`Schedule` is the command of a simulated run as a function of travelled distance (and of
time), with its units and the scenario it came from. It is written as CSV (``#`` header lines
carry the metadata) and JSON, and replayed by the ``schedule`` control scheme
(:class:`offroad_mpc.control.controllers.schedule_replay.ScheduleReplay`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from offroad_mpc.core.errors import InputError
from offroad_mpc.core.io import atomic_write_text, parse_strict_json, read_text

UNITS = {"voltage": "V", "current": "A"}


@dataclass(frozen=True)
class Schedule:
    """Command against travelled distance (monotone) and time."""

    distance_m: np.ndarray
    time_s: np.ndarray
    command: np.ndarray
    manipulated_variable: str
    source_scheme: str = ""
    period_s: float = 0.02
    scenario: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        d = np.asarray(self.distance_m, dtype=float)
        if d.ndim != 1 or len(d) < 2:
            raise InputError("schedule: needs at least two rows")
        if len(self.time_s) != len(d) or len(self.command) != len(d):
            raise InputError("schedule: distance, time and command must have the same length")
        if not (np.all(np.isfinite(d)) and np.all(np.isfinite(self.command)) and np.all(np.isfinite(self.time_s))):
            raise InputError("schedule: values must be finite")
        if np.any(np.diff(d) <= 0):
            raise InputError("schedule: distance must increase strictly")
        if self.manipulated_variable not in UNITS:
            raise InputError(f"schedule: manipulated_variable = {self.manipulated_variable!r}: use 'voltage' or 'current'")

    @property
    def unit(self) -> str:
        return UNITS[self.manipulated_variable]

    def command_at(self, distance_m: float) -> float:
        """The command for a measured distance: linear between rows, held outside."""
        return float(np.interp(distance_m, self.distance_m, self.command))

    # ------------------------------------------------------------------ io
    def metadata(self) -> dict[str, Any]:
        return {
            "manipulated_variable": self.manipulated_variable,
            "command_unit": self.unit,
            "distance_unit": "m",
            "time_unit": "s",
            "source_scheme": self.source_scheme,
            "period_s": self.period_s,
        }

    def to_json(self) -> str:
        return json.dumps({
            **self.metadata(),
            "scenario": self.scenario,
            "rows": {"distance_m": self.distance_m.tolist(), "time_s": self.time_s.tolist(), "command": self.command.tolist()},
        }, indent=1)

    def to_csv(self) -> str:
        lines = [f"# {key}: {value}" for key, value in self.metadata().items()]
        lines.append(f"# scenario: {json.dumps(self.scenario, separators=(',', ':'))}")
        lines.append(f"distance_m,time_s,command_{self.unit}")
        lines += [f"{d:.10g},{t:.10g},{c:.10g}" for d, t, c in zip(self.distance_m, self.time_s, self.command)]
        return "\n".join(lines) + "\n"

    def write(self, directory: Path, stem: str) -> tuple[Path, Path]:
        """``<stem>.csv`` and ``<stem>.json`` in ``directory``, each written atomically."""
        csv_path, json_path = directory / f"{stem}.csv", directory / f"{stem}.json"
        atomic_write_text(csv_path, self.to_csv())
        atomic_write_text(json_path, self.to_json())
        return csv_path, json_path

    @classmethod
    def read(cls, path: str | Path) -> "Schedule":
        """Read a schedule written by :meth:`write` (``.json`` or ``.csv``)."""
        file = Path(path)
        text = read_text(file, f"schedule {file}")
        if file.suffix.lower() == ".json":
            try:
                data = parse_strict_json(text)
                rows = data["rows"]
                return cls(np.asarray(rows["distance_m"], float), np.asarray(rows["time_s"], float),
                           np.asarray(rows["command"], float), data["manipulated_variable"],
                           data.get("source_scheme", ""), float(data.get("period_s", 0.02)), data.get("scenario", {}))
            except (ValueError, KeyError, TypeError, AttributeError) as error:
                raise InputError(f"schedule {file}: not a schedule JSON ({error})") from None
        meta: dict[str, str] = {}
        rows = []
        for number, line in enumerate(text.splitlines(), start=1):
            if line.startswith("#"):
                key, _, value = line[1:].partition(":")
                meta[key.strip()] = value.strip()
                continue
            if not line.strip() or line.startswith("distance_m"):
                continue
            try:
                rows.append([float(v) for v in line.split(",")[:3]])
            except ValueError:
                raise InputError(f"schedule {file} line {number}: {line!r} is not three numbers") from None
        if "manipulated_variable" not in meta:
            raise InputError(f"schedule {file}: missing '# manipulated_variable:' header")
        array = np.array(rows) if rows else np.zeros((0, 3))
        scenario = json.loads(meta["scenario"]) if meta.get("scenario") else {}
        return cls(array[:, 0], array[:, 1], array[:, 2], meta["manipulated_variable"], meta.get("source_scheme", ""),
                   float(meta.get("period_s", 0.02)), scenario)
