"""Long routes (issue 18): the 1 km route of ``scenarios/route_1km.toml`` (ISO 8608 class C with three
ditches, seeded) with the whole-route optimum, the economic MPC and the supervisory scheme.

    python benchmarks/long_route.py [--length 1000] [--json FILE] [--skip-certify]

Prints, each job in its own process (its peak memory is the process's):

* the economic MPC's time per re-plan on routes of growing length (20 re-plans from the same state
  20 m into each), and the level-road dynamic program over the whole route that its terminal cost
  needed before the cap;
* the whole-route optimum: dynamic-program time, memory of its value functions, energy drawn, and
  its certification (grid refinement, the plan tracked in the full plant);
* the simulation alone (open loop): wall time against simulated time, peak memory;
* the economic MPC alone and the supervisory scheme: energy drawn to cross against the optimum,
  every feature crossed, controller compute time, wall time against simulated time, peak memory;
* the load average before and after (the machine is shared: ratios in one run, not absolutes).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _machine import finish, machine  # noqa: E402

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "route_1km.toml"


def _scenario(length: float):
    from offroad_mpc.core.scenario import Scenario, TerrainSpec

    scenario = Scenario.load(SCENARIO)
    if length != scenario.terrain.length_m:
        simulation = {**scenario.simulation.model_dump(), "duration_s": round(0.9 * length / 5) * 5 or 5.0}
        scenario = scenario.with_changes(terrain=TerrainSpec(route_name="iso-c-ditches", length_m=length, seed=1),
                                         simulation=simulation)
    return scenario


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def job_replan(length: float) -> dict:
    """Re-plans of the economic MPC at the same state 20 m into routes of different length (the
    first, which plans the level road of the terminal cost once, apart)."""
    from offroad_mpc.control.controllers.base import Measurement, Preview
    from offroad_mpc.control.controllers.schemes import build_controller
    from offroad_mpc.control.planning.spatial_dp import Road
    from offroad_mpc.core.terrain import Terrain

    base = _scenario(length)  # a deadline that never binds: every re-plan is one window's program
    scenario = base.with_changes(simulation={**base.simulation.model_dump(), "duration_s": 3600.0})
    terrain = scenario.build_terrain()
    controller = build_controller("economic_mpc", scenario)
    preview = Preview(terrain)
    speed = 1.6
    motor = scenario.robot.motor_speed_rad_s(speed)
    for k in range(21):
        controller.engage()  # a fresh plan at every call: one re-plan each
        x = 20.0 + 0.25 * k
        controller.step(Measurement(time_s=x / speed, position_m=x, motor_speed_rad_s=motor, armature_current_A=0.3,
                                    armature_voltage_V=4.2, ground_speed_mps=speed), preview)
    times = sorted(controller.replan_times[1:])
    level = Terrain.from_segments([(terrain.finish_m, 0.0)], name="level")
    started = time.perf_counter()
    controller.planner.values(Road.of(level, 0.0, terrain.finish_m, controller.planner.dx))
    whole_level_s = time.perf_counter() - started
    return {"length_m": terrain.finish_m, "replans": len(times), "first_replan_ms": controller.replan_times[0] * 1e3,
            "replan_median_ms": times[len(times) // 2] * 1e3, "replan_max_ms": times[-1] * 1e3,
            "terminal_level_road_m": controller.describe()["terminal_level_road_m"],
            "whole_route_level_dp_s": whole_level_s}


def job_optimum(length: float, certify: bool) -> dict:
    from offroad_mpc.control.planning.route_dp import route_crossing
    from offroad_mpc.control.planning.spatial_dp import SpatialPlanner
    from offroad_mpc.sim.optimum import certified_optimum

    scenario = _scenario(length)
    if not certify:
        scenario = scenario.with_changes(schemes={**scenario.schemes, "optimum": {"certify": False}})
    terrain = scenario.build_terrain()
    sim, planning = scenario.simulation, scenario.planning
    planner = SpatialPlanner(scenario.robot, "energy_drawn", sim.speed_limit_mps, planning.dx_m, planning.dv_mps)
    started = time.perf_counter()
    plan, solve = route_crossing(planner, terrain, sim.window)
    dp_s = time.perf_counter() - started
    started = time.perf_counter()
    certified = certified_optimum(scenario, terrain)
    record = certified.summary.optimum
    return {"dp_s": dp_s, "certified_optimum_s": time.perf_counter() - started, "energy_drawn_J": plan.energy_drawn_J,
            "crossing_time_s": plan.crossing_time_s, "time_multiplier": plan.time_multiplier,
            "value_function_MB": solve.peak_values_bytes / 2**20, "windows": len(solve.cuts_m) - 1,
            "dynamic_programming": record.get("dynamic_programming"), "tracked": record.get("tracked"),
            "gap_tracked_dp_relative": record.get("gap_tracked_dp_relative"),
            "sections": certified.summary.sections, "peak_MB": _peak_mb()}


def job_run(length: float, scheme: str) -> dict:
    from offroad_mpc.sim.runner import run_scheme

    scenario = _scenario(length)
    started = time.perf_counter()
    result = run_scheme(scenario, scheme)
    wall = time.perf_counter() - started
    summary = result.summary
    controller = summary.controller
    return {"scheme": scheme, "wall_s": wall, "simulated_s": scenario.simulation.duration_s,
            "real_time_factor": scenario.simulation.duration_s / wall, "crossed": summary.crossed,
            "practicable": summary.practicable, "crossing_time_s": summary.crossing_time_s,
            "energy_drawn_to_cross_J": summary.energy_drawn_to_cross_J, "max_speed_mps": summary.max_speed_mps,
            "compute_s": result.trajectory.compute_s, "log_rows": len(result.trajectory.log),
            "replans": controller.get("replans", controller.get("economic_replans")),
            "switches": controller.get("switches"), "sections": summary.sections, "peak_MB": _peak_mb()}


def _in_process(*arguments: str) -> dict:
    output = subprocess.run([sys.executable, __file__, "--job", *arguments], check=True, capture_output=True, text=True)
    return json.loads(output.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--length", type=float, default=1000.0)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--skip-certify", action="store_true")
    parser.add_argument("--job", nargs="+", help=argparse.SUPPRESS)
    arguments = parser.parse_args()
    if arguments.job:
        kind, *rest = arguments.job
        if kind == "replan":
            print(json.dumps(job_replan(float(rest[0]))))
        elif kind == "optimum":
            print(json.dumps(job_optimum(float(rest[0]), rest[1] == "certify")))
        else:
            print(json.dumps(job_run(float(rest[0]), rest[1])))
        return
    load_before = os.getloadavg()
    length = arguments.length
    replans = [_in_process("replan", str(value)) for value in (50.0, 200.0, length)]
    print("economic MPC re-plan (20 re-plans at 1.6 m/s from 20 m on; window 4.7 m, 5 cm x 0.04 m/s grid):")
    print("  route [m]   replans  first [ms]  median [ms]  max [ms]  terminal level road [m]  whole-route level DP [s]")
    for row in replans:
        print(f"  {row['length_m']:9.0f}   {row['replans']:7d}  {row['first_replan_ms']:10.0f}  {row['replan_median_ms']:11.1f}"
              f"  {row['replan_max_ms']:8.0f}  {row['terminal_level_road_m']:23.1f}  {row['whole_route_level_dp_s']:24.2f}")
    optimum = _in_process("optimum", str(length), "skip" if arguments.skip_certify else "certify")
    print(f"whole-route optimum: DP {optimum['dp_s']:.1f} s ({optimum['windows']} window(s), value functions "
          f"{optimum['value_function_MB']:.1f} MB), energy drawn {optimum['energy_drawn_J']:.2f} J, "
          f"crossing {optimum['crossing_time_s']:.1f} s, lambda {optimum['time_multiplier']:.3g} J/s; "
          f"with certification {optimum['certified_optimum_s']:.1f} s, peak {optimum['peak_MB']:.0f} MB")
    if optimum["dynamic_programming"]:
        dp = optimum["dynamic_programming"]
        print(f"  grid refinement: dx halved {dp.get('dx_halved_J', float('nan')):.2f} J, dv halved "
              f"{dp.get('dv_halved_J', float('nan')):.2f} J (convergence {dp.get('grid_convergence_relative', float('nan')):.2%}); "
              f"tracked in the full plant: gap {optimum['gap_tracked_dp_relative'] or float('nan'):.2%}")
    runs = {scheme: _in_process("run", str(length), scheme) for scheme in ("open_loop_voltage", "economic_mpc", "supervisory")}
    plant = runs.pop("open_loop_voltage")
    print(f"simulation alone (open loop at 4.3 V, per-period log): wall {plant['wall_s']:.1f} s for "
          f"{plant['simulated_s']:.0f} s simulated ({plant['real_time_factor']:.1f}x real time), {plant['log_rows']} log rows, "
          f"peak {plant['peak_MB']:.0f} MB")
    reference = optimum["energy_drawn_J"]
    crossed_by_optimum = {row["section"] for row in optimum["sections"] if row["crossed"] and row["kind"] == "feature"}
    for scheme, run in runs.items():
        crossed = {row["section"] for row in run["sections"] if row["crossed"] and row["kind"] == "feature"}
        ratio = run["energy_drawn_to_cross_J"] / reference if run["energy_drawn_to_cross_J"] else float("nan")
        print(f"{scheme}: crossed {run['crossed']} (practicable {run['practicable']}), drawn to cross "
              f"{run['energy_drawn_to_cross_J'] or float('nan'):.2f} J = {ratio:.4f} x optimum, features crossed "
              f"{len(crossed)}/{len(crossed_by_optimum)} of the optimum's{' (all)' if crossed >= crossed_by_optimum else ' (MISSES SOME)'}, "
              f"controller compute {run['compute_s']:.1f} s, re-plans {run['replans']}, switches {run['switches']}, "
              f"wall {run['wall_s']:.1f} s for {run['simulated_s']:.0f} s simulated ({run['real_time_factor']:.1f}x real time), "
              f"{run['log_rows']} log rows, peak {run['peak_MB']:.0f} MB")
    alone, supervised = runs["economic_mpc"], runs["supervisory"]
    if alone["energy_drawn_to_cross_J"] and supervised["energy_drawn_to_cross_J"]:
        print(f"supervisory against the economic MPC alone: controller compute "
              f"{1 - supervised['compute_s'] / alone['compute_s']:.1%} less, energy drawn "
              f"{supervised['energy_drawn_to_cross_J'] / alone['energy_drawn_to_cross_J'] - 1:+.2%}, "
              f"{supervised['switches']} switches")
    print("per section (energy drawn [J]): section, optimum, economic MPC, supervisory")
    for rows in zip(optimum["sections"], alone["sections"], supervised["sections"]):
        print("  " + f"{rows[0]['section']:<10} {rows[0]['start_m']:7.1f}-{rows[0]['end_m']:7.1f} m  "
              + "  ".join(f"{row['energy_drawn_J']:8.2f}" if row["energy_drawn_J"] is not None else "       -" for row in rows))
    load_after = os.getloadavg()
    print(f"load average before {load_before[0]:.1f}, after {load_after[0]:.1f} (2 cores shared)")
    report = {"length_m": length, "replans": replans, "optimum": optimum, "runs": runs, "plant": plant,
              "load_before": load_before, "load_after": load_after, "machine": machine()}
    finish(report, arguments.json)


if __name__ == "__main__":
    main()
