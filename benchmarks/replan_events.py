"""The economic MPC re-planning on events against re-planning every ``replan_distance_m``: the same
runs with ``lookahead_min_m`` none (the rule before events) and set, on the default ditch, a sample
of the slope grid and (``--length``) the named route.

    python benchmarks/replan_events.py [--lookahead 1.0] [--length 1000] [--json FILE]

Prints per case and rule: crossed, practicable, energy drawn to cross, top speed, re-plans, CPU time
of the run (``time.process_time``: the machine is shared, CPU time is less disturbed than wall time)
and the ratios between the rules. Both rules run in the same process, one after the other.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _machine import finish, machine  # noqa: E402
from long_route import _scenario  # noqa: E402

from offroad_mpc.core.scenario import Scenario, TerrainSpec  # noqa: E402
from offroad_mpc.sim.runner import run_scheme  # noqa: E402

SLOPE_SAMPLE = ((-47.0, 13.0), (-30.0, 10.0), (-15.0, 15.0), (-40.0, 5.0))
"""(downhill, uphill) pairs of the slope grid [deg]."""


def _with_rule(scenario: Scenario, lookahead_m: float | None) -> Scenario:
    settings = {**scenario.schemes.get("economic_mpc", {}), "lookahead_min_m": lookahead_m}
    return scenario.with_changes(schemes={**scenario.schemes, "economic_mpc": settings})


def _run(scenario: Scenario) -> dict:
    started = time.process_time()
    summary = run_scheme(scenario, "economic_mpc").summary
    controller = summary.controller
    return {"cpu_s": time.process_time() - started, "crossed": summary.crossed, "practicable": summary.practicable,
            "drawn_J": summary.energy_drawn_to_cross_J, "max_speed_mps": summary.max_speed_mps,
            "replans": controller["replans"], "lookahead_replans": controller["lookahead_replans"],
            "tube_replans": controller["tube_replans"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--lookahead", type=float, default=1.0)
    parser.add_argument("--length", type=float, default=1000.0, help="route length [m] (0: no route)")
    parser.add_argument("--json", type=Path)
    arguments = parser.parse_args()
    cases = {"default ditch": Scenario()}
    for downhill, uphill in SLOPE_SAMPLE:
        cases[f"ditch {downhill:g}/{uphill:g} deg"] = Scenario().with_changes(
            terrain=TerrainSpec(downhill_deg=downhill, uphill_deg=uphill))
    if arguments.length > 0:
        cases[f"route {arguments.length:g} m"] = _scenario(arguments.length)
    run_scheme(Scenario().with_changes(simulation={"duration_s": 1.0}), "economic_mpc")  # compile, warm caches
    load_before = os.getloadavg()
    rows = {}
    print("case                     rule        crossed  practicable  drawn [J]   top [m/s]  re-plans (look-ahead, tube)  CPU [s]")
    for label, scenario in cases.items():
        every, events = _run(_with_rule(scenario, None)), _run(_with_rule(scenario, arguments.lookahead))
        rows[label] = {"every": every, "events": events}
        for rule, row in (("every 0.25 m", every), ("events", events)):
            print(f"{label:<24} {rule:<12} {row['crossed']!s:<8} {row['practicable']!s:<12} "
                  f"{row['drawn_J'] if row['drawn_J'] is not None else float('nan'):9.3f}  {row['max_speed_mps']:9.3f}  "
                  f"{row['replans']:8d} ({row['lookahead_replans']}, {row['tube_replans']}){'':12} {row['cpu_s']:7.1f}")
        if every["drawn_J"] and events["drawn_J"]:
            print(f"{'':24} events / every: energy drawn {events['drawn_J'] / every['drawn_J']:.5f}, "
                  f"re-plans {events['replans'] / every['replans']:.3f}, CPU {events['cpu_s'] / every['cpu_s']:.3f}")
    load_after = os.getloadavg()
    print(f"load average before {load_before[0]:.1f}, after {load_after[0]:.1f} (2 cores shared)")
    finish({"lookahead_min_m": arguments.lookahead, "cases": rows, "load_before": load_before,
            "load_after": load_after, "machine": machine()}, arguments.json)


if __name__ == "__main__":
    main()
