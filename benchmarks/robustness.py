"""Cost of the uncertain world: the economic MPC's 14 s crossing of the default ditch as today
(perfect world) and with online estimation and the map built while moving; and the per-draw cost of
the robustness campaign's runs.

    python benchmarks/robustness.py [--repeats 3] [--json FILE]

Both crossings run in the same process, alternately, after a warm-up (numba compiled, caches
filled), and the medians are compared: under a shared load the ratio is what is meaningful, the
load average is printed with it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _machine import finish, machine  # noqa: E402

from offroad_mpc.core.scenario import Scenario  # noqa: E402
from offroad_mpc.core.uncertainty import UncertaintySettings  # noqa: E402
from offroad_mpc.sim.runner import run_optimum, run_scheme  # noqa: E402
from offroad_mpc.sim.uncertain_run import run_uncertain  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path)
    arguments = parser.parse_args()
    scenario = Scenario()
    heavy = scenario.robot.replace(mass_kg=1.2 * scenario.robot.mass_kg)
    settings = UncertaintySettings()
    optimum_scenario = scenario.with_changes(robot=heavy, schemes={"optimum": {"certify": False}})

    def today() -> float:
        start = time.perf_counter()
        run_scheme(scenario, "economic_mpc")
        return time.perf_counter() - start

    def uncertain(scheme: str = "economic_mpc") -> float:
        start = time.perf_counter()
        run_uncertain(scenario, scheme, heavy, settings, seed=1)
        return time.perf_counter() - start

    def optimum() -> float:
        start = time.perf_counter()
        run_optimum(optimum_scenario)
        return time.perf_counter() - start

    for warm in (today, uncertain, optimum):
        warm()
    uncertain("pid_voltage_tuned")
    uncertain("mpc_voltage")
    times: dict[str, list[float]] = {"today": [], "uncertain": [], "optimum": [], "pid": [], "mpc_voltage": []}
    for _ in range(arguments.repeats):
        times["today"].append(today())
        times["uncertain"].append(uncertain())
        times["optimum"].append(optimum())
        times["pid"].append(uncertain("pid_voltage_tuned"))
        times["mpc_voltage"].append(uncertain("mpc_voltage"))
    medians = {name: statistics.median(values) for name, values in times.items()}
    per_draw = medians["uncertain"] + medians["pid"] + medians["mpc_voltage"] + 2 * medians["optimum"]
    report = {
        "economic_mpc_today_median_s": medians["today"],
        "economic_mpc_estimation_and_map_median_s": medians["uncertain"],
        "ratio": medians["uncertain"] / medians["today"],
        "pid_voltage_tuned_uncertain_median_s": medians["pid"],
        "mpc_voltage_uncertain_median_s": medians["mpc_voltage"],
        "true_optimum_dp_median_s": medians["optimum"],
        "campaign_draw_three_schemes_s": per_draw,
        "campaign_1000_draws_2_workers_min": 1000 * per_draw / 2 / 60,
        "repeats": arguments.repeats,
        "load_average": os.getloadavg(),
        "machine": machine(),
    }
    print(f"economic MPC, 14 s crossing, today:                median {medians['today']:.2f} s")
    print(f"economic MPC with estimation and the map (m +20 %): median {medians['uncertain']:.2f} s "
          f"({report['ratio']:.2f}x)")
    print(f"tuned PID / MPC-V in the uncertain world:          {medians['pid']:.2f} s / {medians['mpc_voltage']:.2f} s")
    print(f"true-robot DP optimum (certify=False):             {medians['optimum']:.2f} s (two per draw)")
    print(f"one draw, three schemes and both optima: {per_draw:.1f} s -> 1000 draws on 2 workers "
          f"{report['campaign_1000_draws_2_workers_min']:.0f} min (load average {report['load_average'][0]:.1f})")
    finish(report, arguments.json)


if __name__ == "__main__":
    main()
