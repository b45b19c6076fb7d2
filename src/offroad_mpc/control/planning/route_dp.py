"""The energy-optimal crossing of a long route in bounded memory: the whole-route dynamic program
in windows, stitched at their boundaries by the exact cost-to-go there (checkpoints).

The whole-route dynamic program needs its value function at every position (``N x m`` numbers:
60 MB per kilometre on a 2 cm x 0.02 m/s grid, five such arrays) for its forward plan. Here the
route's planning road (:meth:`Road.of` over the whole route, ``O(N)``) is cut into windows whose
value functions fit in ``memory_budget_bytes`` (one window, the whole route, when it all fits),
and:

1. **backward**, last window first: each window's value function is computed with the value at
   the start of the window after it as its terminal cost (the last window: none, free end speed),
   and only its first row is kept, a *checkpoint* (``m`` numbers and the feasible interval);
2. **forward**, first window first: each window's value function is computed again from the
   checkpoint at its end, the plan is driven through it from the speed the previous window ended
   with (window 0: from rest), and the window's values are dropped.

A window's recursion from its checkpoint is the same arithmetic as the whole-route recursion over
those steps, so the values, and the plan, are those of the whole-route dynamic program bit for bit:
the stitching loses nothing. The cost is two backward passes instead of one where the route
needs more than one window; the memory is one window's value function (within the budget), the
checkpoints and the plan (``O(N)``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from offroad_mpc.control.planning.spatial_dp import (
    OptimalCrossing, PlannedSteps, Road, SpatialPlanner, ValueFunction, least_multiplier,
)
from offroad_mpc.core.errors import InputError
from offroad_mpc.core.terrain import Terrain

MEMORY_BUDGET_BYTES = 64 * 2**20
"""Default largest value function a route optimum holds at once [bytes]."""


@dataclass(frozen=True)
class RouteSolve:
    """How a route optimum was computed.

    Attributes
    ----------
    cuts_m
        Window boundaries [m], start and finish included.
    peak_values_bytes
        Largest value function held at once [bytes] (the whole-route program holds
        ``whole_values_bytes``).
    seconds
        Wall time [s].
    sweeps
        Backward-forward sweeps (one per time multiplier tried).
    """

    cuts_m: tuple[float, ...]
    peak_values_bytes: int
    whole_values_bytes: int
    seconds: float
    sweeps: int
    notes: list[str] = field(default_factory=list)


def window_cuts(road: Road, speeds: int, memory_budget_bytes: float) -> list[int]:
    """Node indices of the window boundaries: windows of equal node counts whose value functions
    (``speeds + 4`` numbers per node) fit in ``memory_budget_bytes``; ends included."""
    per_node = 8 * (speeds + 4)
    if not (math.isfinite(memory_budget_bytes) and memory_budget_bytes >= 4 * per_node):
        raise InputError(f"memory_budget_bytes = {memory_budget_bytes!r} is invalid "
                         f"(allowed range >= {4 * per_node} bytes: four nodes of the speed grid)")
    nodes = len(road.position_m)
    most = int(memory_budget_bytes // per_node)
    count = max(1, int(math.ceil((nodes - 1) / (most - 1))))
    return sorted({0, *(int(round(k * (nodes - 1) / count)) for k in range(1, count)), nodes - 1})


def _window(road: Road, first: int, last: int) -> Road:
    return Road(road.position_m[first:last + 1], road.slope_rad[first:last])


@dataclass
class _Checkpoint:
    values: np.ndarray
    boundary: tuple[float, float, float, float]

    @classmethod
    def of(cls, value: ValueFunction) -> "_Checkpoint":
        return cls(value.values[0].copy(), (float(value.low_speed[0]), float(value.low_value[0]),
                                            float(value.high_speed[0]), float(value.high_value[0])))


def _values(planner: SpatialPlanner, road: Road, multiplier: float, after: _Checkpoint | None,
            terminal_speed_max_mps: float | None) -> ValueFunction:
    if after is None:
        return planner.values(road, multiplier, terminal_speed_max_mps=terminal_speed_max_mps)
    return planner.values(road, multiplier, after.values, boundary=after.boundary)


@dataclass
class _Sweep:
    steps: list[PlannedSteps]
    peak_bytes: int
    feasible: bool

    @property
    def duration(self) -> float:
        return float(sum(step.time_s[-1] for step in self.steps)) if self.feasible else float("inf")


def _sweep(planner: SpatialPlanner, road: Road, cuts: list[int], multiplier: float,
           terminal_speed_max_mps: float | None) -> _Sweep:
    """The backward pass keeping checkpoints, then the forward pass window by window."""
    windows = [_window(road, a, b) for a, b in zip(cuts[:-1], cuts[1:])]
    checkpoints: list[_Checkpoint | None] = [None] * (len(windows) + 1)
    peak = 0
    for k in range(len(windows) - 1, 0, -1):
        value = _values(planner, windows[k], multiplier, checkpoints[k + 1], terminal_speed_max_mps)
        peak = max(peak, value.values.nbytes + 4 * value.low_speed.nbytes)
        checkpoints[k] = _Checkpoint.of(value)
    steps: list[PlannedSteps] = []
    speed = 0.0
    for k, window in enumerate(windows):
        value = _values(planner, window, multiplier, checkpoints[k + 1], terminal_speed_max_mps)
        peak = max(peak, value.values.nbytes + 4 * value.low_speed.nbytes)
        plan = planner.plan(value, speed)
        if plan is None:
            return _Sweep(steps, peak, False)
        steps.append(plan)
        speed = float(plan.speed_mps[-1])
    return _Sweep(steps, peak, True)


def route_crossing(
    planner: SpatialPlanner,
    terrain: Terrain,
    window_s: float,
    memory_budget_bytes: float = MEMORY_BUDGET_BYTES,
    terminal_speed_max_mps: float | None = None,
    multiplier_guess: float = 0.0,
) -> tuple[OptimalCrossing, RouteSolve]:
    """The energy-optimal crossing of ``terrain`` from rest (no run-up) within ``window_s``: the
    whole-route dynamic program in windows that fit ``memory_budget_bytes`` (the module's method);
    the time limit by the least multiplier on time (:func:`least_multiplier`, from ``multiplier_guess``)."""
    if not (np.isfinite(window_s) and 0 < window_s <= 1e6):
        raise InputError(f"window_s = {window_s!r} is invalid (allowed range (0, 1e6] s)")
    started = time.perf_counter()
    road = Road.of(terrain, 0.0, terrain.finish_m, planner.dx)
    cuts = window_cuts(road, len(planner.speeds), memory_budget_bytes)
    sweeps: dict[float, _Sweep] = {}

    def run(multiplier: float) -> _Sweep:
        if multiplier not in sweeps:
            sweeps[multiplier] = _sweep(planner, road, cuts, multiplier, terminal_speed_max_mps)
        return sweeps[multiplier]

    multiplier = 0.0
    result = run(0.0)
    if result.feasible and result.duration > window_s:
        multiplier, _ = least_multiplier(lambda m: run(m).duration, window_s, start=multiplier_guess)
        result = run(multiplier)
    notes = [f"whole-route dynamic program in {len(cuts) - 1} window(s) of at most "
             f"{memory_budget_bytes / 2**20:.3g} MiB of values" + (" (checkpointed)" if len(cuts) > 2 else "")]
    solve = RouteSolve(tuple(float(road.position_m[c]) for c in cuts), result.peak_bytes,
                       len(road.position_m) * (len(planner.speeds) + 4) * 8, time.perf_counter() - started, len(sweeps), notes)
    common = dict(objective=planner.objective, dx_m=planner.dx, dv_mps=planner.dv, controls=planner.controls,
                  time_multiplier=multiplier)
    if not result.feasible:
        crossing = OptimalCrossing(position_m=np.array([0.0]), speed_mps=np.array([0.0]), time_s=np.array([0.0]),
                                   voltage_V=np.array([]), current_A=np.array([]), energy_J=float("nan"),
                                   energy_drawn_J=float("nan"), crossing_time_s=float("nan"), feasible=False,
                                   notes=notes + ["no admissible speed profile from rest reaches the finish"], **common)
        return crossing, solve
    steps = result.steps
    clock = np.cumsum([0.0] + [float(s.time_s[-1]) for s in steps[:-1]])
    position = np.concatenate([steps[0].road.position_m[:1]] + [s.road.position_m[1:] for s in steps])
    speed = np.concatenate([steps[0].speed_mps[:1]] + [s.speed_mps[1:] for s in steps])
    times = np.concatenate([steps[0].time_s[:1]] + [t0 + s.time_s[1:] for t0, s in zip(clock, steps)])
    energy = np.concatenate([s.energy_J for s in steps])
    drawn = np.concatenate([s.energy_drawn_J for s in steps])
    feasible = bool(result.duration <= window_s * (1 + 1e-9))
    if not feasible:
        notes.append(f"the fastest plan takes {result.duration:.2f} s, beyond the {window_s:g} s window")
    crossing = OptimalCrossing(
        position_m=position, speed_mps=speed, time_s=times,
        voltage_V=np.concatenate([s.voltage_V for s in steps]), current_A=np.concatenate([s.current_A for s in steps]),
        energy_J=float(np.sum(energy)), energy_drawn_J=float(np.sum(drawn)), crossing_time_s=result.duration,
        feasible=feasible, notes=notes, step_energy_J=energy, step_energy_drawn_J=drawn, **common,
    )
    return crossing, solve


__all__ = ["MEMORY_BUDGET_BYTES", "RouteSolve", "route_crossing", "window_cuts"]
