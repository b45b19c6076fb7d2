"""Figures of the robustness campaign: energy-ratio distributions, crossing rate against sensor
range and against parameter spread."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from offroad_mpc.report.palette import look  # noqa: E402


def energy_ratio_figure(records: Sequence[dict[str, Any]], level: str, path: Path) -> Path:
    """Box plots of the energy drawn to cross over the true robot's optimum, per scheme (eligible
    draws crossed at ``level``), log scale."""
    schemes = sorted({r["scheme"] for r in records if r["level"] == level})
    data = [[r["energy_ratio"] for r in records if r["level"] == level and r["scheme"] == s and r.get("eligible")
             and r.get("crossed") and r.get("energy_ratio") is not None] for s in schemes]
    figure, axis = plt.subplots(figsize=(7, 4))
    kept = [(s, d) for s, d in zip(schemes, data) if d]
    if kept:
        boxes = axis.boxplot([d for _, d in kept], tick_labels=[f"{s}\n(n = {len(d)})" for s, d in kept], whis=(5, 95),
                             patch_artist=True)
        for patch, (scheme, _) in zip(boxes["boxes"], kept):
            patch.set_facecolor(look(scheme).colour)
            patch.set_alpha(0.6)
        axis.set_yscale("log")
    for value, style in ((1.15, "--"), (1.3, ":")):
        axis.axhline(value, color="k", linestyle=style, linewidth=0.8)
    axis.set_ylabel("energy drawn to cross / true-robot optimum")
    axis.set_title(f"{level}: whiskers 5-95 %, lines 1.15 and 1.3")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def crossing_rate_figure(summaries: Sequence[dict[str, Any]], levels: Sequence[tuple[str, float]], xlabel: str,
                         path: Path) -> Path:
    """Crossing rate over the eligible draws against a level's value (``levels``: name and x)."""
    figure, axis = plt.subplots(figsize=(6, 4))
    x_of = dict(levels)
    for scheme in sorted({s["scheme"] for s in summaries}):
        points = sorted((x_of[s["level"]], s["crossing_rate_eligible"]) for s in summaries
                        if s["scheme"] == scheme and s["level"] in x_of and s["crossing_rate_eligible"] is not None)
        if points:
            style = look(scheme)
            axis.plot([p[0] for p in points], [p[1] for p in points], marker="o", label=scheme, color=style.colour,
                      linestyle=style.matplotlib_dash)
    axis.axhline(0.99, color="k", linestyle="--", linewidth=0.8)
    axis.set_ylim(-0.02, 1.02)
    axis.set_xlabel(xlabel)
    axis.set_ylabel("crossing rate (eligible draws)")
    axis.legend()
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path
