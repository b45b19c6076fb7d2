"""Size and build time of the HTML pages: the default run's report.html, a DEM route's, the study
report of a 5376-run store and a 1000-draw campaign page (the last two from SYNTHETIC rows).

    python benchmarks/report_pages.py [--repeats 3] [--json FILE]

The runs are simulated once (the default scenario: every scheme and the optimum; six seconds of
PID-V on dem:jacksboro); each page is then built ``repeats`` times in this process and the median
build time reported with the page's size. Load average printed: on a shared machine the times are
relative.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parents[1] / "tests" / "data"))
from synthetic_study import synthetic_rows  # noqa: E402

from _machine import finish, machine  # noqa: E402
from offroad_mpc.control.controllers.schemes import SCHEMES  # noqa: E402
from offroad_mpc.core.scenario import Scenario  # noqa: E402
from offroad_mpc.report.distributions import Parameter, campaign_page  # noqa: E402
from offroad_mpc.report.render import route_map_of  # noqa: E402
from offroad_mpc.report.run_report import run_report  # noqa: E402
from offroad_mpc.report.study_html import study_page  # noqa: E402
from offroad_mpc.sim.runner import run_optimum, run_schemes, with_optimum_ratios  # noqa: E402


def built(make, repeats: int) -> tuple[float, int]:
    times, size = [], 0
    for _ in range(repeats):
        start = time.perf_counter()
        text = make()
        times.append(time.perf_counter() - start)
        size = len(text.encode("utf-8"))
    return statistics.median(times), size


def run_document(scenario: Scenario, schemes: list[str], optimum: bool):
    road = scenario.build_terrain()
    results = run_schemes(scenario, schemes)
    summaries = [r.summary for r in results]
    plan = None
    if optimum:
        plan, summary = run_optimum(scenario, road)
        summaries = with_optimum_ratios(summaries + [summary], summary)
    document = {"scenario": scenario.to_dict(road), "runs": [s.to_record() for s in summaries]}
    return document, results, road, plan


def campaign_rows(draws: int = 1000) -> list[dict]:
    """Synthetic draws: three schemes, a sensor range and a spread per draw, an invented energy ratio."""
    rng = np.random.default_rng(0)
    rows = []
    for scheme in ("economic_mpc", "pid_voltage_tuned", "mpc_voltage"):
        for _ in range(draws):
            sensor, spread = float(rng.choice([1.0, 2.0, 3.0, 4.0, 6.0])), float(rng.uniform(0.0, 0.2))
            crossed = bool(rng.random() < min(1.0, 0.5 + 0.12 * sensor))
            rows.append({"scheme": scheme, "sensor_range_m": sensor, "spread": spread, "crossed": crossed,
                         "energy_ratio": float(1 + rng.gamma(2.0, 0.05)) if crossed else None})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path)
    arguments = parser.parse_args()
    pages = {}
    document, results, road, plan = run_document(Scenario(), list(SCHEMES), True)
    pages["report.html, default run"] = built(lambda: run_report(document, results, road, plan)[0], arguments.repeats)
    base = Scenario().with_changes(terrain={"name": "dem:jacksboro"})
    dem = base.with_changes(simulation={**base.simulation.model_dump(), "duration_s": 6.0, "window_s": 6.0})
    d_document, d_results, d_road, _ = run_document(dem, ["pid_voltage"], False)
    pages["report.html, dem:jacksboro (PID-V, with the map)"] = built(
        lambda: run_report(d_document, d_results, d_road, route=route_map_of(dem, d_road))[0], arguments.repeats)
    rows = synthetic_rows()
    pages[f"study_report.html, {len(rows)} synthetic runs"] = built(lambda: study_page(rows)[0], arguments.repeats)
    draws = campaign_rows()
    parameters = [Parameter("sensor_range_m", "sensor range", "m"), Parameter("spread", "parameter spread", "–")]
    pages[f"campaign page, {len(draws)} synthetic draws"] = built(lambda: campaign_page(draws, parameters=parameters)[0],
                                                                   arguments.repeats)
    report = {"pages": {name: {"build_median_s": t, "size_MB": size / 1e6} for name, (t, size) in pages.items()},
              "repeats": arguments.repeats, "load_average": os.getloadavg(), "machine": machine()}
    for name, (t, size) in pages.items():
        print(f"{name:<55} {size / 1e6:6.2f} MB  built in {t:.2f} s (median of {arguments.repeats})")
    print(f"load average {', '.join(f'{v:.1f}' for v in os.getloadavg())}")
    finish(report, arguments.json)


if __name__ == "__main__":
    main()
