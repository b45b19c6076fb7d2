"""Wall time of ``offroad-mpc run`` (the README's main job) from a fresh process.

    python benchmarks/run.py [--repeats 5] [--json FILE]

Times the whole command (interpreter start, imports, every scheme, CSVs, figures) and, in the
same session, the same command without figures, and reports medians.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _machine import finish, machine  # noqa: E402


def timed(arguments: list[str], repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as output:
            start = time.perf_counter()
            subprocess.run([sys.executable, "-m", "offroad_mpc.cli", "run", "-q", "--output", output, *arguments], check=True)
            times.append(time.perf_counter() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", type=Path)
    arguments = parser.parse_args()
    timed([], 1)  # warm the numba cache and the file system
    full = timed([], arguments.repeats)
    bare = timed(["--no-figures"], arguments.repeats)
    report = {
        "run_median_s": statistics.median(full),
        "run_no_figures_median_s": statistics.median(bare),
        "repeats": arguments.repeats,
        "machine": machine(),
    }
    print(f"offroad-mpc run:               median {report['run_median_s']:.2f} s of {arguments.repeats} ({', '.join(f'{t:.2f}' for t in full)})")
    print(f"offroad-mpc run --no-figures:  median {report['run_no_figures_median_s']:.2f} s")
    finish(report, arguments.json)


if __name__ == "__main__":
    main()
