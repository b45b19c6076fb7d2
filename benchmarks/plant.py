"""Plant integrator speed and accuracy against scipy Radau (rtol 1e-8), same experiments, same run.

    python benchmarks/plant.py [--repeats 7] [--json FILE]

Experiments: the thesis ditch at a constant 4.3 V for 14 s (700 control periods of 20 ms; the
reference restarts Radau each period as the fast integrator does), and a reversing, saturating
voltage sequence over 4 s; the ditch again on gravel and on wet asphalt (the slip plant, issue 16:
vehicle and wheel speed apart, same command). Reports the median wall time of ours, the Radau time,
their ratio and the relative difference in electrical input energy; for the slip runs also their
time over the rigid ditch's in the same run, and the first run's time (the propagator cache of the
slip kernel filled on the way).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _machine import finish, machine  # noqa: E402

from offroad_mpc.core.params import RobotParams  # noqa: E402
from offroad_mpc.physics.plant import Plant  # noqa: E402
from offroad_mpc.physics.radau import integrate_fast, integrate_reference  # noqa: E402
from offroad_mpc.core.terrain import Terrain, parse_terrain  # noqa: E402

EXPERIMENTS = {
    "ditch_4.3V_14s": (Terrain.ditch(), lambda k: 4.3, 14.0),
    "reversing_voltage_4s": (
        Terrain.from_segments([(1.0, 0.0), (5.0, 8.0)]),
        lambda k: 6.0 * math.sin(0.37 * k) * (1 if (k // 7) % 2 else -1),
        4.0,
    ),
    "ditch_4.3V_14s_gravel": (parse_terrain("ditch:-47,13:gravel"), lambda k: 4.3, 14.0),
    "ditch_4.3V_14s_asphalt_wet": (parse_terrain("ditch:-47,13:asphalt_wet"), lambda k: 4.3, 14.0),
}
RIGID_BASE = "ditch_4.3V_14s"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--reference-repeats", type=int, default=1)
    parser.add_argument("--json", type=Path)
    arguments = parser.parse_args()
    params = RobotParams()
    report: dict[str, object] = {"machine": machine(), "load_average": os.getloadavg(), "experiments": {}}
    for name, (terrain, voltage, duration) in EXPERIMENTS.items():
        plant = Plant(params, terrain)
        periods = int(round(duration / 0.02))
        integrate_fast(plant, voltage, 0.02, 2)  # compile
        start = time.perf_counter()
        integrate_fast(plant, voltage, 0.02, periods)
        first = time.perf_counter() - start
        ours = []
        for _ in range(arguments.repeats):
            start = time.perf_counter()
            _, fast = integrate_fast(plant, voltage, 0.02, periods)
            ours.append(time.perf_counter() - start)
        reference = []
        for _ in range(arguments.reference_repeats):
            start = time.perf_counter()
            _, exact = integrate_reference(plant, voltage, 0.02, periods)
            reference.append(time.perf_counter() - start)
        row = {
            "ours_median_s": statistics.median(ours),
            "radau_median_s": statistics.median(reference),
            "speedup": statistics.median(reference) / statistics.median(ours),
            "energy_relative_difference": abs(fast[0] - exact[0]) / abs(exact[0]),
            "step_s": plant.step_s,
            "first_run_s": first,
        }
        if plant.slip:
            row["over_rigid_ditch"] = row["ours_median_s"] / report["experiments"][RIGID_BASE]["ours_median_s"]
        report["experiments"][name] = row
        print(
            f"{name:22s} ours {row['ours_median_s'] * 1e3:7.1f} ms (median of {arguments.repeats})  "
            f"Radau {row['radau_median_s']:6.2f} s  speed-up {row['speedup']:6.0f}x  "
            f"energy difference {row['energy_relative_difference']:.1e}"
            + (f"  {row['over_rigid_ditch']:.2f}x the rigid ditch (first run {first * 1e3:.1f} ms)" if plant.slip else "")
        )
    finish(report, arguments.json)


if __name__ == "__main__":
    main()
