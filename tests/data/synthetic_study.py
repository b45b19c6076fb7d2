"""A SYNTHETIC study store's rows: the default study's grid (48 downhill x 14 uphill angles; PID-V,
the economic MPC and MPC-V at six horizons: 5376 runs) with made-up outcomes, for testing the study
report's size and structure without running 5376 simulations. Not results of the model."""

from __future__ import annotations

import numpy as np

from offroad_mpc.studies.sweep import StudySpec


def synthetic_rows(seed: int = 0) -> list[dict]:
    """Rows as :meth:`offroad_mpc.studies.store.ResultStore.rows` returns them, outcomes invented:
    a smooth energy with noise, crossings where the climb is gentle enough, a few errors."""
    spec = StudySpec()
    rng = np.random.default_rng(seed)
    groups = [("pid_voltage", None), ("economic_mpc", None)] + [("mpc_voltage", h) for h in spec.horizons_s]
    rows = []
    for scheme, horizon in groups:
        for down in spec.downhill.values():
            for up in spec.uphill.values():
                limit = {"pid_voltage": 9.0, "economic_mpc": 12.5}.get(scheme, 10.0 + 0.05 * (horizon or 0))
                crossed = bool(up <= limit + 0.05 * abs(down))
                energy = 20 + 3.0 * up - 0.4 * down + 0.002 * down**2 * up + (horizon or 0) * 0.1 + rng.normal(0, 0.5)
                error = "RuntimeError: synthetic failure" if rng.random() < 0.002 else None
                summary = None if error else {"crossed": crossed, "energy_J": float(energy), "energy_drawn_J": float(energy + 5)}
                rows.append({"hash": f"{scheme}-{horizon}-{down}-{up}", "scheme": scheme, "downhill_deg": down, "uphill_deg": up,
                             "horizon_s": horizon, "config": {"scheme": scheme}, "summary": summary, "error": error,
                             "elapsed_s": 0.0})
    return rows
