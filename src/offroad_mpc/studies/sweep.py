"""The parametric study (thesis chapter 5) as a resumable sweep.

A study is a grid over the downhill and uphill angles of the ditch, a list of schemes and, for the
predictive ones, prediction horizons. Each case is one run; its summary (the ``summary.json``
record) is stored as it finishes (:mod:`offroad_mpc.studies.store`). Local worker processes by
default; a Dask distributed scheduler gives the same rows.
"""

from __future__ import annotations

import time
import traceback
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from offroad_mpc.core.errors import InputError
from offroad_mpc.core.io import load_toml_model
from offroad_mpc.core.scenario import Scenario, TerrainSpec
from offroad_mpc.core.workers import (
    completed,
    default_workers,
    limit_blas_threads,
)
from offroad_mpc.sim.runner import run_optimum, run_scheme
from offroad_mpc.studies.horizon import settings_for_horizon
from offroad_mpc.studies.store import ResultStore, config_hash

HORIZON_SCHEMES = ("mpc_voltage", "economic_mpc")
KNOWN = ("pid_voltage", "pid_voltage_tuned", "p_current", "open_loop_voltage", "mpc_voltage", "mpc_current",
         "economic_mpc", "optimum")


class AngleRange(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    start: float = Field(..., ge=-89, le=89)
    stop: float = Field(..., ge=-89, le=89)
    step: float = Field(1.0, gt=0, le=90)

    def values(self) -> list[float]:
        low, high = sorted((self.start, self.stop))
        count = int(round((high - low) / self.step)) + 1
        return [float(v) for v in np.round(np.linspace(low, low + (count - 1) * self.step, count), 10) if v <= high + 1e-9]


class StudySpec(BaseModel):
    """What to sweep (a ``[study]`` table in TOML)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    downhill: AngleRange = Field(default_factory=lambda: AngleRange(start=-47, stop=0, step=1))
    uphill: AngleRange = Field(default_factory=lambda: AngleRange(start=0, stop=13, step=1))
    schemes: list[str] = Field(default_factory=lambda: ["pid_voltage", "mpc_voltage", "economic_mpc"])
    horizons_s: list[float] = Field(default_factory=lambda: [4.0, 6.0, 8.0, 12.0, 16.0, 18.0])
    horizon_schemes: list[str] = Field(
        default_factory=lambda: ["mpc_voltage"],
        description="schemes run at every horizon of horizons_s (mpc_voltage, economic_mpc); the others run at their "
                    "own setting",
    )
    blocking_steps: int = Field(1, ge=1, le=100, description="MPC-V moves blocked in groups of this many beyond 8 s "
                                "(1, the default: every move free, m = p, as the thesis)")
    robot: dict[str, list[float]] = Field(default_factory=dict, description="robot parameter variations, e.g. mass_kg = [5, 6]")

    @model_validator(mode="after")
    def _check(self) -> "StudySpec":
        for name in self.schemes:
            if name not in KNOWN:
                raise ValueError(f"scheme {name!r} is unknown; choose from {', '.join(KNOWN)}")
        if self.downhill.start > 0 or self.downhill.stop > 0:
            raise ValueError("downhill angles must be <= 0")
        if self.uphill.start < 0 or self.uphill.stop < 0:
            raise ValueError("uphill angles must be >= 0")
        for name in self.horizon_schemes:
            if name not in HORIZON_SCHEMES:
                raise ValueError(f"horizon_schemes: {name!r} has no prediction horizon; choose from {', '.join(HORIZON_SCHEMES)}")
        for h in self.horizons_s:
            if not 0 < h <= 60:
                raise ValueError(f"horizon {h} s is out of the allowed range (0, 60]")
        return self

    @classmethod
    def load(cls, path: str | Path) -> "StudySpec":
        return load_toml_model(cls, path, "study", section="study")


def cases(spec: StudySpec, scenario: Scenario) -> list[tuple[str, dict[str, Any], dict[str, Any]]]:
    """``(hash, case, scenario data)`` for every run of the study, in a stable order."""
    variations: list[dict[str, float]] = [{}]
    for name, values in spec.robot.items():
        variations = [{**v, name: float(value)} for v in variations for value in values]
    out = []
    for change in variations:
        robot = scenario.robot.replace(**change) if change else scenario.robot
        for scheme in spec.schemes:
            horizons = spec.horizons_s if scheme in spec.horizon_schemes else [None]
            for horizon in horizons:
                for down in spec.downhill.values():
                    for up in spec.uphill.values():
                        settings = dict(scenario.schemes.get(scheme, {}))
                        if horizon is not None:
                            settings = settings_for_horizon(scheme, horizon, settings, spec.blocking_steps)
                        data = scenario.to_data()
                        data.pop("base_directory")
                        data["robot"] = robot.model_dump()
                        data["terrain"] = TerrainSpec(downhill_deg=down, uphill_deg=up).model_dump()
                        data["schemes"] = {**data["schemes"], scheme: settings}
                        case = {"scheme": scheme, "downhill_deg": down, "uphill_deg": up, "horizon_s": horizon,
                                "robot_changes": change}
                        key = config_hash({"case": case, "scenario": data})
                        out.append((key, case, data))
    return out


def run_case(arguments: tuple[str, dict[str, Any], dict[str, Any]]) -> tuple[str, dict[str, Any], dict[str, Any] | None, str | None, float]:
    """Run one case; never raises (the error is returned to be stored)."""
    key, case, data = arguments
    started = time.perf_counter()
    try:
        scenario = Scenario.create(**data)
        if case["scheme"] == "optimum":
            summary = run_optimum(scenario)[1].to_record()
        else:
            summary = run_scheme(scenario, case["scheme"]).summary.to_record()
        return key, case, summary, None, time.perf_counter() - started
    except Exception as error:  # recorded with the row; the sweep goes on
        message = f"{type(error).__name__}: {error}"
        return key, case, None, message + "\n" + traceback.format_exc(limit=3), time.perf_counter() - started


def _local(jobs, workers: int) -> Iterator[tuple]:
    yield from completed(run_case, jobs, workers)


def _dask_case(job: dict) -> tuple:
    limit_blas_threads()  # a Dask worker process: one BLAS thread, as the local workers
    return run_case(job)


def _dask(jobs, address: str) -> Iterator[tuple]:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise InputError("--scheduler needs dask[distributed] (pip install -e .[dask])") from None
    client = address if not isinstance(address, str) else Client(address)
    try:
        futures = client.map(_dask_case, jobs, pure=False)
        for future in as_completed(futures):
            yield future.result()
    finally:
        if isinstance(address, str):
            client.close()


def sweep(
    spec: StudySpec,
    scenario: Scenario,
    store_path: str | Path,
    workers: int | None = None,
    scheduler: Any = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, int]:
    """Run the missing cases of the study into the store; return counts."""
    all_cases = cases(spec, scenario)
    with ResultStore(store_path) as store:
        done = store.done()
        missing = [job for job in all_cases if job[0] not in done]
        total = len(missing)
        if progress:
            progress(0, total)
        workers = workers or default_workers()
        results = _dask(missing, scheduler) if scheduler is not None else _local(missing, workers)
        failed = 0
        for number, (key, case, summary, error, elapsed) in enumerate(results, start=1):
            store.add(key, case, summary, error, elapsed)
            failed += error is not None
            if progress:
                progress(number, total)
    return {"cases": len(all_cases), "already_stored": len(all_cases) - total, "computed": total, "failed": failed}
