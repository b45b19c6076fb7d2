"""Cost of the plant's band steps and exact energy quadrature: wall time of whole runs, medians.

    python benchmarks/ledger_step.py [--repeats 7] [--json FILE]

Cases: the default ditch with every quick scheme (its robot's sub-step is the base 0.25 ms), and
the worst robot the random-scenario test found (a 2 kg robot whose tuned PID chatters between the
converter limits, its current crossing the brush band every period: 2.6e-4 ledger residual before
the band steps). Prints each run's median wall time and its ledger residual; compare two versions
by running this script on each (same machine, same load: note ``uptime``).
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

from offroad_mpc.core.params import RobotParams  # noqa: E402
from offroad_mpc.core.scenario import Scenario, SimulationSettings, TerrainSpec  # noqa: E402
from offroad_mpc.sim.runner import run_scheme  # noqa: E402

QUICK = ("open_loop_voltage", "open_loop_current", "pid_voltage", "pid_voltage_tuned", "p_current")
CHATTERING = Scenario(
    robot=RobotParams(mass_kg=2.0, rolling_resistance=0.005, gearbox_efficiency=0.8575843350225376,
                      armature_inductance_H=0.0007142632663060168, armature_resistance_ohm=0.8575843350225376,
                      torque_constant_Nm_per_A=0.019112244266738136),
    terrain=TerrainSpec(downhill_deg=-33.7317042058953, uphill_deg=5.829425653618252),
    simulation=SimulationSettings(duration_s=12.52, speed_limit_mps=2.92215738310281),
)
CASES = {**{f"default_{name}": (Scenario(), name) for name in QUICK},
         "chattering_2kg_pid_voltage_tuned": (CHATTERING, "pid_voltage_tuned")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", type=Path)
    arguments = parser.parse_args()
    report: dict[str, object] = {"machine": machine(), "load_average": os.getloadavg(), "cases": {}}
    for name, (scenario, scheme) in CASES.items():
        result = run_scheme(scenario, scheme)  # compile
        times = []
        for _ in range(arguments.repeats):
            start = time.perf_counter()
            run_scheme(scenario, scheme)
            times.append(time.perf_counter() - start)
        row = {"median_s": statistics.median(times), "residual": result.summary.energy_balance_residual,
               "step_s": result.trajectory.plant.step_s}
        report["cases"][name] = row
        print(f"{name:34s} {row['median_s'] * 1e3:8.1f} ms (median of {arguments.repeats})  "
              f"ledger residual {row['residual']:.1e}", flush=True)
    report["load_average_end"] = os.getloadavg()
    finish(report, arguments.json)


if __name__ == "__main__":
    main()
