"""The parametric study (thesis chapter 5) as a resumable sweep.

A study is a grid over the downhill and uphill angles of the ditch, a list of schemes and, for the
predictive ones, prediction horizons. Each case is one run; its summary (the ``summary.json``
record) is stored as it finishes (:mod:`offroad_mpc.studies.store`). Local worker processes by
default; a Dask distributed scheduler gives the same rows.
"""

from __future__ import annotations

import contextlib
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
from pydantic import Field, model_validator

from offroad_mpc.core.errors import InputError
from offroad_mpc.core.io import load_toml_model
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.scenario import Scenario, TerrainSpec
from offroad_mpc.core.settings import Settings
from offroad_mpc.core.workers import (
    WorkerLost,
    default_workers,
    limit_blas_threads,
    resilient_map,
)
from offroad_mpc.sim.runner import check_scenario, run_optimum, run_scheme
from offroad_mpc.studies.horizon import settings_for_horizon
from offroad_mpc.studies.store import WORKER_LOST, ResultStore, config_hash

HORIZON_SCHEMES = ("mpc_voltage", "economic_mpc")
KNOWN = ("pid_voltage", "pid_voltage_tuned", "p_current", "open_loop_voltage", "mpc_voltage", "mpc_current",
         "economic_mpc", "optimum")


class AngleRange(Settings):
    """Angles from ``start`` to ``stop`` in steps of ``step`` degrees, in the order given (``0:-47``
    runs from 0 down to -47); ``stop`` is included when the steps reach it."""

    start: float = Field(..., ge=-89, le=89)
    stop: float = Field(..., ge=-89, le=89)
    step: float = Field(1.0, gt=0, le=90)

    @model_validator(mode="after")
    def _reachable(self) -> "AngleRange":
        if abs(self.stop - self.start) / self.step > 10_000:
            raise ValueError(f"{self.start:g}:{self.stop:g}:{self.step:g} has more than 10000 angles")
        return self

    def values(self) -> list[float]:
        direction = 1.0 if self.stop >= self.start else -1.0
        count = int(np.floor(abs(self.stop - self.start) / self.step + 1e-9)) + 1
        return [float(v) for v in np.round(self.start + direction * self.step * np.arange(count), 10)]


class StudySpec(Settings):
    """What to sweep (a ``[study]`` table in TOML)."""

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
    robot: dict[str, list[int | float]] = Field(default_factory=dict,
                                                description="robot parameter variations, e.g. mass_kg = [5, 6]")

    @model_validator(mode="after")
    def _check(self) -> "StudySpec":
        if not self.schemes:
            raise ValueError(f"schemes is empty: no scheme to run; choose from {', '.join(KNOWN)}")
        for name in self.schemes:
            if name not in KNOWN:
                raise ValueError(f"schemes: {name!r} is unknown; choose from {', '.join(KNOWN)}")
        if len(set(self.schemes)) != len(self.schemes):
            raise ValueError("schemes: a scheme is named twice")
        if max(self.downhill.start, self.downhill.stop) > 0:
            raise ValueError("downhill: angles must be <= 0")
        if min(self.uphill.start, self.uphill.stop) < 0:
            raise ValueError("uphill: angles must be >= 0")
        for name in self.horizon_schemes:
            if name not in HORIZON_SCHEMES:
                raise ValueError(f"horizon_schemes: {name!r} has no prediction horizon; choose from {', '.join(HORIZON_SCHEMES)}")
        if any(name in self.schemes for name in self.horizon_schemes) and not self.horizons_s:
            raise ValueError("horizons_s is empty; give at least one horizon")
        for h in self.horizons_s:
            if not 0 < h <= 60:
                raise ValueError(f"horizons_s: {h:g} s is out of the allowed range (0, 60]")
        for name, values in self.robot.items():
            if name not in RobotParams.model_fields:
                raise ValueError(f"robot.{name}: unknown robot parameter; known: {', '.join(RobotParams.model_fields)}")
            if not values:
                raise ValueError(f"robot.{name}: give at least one value")
        return self

    @classmethod
    def load(cls, path: str | Path) -> "StudySpec":
        return load_toml_model(cls, path, "study", section="study")


def study_fingerprint(spec: StudySpec, scenario: Scenario) -> tuple[str, dict[str, Any]]:
    """The fingerprint of the study a store holds and what it is made of: the scenario every case
    varies (robot, simulation, planning, scheme settings) and the move blocking. The grid, the
    schemes and the horizons are not part of it: a study can be extended into its store."""
    data = scenario.to_data()
    for key in ("base_directory", "terrain"):
        data.pop(key, None)
    description = {"scenario": data, "blocking_steps": spec.blocking_steps}
    return config_hash(description), description


def cases(spec: StudySpec, scenario: Scenario) -> list[tuple[str, dict[str, Any], dict[str, Any]]]:
    """``(hash, case, scenario data)`` for every run of the study, in a stable order.

    Every (robot variation, scheme, horizon) is checked as a run would check it
    (:func:`offroad_mpc.sim.runner.check_scenario`) before any case is made.

    Raises
    ------
    InputError
        A robot variation or a scheme's settings at some horizon is invalid.
    """
    variations: list[dict[str, Any]] = [{}]
    for name, values in spec.robot.items():
        variations = [{**v, name: value} for v in variations for value in values]
    out = []
    for change in variations:
        robot = scenario.robot.replace(**change) if change else scenario.robot
        for scheme in spec.schemes:
            horizons = spec.horizons_s if scheme in spec.horizon_schemes else [None]
            for horizon in horizons:
                settings = dict(scenario.schemes.get(scheme, {}))
                if horizon is not None:
                    settings = settings_for_horizon(scheme, horizon, settings, spec.blocking_steps)
                check_scenario(scenario.with_changes(robot=robot, schemes={**scenario.schemes, scheme: settings}), [scheme])
                for down in spec.downhill.values():
                    for up in spec.uphill.values():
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


def _local(jobs: list, workers: int) -> Iterator[tuple]:
    """Run cases in local worker processes; a case whose worker died every attempt comes back
    as a lost run (``error_kind`` worker_lost: the next sweep runs it again)."""
    for index, result in resilient_map(run_case, jobs, workers):
        if isinstance(result, WorkerLost):
            key, case, _ = jobs[index]
            yield key, case, None, f"WorkerLost: {result}", 0.0, WORKER_LOST
        else:
            yield (*result, None)


def _dask_case(job: tuple) -> tuple:
    limit_blas_threads()  # a Dask worker process: one BLAS thread, as the local workers
    return run_case(job)


class SweepAborted(RuntimeError):
    """The sweep stopped before its end (no worker left); what finished is in the store."""


NO_WORKER_TIMEOUT_S = 60.0
"""A Dask cluster without a worker for this long ends the sweep (resumable)."""

CONNECT_TIMEOUT_S = 5.0
"""How long to try to reach a Dask scheduler."""


def connect(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> Any:
    """A Dask client of the scheduler at ``address``; an unreachable one is one :class:`InputError`."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise InputError("--scheduler needs dask[distributed] (pip install -e .[dask])") from None
    try:
        return Client(address, timeout=f"{timeout_s:g}s")
    except (OSError, TimeoutError, ValueError) as error:
        detail = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise InputError(f"--scheduler {address}: cannot reach the Dask scheduler within {timeout_s:g} s "
                         f"({detail[:160]})") from None


def _dask(jobs: list, scheduler: Any, no_worker_timeout_s: float = NO_WORKER_TIMEOUT_S) -> Iterator[tuple]:
    """Run cases on a Dask cluster (a client). A case whose workers kept dying
    (``KilledWorker``) comes back as a lost run; no worker at all for ``no_worker_timeout_s``
    raises :class:`SweepAborted` (cases in flight are cancelled, the store stays resumable)."""
    from dask.distributed import wait as dask_wait

    client = scheduler
    futures: dict = {}
    try:
        futures = {client.submit(_dask_case, job, pure=False): job for job in jobs}
        alone_since: float | None = None
        pending = set(futures)
        while pending:
            try:
                done, pending = dask_wait(list(pending), timeout=1.0, return_when="FIRST_COMPLETED")
            except TimeoutError:  # nothing finished within the second
                done = set()
            for future in done:
                key, case, _ = futures[future]
                try:
                    result = future.result()
                except Exception as error:  # KilledWorker and the like: the worker, not the case, failed
                    yield key, case, None, f"{type(error).__name__}: {str(error)[:300]}", 0.0, WORKER_LOST
                else:
                    yield (*result, None)
            if not pending:
                break
            workers = len(client.scheduler_info().get("workers", {}))
            if workers:
                alone_since = None
            elif alone_since is None:
                alone_since = time.monotonic()
            elif time.monotonic() - alone_since > no_worker_timeout_s:
                raise SweepAborted(f"no Dask worker for {no_worker_timeout_s:g} s; {len(pending)} cases not run. "
                                   "The store keeps every finished run: run the same sweep again to resume")
    finally:
        with contextlib.suppress(Exception):
            client.cancel(list(futures))


def sweep(
    spec: StudySpec,
    scenario: Scenario,
    store_path: str | Path,
    workers: int | None = None,
    scheduler: Any = None,
    progress: Callable[[int, int], None] | None = None,
    no_worker_timeout_s: float = NO_WORKER_TIMEOUT_S,
) -> dict[str, int]:
    """Run the missing cases of the study into the store; return counts.

    Raises
    ------
    InputError
        The store is damaged, of another schema, holds another study, or another sweep writes
        to it; the scheduler cannot be reached.
    SweepAborted
        No Dask worker was left for ``no_worker_timeout_s``.
    """
    all_cases = cases(spec, scenario)
    fingerprint, description = study_fingerprint(spec, scenario)
    new_store = not Path(store_path).exists()
    with ResultStore(store_path, create=True, lock=True) as store:
        store.rows()  # every stored row must read back (a damaged store is refused before any work)
        store.claim_study(fingerprint, description)
        done = store.done()
        missing = [job for job in all_cases if job[0] not in done]
        total = len(missing)
        try:
            client = connect(scheduler) if isinstance(scheduler, str) and missing else scheduler
        except InputError:
            if new_store:  # refused before any work: leave nothing behind
                store.close()
                for suffix in ("", "-wal", "-shm"):
                    Path(f"{store_path}{suffix}").unlink(missing_ok=True)
            raise
        try:
            if progress:
                progress(0, total)
            workers = workers or default_workers()
            results = _dask(missing, client, no_worker_timeout_s) if client is not None else _local(missing, workers)
            failed = lost = 0
            for number, (key, case, summary, error, elapsed, kind) in enumerate(results, start=1):
                store.add(key, case, summary, error, elapsed, kind)
                failed += error is not None and kind is None
                lost += kind == WORKER_LOST
                if progress:
                    progress(number, total)
        finally:
            if isinstance(scheduler, str) and client is not None:
                with contextlib.suppress(Exception):
                    client.close()
    return {"cases": len(all_cases), "already_stored": len(all_cases) - total, "computed": total - lost,
            "failed": failed, "lost": lost}
