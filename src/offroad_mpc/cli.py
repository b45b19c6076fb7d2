"""Command line ``offroad-mpc``: every command parses and checks its options, calls the library and
renders what it returns."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer
from pydantic import ValidationError
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from offroad_mpc.control.controllers.schemes import OPTIONAL_SCHEMES, SCHEMES
from offroad_mpc.core.errors import InputError, input_error_from_validation
from offroad_mpc.core.io import atomic_write_text
from offroad_mpc.core.scenario import Scenario, TerrainSpec
from offroad_mpc.core.terrain import RIGS
from offroad_mpc.report.analysis import analysis, as_json_ready, format_text
from offroad_mpc.report.figures import comparison_figure, horizon_figure, surface_figure
from offroad_mpc.report.outputs import (
    SUMMARY_COLUMNS,
    summary_rows,
    write_optimum,
    write_summary,
    write_time_series,
)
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
    run_optimum,
    run_scheme,
    run_schemes_parallel,
    with_optimum_ratios,
)
from offroad_mpc.sim.summary import OPTIMUM
from offroad_mpc.studies.fit import fits_from_rows, horizon_trends, table_5_1
from offroad_mpc.studies.horizon import horizon_study
from offroad_mpc.studies.pid_tuning import OBJECTIVE, search_gains, write_record
from offroad_mpc.studies.schedule_robustness import markdown as robustness_markdown
from offroad_mpc.studies.schedule_robustness import robustness
from offroad_mpc.studies.slope_grid import check, slope_grid
from offroad_mpc.studies.slope_grid import markdown as slope_grid_markdown
from offroad_mpc.studies.store import ResultStore
from offroad_mpc.studies.sweep import AngleRange, StudySpec
from offroad_mpc.studies.robustness import PRESETS, RobustnessSpec
from offroad_mpc.studies.robustness import aggregate as robustness_aggregate
from offroad_mpc.studies.robustness import campaign as robustness_campaign
from offroad_mpc.studies.robustness import markdown as robustness_table
from offroad_mpc.studies.robustness import outcomes as robustness_outcomes
from offroad_mpc.studies.sweep import sweep as run_sweep

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Terrain-aware drive control of electric ground robots: simulate, compare, tune.",
)
console = Console(stderr=True)
# a wide table even when piped: the summary has thirteen columns
stdout = Console(width=None if sys.stdout.isatty() else 180)


def _scenario(config: Optional[Path], terrain: Optional[str], duration: Optional[float], road_indexing: Optional[str],
              rig: Optional[str] = None):
    scenario = Scenario.load(config) if config else Scenario()
    changes = {}
    if rig is not None:
        if rig not in RIGS:
            raise InputError(f"--rig {rig!r} is unknown; choose from {', '.join(RIGS)}")
        robot = scenario.robot
        limit = float(RIGS[rig]["duty_cycle"]) * robot.battery_voltage_V
        changes["robot"] = robot.replace(voltage_limit_V=limit)
        changes["terrain"] = TerrainSpec(name=rig)
        schemes = {**scenario.schemes}
        schemes.setdefault("open_loop_voltage", {"voltage_V": limit})
        changes["schemes"] = schemes
    if terrain is not None:
        changes["terrain"] = TerrainSpec(name=terrain) if not terrain.lower().endswith(".csv") else TerrainSpec(csv=terrain)
    simulation = scenario.simulation.model_dump()
    if duration is not None:
        simulation["duration_s"] = duration
        if scenario.simulation.window_s is not None and scenario.simulation.window_s > duration:
            simulation["window_s"] = duration
    if road_indexing is not None:
        simulation["road_indexing"] = road_indexing
    changes["simulation"] = simulation
    return scenario.with_changes(**changes)


@app.command()
def run(
    scheme: Annotated[Optional[list[str]], typer.Option("--scheme", "-s", help="scheme to run (repeatable); default all")] = None,
    terrain: Annotated[Optional[str], typer.Option(help="ditch, ramp-30, ramp-47-13, ditch:DOWN,UP or a CSV file")] = None,
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML file")] = None,
    duration: Annotated[Optional[float], typer.Option(help="simulated time [s] (default 14)")] = None,
    output: Annotated[Path, typer.Option(help="directory for summary.json, time series and figures")] = Path("results"),
    road_indexing: Annotated[Optional[str], typer.Option(help="position (physical, default) or time (thesis reproduction aid)")] = None,
    rig: Annotated[Optional[str], typer.Option(help="an experiment of the thesis: rig-47-13 or rig-30 (duty 0.6)")] = None,
    figures: Annotated[bool, typer.Option(help="write the PNG figures")] = True,
    report: Annotated[bool, typer.Option(help="write report.html, the interactive report (open it in a browser)")] = True,
    workers: Annotated[int, typer.Option(min=1, max=64, help="processes to run schemes in parallel")] = 2,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress, no table")] = False,
) -> None:
    """Run every control scheme on the scenario (default: the thesis ditch) and write the results."""
    started = time.perf_counter()
    scenario = _scenario(config, terrain, duration, road_indexing, rig)
    known = [*SCHEMES, OPTIMUM, *OPTIONAL_SCHEMES]
    names = list(dict.fromkeys(scheme)) if scheme else [*SCHEMES, OPTIMUM]
    for name in names:
        if name not in known:
            raise InputError(f"--scheme {name!r} is unknown; choose from {', '.join(known)}")
    road = scenario.build_terrain()
    output.mkdir(parents=True, exist_ok=True)
    results = []
    optimum = optimum_summary = None
    # the optimum is defined on the physical road; the time-indexed road has no position profile
    if OPTIMUM in names and scenario.simulation.road_indexing == "position":
        optimum, optimum_summary = run_optimum(scenario, road)
        write_optimum(optimum, output / f"{OPTIMUM}.csv")
    simulated = [name for name in names if name != OPTIMUM]
    with Progress(
        TextColumn("{task.description:<20}"), BarColumn(), TextColumn("{task.completed}/{task.total} schemes"), TimeElapsedColumn(),
        console=console, disable=quiet, transient=True,
    ) as progress:
        task = progress.add_task("simulating", total=len(simulated))
        after = FigureWriter(output) if figures else None
        for result in run_schemes_parallel(scenario, simulated, workers, lambda: progress.advance(task), after):
            results.append(result)
            write_time_series(result.signals, output / f"{result.scheme}.csv", scenario.simulation.log_interval_s)
    summaries = [r.summary for r in results] + ([optimum_summary] if optimum_summary is not None else [])
    summaries = with_optimum_ratios(summaries, optimum_summary)
    scenario_record = scenario.to_dict(road)
    if rig is not None:
        scenario_record["rig"] = {"name": rig, **{k: v for k, v in RIGS[rig].items() if k != "segments"}}
    records = [s.to_record() for s in summaries]
    write_summary(scenario_record, records, output / "summary.json")
    route = route_map_of(scenario, road) if report or figures else None
    if report:
        write_run_report(output / "report.html", output / "summary.json", results, road, optimum, route)
    if figures:
        render_run_figures(results, road, scenario, output, optimum, per_run=False, route=route)
    if not quiet:
        table = Table(title=f"{road.describe()} — {scenario.simulation.road_indexing}-indexed road, window {scenario.simulation.window:g} s")
        for _, label in SUMMARY_COLUMNS:
            if label == "scheme":
                table.add_column(label, justify="left", no_wrap=True, min_width=17)
            else:
                table.add_column(label, justify="left" if label == "MV" else "right")
        for row in summary_rows(records):
            table.add_row(*row)
        stdout.print(table)
        worst = max(s.energy_balance_residual for s in summaries)
        stdout.print(
            f"energy balance residual <= {worst:.1e} (relative); results in {output}/ "
            f"({time.perf_counter() - started:.1f} s)"
        )


@app.command("tune-pid")
def tune_pid(
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML file")] = None,
    output: Annotated[Path, typer.Option(help="where to write the tuned-gain record")] = Path("results/tuned_pid.json"),
    points_per_decade: Annotated[int, typer.Option(min=1, max=10, help="coarse grid density")] = 1,
    refine_per_decade: Annotated[int, typer.Option(min=1, max=20, help="refinement grid density")] = 4,
    low: Annotated[float, typer.Option(min=1e-9, help="smallest gain tried")] = 1e-3,
    high: Annotated[float, typer.Option(min=1e-9, help="largest gain tried")] = 1e4,
    workers: Annotated[int, typer.Option(min=1, max=64, help="worker processes")] = 2,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Reproduce the thesis's log-spaced PID gain search (0.001 .. 10000) with a stated objective."""
    if high <= low:
        raise InputError(f"--high = {high:g} must exceed --low = {low:g}")
    scenario = _scenario(config, None, None, None)
    with Progress(
        TextColumn("gain search"), BarColumn(), TextColumn("{task.completed}/{task.total}"), TimeElapsedColumn(),
        console=console, disable=quiet, transient=True,
    ) as progress:
        task = progress.add_task("search", total=None)

        def report(done: int, total: int) -> None:
            progress.update(task, completed=done, total=total)

        result = search_gains(
            scenario, points_per_decade=points_per_decade, refine_per_decade=refine_per_decade,
            low=low, high=high, workers=workers, progress=report,
        )
    output.parent.mkdir(parents=True, exist_ok=True)
    write_record(result, scenario, output)
    best = result.best
    stdout.print(
        f"best gains: Kp {best.kp:.4g}, Ki {best.ki:.4g}, Kd {best.kd:.4g} "
        f"(admissible {best.admissible}, IAE {best.iae_rad:.1f} rad, drawn {best.energy_drawn_J:.1f} J, "
        f"voltage variation {best.voltage_variation_V_per_s:.1f} V/s); "
        f"{sum(c.admissible for c in result.evaluated)} of {len(result.evaluated)} candidates admissible"
    )
    stdout.print(f"objective: {OBJECTIVE}")
    stdout.print(f"written to {output}")


def _progress_bar(label: str, quiet: bool) -> Progress:
    return Progress(
        TextColumn(label), BarColumn(), TextColumn("{task.completed}/{task.total}"), TimeElapsedColumn(),
        console=console, disable=quiet, transient=True,
    )


@app.command()
def horizon(
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML file")] = None,
    terrain: Annotated[Optional[str], typer.Option(help="ditch, ditch:DOWN,UP, a CSV ...")] = None,
    output: Annotated[Path, typer.Option(help="directory for horizon.json, horizon.md and horizon.png")] = Path("results"),
    horizons: Annotated[str, typer.Option(help="prediction horizons [s], comma separated")] = "4,6,8,12,16,18",
    workers: Annotated[int, typer.Option(min=1, max=64)] = 2,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Energy against prediction horizon for MPC-V and the economic MPC (thesis 5.4)."""
    try:
        values = [float(v) for v in horizons.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"--horizons = {horizons!r} is invalid: give seconds separated by commas") from None
    if not values or any(not (0 < v <= 60) for v in values):
        raise InputError(f"--horizons = {horizons!r} is invalid (allowed range (0, 60] s each)")
    scenario = _scenario(config, terrain, None, None)
    with _progress_bar("horizon study", quiet) as progress:
        task = progress.add_task("h", total=None)
        rows = horizon_study(scenario, values, workers=workers, progress=lambda d, t: progress.update(task, completed=d, total=t))
    output.mkdir(parents=True, exist_ok=True)
    road = scenario.build_terrain()
    atomic_write_text(output / "horizon.json", json.dumps({"terrain": road.to_dict(), "rows": rows}, indent=2) + "\n")
    lines = ["| scheme | horizon [s] | crossed | drawn [J] | drawn to cross [J] | x end [m] |", "|---|---|---|---|---|---|"]
    for r in rows:
        cross = "–" if r["energy_drawn_to_cross_J"] is None else f"{r['energy_drawn_to_cross_J']:.2f}"
        lines.append(f"| {r['scheme']} | {r['horizon_s']:g} | {'yes' if r['crossed'] else 'no'} | {r['energy_drawn_J']:.2f} | {cross} | {r['final_position_m']:.2f} |")
    atomic_write_text(output / "horizon.md", "\n".join(lines) + "\n")
    horizon_figure(rows, road.name, output / "horizon.png")
    if not quiet:
        stdout.print("\n".join(lines))
        stdout.print(f"written to {output}/horizon.json, horizon.md, horizon.png")


@app.command("slope-grid")
def slope_grid_command(
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML file")] = None,
    output: Annotated[Path, typer.Option(help="directory for slope_grid.json and slope_grid.md")] = Path("results"),
    points: Annotated[int, typer.Option(min=2, max=50, help="grid points per angle (downhill -47..0, uphill 0..13)")] = 5,
    workers: Annotated[int, typer.Option(min=1, max=64)] = 2,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Optimum, economic MPC and PIDs over a grid of ditch angles: where each crosses and what it costs."""
    scenario = _scenario(config, None, None, None)
    with _progress_bar("slope grid", quiet) as progress:
        task = progress.add_task("g", total=None)
        rows = slope_grid(scenario, np.linspace(-47, 0, points), np.linspace(0, 13, points), workers=workers,
                          progress=lambda d, t: progress.update(task, completed=d, total=t))
    summary = check(rows)
    output.mkdir(parents=True, exist_ok=True)
    atomic_write_text(output / "slope_grid.json", json.dumps({"rows": rows, "checks": summary}, indent=2) + "\n")
    atomic_write_text(output / "slope_grid.md", slope_grid_markdown(rows) + "\n")
    if not quiet:
        stdout.print(slope_grid_markdown(rows))
        stdout.print(json.dumps(summary, indent=2))


@app.command()
def schedule(
    from_scheme: Annotated[str, typer.Option("--from", help="scheme whose command becomes the schedule")] = "economic_mpc",
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML file")] = None,
    terrain: Annotated[Optional[str], typer.Option(help="ditch, ramp-47-13, ditch:DOWN,UP, a CSV ...")] = None,
    output: Annotated[Path, typer.Option(help="directory for the schedule and the robustness table")] = Path("results"),
    encoder_resolution: Annotated[float, typer.Option(min=1e-6, max=0.1, help="encoder resolution [m per count]")] = 5e-4,
    robustness_check: Annotated[bool, typer.Option("--robustness/--no-robustness", help="replay on varied robots")] = True,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Export a run's command against travelled distance (CSV + JSON) and test it on varied robots."""
    if from_scheme not in SCHEMES:
        raise InputError(f"--from {from_scheme!r} is unknown; choose from {', '.join(SCHEMES)}")
    scenario = _scenario(config, terrain, None, None)
    result = run_scheme(scenario, from_scheme)
    made = schedule_from_trajectory(result.trajectory, float(result.trajectory.controller_settings["period_s"]),
                                    scenario.to_dict())
    output.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = made.write(output, f"schedule_{from_scheme}")
    if not quiet:
        stdout.print(f"schedule of {from_scheme}: {len(made.distance_m)} rows over {made.distance_m[-1]:.3f} m, "
                     f"command in {made.unit}; written to {csv_path} and {json_path}")
    if robustness_check:
        rows = robustness(scenario, made, encoder_resolution)
        atomic_write_text(output / f"schedule_{from_scheme}_robustness.json", json.dumps(rows, indent=2) + "\n")
        table = robustness_markdown(rows, from_scheme)
        atomic_write_text(output / f"schedule_{from_scheme}_robustness.md", table + "\n")
        if not quiet:
            stdout.print(table)


@app.command("synthesize-log")
def synthesize_log(
    output: Annotated[Path, typer.Option(help="CSV file to write")] = Path("results/synthetic_log.csv"),
    scheme: Annotated[str, typer.Option(help="the scheme that drives the simulated robot")] = "pid_voltage_tuned",
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML file: the (perturbed) robot of the log")] = None,
    terrain: Annotated[Optional[str], typer.Option(help="ditch, ramp-47-13, ...")] = None,
    sample_period: Annotated[float, typer.Option(min=1e-4, max=1.0, help="log sample period [s]")] = 0.01,
    seed: Annotated[int, typer.Option(help="noise seed")] = 0,
    bidirectional: Annotated[bool, typer.Option(help="a current sensor that reads negative currents (the X80's does not)")] = False,
) -> None:
    """Write a SYNTHETIC robot log (simulated, with a sensor model) to try compare/identify on."""
    if scheme not in SCHEMES:
        raise InputError(f"--scheme {scheme!r} is unknown; choose from {', '.join(SCHEMES)}")
    scenario = _scenario(config, terrain, None, None)
    result = run_scheme(scenario, scheme)
    sensor = SensorModel(unidirectional_current=not bidirectional, sample_period_s=sample_period)
    log = sensor.measure(log_from_trajectory(result.trajectory, sample_period), seed=seed)
    output.parent.mkdir(parents=True, exist_ok=True)
    write_log(log, output, note=f"scheme {scheme}, robot {scenario.robot.model_dump()}")
    stdout.print(f"synthetic log of {scheme}: {len(log)} samples written to {output}")


@app.command()
def identify(
    logs: Annotated[list[Path], typer.Argument(help="one or more CSV logs")],
    mapping: Annotated[Optional[Path], typer.Option(help="TOML [log] table mapping columns and units")] = None,
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML: the known parameters and the road of the logs")] = None,
    terrain: Annotated[Optional[str], typer.Option(help="road the logs were recorded on")] = None,
    output: Annotated[Path, typer.Option(help="directory for identified.toml and identification.json")] = Path("results"),
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Estimate R_a, K_a, J_eff, b and f from logs (least squares) and write a scenario file."""
    scenario = _scenario(config, terrain, None, None)
    columns = LogMapping.load(mapping)
    read = [read_log(path, columns, scenario.robot.gear_ratio) for path in logs]
    road = scenario.build_terrain()
    result = run_identification(read, scenario.robot, road)
    output.mkdir(parents=True, exist_ok=True)
    robot = result.robot(scenario.robot)
    atomic_write_text(output / "identified.toml", scenario_toml(robot, road, ", ".join(str(p) for p in logs)))
    report = {**result.to_dict(), "logs": [str(p) for p in logs], "synthetic": [log.synthetic for log in read]}
    atomic_write_text(output / "identification.json", json.dumps(report, indent=2) + "\n")
    if not quiet:
        table = Table(title="identified parameters (95 % statistical interval; systematic = filter-window sensitivity)")
        for column in ("parameter", "estimate", "95 % interval", "systematic"):
            table.add_column(column)
        for name, e in result.estimates.items():
            table.add_row(name, f"{e.value:.5g}", f"[{e.low:.5g}, {e.high:.5g}]", f"{e.systematic:.2g}")
        stdout.print(table)
        stdout.print(f"samples {result.samples}, R^2 {result.r_squared}")
        for note in result.notes:
            stdout.print(f"- {note}")
        if any(log.synthetic for log in read):
            stdout.print("note: the log is SYNTHETIC (made by the tool from a simulation), not a measurement")
        stdout.print(f"scenario with the identified robot: {output / 'identified.toml'} (offroad-mpc run --config ...)")


@app.command("compare")
def compare_command(
    log_file: Annotated[Path, typer.Argument(help="robot log (CSV)")],
    mapping: Annotated[Optional[Path], typer.Option(help="TOML [log] table mapping columns and units")] = None,
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML: the robot and road of the log")] = None,
    terrain: Annotated[Optional[str], typer.Option(help="road the log was recorded on")] = None,
    output: Annotated[Path, typer.Option(help="directory for comparison.json and comparison_log.png")] = Path("results"),
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Replay a log's voltage on the simulated robot and compare (RMSE per signal, energies, overlays)."""
    scenario = _scenario(config, terrain, None, None)
    log = read_log(log_file, LogMapping.load(mapping), scenario.robot.gear_ratio)
    result = compare(log, scenario)
    output.mkdir(parents=True, exist_ok=True)
    atomic_write_text(output / "comparison.json", json.dumps({**result.to_dict(), "log": str(log_file)}, indent=2) + "\n")
    title = f"{log_file.name}{' (SYNTHETIC)' if log.synthetic else ''} against the simulation of the same voltage"
    comparison_figure(result, output / "comparison_log.png", title)
    if not quiet:
        stdout.print("RMSE: " + ", ".join(f"{k} {v:.4g}" for k, v in result.rmse.items()))
        stdout.print("energy [J], both motors: " + ", ".join(f"{k} {v:.2f}" for k, v in result.energy.items()))
        if log.synthetic:
            stdout.print("note: the log is SYNTHETIC (made by the tool from a simulation), not a measurement")
        stdout.print(f"written to {output / 'comparison.json'} and {output / 'comparison_log.png'}")


def _angle_range(text: str | None, label: str):
    if text is None:
        return None
    try:
        parts = [float(v) for v in text.split(":")]
        if len(parts) == 2:
            parts.append(1.0)
        start, stop, step = parts
    except ValueError:
        raise InputError(f"--{label} = {text!r} is invalid: use START:STOP[:STEP] in degrees") from None
    try:
        return AngleRange(start=start, stop=stop, step=step)
    except Exception as error:
        raise InputError(f"--{label} = {text!r} is invalid ({error})") from None


@app.command()
def sweep(
    study: Annotated[Optional[Path], typer.Option(help="study TOML file ([study] table)")] = None,
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML file (robot, simulation)")] = None,
    store: Annotated[Path, typer.Option(help="SQLite results store (resumed if it exists)")] = Path("results/sweep.sqlite"),
    downhill: Annotated[Optional[str], typer.Option(help="START:STOP[:STEP] degrees, e.g. -47:0:1")] = None,
    uphill: Annotated[Optional[str], typer.Option(help="START:STOP[:STEP] degrees, e.g. 0:13:1")] = None,
    schemes: Annotated[Optional[str], typer.Option(help="comma-separated schemes (optimum allowed)")] = None,
    horizons: Annotated[Optional[str], typer.Option(help="comma-separated horizons [s]")] = None,
    horizon_schemes: Annotated[Optional[str], typer.Option(
        help="schemes run at every horizon (default mpc_voltage; add economic_mpc for its horizon curve)")] = None,
    workers: Annotated[int, typer.Option(min=1, max=256)] = 2,
    scheduler: Annotated[Optional[str], typer.Option(help="Dask distributed scheduler address")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Sweep ditch angles x schemes x horizons into a resumable results store."""
    spec = StudySpec.load(study) if study else StudySpec()
    changes: dict = {}
    for label, text in (("downhill", downhill), ("uphill", uphill)):
        value = _angle_range(text, label)
        if value is not None:
            changes[label] = value
    if schemes is not None:
        changes["schemes"] = [s.strip() for s in schemes.split(",") if s.strip()]
    if horizon_schemes is not None:
        changes["horizon_schemes"] = [s.strip() for s in horizon_schemes.split(",") if s.strip()]
    if horizons is not None:
        try:
            changes["horizons_s"] = [float(h) for h in horizons.split(",") if h.strip()]
        except ValueError:
            raise InputError(f"--horizons = {horizons!r} is invalid: seconds separated by commas") from None
    if changes:
        try:
            spec = StudySpec(**{**spec.model_dump(), **{k: (v.model_dump() if hasattr(v, "model_dump") else v) for k, v in changes.items()}})
        except ValidationError as error:
            raise input_error_from_validation(error, StudySpec, prefix="study") from None
    scenario = _scenario(config, None, None, None)
    with Progress(TextColumn("sweep"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=console, disable=quiet) as progress:
        task = progress.add_task("sweep", total=None, rate="")
        started = time.perf_counter()

        def report(done: int, total: int) -> None:
            rate = done / max(time.perf_counter() - started, 1e-9)
            progress.update(task, completed=done, total=total, rate=f"{rate:.2f} runs/s")

        counts = run_sweep(spec, scenario, store, workers=workers, scheduler=scheduler, progress=report)
    if not quiet:
        stdout.print(f"{counts['cases']} cases: {counts['already_stored']} already in {store}, {counts['computed']} computed, "
                     f"{counts['failed']} failed ({time.perf_counter() - started:.1f} s)")


@app.command()
def robustness(
    preset: Annotated[str, typer.Option(help="levels: reference (the targets' case), ranges (sensor range), spreads "
                                             "(parameter spread) or all")] = "reference",
    draws: Annotated[int, typer.Option(min=1, max=100_000, help="seeded draws per level")] = 100,
    seed: Annotated[int, typer.Option(min=0, help="campaign seed")] = 0,
    schemes: Annotated[str, typer.Option(help="comma-separated schemes")] = "economic_mpc,pid_voltage_tuned,mpc_voltage",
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
    known = set(SCHEMES)
    scheme_list = [name.strip() for name in schemes.split(",") if name.strip()]
    unknown = [name for name in scheme_list if name not in known]
    if unknown or not scheme_list:
        raise InputError(f"--schemes = {schemes!r} is invalid: choose from {', '.join(SCHEMES)}")
    try:
        spec = RobustnessSpec(draws=draws, seed=seed, schemes=scheme_list, levels=levels,
                              terrains=[t.strip() for t in terrains.split(",") if t.strip()])
    except ValidationError as error:
        raise input_error_from_validation(error, RobustnessSpec, prefix="robustness") from None
    scenario = _scenario(config, None, None, None)
    started = time.perf_counter()
    with Progress(TextColumn("robustness"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=console, disable=quiet) as progress:
        task = progress.add_task("robustness", total=None, rate="")

        def report(done: int, total: int) -> None:
            rate = done / max(time.perf_counter() - started, 1e-9)
            progress.update(task, completed=done, total=total, rate=f"{rate:.2f} runs/s")

        counts = robustness_campaign(spec, scenario, store, workers=workers, progress=report)
    elapsed = time.perf_counter() - started
    with ResultStore(store) as results:
        records = robustness_outcomes(spec, results.rows(), scenario)
    summaries = robustness_aggregate(records)
    output.mkdir(parents=True, exist_ok=True)
    atomic_write_text(output / "robustness.json", json.dumps(
        {"spec": spec.model_dump(), "counts": counts, "elapsed_s": elapsed, "summaries": summaries,
         "records": records}, indent=1, default=str))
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
    metric: Annotated[str, typer.Option(help="summary metric to fit (energy_J as the thesis, or energy_drawn_J, ...)")] = "energy_J",
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Quintic energy surfaces per scheme and horizon (thesis 5.5, Table 5-1) from a sweep's store."""
    if not store.exists():
        raise InputError(f"--store {store}: no such results store; run offroad-mpc sweep first")
    with ResultStore(store) as results:
        rows = results.rows()
    fits, failures = fits_from_rows(rows, metric)
    if not fits:
        raise InputError(f"fit: no (scheme, horizon) group in {store} has more than 21 successful crossings to fit")
    output.mkdir(parents=True, exist_ok=True)
    markdown, csv = table_5_1(fits)
    atomic_write_text(output / "table_5_1.md", markdown)
    atomic_write_text(output / "table_5_1.csv", csv)
    trends = {scheme: horizon_trends(fits, scheme) for scheme in ("mpc_voltage", "economic_mpc")}
    atomic_write_text(output / "fits.json", json.dumps({"metric": metric, "fits": {k: v.to_dict() for k, v in fits.items()},
                                                        "failures": failures, "horizon_trends": trends}, indent=2) + "\n")
    for label, surface in fits.items():
        members = [r for r in rows if (r["scheme"] if r["horizon_s"] is None else f"{r['scheme']} {r['horizon_s']:g} s") == label]
        surface_figure(surface, members, label, metric, output / f"surface_{label.replace(' ', '_')}.png")
    if not quiet:
        stdout.print(markdown)
        stdout.print(f"written to {output}/table_5_1.md, table_5_1.csv, fits.json and surface_*.png")


@app.command()
def report(
    store: Annotated[Path, typer.Option(help="SQLite results store written by sweep")] = Path("results/sweep.sqlite"),
    output: Annotated[Path, typer.Option(help="directory for study_report.md, study_report.html and the figures")] = Path("results"),
    metric: Annotated[str, typer.Option(help="summary metric")] = "energy_J",
) -> None:
    """A Markdown and an interactive HTML report of a study: where each controller crosses, energy
    against horizon, surfaces, Table 5-1."""
    if not store.exists():
        raise InputError(f"--store {store}: no such results store; run offroad-mpc sweep first")
    with ResultStore(store) as results:
        rows = results.rows()
    if not rows:
        raise InputError(f"--store {store}: the store holds no runs")
    path = write_report(rows, output, metric)
    page = write_study_html(rows, output / "study_report.html", metric)
    stdout.print(f"report written to {path} and {page}")


@app.command()
def analyze(
    config: Annotated[Optional[Path], typer.Option(help="scenario TOML file (robot parameters)")] = None,
    json_output: Annotated[bool, typer.Option("--json", help="print JSON instead of text")] = False,
) -> None:
    """Transfer-function matrices (5-1 .. 5-5), the discrete PID (5-6) and structure of the thesis models."""
    scenario = _scenario(config, None, None, None)
    result = analysis(scenario.robot)
    if json_output:
        print(json.dumps(as_json_ready(result), indent=2))
    else:
        print(format_text(result))


def main() -> None:
    """Entry point: bad input exits with status 2 and one line, never a traceback.

    Usage errors (unknown option, extra argument) are reported by the CLI framework itself with
    the usage line and status 2; errors in the values are :class:`InputError`.
    """
    try:
        app()
    except InputError as error:
        console.print(f"[bold red]error:[/] {error}", highlight=False, soft_wrap=True)
        sys.exit(2)
    except KeyboardInterrupt:
        console.print("interrupted")
        sys.exit(130)


if __name__ == "__main__":
    main()
