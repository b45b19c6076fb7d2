"""Monte Carlo robustness campaign: the schemes in the uncertain world, against the true optimum.

A campaign is ``draws`` seeded draws, each a terrain (the default ditch, the 5 x 5 slope grid of
ditches, irregular profiles of the corpus), a true robot (:func:`offroad_mpc.core.uncertainty.draw_robot`
about the nominal one) and the sensors' noise seeds, run at one or more **uncertainty levels**
(sensor range, parameter spread, preview mode, estimation). Draw ``k`` is the same at every level
(common random numbers: a level's robot is the same uniform variates times its spread), so levels
differ only by what they change.

Per draw the references are the perfect-knowledge optimum of the TRUE robot (the spatial dynamic
program, ``certify=False``, on the scenario's planning grid: an optimum of the quasi-static model,
not the collocation-certified one, which takes ten times longer) and the same optimum with the
converter's voltage and current limits ``margin`` (10 %) lower: a draw is **eligible** when that
one still crosses (the optimum crosses with a margin). Both are stored once per (terrain, robot),
shared by the levels that share the robot.

Every run is a row of the study store (:class:`offroad_mpc.studies.store.ResultStore`), written as
it finishes: a campaign killed and re-run computes only what is missing.
"""

from __future__ import annotations

import math
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.scenario import Scenario, TerrainSpec
from offroad_mpc.core.uncertainty import (
    RELATIVE_DRAWS,
    MeasurementSettings,
    ParameterSpread,
    TerrainSensorSettings,
    UncertaintySettings,
    draw_robot,
)
from offroad_mpc.core.workers import WorkerLost, default_workers, resilient_map
from offroad_mpc.sim.runner import run_optimum
from offroad_mpc.sim.uncertain_run import run_uncertain
from offroad_mpc.studies.corpus import CLASSES, crossing_window_s, generate, profile_seed
from offroad_mpc.studies.store import WORKER_LOST, ResultStore, config_hash

OPTIMUM = "optimum"
OPTIMUM_MARGIN = "optimum_margin"
SLOPE_GRID = [(float(d), float(u)) for d in np.linspace(-47.0, 0.0, 5) for u in np.linspace(0.0, 13.0, 5)]
"""The 5 x 5 slope grid of ditches (downhill, uphill) [deg]."""

IRREGULAR_CLASSES = ("ditch", "rough-ditch", "double-dip", "momentum-climb")
"""Corpus classes drawn as the irregular profiles (the ditch-like ones: short enough to run 1000 draws)."""


class Level(BaseModel):
    """One uncertainty level."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)
    name: str = Field("reference", min_length=1, max_length=60)
    preview: Literal["perfect", "sensed"] = "sensed"
    sensor_range_m: float = Field(3.0, gt=0, le=100)
    range_noise_m: float = Field(0.01, ge=0, le=1)
    spread_factor: float = Field(1.0, ge=0, le=4, description="times the reference spread (mass, f +-20 %, others +-5 %)")
    estimation: bool = True
    command_delay_periods: int = Field(0, ge=0, le=100)

    def settings(self) -> UncertaintySettings:
        return UncertaintySettings(
            sensor=TerrainSensorSettings(preview=self.preview, range_m=self.sensor_range_m,
                                         range_noise_m=self.range_noise_m),
            measurement=MeasurementSettings(command_delay_periods=self.command_delay_periods),
            spread=ParameterSpread().scaled(self.spread_factor),
            estimation=self.estimation,
        )


PRESETS: dict[str, list[Level]] = {
    "reference": [Level()],
    "ranges": [Level(name=f"range {r:g} m", sensor_range_m=r) for r in (1.0, 2.0, 3.0, 5.0)]
    + [Level(name="perfect preview", preview="perfect")],
    "spreads": [Level(name=f"spread x{f:g}", spread_factor=f) for f in (0.0, 0.5, 1.0, 2.0)],
}
"""Named sets of levels: the reference case of the targets, the value of preview in metres of
sensing, the parameter spread."""


class RobustnessSpec(BaseModel):
    """What a campaign draws and runs."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    draws: int = Field(100, ge=1, le=100_000)
    seed: int = Field(0, ge=0)
    schemes: list[str] = Field(default_factory=lambda: ["economic_mpc", "pid_voltage_tuned", "mpc_voltage"])
    terrains: list[Literal["ditch", "slope_grid", "irregular"]] = Field(default_factory=lambda: ["ditch", "slope_grid"])
    levels: list[Level] = Field(default_factory=lambda: list(PRESETS["reference"]))
    margin: float = Field(0.1, ge=0, lt=1, description="eligible: the true optimum crosses with limits this much lower")


# ----------------------------------------------------------------------------- draws
def draw_terrain(spec: RobustnessSpec, k: int) -> dict[str, Any]:
    """Draw ``k``'s terrain: a TerrainSpec's data, a label and its duration [s]."""
    rng = np.random.default_rng([spec.seed, k, 1])
    choices: list[tuple[str, Any]] = []
    if "ditch" in spec.terrains:
        choices.append(("ditch", None))
    if "slope_grid" in spec.terrains:
        choices += [("slope_grid", pair) for pair in SLOPE_GRID]
    if "irregular" in spec.terrains:
        choices += [("irregular", name) for name in IRREGULAR_CLASSES]
    kind, value = choices[int(rng.integers(len(choices)))]
    if kind == "ditch":
        return {"terrain": {"name": "ditch"}, "label": "ditch", "duration_s": 14.0}
    if kind == "slope_grid":
        down, up = value
        return {"terrain": {"downhill_deg": down, "uphill_deg": up}, "label": f"ditch({down:g},{up:g})",
                "duration_s": 14.0}
    seed = profile_seed(spec.seed, value, k)
    terrain, _ = generate(value, seed)
    return {"terrain": {"segments": terrain.segments, "label": f"{value}-{k}"}, "label": f"{value}-{k}",
            "duration_s": crossing_window_s(terrain, RobotParams())}


def draw_robot_for(spec: RobustnessSpec, k: int, level: Level, nominal: RobotParams) -> RobotParams:
    """Draw ``k``'s true robot at ``level``'s spread (the same variates at every level)."""
    return draw_robot(nominal, level.settings().spread, np.random.default_rng([spec.seed, k, 2]))


def _robot_changes(robot: RobotParams, nominal: RobotParams) -> dict[str, float]:
    return {field: getattr(robot, field) for field in RELATIVE_DRAWS.values() if getattr(robot, field) != getattr(nominal, field)}


def jobs(spec: RobustnessSpec, scenario: Scenario) -> list[tuple[str, dict[str, Any], dict[str, Any]]]:
    """Every run of the campaign: ``(key, case, payload)``; the optimum rows once per (terrain, robot)."""
    base = scenario.to_data()
    out: dict[str, tuple[str, dict[str, Any], dict[str, Any]]] = {}
    for k in range(spec.draws):
        road = draw_terrain(spec, k)
        for level in spec.levels:
            robot = draw_robot_for(spec, k, level, scenario.robot)
            changes = _robot_changes(robot, scenario.robot)
            common = {"draw": k, "terrain": road["label"], "robot_changes": changes}
            for scheme in [OPTIMUM, OPTIMUM_MARGIN]:
                case = {**common, "scheme": scheme}
                key = config_hash({"robustness": case, "terrain": road, "scenario": base, "margin": spec.margin})
                out.setdefault(key, (key, case, {"scenario": base, "road": road, "margin": spec.margin}))
            for scheme in spec.schemes:
                case = {**common, "scheme": scheme, "level": level.name}
                key = config_hash({"robustness": case, "terrain": road, "scenario": base, "level": level.model_dump(),
                                   "seed": spec.seed})
                out[key] = (key, case, {"scenario": base, "road": road, "level": level.model_dump(),
                                        "noise_seed": int(np.random.SeedSequence([spec.seed, k, 3]).generate_state(1)[0])})
    return list(out.values())


# ----------------------------------------------------------------------------- runs
def _scenario_of(payload: dict[str, Any]) -> Scenario:
    data = dict(payload["scenario"])
    road = payload["road"]
    data["terrain"] = TerrainSpec(**road["terrain"]).model_dump(exclude_none=True)
    data["simulation"] = {**data["simulation"], "duration_s": road["duration_s"], "window_s": road["duration_s"]}
    return Scenario.create(**data)


def run_job(job: tuple[str, dict[str, Any], dict[str, Any]]) -> tuple[str, dict[str, Any], dict[str, Any] | None, str | None, float]:
    """One run; never raises (the error is returned to be stored)."""
    key, case, payload = job
    started = time.perf_counter()
    try:
        scenario = _scenario_of(payload)
        robot = scenario.robot.replace(**case["robot_changes"])
        if case["scheme"] in (OPTIMUM, OPTIMUM_MARGIN):
            if case["scheme"] == OPTIMUM_MARGIN:
                keep = 1.0 - payload["margin"]
                robot = robot.replace(voltage_limit_V=robot.voltage_limit_V * keep,
                                      current_limit_A=robot.current_limit_A * keep)
            schemes = {**scenario.schemes, "optimum": {**scenario.schemes.get("optimum", {}), "certify": False}}
            summary = run_optimum(scenario.with_changes(robot=robot, schemes=schemes))[1]
            record = summary.to_record()
        else:
            level = Level(**payload["level"])
            result = run_uncertain(scenario, case["scheme"], robot, level.settings(), seed=payload["noise_seed"])
            record = result.summary.to_record()
            record["speed_limit_mps"] = scenario.simulation.speed_limit_mps
        return key, case, record, None, time.perf_counter() - started
    except Exception as error:  # stored with the row; the campaign goes on
        return key, case, None, f"{type(error).__name__}: {error}\n{traceback.format_exc(limit=3)}", time.perf_counter() - started


def campaign(spec: RobustnessSpec, scenario: Scenario, store_path: str | Path, workers: int | None = None,
             progress: Callable[[int, int], None] | None = None) -> dict[str, int]:
    """Run the campaign's missing rows into the store; return counts."""
    every = jobs(spec, scenario)
    with ResultStore(store_path) as store:
        done = store.done()
        missing = [job for job in every if job[0] not in done]
        # the optima first: they are shared, and a partial campaign is then usable
        missing.sort(key=lambda job: job[1]["scheme"] not in (OPTIMUM, OPTIMUM_MARGIN))
        if progress:
            progress(0, len(missing))
        failed = 0
        for number, (index, result) in enumerate(resilient_map(run_job, missing, workers or default_workers()), 1):
            if isinstance(result, WorkerLost):  # stored as lost: the next campaign runs it again
                key, case, _ = missing[index]
                store.add(key, case, None, f"WorkerLost: {result}", 0.0, WORKER_LOST)
                failed += 1
            else:
                key, case, record, error, elapsed = result
                store.add(key, case, record, error, elapsed)
                failed += error is not None
            if progress:
                progress(number, len(missing))
    return {"runs": len(every), "already_stored": len(every) - len(missing), "computed": len(missing), "failed": failed}


# ----------------------------------------------------------------------------- results
def outcomes(spec: RobustnessSpec, rows: list[dict[str, Any]], scenario: Scenario) -> list[dict[str, Any]]:
    """One record per (level, scheme, draw) of this campaign with its references and verdicts."""
    by_key = {row["hash"]: row for row in rows}
    table = []
    for key, case, payload in jobs(spec, scenario):
        if case["scheme"] in (OPTIMUM, OPTIMUM_MARGIN) or key not in by_key:
            continue
        row = by_key[key]
        summary = row["summary"]
        references = {}
        for scheme in (OPTIMUM, OPTIMUM_MARGIN):
            ref_case = {"draw": case["draw"], "terrain": case["terrain"], "robot_changes": case["robot_changes"], "scheme": scheme}
            ref_key = config_hash({"robustness": ref_case, "terrain": payload["road"], "scenario": payload["scenario"],
                                   "margin": spec.margin})
            references[scheme] = (by_key.get(ref_key) or {}).get("summary")
        optimum, margin = references[OPTIMUM], references[OPTIMUM_MARGIN]
        record: dict[str, Any] = {"level": case["level"], "scheme": case["scheme"], "draw": case["draw"],
                                  "terrain": case["terrain"], "error": row["error"],
                                  "sensor_range_m": payload["level"]["sensor_range_m"],
                                  "spread_factor": payload["level"]["spread_factor"]}
        record["optimum_crosses"] = bool(optimum and optimum["crossed"])
        record["eligible"] = bool(margin and margin["crossed"])
        if summary is None:
            table.append(record)
            continue
        controller = summary.get("controller") or {}
        cannot = bool(controller.get("cannot_cross"))
        limit = summary.get("speed_limit_mps", scenario.simulation.speed_limit_mps)
        optimum_J = optimum["energy_drawn_to_cross_J"] if record["optimum_crosses"] else None
        drawn = summary["energy_drawn_to_cross_J"]
        record.update({
            "crossed": bool(summary["crossed"]),
            "energy_ratio": drawn / optimum_J if summary["crossed"] and optimum_J and drawn is not None else None,
            "max_speed_over_limit": summary["max_speed_mps"] / limit,
            "exceeds_5pct": summary["max_speed_mps"] > 1.05 * limit,
            "stalled": bool(summary["stalled"]) and not summary["crossed"],
            "stalled_judged_crossable": bool(summary["stalled"]) and not summary["crossed"] and not cannot,
            "cannot_cross": cannot,
            "wrong_cannot_cross": cannot and record["optimum_crosses"],
            "estimated_mass_kg": (controller.get("estimation") or {}).get("mass_kg"),
        })
        table.append(record)
    return table


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def aggregate(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (level, scheme): the campaign's measures (crossing rate over the eligible draws, energy
    ratios over the eligible draws crossed, counts of exceedances, stalls and wrong decisions)."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for record in records:
        groups.setdefault((record["level"], record["scheme"]), []).append(record)
    out = []
    for (level, scheme), items in groups.items():
        done = [r for r in items if "crossed" in r]
        eligible = [r for r in done if r["eligible"]]
        ratios = [r["energy_ratio"] for r in eligible if r["crossed"] and r["energy_ratio"] is not None]
        out.append({
            "level": level,
            "scheme": scheme,
            "draws": len(items),
            "failed_runs": sum(1 for r in items if r.get("error")),
            "eligible": len(eligible),
            "crossing_rate_eligible": (sum(r["crossed"] for r in eligible) / len(eligible)) if eligible else None,
            "crossing_rate_all": (sum(r["crossed"] for r in done) / len(done)) if done else None,
            "energy_ratio_median": _percentile(ratios, 50),
            "energy_ratio_p95": _percentile(ratios, 95),
            "speed_exceedances_5pct": sum(r["exceeds_5pct"] for r in done),
            "max_speed_over_limit": max((r["max_speed_over_limit"] for r in done), default=None),
            "stalls": sum(r["stalled"] for r in done),
            "stalls_judged_crossable": sum(r["stalled_judged_crossable"] for r in done),
            "cannot_cross_decisions": sum(r["cannot_cross"] for r in done),
            "wrong_cannot_cross": sum(r["wrong_cannot_cross"] for r in done),
        })
    return out


TARGETS = {
    "crossing_rate_eligible": (">=", 0.99),
    "energy_ratio_median": ("<=", 1.15),
    "energy_ratio_p95": ("<=", 1.30),
    "speed_exceedances_5pct": ("<=", 0),
    "stalls_judged_crossable": ("<=", 0),
}
"""The economic MPC's targets in the reference case."""


def verdicts(summary: dict[str, Any]) -> dict[str, bool | None]:
    """Which targets a (level, scheme) row meets (None: not measurable, e.g. no eligible draw)."""
    out: dict[str, bool | None] = {}
    for name, (relation, bound) in TARGETS.items():
        value = summary.get(name)
        if value is None or (isinstance(value, float) and math.isnan(value)):
            out[name] = None
        else:
            out[name] = bool(value >= bound) if relation == ">=" else bool(value <= bound)
    return out


def markdown(summaries: list[dict[str, Any]], counts: dict[str, Any] | None = None) -> str:
    """The campaign's tables (one row per level and scheme) and the economic MPC's targets."""
    def cell(value: Any, digits: int = 3) -> str:
        if value is None:
            return "-"
        if isinstance(value, float):
            return f"{value:.{digits}g}"
        return str(value)

    lines = ["| level | scheme | draws | eligible | crossing rate (eligible) | energy ratio median | p95 | "
             "> 5 % over speed limit | max speed / limit | stalls (judged crossable) | cannot-cross (wrong) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in summaries:
        lines.append(
            f"| {s['level']} | {s['scheme']} | {s['draws']} | {s['eligible']} | {cell(s['crossing_rate_eligible'])} | "
            f"{cell(s['energy_ratio_median'])} | {cell(s['energy_ratio_p95'])} | {s['speed_exceedances_5pct']} | "
            f"{cell(s['max_speed_over_limit'])} | {s['stalls']} ({s['stalls_judged_crossable']}) | "
            f"{s['cannot_cross_decisions']} ({s['wrong_cannot_cross']}) |")
    economic = [s for s in summaries if s["scheme"] == "economic_mpc"]
    if economic:
        lines += ["", "| level | " + " | ".join(TARGETS) + " |", "|---|" + "---|" * len(TARGETS)]
        for s in economic:
            marks = verdicts(s)
            lines.append(f"| {s['level']} | " + " | ".join(
                "-" if marks[name] is None else ("met" if marks[name] else "NOT met") for name in TARGETS) + " |")
    return "\n".join(lines) + "\n"
