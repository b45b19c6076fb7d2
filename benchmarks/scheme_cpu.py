"""CPU time of one scheme's default-ditch run, side by side with another checkout of the tool.

    python benchmarks/scheme_cpu.py [--scheme economic_mpc] [--repeats 7] [--rounds 3]
                                    [--against /path/to/other/.venv/bin/python] [--json FILE]

Each measurement is ``time.process_time`` (CPU time of the process: far less disturbed by other
work on the machine than wall time) of ``run_scheme(Scenario(), scheme)`` in a fresh interpreter,
median of ``--repeats`` after a warm-up run (numba caches, imports). With ``--against`` the same
measurement runs in the other interpreter (e.g. the virtual environment of an older checkout), the
two alternating ``--rounds`` times, and the ratio of the medians is reported: a ratio measured in
one session, which is what a busy machine allows.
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
import json, statistics, sys, time
try:
    from offroad_mpc.sim.runner import run_scheme
    from offroad_mpc.core.scenario import Scenario
except ImportError:  # checkouts before the layered package
    from offroad_mpc.runner import run_scheme
    from offroad_mpc.scenario import Scenario
scheme, repeats = sys.argv[1], int(sys.argv[2])
run_scheme(Scenario(), scheme)
cpu = []
for _ in range(repeats):
    started = time.process_time()
    run_scheme(Scenario(), scheme)
    cpu.append(time.process_time() - started)
print(json.dumps(cpu))
"""


def measure(python: str, scheme: str, repeats: int) -> list[float]:
    done = subprocess.run([python, "-c", INNER, scheme, str(repeats)], check=True, capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scheme", default="economic_mpc")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--against", help="another interpreter with another checkout installed")
    parser.add_argument("--json", type=Path)
    arguments = parser.parse_args()
    sides = {"this": sys.executable}
    if arguments.against:
        sides["against"] = arguments.against
    samples: dict[str, list[float]] = {side: [] for side in sides}
    for round_ in range(arguments.rounds):
        for side, python in sides.items():
            cpu = measure(python, arguments.scheme, arguments.repeats)
            samples[side] += cpu
            print(f"round {round_ + 1} {side}: median {statistics.median(cpu):.3f} s CPU", flush=True)
    report = {side: {"median_cpu_s": statistics.median(cpu), "samples": cpu} for side, cpu in samples.items()}
    if arguments.against:
        report["ratio_this_over_against"] = report["this"]["median_cpu_s"] / report["against"]["median_cpu_s"]
        print(f"{arguments.scheme}: {report['this']['median_cpu_s']:.3f} s CPU against "
              f"{report['against']['median_cpu_s']:.3f} s: {report['ratio_this_over_against']:.2f}x")
    report["scheme"] = arguments.scheme
    report["machine"] = machine()
    finish(report, arguments.json)


if __name__ == "__main__":
    main()
