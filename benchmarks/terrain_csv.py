"""Reading a terrain CSV of 1e4 .. 1e6 rows (issue 14: "1e6 rows in seconds", linear time).

    python benchmarks/terrain_csv.py [--repeats 3] [--json out.json]

Each size is a smooth profile (distance_m, elevation_m, 1 cm spacing) written once; the median of
``repeats`` reads through :meth:`Terrain.from_csv` is reported with the time per row, which stays
flat when the reader is linear.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _machine import finish, machine  # noqa: E402

from offroad_mpc.core.terrain import Terrain  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None)
    arguments = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as directory:
        for count in (10_000, 100_000, 1_000_000):
            distance = np.arange(count) * 0.01
            elevation = 0.05 * np.sin(distance)
            path = Path(directory) / f"profile_{count}.csv"
            np.savetxt(path, np.column_stack([distance, elevation]), delimiter=",", fmt="%.6f",
                       header="distance_m,elevation_m", comments="")
            times = []
            for _ in range(arguments.repeats):
                started = time.perf_counter()
                Terrain.from_csv(path)
                times.append(time.perf_counter() - started)
            median = statistics.median(times)
            rows.append({"rows": count, "median_s": median, "per_row_us": 1e6 * median / count})
            print(f"{count:>9} rows: median {median:.3f} s ({1e6 * median / count:.2f} us per row)")
    finish({"machine": machine(), "rows": rows}, arguments.json)


if __name__ == "__main__":
    main()
