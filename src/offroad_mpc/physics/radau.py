"""Tight-tolerance reference integration of the plant with scipy's Radau (verification only).

The same right-hand side as the fast kernel, integrated by ``solve_ivp(method="Radau")`` one
control period at a time (the applied voltage is piecewise constant), with the power terms as
quadrature states. Tests and benchmarks compare :class:`offroad_mpc.physics.plant.Plant` against it.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.integrate import solve_ivp

from offroad_mpc.physics.log_layout import ENERGY_TERMS
from offroad_mpc.physics.plant import Converter, Plant


def integrate_reference(
    plant: Plant,
    voltage: Callable[[int], float],
    period_s: float,
    periods: int,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    history: list | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate from rest with voltage ``voltage(k)`` held over period k (``history``: a list that
    receives the state and energies at the end of every period).

    The slip plant's reference integrates the same four states (the wheel and the vehicle apart)
    with the same contact law; its stiffness (the slip velocity relaxes in microseconds near
    standstill) is what Radau is for.

    Returns
    -------
    state, energies
        Final ``[x, w, I]`` (rigid) or ``[x, w, I, v]`` (slip) and the cumulative one-motor energies
        in :data:`ENERGY_TERMS` order.
    """
    n = plant.state_size
    y = np.zeros(n + len(ENERGY_TERMS))
    edges = plant.terrain.edges_m
    for k in range(periods):
        applied = float(np.clip(voltage(k), -plant.params.voltage_limit_V, plant.params.voltage_limit_V))

        def rhs(t: float, state: np.ndarray, applied: float = applied) -> np.ndarray:
            return np.concatenate(
                [plant.derivatives(t, state[:n], applied), plant.power_terms(t, state[:n], applied)]
            )

        start, end = k * period_s, (k + 1) * period_s
        # the right-hand side jumps at a slope (or ground) edge: stop there and restart, so the
        # implicit steps never straddle it (a step over it is what limited the reference to 1e-3)
        while start < end:
            if plant.time_indexed:
                events = None
            else:
                index = int(np.searchsorted(edges, y[0], side="right"))
                below = edges[index - 1] if index > 0 else -np.inf
                above = edges[index] if index < len(edges) else np.inf

                def leave_up(t, state, above=above):
                    return state[0] - above

                def leave_down(t, state, below=below):
                    return state[0] - below

                leave_up.terminal = leave_down.terminal = True
                leave_up.direction, leave_down.direction = 1.0, -1.0
                events = [leave_up, leave_down]
            solution = solve_ivp(rhs, (start, end), y, method="Radau", rtol=rtol, atol=atol, events=events)
            if not solution.success:
                raise RuntimeError(f"reference integration failed in period {k}: {solution.message}")
            y = solution.y[:, -1]
            if solution.status == 1:  # an edge: step just across it
                crossed = [e for e in solution.y_events if len(e)]
                y = crossed[0][0].copy()
                target = above if solution.t_events[0].size else below
                y[0] = np.nextafter(target, np.inf if solution.t_events[0].size else -np.inf)
                start = float(solution.t[-1])
            else:
                start = end
        if history is not None:
            history.append((y[:n].copy(), y[n:].copy()))
    return y[:n], y[n:]


def integrate_fast(plant: Plant, voltage: Callable[[int], float], period_s: float, periods: int,
                   history: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The same experiment with the plant's own integrator (for comparison with the reference)."""
    substeps = plant.substeps(period_s)
    log = plant.new_log(substeps * periods)
    state = plant.new_state()
    energies = np.zeros(len(ENERGY_TERMS))
    for k in range(periods):
        plant.advance(state, k * period_s, Converter.VOLTAGE, float(voltage(k)), substeps, log, k * substeps, energies)
        if history is not None:
            history.append((state[: plant.state_size].copy(), energies.copy()))
    return state[: plant.state_size], energies
