"""A report of a stored study: where each controller crosses, energy against horizon, surfaces."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from offroad_mpc.core.io import atomic_write_text
from offroad_mpc.report.figures import plt, surface_figure
from offroad_mpc.report.palette import look
from offroad_mpc.studies.fit import case_label, fits_from_rows


def label_of(row: dict[str, Any]) -> str:
    """A stored run's group (:func:`offroad_mpc.studies.fit.case_label`): the scheme, its horizon
    where it has one and its robot variation where the study varies the robot."""
    return case_label(row)


def failure_map(rows: list[dict[str, Any]], label: str) -> str:
    """A text grid: uphill across, downhill down; X = did not cross, . = crossed, E = error."""
    members = [r for r in rows if label_of(r) == label]
    downs = sorted({r["downhill_deg"] for r in members})
    ups = sorted({r["uphill_deg"] for r in members})
    cell = {(r["downhill_deg"], r["uphill_deg"]): ("E" if r["error"] or not r["summary"] else "." if r["summary"]["crossed"] else "X")
            for r in members}
    lines = ["down \\ up " + " ".join(f"{u:>5g}" for u in ups)]
    for d in downs:
        lines.append(f"{d:>9g} " + " ".join(f"{cell.get((d, u), ' '):>5}" for u in ups))
    return "\n".join(lines)


@dataclass(frozen=True)
class HorizonCurve:
    """One scheme's ``metric`` against prediction horizon over a study grid: the mean and the 10-90 %
    band over the cells every horizon crossed (``common``), and how many cells each horizon crossed."""

    scheme: str
    horizons_s: list[float]
    mean: list[float]
    low: list[float]
    high: list[float]
    common: int
    crossed: list[int]


def horizon_curves(rows: list[dict[str, Any]], metric: str) -> list[HorizonCurve]:
    """The :class:`HorizonCurve` of every scheme of the study that has horizons."""
    curves = []
    for scheme in sorted({r["scheme"] for r in rows if r["horizon_s"] is not None}):
        members = [r for r in rows if r["scheme"] == scheme and r["summary"]]
        horizons = sorted({r["horizon_s"] for r in members})
        cells = [{(r["downhill_deg"], r["uphill_deg"]) for r in members if r["horizon_s"] == h and r["summary"]["crossed"]} for h in horizons]
        common = set.intersection(*cells) if cells else set()
        samples = [np.array([r["summary"][metric] for r in members if r["horizon_s"] == h and (r["downhill_deg"], r["uphill_deg"]) in common])
                   for h in horizons]
        mean = [float(np.mean(v)) if len(v) else float("nan") for v in samples]
        low = [float(np.percentile(v, 10)) if len(v) else float("nan") for v in samples]
        high = [float(np.percentile(v, 90)) if len(v) else float("nan") for v in samples]
        curves.append(HorizonCurve(scheme, horizons, mean, low, high, len(common), [len(c) for c in cells]))
    return curves


def horizon_curve(rows: list[dict[str, Any]], metric: str, path: Path) -> Path | None:
    """Mean over the grid's common crossings of ``metric`` against horizon, per scheme, with the
    10-90 % band across the grid and the number of crossings at each horizon."""
    curves = horizon_curves(rows, metric)
    if not curves:
        return None
    figure, axis = plt.subplots(figsize=(7, 4.5))
    for curve in curves:
        colour = look(curve.scheme).colour
        axis.plot(curve.horizons_s, curve.mean, "o-", color=colour, label=f"{curve.scheme}: mean over {curve.common} common crossings")
        if curve.common:
            axis.fill_between(curve.horizons_s, curve.low, curve.high, color=colour, alpha=0.15,
                              label=f"{curve.scheme}: 10-90 % of the grid")
        for h, mean, crossed in zip(curve.horizons_s, curve.mean, curve.crossed):
            axis.annotate(f"{crossed} crossed", (h, mean), textcoords="offset points", xytext=(0, 8), fontsize=7,
                          ha="center")
    axis.ticklabel_format(axis="y", useOffset=False)
    axis.set_xlabel("prediction horizon [s]")
    axis.set_ylabel(f"{metric.removesuffix('_J')} [J]")
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
    axis.set_title("Energy against prediction horizon over the study grid", fontsize=10)
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path


def write_report(rows: list[dict[str, Any]], output: Path, metric: str = "energy_J",
                 study: dict[str, Any] | None = None) -> Path:
    """Write ``study_report.md`` and its figures into ``output``; ``study``: the store's study record."""
    output.mkdir(parents=True, exist_ok=True)
    fits, failures = fits_from_rows(rows, metric)
    labels = sorted({label_of(r) for r in rows})
    lines = ["# Study report", "", f"{len(rows)} stored runs; metric `{metric}`.", ""]
    if study is not None:
        lines += [f"One study (fingerprint `{str(study.get('fingerprint', ''))[:12]}`): every run shares its robot, "
                  "simulation, planning and scheme settings; only the ditch angles, schemes, horizons and the robot "
                  "variations named in each group differ.", ""]
    curve = horizon_curve(rows, metric, output / "study_horizon.png")
    if curve:
        lines += ["![energy against horizon](study_horizon.png)", ""]
    for label in labels:
        members = [r for r in rows if label_of(r) == label]
        crossed = sum(1 for r in members if r["summary"] and r["summary"]["crossed"])
        errors = sum(1 for r in members if r["error"])
        lines += [f"## {label}", "", f"crosses in {crossed} of {len(members)} cases; {errors} errors", "", "```",
                  failure_map(rows, label), "```", ""]
        if label in fits:
            fit = fits[label]
            name = f"surface_{label.replace(' ', '_')}.png"
            surface_figure(fit, members, label, metric, output / name)
            lines += [f"quintic fit: R² {fit.r_squared:.4f}, adjusted R² {fit.adjusted_r_squared:.4f}, RMSE {fit.rmse:.3g} J, "
                      f"{fit.points} points", "", f"![{label}]({name})", ""]
        else:
            lines += [f"not fitted: {failures['not_fitted'].get(label, 'no crossings')}", ""]
    return atomic_write_text(output / "study_report.md", "\n".join(lines) + "\n") or output / "study_report.md"
