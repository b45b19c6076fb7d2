"""Run named schemes and the optimum on a scenario and return their results (the engine behind
``offroad-mpc run``). Rendering and writing are the caller's (``report/``, the CLI)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from offroad_mpc.control.controllers.base import Controller
from offroad_mpc.control.controllers.schemes import (
    OPTIONAL_SCHEMES,
    SCHEMES,
    build_controller,
    controller_period_s,
    scheme_settings,
)
from offroad_mpc.control.planning.spatial_dp import OptimalCrossing
from offroad_mpc.core.errors import InputError
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.core.settings import whole_multiple
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.core.workers import WorkerLost, resilient_map, single_blas_thread
from offroad_mpc.physics.plant import build_plant, integration_step_s
from offroad_mpc.sim.metrics import signals
from offroad_mpc.sim.optimum import certified_optimum, settings_of
from offroad_mpc.sim.simulate import Trajectory, simulate
from offroad_mpc.sim.summary import OPTIMUM, RunSummary, summarize

KNOWN_SCHEMES: tuple[str, ...] = (*SCHEMES, OPTIMUM, *OPTIONAL_SCHEMES)
"""Every name ``--scheme`` and ``[schemes.<name>]`` take."""

def check_scenario(scenario: Scenario, schemes: Sequence[str] = ()) -> None:
    """Check the scenario's settings together, before any run, as the runs would.

    Every ``[schemes.<name>]`` table must name a known scheme and validate (types, ranges,
    converter limits), whether or not that scheme runs now; each scheme of ``schemes`` and each
    scheme with a table must have a sample time that is a whole number of integration steps and fits a whole number of times into
    the simulated duration.

    Raises
    ------
    InputError
        One line naming the field, the value and what is allowed.
    """
    for name in scenario.schemes:
        if name not in KNOWN_SCHEMES:
            raise InputError(f"schemes.{name}: unknown scheme table; known: {', '.join(KNOWN_SCHEMES)}")
        if name == OPTIMUM:
            settings_of(scenario)
        else:
            scheme_settings(name, scenario)
    sim = scenario.simulation
    step = integration_step_s(scenario.robot, sim.integration_step_s)
    for name in dict.fromkeys([*schemes, *scenario.schemes]):
        if name not in KNOWN_SCHEMES:
            raise InputError(f"scheme = {name!r} is unknown; choose from {', '.join(KNOWN_SCHEMES)}")
        if name == OPTIMUM:
            settings_of(scenario)
            continue
        period = controller_period_s(name, scenario)
        field = "simulation.control_period_s" if period == sim.control_period_s else f"schemes.{name}.period_s"
        if not whole_multiple(period, step):
            raise InputError(f"{field} = {period:g} is invalid: not a whole number of integration steps "
                             f"({step:g} s for this robot)")
        if not whole_multiple(sim.duration_s, period):
            raise InputError(f"simulation.duration_s = {sim.duration_s:g} is invalid: not a whole number of {name} "
                             f"periods ({period:g} s, {field})")


@dataclass
class RunResult:
    """One scheme's run: the full trajectory, its signals and its summary (and, where the caller
    built it, the controller as it ended the run: an estimator's history, say)."""

    scheme: str
    trajectory: Trajectory
    signals: dict[str, np.ndarray]
    summary: RunSummary
    controller: Controller | None = None


def run_scheme(
    scenario: Scenario,
    scheme: str,
    terrain: Terrain | None = None,
    progress: Callable[[float], None] | None = None,
) -> RunResult:
    """Simulate one named scheme on the scenario (its road unless ``terrain`` is given).

    The run uses one BLAS thread: its matrices are a few states wide, so more threads only spin
    (on a busy machine they doubled the CPU time of a PID run); parallel work runs whole runs side by side."""
    with single_blas_thread():
        road = terrain or scenario.build_terrain()
        controller = build_controller(scheme, scenario)
        sim = scenario.simulation
        trajectory = simulate(build_plant(scenario, road), controller, sim.duration_s, progress, sim.log_rows,
                              sim.control_period_s)
        sig = signals(trajectory)
        return RunResult(scheme, trajectory, sig, summarize(trajectory, scenario.simulation, sig))


def run_schemes(
    scenario: Scenario,
    schemes: Sequence[str] | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> list[RunResult]:
    """Simulate several schemes (default: all known) on the same road, one after the other."""
    road = scenario.build_terrain()
    names = list(schemes) if schemes else list(SCHEMES)
    results = []
    for name in names:
        callback = (lambda fraction, name=name: progress(name, fraction)) if progress else None
        results.append(run_scheme(scenario, name, road, callback))
    return results


def run_optimum(scenario: Scenario, terrain: Terrain | None = None) -> tuple[OptimalCrossing, RunSummary]:
    """The certified energy-optimal crossing of the scenario (:mod:`offroad_mpc.sim.optimum`): the
    dynamic program's plan and the summary of what is reported."""
    certified = certified_optimum(scenario, terrain)
    return certified.plan, certified.summary


def with_optimum_ratios(summaries: Sequence[RunSummary], optimum: RunSummary | None) -> list[RunSummary]:
    """Every summary with its energy drawn to cross over the optimum's (``None`` where either did not cross)."""
    reference = optimum.energy_drawn_to_cross_J if optimum is not None and optimum.crossed else None
    return [summary.with_optimum_ratio(reference) for summary in summaries]


SLOW_FIRST = ("mpc_voltage", "mpc_current", "economic_mpc")
"""Schemes started first when running in parallel (the longest runs)."""

AfterRun = Callable[[RunResult, Scenario], Any]
"""Work done on a result in the process that ran it (e.g. rendering its figure); must be picklable."""


def _run_packed(arguments: tuple[dict[str, Any], str, AfterRun | None]) -> RunResult:
    data, name, after = arguments
    scenario = Scenario.create(**data)
    result = run_scheme(scenario, name)
    if after is not None:
        after(result, scenario)
    return result


def run_schemes_parallel(
    scenario: Scenario,
    schemes: Sequence[str],
    workers: int = 2,
    done: Callable[[], None] | None = None,
    after: AfterRun | None = None,
) -> list[RunResult]:
    """Run schemes in worker processes (results in the order asked for); ``workers=1`` runs inline.

    ``after(result, scenario)`` runs in the process that made the result, before it is returned.
    A scheme whose worker process dies is run again (:func:`offroad_mpc.core.workers.resilient_map`).

    Raises
    ------
    WorkerLost
        A scheme's worker died every time it ran.
    """
    data = scenario.to_data()
    count = 1 if len(schemes) <= 1 else workers
    order = sorted(schemes, key=lambda n: (n not in SLOW_FIRST, SLOW_FIRST.index(n) if n in SLOW_FIRST else 0))
    finished: dict[str, RunResult] = {}
    for index, result in resilient_map(_run_packed, [(data, name, after) for name in order], count):
        if isinstance(result, WorkerLost):
            raise WorkerLost(f"scheme {order[index]}: {result}")
        finished[order[index]] = result
        if done:
            done()
    return [finished[name] for name in schemes]
