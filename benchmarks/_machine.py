"""Machine description for benchmark reports, and the common end of every report."""

import json
import os
import platform
from pathlib import Path

import numpy


def machine() -> dict[str, object]:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "system": platform.system(),
    }


def finish(report: dict, json_path: Path | None) -> None:
    """Print the machine line and write ``report`` as JSON when asked."""
    print(f"machine: {report['machine']}")
    if json_path:
        json_path.write_text(json.dumps(report, indent=2) + "\n")
