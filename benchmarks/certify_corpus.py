"""The certified optimum on corpus profiles, one at a time: what each method gives and costs.

    python benchmarks/certify_corpus.py [--cases ID,ID,...|CLASS,...] [--json FILE]

Per case (``offroad_mpc.studies.corpus``; default all 48, those the optimum does not cross are
listed as such): the DP's energy drawn and its grid refinement (dx/2, dv/2), the collocation's
energy, IPOPT's status and iterations, the gap between them, the better tracked plan's energy
drawn to cross and its gap to the DP, whether the optimum is certified, and the CPU time of the
whole certified optimum (DP and its refinement, collocation with its smoothing re-solve, the
tracked plans) and of the collocation alone. Runs one case after the other in this process: the
CPU times are of this process (``time.process_time``), the load average is printed beside them.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _machine import finish, machine  # noqa: E402

from offroad_mpc.sim.optimum import certified_optimum  # noqa: E402
from offroad_mpc.studies.corpus import corpus  # noqa: E402


def chosen(selection: str | None):
    entries = corpus()
    if not selection:
        return entries
    wanted = [w.strip() for w in selection.split(",") if w.strip()]
    picked = [e for e in entries if e.id in wanted or e.terrain_class in wanted]
    unknown = [w for w in wanted if not any(e.id == w or e.terrain_class == w for e in entries)]
    if unknown:
        raise SystemExit(f"--cases: unknown {', '.join(unknown)} (corpus ids or classes)")
    return picked


def certify(entry) -> dict:
    started = time.process_time()
    result = certified_optimum(entry.scenario())
    seconds = time.process_time() - started
    o = result.summary.optimum or {}
    row: dict = {"case": entry.id, "crossed": bool(result.plan.feasible), "cpu_s": seconds,
                 "certified": bool(o.get("certified"))}
    if not result.plan.feasible or result.collocation is None:
        return row
    dp = o["dynamic_programming"]
    tracked = [v["energy_drawn_to_cross_J"] for v in o["tracked"].values() if v.get("energy_drawn_to_cross_J") is not None]
    colloc = result.collocation
    row.update({
        "dp_J": dp["dp_J"], "dx_halved_J": dp["dx_halved_J"], "dv_halved_J": dp["dv_halved_J"],
        "grid_convergence": dp["grid_convergence_relative"],
        "collocation_J": colloc.energy_drawn_J if colloc.success else None, "status": colloc.status,
        "iterations": colloc.iterations, "intervals": colloc.intervals, "collocation_cpu_s": colloc.cpu_time_s,
        "gap": o.get("gap_collocation_dp_relative"),
        "tracked_J": min(tracked) if tracked else None, "tracked_gap": o.get("gap_tracked_dp_relative"),
        "tracked_practicable": all(v["practicable"] for v in o["tracked"].values() if v["crossed"]),
    })
    return row


def line(row: dict) -> str:
    if not row["crossed"]:
        return f"| {row['case']} | no crossing | | | | | | | | | {row['cpu_s']:.1f} |"

    def joules(value):
        return "–" if value is None else f"{value:.4f}"

    def share(value):
        return "–" if value is None else f"{100 * value:.2f} %"

    return (f"| {row['case']} | {joules(row['dp_J'])} | {share(row['grid_convergence'])} | {joules(row['collocation_J'])} | "
            f"{row['status']} ({row['iterations']}) | {share(row['gap'])} | {joules(row['tracked_J'])} | "
            f"{share(row['tracked_gap'])}{'' if row['tracked_practicable'] else ' (limit)'} | "
            f"{'yes' if row['certified'] else 'no'} | {row['collocation_cpu_s']:.1f} | {row['cpu_s']:.1f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", help="corpus ids or classes, comma separated (default: all)")
    parser.add_argument("--json", type=Path)
    arguments = parser.parse_args()
    entries = chosen(arguments.cases)
    report: dict = {"machine": machine(), "rows": []}
    print("| case | DP [J] | DP grid change | collocation [J] | IPOPT (iterations) | gap coll./DP | tracked [J] | "
          "gap tracked/DP | certified | collocation CPU [s] | total CPU [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    started = time.perf_counter()
    for k, entry in enumerate(entries):
        row = certify(entry)
        row["load_average"] = os.getloadavg()[0]
        report["rows"].append(row)
        print(line(row), flush=True)
        elapsed = time.perf_counter() - started
        print(f"  {k + 1}/{len(entries)} in {elapsed:.0f} s, ETA {elapsed / (k + 1) * (len(entries) - k - 1):.0f} s, "
              f"load {row['load_average']:.1f}", file=sys.stderr, flush=True)
    rows = [r for r in report["rows"] if r["crossed"]]
    report["summary"] = {"crossed": len(rows), "certified": sum(r["certified"] for r in rows),
                         "collocation_solved": sum(r.get("collocation_J") is not None for r in rows)}
    print(f"\n{report['summary']['certified']} of {len(rows)} crossings certified; collocation solved "
          f"{report['summary']['collocation_solved']}")
    finish(report, arguments.json)


if __name__ == "__main__":
    main()
