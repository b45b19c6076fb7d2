"""Command line ``offroad-mpc``: every command parses and checks its options, calls the library and
renders what it returns.

Conventions shared by every command:

* Bad input is refused before any work, in one line naming the option or field and what is
  allowed, with exit status 2 (:func:`main`); output paths are checked first.
* A list is given by repeating its option (``--scheme pid_voltage --scheme mpc_voltage``,
  ``--horizon 4 --horizon 8``); the comma-separated spellings of earlier versions (``--schemes``,
  ``--horizons``, ``--horizon-schemes``) still work.
* A closed set of values is a choice list (schemes, road indexing, rigs, metrics), shown in
  ``--help``.
* Work that takes more than a few seconds shows a progress bar with its rate and ETA.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from enum import Enum
from pathlib import Path
from typing import Annotated, Any, Optional, Sequence

import numpy as np
import typer
from pydantic import ValidationError
from rich.console import Console
from rich.table import Table
from rich.text import Text

from offroad_mpc import __version__
from offroad_mpc.control.controllers.schemes import SCHEMES
from offroad_mpc.core.errors import InputError, input_error_from_validation
from offroad_mpc.core.io import (
    OutputUnit,
    atomic_write_text,
    check_output_directory,
    check_output_file,
    strict_json,
)
from offroad_mpc.core.scenario import Scenario, TerrainSpec
from offroad_mpc.core.terrain import RIGS
from offroad_mpc.core.workers import WorkerLost
from offroad_mpc.report.analysis import analysis, as_json_ready, format_text
from offroad_mpc.report.console import progress_bar, reporter, summary_table
from offroad_mpc.report.figures import comparison_figure, horizon_figure, surface_figure, traversability_figure
from offroad_mpc.report.outputs import run_notes, write_optimum, write_sections, write_summary, write_time_series
from offroad_mpc.report.distributions import Parameter, write_campaign_html
from offroad_mpc.report.render import FigureWriter, render_run_figures, route_map_of
from offroad_mpc.report.robustness_figures import crossing_rate_figure, energy_ratio_figure
from offroad_mpc.report.run_report import write_run_report
from offroad_mpc.report.study_html import write_study_html
from offroad_mpc.report.study_report import write_report
from offroad_mpc.robot.compare import compare
from offroad_mpc.robot.identify import identify as run_identification
from offroad_mpc.robot.identify import scenario_toml
from offroad_mpc.robot.logs import (
    LogMapping,
    SensorModel,
    log_from_trajectory,
    read_log,
    write_log,
)
from offroad_mpc.robot.schedules import schedule_from_trajectory
from offroad_mpc.sim.runner import (
    KNOWN_SCHEMES,
    check_scenario,
    run_optimum,
    run_scheme,
    run_schemes_parallel,
    with_optimum_ratios,
)
from offroad_mpc.sim.summary import OPTIMUM
from offroad_mpc.studies.fit import METRICS, case_label, fits_from_rows, horizon_trends, table_5_1
from offroad_mpc.studies.horizon import horizon_study
from offroad_mpc.studies.pid_tuning import OBJECTIVE, search_gains, write_record
from offroad_mpc.studies.schedule_robustness import markdown as robustness_markdown
from offroad_mpc.studies.schedule_robustness import robustness as schedule_robustness
from offroad_mpc.studies.slope_grid import check, slope_grid
from offroad_mpc.studies.slope_grid import markdown as slope_grid_markdown
from offroad_mpc.studies.store import ResultStore
from offroad_mpc.studies import traction
from offroad_mpc.studies.sweep import KNOWN as STUDY_SCHEMES
from offroad_mpc.studies.sweep import NO_WORKER_TIMEOUT_S, AngleRange, StudySpec, SweepAborted
from offroad_mpc.studies.robustness import PRESETS, RobustnessSpec
from offroad_mpc.studies.robustness import aggregate as robustness_aggregate
from offroad_mpc.studies.robustness import campaign as robustness_campaign
from offroad_mpc.studies.robustness import markdown as robustness_table
from offroad_mpc.studies.robustness import outcomes as robustness_outcomes
from offroad_mpc.studies.sweep import sweep as run_sweep


def _choices(name: str, values: Sequence[str]) -> type[Enum]:
    """A closed set of strings as an Enum (the CLI shows and checks the choices)."""
    return Enum(name, {value: value for value in values}, type=str)  # type: ignore[return-value]


SchemeName = _choices("SchemeName", KNOWN_SCHEMES)
SimulatedScheme = _choices("SimulatedScheme", tuple(SCHEMES))
StudyScheme = _choices("StudyScheme", STUDY_SCHEMES)
HorizonScheme = _choices("HorizonScheme", ("mpc_voltage", "economic_mpc"))
RoadIndexing = _choices("RoadIndexing", ("position", "time"))
Rig = _choices("Rig", tuple(RIGS))
Metric = _choices("Metric", METRICS)


def _version(value: bool) -> None:
    if value:
        print(f"offroad-mpc {__version__}")
        raise typer.Exit()


app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    # plain help text: brackets are units ("[s]", "[m]"), not markup
    rich_markup_mode=None,
    pretty_exceptions_enable=False,
    help="Terrain-aware drive control of electric ground robots: simulate, compare, tune.",
)


@app.callback()
def _options(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="print the version and exit")] = False,
) -> None:
    """Terrain-aware drive control of electric ground robots: simulate, compare, tune."""


console = Console(stderr=True)
stdout = Console()
WIDE_WIDTH = 200
"""Width of the wide summary table when the output is not a terminal."""


def _finite(value: Any) -> Any:
    """Option callback: a real number must be finite (``inf`` and ``nan`` are refused)."""
    values = value if isinstance(value, (list, tuple)) else [value]
    for item in values:
        if isinstance(item, float) and not math.isfinite(item):
            raise typer.BadParameter(f"{item!r} is not a finite number")
    return value


def _value(choice: Any) -> Any:
    return choice.value if isinstance(choice, Enum) else choice


def _comma_list(text: str | None, option: str) -> list[str]:
    """The items of an earlier version's comma-separated option (``--schemes a,b``)."""
    if text is None:
        return []
    return [item.strip() for item in text.split(",") if item.strip()]


def _scenario(config: Optional[Path], terrain: Optional[str], duration: Optional[float], road_indexing: Any = None,
              rig: Any = None) -> Scenario:
    """The scenario of ``--config`` with the command's options applied (each checked)."""
    rig, road_indexing = _value(rig), _value(road_indexing)
    if rig is not None and terrain is not None:
        raise InputError(f"--rig {rig} and --terrain {terrain} both name the road; give one of them")
    scenario = Scenario.load(config) if config else Scenario()
    changes: dict[str, Any] = {}
    if rig is not None:
        robot = scenario.robot
        limit = float(RIGS[rig]["duty_cycle"]) * robot.battery_voltage_V
        changes["robot"] = robot.replace(voltage_limit_V=limit)
        changes["terrain"] = TerrainSpec(name=rig)
        schemes = {**scenario.schemes}
        schemes.setdefault("open_loop_voltage", {"voltage_V": limit})
        changes["schemes"] = schemes
    if terrain is not None:
        try:
            spec = TerrainSpec(name=terrain) if not terrain.lower().endswith(".csv") else TerrainSpec(csv=terrain)
            spec.build(None, scenario.robot)  # checked now, before any work
        except InputError as error:
            raise InputError(f"--terrain {terrain}: {error}") from None
        changes["terrain"] = spec
    simulation = scenario.simulation.model_dump()
    if duration is not None:
        simulation["duration_s"] = duration
        if scenario.simulation.window_s is not None and scenario.simulation.window_s > duration:
            simulation["window_s"] = duration
    if road_indexing is not None:
        simulation["road_indexing"] = road_indexing
    changes["simulation"] = simulation
    return scenario.with_changes(**changes)


QUIET = Annotated[bool, typer.Option("--quiet", "-q", help="no progress, no tables")]
CONFIG = Annotated[Optional[Path], typer.Option(help="scenario TOML file")]
WORKERS = Annotated[int, typer.Option(min=1, max=64, help="worker processes")]


@app.command()
def run(
    scheme: Annotated[Optional[list[SchemeName]], typer.Option(  # type: ignore[valid-type]
        "--scheme", "-s", help="scheme to run (repeat the option for several); default: every scheme and the optimum")] = None,
    terrain: Annotated[Optional[str], typer.Option(help="ditch, ramp-30, ramp-47-13, ditch:DOWN,UP, a CSV file, dem:..., gpx:..., iso8608:..., route:iso-c-ditches")] = None,
    config: CONFIG = None,
    duration: Annotated[Optional[float], typer.Option(callback=_finite, help="simulated time [s] (default 14)")] = None,
    output: Annotated[Path, typer.Option(help="directory for summary.json, sections.csv, time series and figures")] = Path("results"),
    road_indexing: Annotated[Optional[RoadIndexing], typer.Option(  # type: ignore[valid-type]
        help="position (physical, default) or time (the slope as a function of time, as the thesis's model)")] = None,
    rig: Annotated[Optional[Rig], typer.Option(  # type: ignore[valid-type]
        help="an experiment of the thesis (its ramp, duty cycle 0.6); not with --terrain")] = None,
    figures: Annotated[bool, typer.Option(help="write the PNG figures")] = True,
    report: Annotated[bool, typer.Option(help="write report.html, the interactive report (open it in a browser)")] = True,
    wide: Annotated[bool, typer.Option("--wide", help="the full summary table (about 190 columns)")] = False,
    workers: Annotated[int, typer.Option(min=1, max=64, help="processes to run schemes in parallel")] = 2,
    quiet: QUIET = False,
) -> None:
    """Run every control scheme on the scenario (default: the thesis ditch) and write the results.

    The files of a run are written together: into a hidden staging directory first, then moved
    into OUTPUT with run_manifest.json (every file, its size and SHA-256) written last.
    """
    started = time.perf_counter()
    check_output_directory(output)
    scenario = _scenario(config, terrain, duration, road_indexing, rig)
    names = list(dict.fromkeys(_value(s) for s in scheme)) if scheme else [*SCHEMES, OPTIMUM]
    simulated = [name for name in names if name != OPTIMUM]
    check_scenario(scenario, simulated)
    road = scenario.build_terrain()
    results = []
    optimum = optimum_summary = None
    with OutputUnit(output, "run") as unit:
        # the optimum is defined on the physical road; the time-indexed road has no position profile
        if OPTIMUM in names and scenario.simulation.road_indexing == "position":
            if not quiet:
                console.print(Text("computing the energy optimum (certified: refined grids, collocation) ..."))
            optimum, optimum_summary = run_optimum(scenario, road)
            write_optimum(optimum, unit.path(f"{OPTIMUM}.csv"))
        with progress_bar(console, "simulating", "schemes", quiet) as progress:
            task = progress.add_task("simulating", total=len(simulated))
            after = FigureWriter(unit.staging) if figures else None
            for result in run_schemes_parallel(scenario, simulated, workers, lambda: progress.advance(task), after):
                results.append(result)
                write_time_series(result.signals, unit.path(f"{result.scheme}.csv"), scenario.simulation.log_interval_s)
        summaries = [r.summary for r in results] + ([optimum_summary] if optimum_summary is not None else [])
        summaries = with_optimum_ratios(summaries, optimum_summary)
        scenario_record = scenario.to_dict(road)
        if rig is not None:
            scenario_record["rig"] = {"name": _value(rig), **{k: v for k, v in RIGS[_value(rig)].items() if k != "segments"}}
        records = [s.to_record() for s in summaries]
        write_summary(scenario_record, records, unit.path("summary.json"))
        write_sections(records, unit.path("sections.csv"))
        route = route_map_of(scenario, road) if report or figures else None
        if report:
            write_run_report(unit.path("report.html"), unit.path("summary.json"), results, road, optimum, route)
        if figures:
            render_run_figures(results, road, scenario, unit.staging, optimum, per_run=False, route=route)
        unit.commit({"schemes": names})
    if not quiet:
        title = f"{road.describe()} - {scenario.simulation.road_indexing}-indexed road, window {scenario.simulation.window:g} s"
        table = summary_table(records, title, wide=wide)
        screen = stdout if not wide or stdout.is_terminal else Console(width=WIDE_WIDTH)
        screen.print(table)
        for note in run_notes(records, scenario.simulation.speed_limit_mps):
            screen.print(Text(note), soft_wrap=True)
        worst = max(s.energy_balance_residual for s in summaries)
        screen.print(Text(f"energy balance residual <= {worst:.1e} (relative); results in {output}/ "
                          f"({time.perf_counter() - started:.1f} s)"), soft_wrap=True)


@app.command("tune-pid")
def tune_pid(
    config: CONFIG = None,
    output: Annotated[Path, typer.Option(help="where to write the tuned-gain record (JSON)")] = Path("results/tuned_pid.json"),
    points_per_decade: Annotated[int, typer.Option(min=1, max=10, help="coarse grid density")] = 1,
    refine_per_decade: Annotated[int, typer.Option(min=1, max=20, help="refinement grid density")] = 4,
    low: Annotated[float, typer.Option(min=1e-9, max=1e9, callback=_finite, help="smallest gain tried")] = 1e-3,
    high: Annotated[float, typer.Option(min=1e-9, max=1e9, callback=_finite, help="largest gain tried")] = 1e4,
    workers: WORKERS = 2,
    quiet: QUIET = False,
) -> None:
    """Reproduce the thesis's log-spaced PID gain search (0.001 .. 10000) with a stated objective."""
    check_output_file(output)
    if high <= low:
        raise InputError(f"--high = {high:g} must exceed --low = {low:g}")
    scenario = _scenario(config, None, None)
    check_scenario(scenario, ["pid_voltage"])
    scenario.build_terrain()
    with progress_bar(console, "gain search", "gains", quiet) as progress:
        task = progress.add_task("search", total=None)
        result = search_gains(
            scenario, points_per_decade=points_per_decade, refine_per_decade=refine_per_decade,
            low=low, high=high, workers=workers, progress=reporter(progress, task),
        )
    write_record(result, scenario, output)
    best = result.best
    stdout.print(Text(
        f"best gains: Kp {best.kp:.4g}, Ki {best.ki:.4g}, Kd {best.kd:.4g} "
        f"(admissible {best.admissible}, IAE {best.iae_rad:.1f} rad, drawn {best.energy_drawn_J:.1f} J, "
        f"voltage variation {best.voltage_variation_V_per_s:.1f} V/s); "
        f"{sum(c.admissible for c in result.evaluated)} of {len(result.evaluated)} candidates admissible"
    ), soft_wrap=True)
    stdout.print(Text(f"objective: {OBJECTIVE}"), soft_wrap=True)
    stdout.print(Text(f"written to {output}"))


def _horizons(repeated: Optional[list[float]], comma: Optional[str]) -> list[float]:
    """Horizons [s] from ``--horizon`` (repeated) and the earlier ``--horizons a,b,c``."""
    values = list(repeated or [])
    if comma is not None and not _comma_list(comma, "--horizons"):
        raise InputError(f"--horizons {comma!r} is empty: give seconds separated by commas")
    for item in _comma_list(comma, "--horizons"):
        try:
            values.append(float(item))
        except ValueError:
            raise InputError(f"--horizons {comma!r} is invalid: give seconds separated by commas") from None
    for value in values:
        if not (math.isfinite(value) and 0 < value <= 60):
            raise InputError(f"--horizon {value:g} is invalid (allowed range (0, 60] s)")
    return values


HORIZON = Annotated[Optional[list[float]], typer.Option(
    "--horizon", help="prediction horizon [s] (repeat the option for several)")]
HORIZONS_OLD = Annotated[Optional[str], typer.Option(hidden=True, help="earlier spelling: horizons [s], comma separated")]


@app.command()
def horizon(
    config: CONFIG = None,
    terrain: Annotated[Optional[str], typer.Option(help="ditch, ditch:DOWN,UP, a CSV ...")] = None,
    output: Annotated[Path, typer.Option(help="directory for horizon.json, horizon.md and horizon.png")] = Path("results"),
    horizon_s: HORIZON = None,
    horizons: HORIZONS_OLD = None,
    workers: WORKERS = 2,
    quiet: QUIET = False,
) -> None:
    """Energy against prediction horizon for MPC-V and the economic MPC (thesis 5.4); default
    horizons 4, 6, 8, 12, 16 and 18 s."""
    check_output_directory(output)
    values = _horizons(horizon_s, horizons) or [4.0, 6.0, 8.0, 12.0, 16.0, 18.0]
    scenario = _scenario(config, terrain, None)
    check_scenario(scenario, ["mpc_voltage", "economic_mpc"])
    road = scenario.build_terrain()
    with progress_bar(console, "horizon study", "runs", quiet) as progress:
        task = progress.add_task("h", total=None)
        rows = horizon_study(scenario, values, workers=workers, progress=reporter(progress, task))
    with OutputUnit(output, "horizon") as unit:
        atomic_write_text(unit.staging / "horizon.json", strict_json({"terrain": road.to_dict(), "rows": rows}) + "\n")
        lines = ["| scheme | horizon [s] | crossed | drawn [J] | drawn to cross [J] | x end [m] |", "|---|---|---|---|---|---|"]
        for r in rows:
            cross = "-" if r["energy_drawn_to_cross_J"] is None else f"{r['energy_drawn_to_cross_J']:.2f}"
            lines.append(f"| {r['scheme']} | {r['horizon_s']:g} | {'yes' if r['crossed'] else 'no'} | {r['energy_drawn_J']:.2f} "
                         f"| {cross} | {r['final_position_m']:.2f} |")
        atomic_write_text(unit.staging / "horizon.md", "\n".join(lines) + "\n")
        horizon_figure(rows, road.name, unit.staging / "horizon.png")
        unit.commit()
    if not quiet:
        stdout.print(Text("\n".join(lines)))
        stdout.print(Text(f"written to {output}/horizon.json, horizon.md, horizon.png"))


@app.command("slope-grid")
def slope_grid_command(
    config: CONFIG = None,
    output: Annotated[Path, typer.Option(help="directory for slope_grid.json and slope_grid.md")] = Path("results"),
    points: Annotated[int, typer.Option(min=2, max=50, help="grid points per angle (downhill -47..0, uphill 0..13)")] = 5,
    workers: WORKERS = 2,
    quiet: QUIET = False,
) -> None:
    """Optimum, economic MPC and PIDs over a grid of ditch angles: where each crosses and what it costs."""
    check_output_directory(output)
    scenario = _scenario(config, None, None)
    check_scenario(scenario, ["economic_mpc", "pid_voltage", "pid_voltage_tuned", OPTIMUM])
    with progress_bar(console, "slope grid", "cells", quiet) as progress:
        task = progress.add_task("g", total=None)
        rows = slope_grid(scenario, np.linspace(-47, 0, points), np.linspace(0, 13, points), workers=workers,
                          progress=reporter(progress, task))
    summary = check(rows)
    with OutputUnit(output, "slope_grid") as unit:
        atomic_write_text(unit.staging / "slope_grid.json", strict_json({"rows": rows, "checks": summary}) + "\n")
        atomic_write_text(unit.staging / "slope_grid.md", slope_grid_markdown(rows) + "\n")
        unit.commit()
    if not quiet:
        stdout.print(Text(slope_grid_markdown(rows)))
        stdout.print(Text(strict_json(summary)))


def _ground_names(table: dict, asked: Optional[list[str]]) -> list[str]:
    """The ``--ground`` options (default: every ground of the table), each checked."""
    names = list(asked) if asked else list(table)
    for name in names:
        if name not in table:
            raise InputError(f"--ground {name!r} is unknown; choose one of {', '.join(table)}")
    return names


@app.command("traction-map")
def traction_map_command(
    config: CONFIG = None,
    ground: Annotated[Optional[list[str]], typer.Option(help="ground type (repeatable); default every built-in one")] = None,
    output: Annotated[Path, typer.Option(help="directory for traction_map.json, .md and .png")] = Path("results"),
    points: Annotated[int, typer.Option(min=2, max=50, help="grid points per angle (downhill -47..0, uphill 0..13)")] = 4,
    workers: WORKERS = 2,
    quiet: QUIET = False,
) -> None:
    """Gradeability (motor stall, adhesion) per ground and which ditches the optimum, the economic MPC
    and the tuned PID cross on each."""
    check_output_directory(output)
    scenario = _scenario(config, None, None)
    table = scenario.ground_table()
    names = _ground_names(table, ground)
    limits = {name: traction.gradeability(scenario.robot, table[name]) for name in names}
    downhills, uphills = traction.grid(points)
    with progress_bar(console, "traction map", "cells", quiet) as progress:
        task = progress.add_task("g", total=None)
        rows = traction.traversability(scenario, names, downhills, uphills, workers=workers,
                                       progress=reporter(progress, task))
    # JSON has no infinity: the rigid ground's adhesion limit is written as null
    finite = {n: {k: (None if isinstance(x, float) and math.isinf(x) else x) for k, x in v.items()} for n, v in limits.items()}
    record = {"gradeability": finite, "rows": rows, "voltage_limit_V": scenario.robot.voltage_limit_V}
    grades = ["| ground | motor (stall) [deg] | adhesion [deg] | limited by |", "|---|---|---|---|"]
    grades += [f"| {n} | {v['motor_deg']:.2f} | {v['adhesion_deg']:.2f} | {v['limited_by']} |" for n, v in limits.items()]
    text = "\n".join(grades) + "\n\n" + traction.map_markdown(rows) + "\n"
    with OutputUnit(output, "traction_map") as unit:
        atomic_write_text(unit.staging / "traction_map.json", strict_json(record) + "\n")
        atomic_write_text(unit.staging / "traction_map.md", text)
        traversability_figure(rows, limits, unit.staging / "traction_map.png")
        unit.commit()
    if not quiet:
        stdout.print(Text(text))


@app.command("ground-table")
def ground_table_command(
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML file (its road; default the thesis ditch)")] = None,
    terrain: Annotated[Optional[str], typer.Option(help="ditch, ditch:DOWN,UP, a CSV ... (its ground is replaced)")] = None,
    ground: Annotated[Optional[list[str]], typer.Option(help="ground type (repeatable); default every built-in one")] = None,
    output: Annotated[Path, typer.Option(help="directory for ground_table.json and ground_table.md")] = Path("results"),
    workers: WORKERS = 2,
    quiet: QUIET = False,
) -> None:
    """The road on each ground type x scheme (open-loop V, tuned PID, MPC-V, economic MPC, optimum):
    crossed, energy drawn to cross, slip energy, peak slip, speed limit respected."""
    check_output_directory(output)
    scenario = _scenario(config, terrain, None)
    names = _ground_names(scenario.ground_table(), ground)
    with progress_bar(console, "ground table", "grounds", quiet) as progress:
        task = progress.add_task("g", total=None)
        rows = traction.ground_runs(scenario, names, workers=workers, progress=reporter(progress, task))
    checks = traction.check(rows)
    with OutputUnit(output, "ground_table") as unit:
        atomic_write_text(unit.staging / "ground_table.json", strict_json({"rows": rows, "checks": checks}) + "\n")
        atomic_write_text(unit.staging / "ground_table.md", traction.markdown(rows) + "\n")
        unit.commit()
    if not quiet:
        stdout.print(Text(traction.markdown(rows)))
        stdout.print(Text(strict_json(checks)))


@app.command()
def schedule(
    from_scheme: Annotated[SimulatedScheme, typer.Option(  # type: ignore[valid-type]
        "--from", help="scheme whose command becomes the schedule")] = "economic_mpc",
    config: CONFIG = None,
    terrain: Annotated[Optional[str], typer.Option(help="ditch, ramp-47-13, ditch:DOWN,UP, a CSV ...")] = None,
    output: Annotated[Path, typer.Option(help="directory for the schedule and the robustness table")] = Path("results"),
    encoder_resolution: Annotated[float, typer.Option(min=1e-6, max=0.1, callback=_finite,
                                                      help="encoder resolution [m per count]")] = 5e-4,
    robustness_check: Annotated[bool, typer.Option("--robustness/--no-robustness", help="replay on varied robots")] = True,
    quiet: QUIET = False,
) -> None:
    """Export a run's command against travelled distance (CSV + JSON) and test it on varied robots."""
    check_output_directory(output)
    source = _value(from_scheme)
    scenario = _scenario(config, terrain, None)
    check_scenario(scenario, [source])
    result = run_scheme(scenario, source)
    made = schedule_from_trajectory(result.trajectory, float(result.trajectory.controller_settings["period_s"]),
                                    scenario.to_dict())
    rows = None
    if robustness_check:
        with progress_bar(console, "robustness", "robots", quiet) as progress:
            task = progress.add_task("r", total=None)
            rows = schedule_robustness(scenario, made, encoder_resolution, progress=reporter(progress, task))
    stem = f"schedule_{source}"
    with OutputUnit(output, stem) as unit:
        made.write(unit.staging, stem)
        if rows is not None:
            atomic_write_text(unit.path(f"{stem}_robustness.json"), strict_json(rows) + "\n")
            atomic_write_text(unit.path(f"{stem}_robustness.md"), robustness_markdown(rows, source) + "\n")
        unit.commit()
    if not quiet:
        stdout.print(Text(f"schedule of {source}: {len(made.distance_m)} rows over {made.distance_m[-1]:.3f} m, "
                          f"command in {made.unit}; written to {output / stem}.csv and .json"), soft_wrap=True)
        if rows is not None:
            stdout.print(Text(robustness_markdown(rows, source)))


@app.command("synthesize-log")
def synthesize_log(
    output: Annotated[Path, typer.Option(help="CSV file to write")] = Path("results/synthetic_log.csv"),
    scheme: Annotated[SimulatedScheme, typer.Option(  # type: ignore[valid-type]
        help="the scheme that drives the simulated robot")] = "pid_voltage_tuned",
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML file: the (perturbed) robot of the log")] = None,
    terrain: Annotated[Optional[str], typer.Option(help="ditch, ramp-47-13, ...")] = None,
    sample_period: Annotated[float, typer.Option(min=1e-4, max=1.0, callback=_finite, help="log sample period [s]")] = 0.01,
    seed: Annotated[int, typer.Option(min=0, max=2**32 - 1, help="noise seed")] = 0,
    bidirectional: Annotated[bool, typer.Option(help="a current sensor that reads negative currents (the X80's does not)")] = False,
) -> None:
    """Write a SYNTHETIC robot log (simulated, with a sensor model) to try compare/identify on."""
    check_output_file(output)
    name = _value(scheme)
    scenario = _scenario(config, terrain, None)
    check_scenario(scenario, [name])
    result = run_scheme(scenario, name)
    sensor = SensorModel(unidirectional_current=not bidirectional, sample_period_s=sample_period)
    log = sensor.measure(log_from_trajectory(result.trajectory, sample_period), seed=seed)
    write_log(log, output, note=f"scheme {name}, robot {scenario.robot.model_dump()}")
    stdout.print(Text(f"synthetic log of {name}: {len(log)} samples written to {output}"))


@app.command()
def identify(
    logs: Annotated[list[Path], typer.Argument(help="one or more CSV logs")],
    mapping: Annotated[Optional[Path], typer.Option(help="TOML [log] table mapping columns and units")] = None,
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML: the known parameters and the road of the logs")] = None,
    terrain: Annotated[Optional[str], typer.Option(help="road the logs were recorded on")] = None,
    output: Annotated[Path, typer.Option(help="directory for identified.toml and identification.json")] = Path("results"),
    quiet: QUIET = False,
) -> None:
    """Estimate R_a, K_a, J_eff, b and f from logs (least squares) and write a scenario file."""
    check_output_directory(output)
    scenario = _scenario(config, terrain, None)
    columns = LogMapping.load(mapping)
    read = [read_log(path, columns, scenario.robot.gear_ratio) for path in logs]
    road = scenario.build_terrain()
    result = run_identification(read, scenario.robot, road)
    with OutputUnit(output, "identify") as unit:
        robot = result.robot(scenario.robot)
        atomic_write_text(unit.staging / "identified.toml", scenario_toml(robot, road, ", ".join(str(p) for p in logs)))
        record = {**result.to_dict(), "logs": [str(p) for p in logs], "synthetic": [log.synthetic for log in read]}
        atomic_write_text(unit.staging / "identification.json", strict_json(record) + "\n")
        unit.commit()
    if not quiet:
        table = Table(title=Text("identified parameters (95 % statistical interval; systematic = filter-window sensitivity)"))
        for column in ("parameter", "estimate", "95 % interval", "systematic"):
            table.add_column(Text(column))
        for name, e in result.estimates.items():
            table.add_row(Text(name), Text(f"{e.value:.5g}"), Text(f"[{e.low:.5g}, {e.high:.5g}]"), Text(f"{e.systematic:.2g}"))
        stdout.print(table)
        stdout.print(Text(f"samples {result.samples}, R^2 {result.r_squared}"))
        for note in result.notes:
            stdout.print(Text(f"- {note}"), soft_wrap=True)
        if any(log.synthetic for log in read):
            stdout.print(Text("note: the log is SYNTHETIC (made by the tool from a simulation), not a measurement"))
        stdout.print(Text(f"scenario with the identified robot: {output / 'identified.toml'} (offroad-mpc run --config ...)"))


@app.command("compare")
def compare_command(
    log_file: Annotated[Path, typer.Argument(help="robot log (CSV)")],
    mapping: Annotated[Optional[Path], typer.Option(help="TOML [log] table mapping columns and units")] = None,
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML: the robot and road of the log")] = None,
    terrain: Annotated[Optional[str], typer.Option(help="road the log was recorded on")] = None,
    output: Annotated[Path, typer.Option(help="directory for comparison.json and comparison_log.png")] = Path("results"),
    quiet: QUIET = False,
) -> None:
    """Replay a log's voltage on the simulated robot and compare (RMSE per signal, energies, overlays)."""
    check_output_directory(output)
    scenario = _scenario(config, terrain, None)
    log = read_log(log_file, LogMapping.load(mapping), scenario.robot.gear_ratio)
    result = compare(log, scenario)
    with OutputUnit(output, "compare") as unit:
        atomic_write_text(unit.staging / "comparison.json", strict_json({**result.to_dict(), "log": str(log_file)}) + "\n")
        title = f"{log_file.name}{' (SYNTHETIC)' if log.synthetic else ''} against the simulation of the same voltage"
        comparison_figure(result, unit.staging / "comparison_log.png", title)
        unit.commit()
    if not quiet:
        stdout.print(Text("RMSE: " + ", ".join(f"{k} {v:.4g}" for k, v in result.rmse.items())), soft_wrap=True)
        stdout.print(Text("energy [J], both motors: " + ", ".join(f"{k} {v:.2f}" for k, v in result.energy.items())),
                     soft_wrap=True)
        if log.synthetic:
            stdout.print(Text("note: the log is SYNTHETIC (made by the tool from a simulation), not a measurement"))
        stdout.print(Text(f"written to {output / 'comparison.json'} and {output / 'comparison_log.png'}"))


def _angle_range(text: str | None, label: str) -> AngleRange | None:
    if text is None:
        return None
    try:
        parts = [float(v) for v in text.split(":")]
        if len(parts) == 2:
            parts.append(1.0)
        start, stop, step = parts
    except ValueError:
        raise InputError(f"--{label} {text!r} is invalid: use START:STOP[:STEP] in degrees") from None
    try:
        return AngleRange(start=start, stop=stop, step=step)
    except ValidationError as error:
        raise InputError(f"--{label} {text!r} is invalid: "
                         f"{input_error_from_validation(error, AngleRange, prefix=label)}") from None


@app.command()
def sweep(
    study: Annotated[Optional[Path], typer.Option(help="study TOML file ([study] table)")] = None,
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML file (robot, simulation)")] = None,
    store: Annotated[Path, typer.Option(help="SQLite results store (resumed if it exists)")] = Path("results/sweep.sqlite"),
    downhill: Annotated[Optional[str], typer.Option(
        help="START:STOP[:STEP] degrees, e.g. -47:0:1 (in the order given)")] = None,
    uphill: Annotated[Optional[str], typer.Option(help="START:STOP[:STEP] degrees, e.g. 0:13:1")] = None,
    scheme: Annotated[Optional[list[StudyScheme]], typer.Option(  # type: ignore[valid-type]
        "--scheme", "-s", help="scheme to sweep (repeat the option for several; optimum allowed)")] = None,
    schemes: Annotated[Optional[str], typer.Option(hidden=True, help="earlier spelling: comma-separated schemes")] = None,
    horizon_s: HORIZON = None,
    horizons: HORIZONS_OLD = None,
    horizon_scheme: Annotated[Optional[list[HorizonScheme]], typer.Option(  # type: ignore[valid-type]
        "--horizon-scheme", help="scheme run at every horizon (repeatable; default mpc_voltage)")] = None,
    horizon_schemes: Annotated[Optional[str], typer.Option(hidden=True, help="earlier spelling, comma separated")] = None,
    workers: Annotated[int, typer.Option(min=1, max=256, help="local worker processes")] = 2,
    scheduler: Annotated[Optional[str], typer.Option(help="Dask distributed scheduler address (host:port)")] = None,
    no_worker_timeout_s: Annotated[float, typer.Option(
        "--no-worker-timeout", min=1.0, max=86400.0,
        help="seconds a Dask cluster may have no worker before the sweep ends (resumable, exit status 1)")
    ] = NO_WORKER_TIMEOUT_S,
    quiet: QUIET = False,
) -> None:
    """Sweep ditch angles x schemes x horizons into a resumable results store."""
    spec = StudySpec.load(study) if study else StudySpec()
    changes: dict[str, Any] = {}
    for label, text in (("downhill", downhill), ("uphill", uphill)):
        value = _angle_range(text, label)
        if value is not None:
            changes[label] = value.model_dump()
    if scheme is not None or schemes is not None:
        changes["schemes"] = [_value(s) for s in scheme or []] + _comma_list(schemes, "--schemes")
    if horizon_scheme is not None or horizon_schemes is not None:
        changes["horizon_schemes"] = [_value(s) for s in horizon_scheme or []] + _comma_list(horizon_schemes, "--horizon-schemes")
    if horizon_s is not None or horizons is not None:
        changes["horizons_s"] = _horizons(horizon_s, horizons)
    if changes:
        try:
            spec = StudySpec(**{**spec.model_dump(), **changes})
        except ValidationError as error:
            raise input_error_from_validation(error, StudySpec, prefix="study") from None
    scenario = _scenario(config, None, None)
    started = time.perf_counter()
    with progress_bar(console, "sweep", "runs", quiet) as progress:
        task = progress.add_task("sweep", total=None)
        counts = run_sweep(spec, scenario, store, workers=workers, scheduler=scheduler, progress=reporter(progress, task),
                           no_worker_timeout_s=no_worker_timeout_s)
    if not quiet:
        lost = f", {counts['lost']} lost (their worker died; run the sweep again to retry them)" if counts["lost"] else ""
        stdout.print(Text(f"{counts['cases']} cases: {counts['already_stored']} already in {store}, {counts['computed']} "
                          f"computed, {counts['failed']} failed{lost} ({time.perf_counter() - started:.1f} s)"),
                     soft_wrap=True)


def _stored_rows(store: Path) -> tuple[list[dict[str, Any]], dict[str, Any] | None]:
    with ResultStore(store, create=False) as results:
        rows, study = results.rows(), results.study()
    if not rows:
        raise InputError(f"--store {store}: the store holds no runs")
    return rows, study


@app.command()
def robustness(
    preset: Annotated[str, typer.Option(help="levels: reference (the targets' case), ranges (sensor range), spreads "
                                             "(parameter spread) or all")] = "reference",
    draws: Annotated[int, typer.Option(min=1, max=100_000, help="seeded draws per level")] = 100,
    seed: Annotated[int, typer.Option(min=0, help="campaign seed")] = 0,
    scheme: Annotated[Optional[list[SimulatedScheme]], typer.Option(  # type: ignore[valid-type]
        "--scheme", "-s", help="scheme to run (repeat the option for several; default economic_mpc, "
                               "pid_voltage_tuned, mpc_voltage)")] = None,
    schemes: Annotated[Optional[str], typer.Option(hidden=True, help="earlier spelling: comma-separated schemes")] = None,
    terrains: Annotated[str, typer.Option(help="comma-separated: ditch, slope_grid, irregular")] = "ditch,slope_grid",
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML file (the nominal robot, simulation)")] = None,
    store: Annotated[Path, typer.Option(help="SQLite results store (resumed if it exists)")] = Path("results/robustness.sqlite"),
    output: Annotated[Path, typer.Option(help="directory for robustness.json, robustness.md and figures")] = Path("results"),
    workers: Annotated[int, typer.Option(min=1, max=256)] = 2,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Monte Carlo campaign in the uncertain world: sensed terrain, drawn robots, noisy sensors."""
    names = list(PRESETS) if preset == "all" else [preset]
    if any(name not in PRESETS for name in names):
        raise InputError(f"--preset = {preset!r} is invalid: choose from {', '.join(PRESETS)} or all")
    levels = list({level.name: level for name in names for level in PRESETS[name]}.values())
    scheme_list = [_value(name) for name in scheme or []] + _comma_list(schemes, "--schemes")
    if scheme is None and schemes is None:
        scheme_list = ["economic_mpc", "pid_voltage_tuned", "mpc_voltage"]
    unknown = [name for name in scheme_list if name not in SCHEMES]
    if unknown or not scheme_list:
        raise InputError(f"--scheme = {', '.join(scheme_list) or repr('')} is invalid: choose from {', '.join(SCHEMES)}")
    try:
        spec = RobustnessSpec(draws=draws, seed=seed, schemes=scheme_list, levels=levels,
                              terrains=[t.strip() for t in terrains.split(",") if t.strip()])
    except ValidationError as error:
        raise input_error_from_validation(error, RobustnessSpec, prefix="robustness") from None
    scenario = _scenario(config, None, None)
    started = time.perf_counter()
    with progress_bar(console, "robustness", "runs", quiet) as progress:
        task = progress.add_task("robustness", total=None)
        counts = robustness_campaign(spec, scenario, store, workers=workers, progress=reporter(progress, task))
    elapsed = time.perf_counter() - started
    with ResultStore(store) as results:
        records = robustness_outcomes(spec, results.rows(), scenario)
    summaries = robustness_aggregate(records)
    output.mkdir(parents=True, exist_ok=True)
    atomic_write_text(output / "robustness.json", strict_json(
        {"spec": spec.model_dump(), "counts": counts, "elapsed_s": elapsed, "summaries": summaries,
         "records": records}) + "\n")
    atomic_write_text(output / "robustness.md", robustness_table(summaries))
    first = levels[0].name
    energy_ratio_figure(records, first, output / "robustness_energy_ratio.png")
    ranges = [(level.name, level.sensor_range_m) for level in levels if level.name.startswith("range ")]
    if ranges:
        crossing_rate_figure(summaries, ranges, "sensor range [m]", output / "robustness_range.png")
    spreads = [(level.name, level.spread_factor) for level in levels if level.name.startswith("spread ")]
    if spreads:
        crossing_rate_figure(summaries, spreads, "parameter spread (x the reference: mass, f +-20 %, others +-5 %)",
                             output / "robustness_spread.png")
    finished = [r for r in records if "crossed" in r and r["eligible"]]
    if finished:
        write_campaign_html(output / "robustness.html", finished, group=("scheme", "level"), intro=(
            "The eligible draws (the true robot's optimum crosses with its converter limits 10 % lower); the energy "
            "ratio is the energy drawn to cross over that robot's optimum."), parameters=[
            Parameter("sensor_range_m", "sensor range", "m"),
            Parameter("spread_factor", "parameter spread", "x the reference")])
    if not quiet:
        stdout.print(robustness_table(summaries))
        stdout.print(f"{counts['runs']} runs: {counts['already_stored']} already in {store}, {counts['computed']} "
                     f"computed, {counts['failed']} failed ({elapsed:.1f} s); written to {output}")


@app.command()
def fit(
    store: Annotated[Path, typer.Option(help="SQLite results store written by sweep")] = Path("results/sweep.sqlite"),
    output: Annotated[Path, typer.Option(help="directory for table_5_1.md/.csv, fits.json and surface PNGs")] = Path("results"),
    metric: Annotated[Metric, typer.Option(  # type: ignore[valid-type]
        help="summary metric to fit (energy_J as the thesis, or energy_drawn_J, ...)")] = "energy_J",
    quiet: QUIET = False,
) -> None:
    """Quintic energy surfaces per scheme and horizon (thesis 5.5, Table 5-1) from a sweep's store."""
    check_output_directory(output)
    metric = _value(metric)
    rows, _ = _stored_rows(store)
    fits, failures = fits_from_rows(rows, metric)
    if not fits:
        raise InputError(f"fit: no (scheme, horizon) group in {store} has more than 21 successful crossings to fit")
    with OutputUnit(output, "fit") as unit:
        markdown, csv = table_5_1(fits)
        atomic_write_text(unit.staging / "table_5_1.md", markdown)
        atomic_write_text(unit.staging / "table_5_1.csv", csv)
        trends = {name: horizon_trends(fits, name) for name in ("mpc_voltage", "economic_mpc")}
        atomic_write_text(unit.staging / "fits.json", strict_json({"metric": metric, "fits": {k: v.to_dict() for k, v in fits.items()},
                                                             "failures": failures, "horizon_trends": trends}) + "\n")
        for label, surface in fits.items():
            members = [r for r in rows if case_label(r) == label]
            surface_figure(surface, members, label, metric, unit.staging / f"surface_{label.replace(' ', '_')}.png")
        unit.commit()
    if not quiet:
        stdout.print(Text(markdown))
        stdout.print(Text(f"written to {output}/table_5_1.md, table_5_1.csv, fits.json and surface_*.png"))


@app.command()
def report(
    store: Annotated[Path, typer.Option(help="SQLite results store written by sweep")] = Path("results/sweep.sqlite"),
    output: Annotated[Path, typer.Option(help="directory for study_report.md, study_report.html and the figures")] = Path("results"),
    metric: Annotated[Metric, typer.Option(help="summary metric")] = "energy_J",  # type: ignore[valid-type]
) -> None:
    """A Markdown and an interactive HTML report of a study: where each controller crosses, energy
    against horizon, surfaces, Table 5-1."""
    check_output_directory(output)
    rows, study = _stored_rows(store)
    with OutputUnit(output, "report") as unit:
        path = write_report(rows, unit.staging, _value(metric), study)
        page = write_study_html(rows, unit.path("study_report.html"), _value(metric))
        unit.commit()
    stdout.print(Text(f"report written to {output / path.name} and {output / page.name}"))


@app.command()
def analyze(
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML file (robot parameters)")] = None,
    json_output: Annotated[bool, typer.Option("--json", help="print JSON instead of text")] = False,
) -> None:
    """Transfer-function matrices (5-1 .. 5-5), the discrete PID (5-6) and structure of the thesis models."""
    scenario = _scenario(config, None, None)
    result = analysis(scenario.robot)
    if json_output:
        print(json.dumps(as_json_ready(result), indent=2))
    else:
        print(format_text(result))


def _one_line(text: str) -> str:
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())


def _fail(message: str, status: int) -> None:
    text = _one_line(message).replace("Value error, ", "")
    console.print(Text("error: ", style="bold red") + Text(text), highlight=False, soft_wrap=True)
    sys.exit(status)


def _terminated(number: int, frame: Any) -> None:
    raise KeyboardInterrupt


TRACEBACK_VARIABLE = "OFFROAD_MPC_TRACEBACK"
"""Set to 1 to see the traceback of an internal error instead of its one-line report."""


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point: bad input exits with status 2 and one line, never a traceback.

    Usage errors (unknown option, a value outside its choices or range) and errors in the values
    (:class:`InputError`) are one line and status 2; a sweep or run stopped by lost workers is one
    line and status 1; Ctrl-C is status 130. An internal error (a bug) is one line and status 1,
    with its traceback when the environment variable ``OFFROAD_MPC_TRACEBACK`` is 1.
    """
    # a terminated command cleans up as an interrupted one does (staging removed, workers stopped)
    previous = signal.signal(signal.SIGTERM, _terminated)
    try:
        _main(argv)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _main(argv: Sequence[str] | None) -> None:
    try:
        status = app(args=list(argv) if argv is not None else None, prog_name="offroad-mpc", standalone_mode=False)
    except InputError as error:
        _fail(str(error), 2)
    except typer.TyperException as error:  # usage errors: unknown option, value outside its choices or range
        context = getattr(error, "ctx", None)
        if type(error).__name__ == "NoArgsIsHelpError" and context is not None:  # a bare command: its help
            print(context.get_help())
            sys.exit(2)
        command = context.command_path if context is not None else "offroad-mpc"
        _fail(f"{error.format_message()} (see {command} --help)", 2)
    except (WorkerLost, SweepAborted) as error:
        _fail(str(error), 1)
    except (KeyboardInterrupt, typer.Abort):
        console.print(Text("interrupted; finished results are kept (a sweep resumes from its store)"))
        sys.exit(130)
    except typer.Exit as error:
        sys.exit(error.exit_code)
    except Exception as error:  # a bug: one line unless asked for the traceback
        if os.environ.get(TRACEBACK_VARIABLE) == "1":
            raise
        _fail(f"internal error {type(error).__name__}: {error} (set {TRACEBACK_VARIABLE}=1 for the traceback)", 1)
    if isinstance(status, int) and status:
        sys.exit(status)


if __name__ == "__main__":
    main()
