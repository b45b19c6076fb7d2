"""Convergence of the certified optimum: the DP under independent refinement of every grid step,
the collocation under mesh refinement and smoothing, the tracked plans; the 5 x 5 slope grid.

    python benchmarks/optimum_convergence.py [--json FILE] [--grid]

Prints Markdown tables (docs/optimum.md quotes them) and the wall time of the certified optimum
of the default ditch (median of 3, after a warm-up that compiles the kernels).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _machine import finish, machine  # noqa: E402

from offroad_mpc.control.planning.collocation import collocate  # noqa: E402
from offroad_mpc.control.planning.spatial_dp import optimal_crossing  # noqa: E402
from offroad_mpc.core.params import RobotParams  # noqa: E402
from offroad_mpc.core.scenario import Scenario, TerrainSpec  # noqa: E402
from offroad_mpc.core.terrain import Terrain  # noqa: E402
from offroad_mpc.sim.runner import run_optimum  # noqa: E402

BASE = dict(dx_m=0.02, dv_mps=0.02, controls=12, refinements=12)


def dp(params, terrain, **changes):
    settings = {**BASE, **changes}
    started = time.perf_counter()
    result = optimal_crossing(params, terrain, 14.0, "energy_drawn", 3.0, **settings)
    return result, time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--grid", action="store_true", help="also the 5 x 5 slope grid")
    arguments = parser.parse_args()
    params, ditch = RobotParams(), Terrain.ditch()
    report: dict = {"machine": machine()}
    dp(params, ditch)  # compile
    print("## DP on the default ditch, each step refined on its own (others at dx 0.02 m, dv 0.02 m/s, 12 controls, 12 refinements)\n")
    print("| refined | value | energy drawn to cross [J] | change vs base | time [s] |\n|---|---|---|---|---|")
    base, _ = dp(params, ditch)
    rows = []
    for key, values in (("dx_m", (0.04, 0.02, 0.01, 0.005, 0.0025)), ("dv_mps", (0.04, 0.02, 0.01, 0.005, 0.0025)),
                        ("controls", (4, 8, 12, 24, 48)), ("refinements", (0, 6, 12, 24))):
        for value in values:
            result, seconds = dp(params, ditch, **{key: value})
            change = result.energy_drawn_J / base.energy_drawn_J - 1
            rows.append({"refined": key, "value": value, "energy_drawn_J": result.energy_drawn_J, "seconds": seconds})
            print(f"| {key} | {value:g} | {result.energy_drawn_J:.4f} | {change:+.2%} | {seconds:.2f} |")
    report["dp_refinement"] = rows
    # the position step at a fine speed step: the interpolation in kinetic energy loses a little at
    # every step, so at dv 0.02 m/s a finer dx accumulates more of it; with dv fine, dx converges
    print("\n## DP on the default ditch, position step refined at dv 0.005 m/s\n")
    print("| dx [m] | energy drawn to cross [J] | time [s] |\n|---|---|---|")
    fine = []
    for value in (0.04, 0.02, 0.01, 0.005):
        result, seconds = dp(params, ditch, dx_m=value, dv_mps=0.005)
        fine.append({"dx_m": value, "dv_mps": 0.005, "energy_drawn_J": result.energy_drawn_J, "seconds": seconds})
        print(f"| {value:g} | {result.energy_drawn_J:.4f} | {seconds:.2f} |")
    report["dp_dx_at_fine_dv"] = fine
    print("\n## Collocation of the full model (from the base DP plan)\n")
    print("| mesh factor (DP intervals split) | intervals | energy drawn [J] | smoothing / 10 change | time [s] |\n|---|---|---|---|---|")
    rows = []
    for factor in (1, 2, 4, 8):
        result = collocate(params, ditch, base, 14.0, 3.0, mesh_factor=factor, refinements=1)
        levels = [level["energy_drawn_J"] for level in result.refined]
        change = levels[-1] / levels[0] - 1 if len(levels) > 1 else float("nan")
        rows.append({"mesh_factor": factor, "intervals": result.intervals, "energy_drawn_J": result.energy_drawn_J,
                     "success": result.success, "smoothing": levels, "seconds": result.solve_time_s})
        print(f"| {factor} | {result.intervals} | {result.energy_drawn_J:.4f}{'' if result.success else ' (not converged)'} | "
              f"{change:+.1e} | {result.solve_time_s:.2f} |")
    report["collocation_refinement"] = rows
    times = []
    for _ in range(3):
        started = time.perf_counter()
        _, certified = run_optimum(Scenario())
        times.append(time.perf_counter() - started)
    report["certified_default_s"] = statistics.median(times)
    o = certified.optimum
    print(f"\ncertified optimum of the default ditch: {certified.energy_drawn_to_cross_J:.4f} J drawn in "
          f"{certified.crossing_time_s:.2f} s; DP {o['dynamic_programming']['dp_J']:.4f} J, gap {o['gap_collocation_dp_relative']:.2%}, "
          f"tracked {o['tracked']['collocation_plan']['energy_drawn_to_cross_J']:.4f} J; median wall time {report['certified_default_s']:.2f} s")
    if arguments.grid:
        print("\n## The 5 x 5 slope grid\n")
        print("| down [deg] | up [deg] | DP [J] | dx/2 | dv/2 | collocation [J] | gap | tracked [J] | certified | time [s] |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        rows = []
        for d in np.linspace(-47, 0, 5):
            for u in np.linspace(0, 13, 5):
                started = time.perf_counter()
                _, s = run_optimum(Scenario().with_changes(terrain=TerrainSpec(downhill_deg=float(d), uphill_deg=float(u))))
                seconds = time.perf_counter() - started
                o = s.optimum or {}
                if not s.crossed:
                    print(f"| {d:g} | {u:g} | – | – | – | – | – | – | no crossing | {seconds:.1f} |")
                    rows.append({"downhill_deg": d, "uphill_deg": u, "crossed": False})
                    continue
                dpj = o["dynamic_programming"]
                tracked = min(v["energy_drawn_to_cross_J"] for v in o["tracked"].values() if v["energy_drawn_to_cross_J"])
                rows.append({"downhill_deg": d, "uphill_deg": u, "crossed": True, "optimum": o, "seconds": seconds})
                print(f"| {d:g} | {u:g} | {dpj['dp_J']:.4f} | {dpj['dx_halved_J']:.4f} | {dpj['dv_halved_J']:.4f} | "
                      f"{o['collocation']['energy_drawn_J']:.4f} | {o['gap_collocation_dp_relative']:.2%} | {tracked:.4f} | "
                      f"{'yes' if o['certified'] else 'no'} | {seconds:.1f} |")
        report["grid"] = rows
    finish(report, arguments.json)


if __name__ == "__main__":
    main()
