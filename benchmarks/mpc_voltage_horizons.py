"""CPU time of MPC-V runs per prediction horizon, side by side with another checkout of the tool.

    python benchmarks/mpc_voltage_horizons.py [--horizons 4 6 8 12 16 18] [--cells=-47:13,-23:6,-10:12,0:0]
                                              [--repeats 3] [--rounds 2]
                                              [--against /path/to/other/.venv/bin/python] [--json FILE]

MPC-V runs at the study's horizons (``studies.horizon.settings_for_horizon``, as ``offroad-mpc
sweep`` sets them) on a few ditches (``downhill:uphill`` in degrees). Each measurement is
``time.process_time`` of ``run_scheme`` in a fresh interpreter, median of ``--repeats`` after a
warm-up run, with one BLAS thread (as the study's workers run); with ``--against`` the other interpreter measures the same cases, the two alternating
``--rounds`` times. Besides the ratio of the CPU medians per horizon the report gives the largest
relative difference of the runs' summary numbers between the two checkouts (energy, energy drawn,
crossing time, maximum speed, final position) and whether the crossing and stall flags agree: a
faster solver of the same strictly convex QP must leave them unchanged.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _machine import finish, machine  # noqa: E402

INNER = """
import json, sys, time
from threadpoolctl import threadpool_limits
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.sim.runner import run_scheme
from offroad_mpc.studies.horizon import settings_for_horizon
threadpool_limits(limits=1, user_api="blas")  # after the imports: numpy's and scipy's BLAS both loaded
cases, repeats = json.loads(sys.argv[1]), int(sys.argv[2])
out = []
for horizon, down, up in cases:
    base = Scenario.create(terrain={"downhill_deg": down, "uphill_deg": up})
    settings = settings_for_horizon("mpc_voltage", horizon, base.schemes.get("mpc_voltage", {}), 1)
    scenario = base.with_changes(schemes={**base.schemes, "mpc_voltage": settings})
    run_scheme(scenario, "mpc_voltage")  # warm-up (numba caches)
    cpu = []
    for _ in range(repeats):
        started = time.process_time()
        summary = run_scheme(scenario, "mpc_voltage").summary.to_record()
        cpu.append(time.process_time() - started)
    out.append({"case": [horizon, down, up], "cpu": cpu, "summary": {k: summary[k] for k in (
        "crossed", "stalled", "crossing_time_s", "energy_J", "energy_drawn_J", "max_speed_mps", "final_position_m")}})
print(json.dumps(out))
"""

NUMBERS = ("crossing_time_s", "energy_J", "energy_drawn_J", "max_speed_mps", "final_position_m")
FLAGS = ("crossed", "stalled")


def measure(python: str, cases: list[list[float]], repeats: int) -> list[dict]:
    done = subprocess.run([python, "-c", INNER, json.dumps(cases), str(repeats)], check=True, capture_output=True,
                          text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def relative_difference(a: float | None, b: float | None) -> float:
    if a is None or b is None:
        return 0.0 if a is None and b is None else float("inf")
    return abs(a - b) / max(abs(a), abs(b), 1e-300) if a != b else 0.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--horizons", type=float, nargs="+", default=[4.0, 6.0, 8.0, 12.0, 16.0, 18.0])
    parser.add_argument("--cells", default="-47:13,-23:6,-10:12,0:0",
                        help="ditches as downhill:uphill in degrees, comma-separated (write --cells=...)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--against", help="another interpreter with another checkout installed")
    parser.add_argument("--json", type=Path)
    arguments = parser.parse_args()
    cells = [tuple(float(v) for v in cell.split(":")) for cell in arguments.cells.split(",")]
    cases = [[h, down, up] for h in arguments.horizons for down, up in cells]
    sides = {"this": sys.executable}
    if arguments.against:
        sides["against"] = arguments.against
    cpu: dict[str, dict[int, list[float]]] = {side: {i: [] for i in range(len(cases))} for side in sides}
    summaries: dict[str, list[dict]] = {}
    for round_ in range(arguments.rounds):
        for side, python in sides.items():
            for i, result in enumerate(measure(python, cases, arguments.repeats)):
                cpu[side][i] += result["cpu"]
                summaries[side] = summaries.get(side, [None] * len(cases))
                summaries[side][i] = result["summary"]
            print(f"round {round_ + 1} {side} done", flush=True)
    report: dict[str, object] = {"cases": [], "horizons": {}}
    for h in arguments.horizons:
        totals = {side: 0.0 for side in sides}
        for i, (horizon, down, up) in enumerate(cases):
            if horizon != h:
                continue
            row = {"horizon_s": h, "downhill_deg": down, "uphill_deg": up}
            for side in sides:
                row[f"{side}_median_cpu_s"] = statistics.median(cpu[side][i])
                totals[side] += row[f"{side}_median_cpu_s"]
            if arguments.against:
                a, b = summaries["this"][i], summaries["against"][i]
                row["ratio"] = row["this_median_cpu_s"] / row["against_median_cpu_s"]
                row["max_relative_difference"] = max(relative_difference(a[k], b[k]) for k in NUMBERS)
                row["flags_agree"] = all(a[k] == b[k] for k in FLAGS)
            report["cases"].append(row)
            line = f"{h:5.1f} s {down:6.1f}/{up:5.1f} deg: this {row['this_median_cpu_s']:.3f} s"
            if arguments.against:
                line += (f", against {row['against_median_cpu_s']:.3f} s, ratio {row['ratio']:.3f}, "
                         f"max rel. diff {row['max_relative_difference']:.2e}, flags agree {row['flags_agree']}")
            print(line)
        if arguments.against:
            report["horizons"][h] = {"this_cpu_s": totals["this"], "against_cpu_s": totals["against"],
                                     "ratio": totals["this"] / totals["against"]}
            print(f"{h:5.1f} s total: this {totals['this']:.3f} s, against {totals['against']:.3f} s, "
                  f"ratio {totals['this'] / totals['against']:.3f}")
    if arguments.against:
        total_this = sum(v["this_cpu_s"] for v in report["horizons"].values())
        total_against = sum(v["against_cpu_s"] for v in report["horizons"].values())
        worst = max(row["max_relative_difference"] for row in report["cases"])
        report["ratio_this_over_against"] = total_this / total_against
        report["max_relative_difference"] = worst
        report["flags_agree"] = all(row["flags_agree"] for row in report["cases"])
        print(f"all horizons: this {total_this:.3f} s, against {total_against:.3f} s, ratio {total_this / total_against:.3f}; "
              f"max relative difference of the summaries {worst:.2e}, flags agree {report['flags_agree']}")
    report["machine"] = machine()
    finish(report, arguments.json)


if __name__ == "__main__":
    main()
