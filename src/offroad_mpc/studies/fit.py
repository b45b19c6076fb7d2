"""The bivariate quintic energy surface of thesis 5.5 (Table 5-1).

``E(beta, gamma) = sum_{i + j <= 5} a_ij beta^i gamma^j`` (21 coefficients), with beta the uphill
and gamma the downhill angle in degrees, as in (5-7). The least-squares problem is solved in
scaled variables (each angle mapped onto [-1, 1]), where the monomial basis is well conditioned,
and the coefficients are converted back to the thesis's unscaled form for Table 5-1. Goodness of
fit as the thesis defines it: SSE, R^2 = 1 - SSE/SST, adjusted R^2 = 1 - SSE (n - 1) / (SST v)
with v = n - m residual degrees of freedom, RMSE = sqrt(SSE / v).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from math import comb
from typing import Any

import numpy as np

from offroad_mpc.core.errors import InputError
from offroad_mpc.sim.summary import RunSummary

DEGREE = 5
TERMS = [(i, k - i) for k in range(DEGREE + 1) for i in range(k, -1, -1)]
"""(i, j) of a_ij in Table 5-1's order: a00, a10, a01, a20, a11, a02, a30, ..."""
# Table 5-1 lists, for each total degree, a_{k,0}, a_{k-1,1}, ..., a_{0,k}


@dataclass(frozen=True)
class SurfaceFit:
    coefficients: dict[tuple[int, int], float]
    sse: float
    r_squared: float
    adjusted_r_squared: float
    rmse: float
    points: int

    def evaluate(self, uphill_deg: np.ndarray, downhill_deg: np.ndarray) -> np.ndarray:
        b = np.asarray(uphill_deg, dtype=float)
        g = np.asarray(downhill_deg, dtype=float)
        return sum(c * b**i * g**j for (i, j), c in self.coefficients.items())

    def to_dict(self) -> dict[str, Any]:
        return {
            "coefficients": {f"a_{i},{j}": c for (i, j), c in self.coefficients.items()},
            "SSE": self.sse, "R2": self.r_squared, "adjusted_R2": self.adjusted_r_squared, "RMSE": self.rmse,
            "points": self.points,
        }


def _affine(values: np.ndarray) -> tuple[float, float]:
    """Centre and half-range mapping values onto [-1, 1]."""
    low, high = float(np.min(values)), float(np.max(values))
    centre = 0.5 * (low + high)
    half = 0.5 * (high - low) if high > low else 1.0
    return centre, half


def fit_quintic(uphill_deg: np.ndarray, downhill_deg: np.ndarray, energy_J: np.ndarray) -> SurfaceFit:
    """Least-squares quintic surface through the points (only successful crossings should be given)."""
    b = np.asarray(uphill_deg, dtype=float)
    g = np.asarray(downhill_deg, dtype=float)
    y = np.asarray(energy_J, dtype=float)
    n, m = len(y), len(TERMS)
    if n <= m:
        raise InputError(f"fit: {n} points cannot determine the {m} coefficients of a quintic surface (need > {m})")
    if not (np.all(np.isfinite(b)) and np.all(np.isfinite(g)) and np.all(np.isfinite(y))):
        raise InputError("fit: points must be finite")
    cb, hb = _affine(b)
    cg, hg = _affine(g)
    u, v = (b - cb) / hb, (g - cg) / hg
    basis = np.column_stack([u**i * v**j for i, j in TERMS])
    scaled, _, rank, _ = np.linalg.lstsq(basis, y, rcond=None)
    if rank < m:
        raise InputError(f"fit: the points do not determine every coefficient (rank {rank} < {m}); widen the grid")
    # expand sum c_ij ((b - cb)/hb)^i ((g - cg)/hg)^j into sum a_pq b^p g^q
    coefficients = {(i, j): 0.0 for i, j in TERMS}
    for (i, j), c in zip(TERMS, scaled):
        for p in range(i + 1):
            for q in range(j + 1):
                coefficients[(p, q)] += (
                    c * comb(i, p) * comb(j, q) * (-cb) ** (i - p) * (-cg) ** (j - q) / (hb**i * hg**j)
                )
    residual = y - basis @ scaled
    sse = float(residual @ residual)
    sst = float(np.sum((y - y.mean()) ** 2))
    dof = n - m
    r2 = 1.0 - sse / sst if sst > 0 else float("nan")
    adjusted = 1.0 - sse * (n - 1) / (sst * dof) if sst > 0 else float("nan")
    return SurfaceFit(coefficients, sse, r2, adjusted, float(np.sqrt(sse / dof)), n)


def table_5_1(fits: dict[str, SurfaceFit]) -> tuple[str, str]:
    """Markdown and CSV of the coefficients and statistics, one column per (scheme, horizon)."""
    names = list(fits)
    rows = [(f"a_{i},{j}", [fits[name].coefficients[(i, j)] for name in names]) for i, j in TERMS]
    stats = [("SSE", [fits[n].sse for n in names]), ("R2", [fits[n].r_squared for n in names]),
             ("Adjusted R2", [fits[n].adjusted_r_squared for n in names]), ("RMSE", [fits[n].rmse for n in names]),
             ("points", [fits[n].points for n in names])]
    markdown = ["| coefficient | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    csv = ["coefficient," + ",".join(names)]
    for label, values in rows + stats:
        markdown.append(f"| {label} | " + " | ".join(f"{v:.4g}" for v in values) + " |")
        csv.append(label + "," + ",".join(f"{v:.10g}" for v in values))
    return "\n".join(markdown) + "\n", "\n".join(csv) + "\n"


METRICS: tuple[str, ...] = tuple(
    f.name for f in dataclasses.fields(RunSummary) if str(f.type).replace(" ", "") in ("float", "float|None")
)
"""The summary's numbers a surface can be fitted to (``energy_J``, ``energy_drawn_J``, ...)."""


def check_metric(metric: str) -> str:
    """``metric`` if it is one of :data:`METRICS`, else one :class:`InputError` listing them."""
    if metric not in METRICS:
        raise InputError(f"--metric {metric!r} is unknown; choose from {', '.join(METRICS)}")
    return metric


def case_label(row: dict[str, Any]) -> str:
    """The group of a stored run: its scheme, its horizon (if swept) and its robot variation (if any),
    e.g. ``mpc_voltage 12 s`` or ``pid_voltage (mass_kg=6)``."""
    label = row["scheme"] if row.get("horizon_s") is None else f"{row['scheme']} {row['horizon_s']:g} s"
    changes = (row.get("config") or {}).get("robot_changes") or {}
    if changes:
        label += " (" + ", ".join(f"{key}={value:g}" for key, value in sorted(changes.items())) + ")"
    return label


def fits_from_rows(rows: list[dict[str, Any]], metric: str = "energy_J") -> tuple[dict[str, SurfaceFit], dict[str, Any]]:
    """Fit every group of stored runs (:func:`case_label`) on its successful crossings."""
    check_metric(metric)
    groups: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(case_label(row), []).append(row)
    fits, failures, unfitted = {}, {}, {}
    for label, members in groups.items():
        ok = [r for r in members if r["summary"] and r["summary"].get("crossed")
              and isinstance(r["summary"].get(metric), (int, float)) and not isinstance(r["summary"].get(metric), bool)]
        failures[label] = [(r["downhill_deg"], r["uphill_deg"]) for r in members if r not in ok]
        if len(ok) <= len(TERMS):
            unfitted[label] = f"{len(ok)} successful crossings: not enough for 21 coefficients"
            continue
        try:
            fits[label] = fit_quintic(np.array([r["uphill_deg"] for r in ok]), np.array([r["downhill_deg"] for r in ok]),
                                      np.array([r["summary"][metric] for r in ok]))
        except InputError as error:
            unfitted[label] = str(error)
    return fits, {"did_not_cross": failures, "not_fitted": unfitted}


def horizon_trends(fits: dict[str, SurfaceFit], scheme: str) -> dict[str, list[str]]:
    """Which coefficients increase, decrease or change inconsistently with the horizon (thesis 5.5)."""
    series = sorted(((float(label.split()[1]), fit) for label, fit in fits.items()
                     if label.startswith(scheme + " ") and label.endswith(" s")), key=lambda x: x[0])
    trends: dict[str, list[str]] = {"increase": [], "decrease": [], "inconsistent": []}
    if len(series) < 3:
        return trends
    for i, j in TERMS:
        values = np.array([fit.coefficients[(i, j)] for _, fit in series])
        steps = np.sign(np.diff(values))
        key = "increase" if np.all(steps > 0) else "decrease" if np.all(steps < 0) else "inconsistent"
        trends[key].append(f"a_{i},{j}")
    return trends
