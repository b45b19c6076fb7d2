"""The one result type of a run, :class:`RunSummary`, for every scheme and for the optimum.

Its :meth:`RunSummary.to_record` is the ``summary.json`` record (and the sweep store's row):
energies of all motors together, window quantities over ``[0, window_s]``, the ``_to_cross``
energies from the start to the finish line (``None`` if it was not crossed). A run that did not
cross is a result like any other: ``crossed`` false, the ``_to_cross`` quantities ``None`` and a
``reason`` in words. A quantity that is not defined is ``None`` (``null`` in JSON), never NaN.

Flags and the numbers they summarise (a property test holds them together):

* ``crossed``: the finish was reached within the window (time-indexed road: the profile ran past
  within the window, as the thesis's model has every run cross on schedule; a robot that stood
  still on the way is ``stalled`` as well); then ``crossing_time_s`` and the ``_to_cross`` energies are set, else ``None``
  and ``reason`` says why.
* ``stalled``: ``longest_stall_s`` (speed below ``stall_speed_fraction`` of rated, before the
  crossing) exceeds ``stall_duration_s``.
* ``speed_limit_broken``: ``max_speed_mps`` exceeds ``speed_limit_mps``.
* ``practicable``: crossed, not stalled and the speed limit kept.
* ``plans_infeasible``: the controller reported steps in which no admissible plan existed
  (``infeasible_steps`` of its settings record, any controller may report it);
  ``deadline_relaxed``: steps in which it dropped the deadline (``deadline_relaxed_steps``).
* ``slip_warning``: ``slip_time_s`` > 0 (traction above adhesion somewhere in the window).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from offroad_mpc.control.planning.spatial_dp import OptimalCrossing
from offroad_mpc.core.scenario import SimulationSettings
from offroad_mpc.sim.metrics import energy_balance, signals, traction_ratio
from offroad_mpc.sim.simulate import Trajectory

OPTIMUM = "optimum"
"""The scheme name of the energy-optimal crossing, reported beside the simulated schemes."""


@dataclass(frozen=True)
class RunSummary:
    """How a run (or the optimum) went. Energies in J for all motors, powers in W, times in s."""

    scheme: str
    manipulated_variable: str
    crossed: bool
    crossing_time_s: float | None
    energy_J: float | None
    energy_drawn_J: float | None
    energy_to_cross_J: float | None
    energy_drawn_to_cross_J: float | None
    peak_power_W: float
    mean_power_W: float | None
    max_speed_mps: float
    final_position_m: float
    saturation_time_s: float
    voltage_variation_V_per_s: float | None
    slip_warning: bool
    slip_time_s: float
    max_traction_over_adhesion: float | None
    stalled: bool
    longest_stall_s: float | None
    practicable: bool = False
    energy_balance_residual: float = 0.0
    energy_balance_J: dict[str, float] = field(default_factory=dict)
    window_s: float | None = None
    controller: dict[str, Any] = field(default_factory=dict)
    energy_drawn_to_cross_over_optimum: float | None = None
    optimum: dict[str, Any] | None = None
    reason: str | None = None
    """Why the run did not cross, in words (``None`` when it crossed)."""
    speed_limit_broken: bool = False
    plans_infeasible: bool = False
    deadline_relaxed: bool = False

    def to_record(self) -> dict[str, Any]:
        """The ``summary.json`` record: plain JSON-ready data, every undefined number ``None``.

        Diagnostics of the controller and the optimum may hold a non-finite number where a
        quantity is not defined (an infinite planned arrival, say); the record holds ``None``.
        """
        return _finite_or_none(dataclasses.asdict(self))

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> "RunSummary":
        """The summary of a stored record (unknown keys are ignored)."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{key: value for key, value in record.items() if key in names})

    def with_optimum_ratio(self, optimum_drawn_J: float | None) -> "RunSummary":
        """This summary with ``energy_drawn_to_cross_over_optimum`` set (``None`` unless both crossed)."""
        ok = optimum_drawn_J is not None and np.isfinite(optimum_drawn_J) and optimum_drawn_J > 0
        ratio = self.energy_drawn_to_cross_J / optimum_drawn_J if ok and self.energy_drawn_to_cross_J is not None else None
        return dataclasses.replace(self, energy_drawn_to_cross_over_optimum=None if ratio is None else float(ratio))


def _finite_or_none(value: Any) -> Any:
    """``value`` with every non-finite float (at any depth) replaced by ``None``."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, np.generic):
        return _finite_or_none(value.item())
    if isinstance(value, dict):
        return {key: _finite_or_none(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(item) for item in value]
    return value


def _count(settings: dict[str, Any], key: str) -> int:
    """A step count a controller reports in its settings record (0 if it reports none)."""
    value = settings.get(key)
    return int(value) if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) else 0


def controller_flags(settings: dict[str, Any]) -> dict[str, bool]:
    """``plans_infeasible`` and ``deadline_relaxed`` from a controller's settings record (its
    ``infeasible_steps`` and ``deadline_relaxed_steps`` counts; any controller may report them)."""
    return {"plans_infeasible": _count(settings, "infeasible_steps") > 0,
            "deadline_relaxed": _count(settings, "deadline_relaxed_steps") > 0}


SPEED_LIMIT_TOLERANCE = 1e-6
"""Relative excess over the speed limit that still keeps it (a planner's or solver's rounding)."""


def speed_flags(crossed: bool, stalled: bool, max_speed_mps: float, speed_limit_mps: float | None) -> dict[str, bool]:
    """``speed_limit_broken`` (``max_speed_mps`` above the limit by more than
    :data:`SPEED_LIMIT_TOLERANCE`) and ``practicable`` (crossed, not stalled, limit kept)."""
    broken = speed_limit_mps is not None and max_speed_mps > speed_limit_mps * (1 + SPEED_LIMIT_TOLERANCE)
    return {"speed_limit_broken": bool(broken), "practicable": bool(crossed and not stalled and not broken)}


def describe_slope(slope_deg: float) -> str:
    """``a 13.0 deg climb``, ``a 47.0 deg descent`` or ``level road``."""
    if abs(slope_deg) < 0.05:
        return "level road"
    return f"a {abs(slope_deg):.1f} deg {'climb' if slope_deg > 0 else 'descent'}"


def _crossing(time_s: np.ndarray, position_m: np.ndarray, finish_m: float) -> tuple[int | None, float | None]:
    """First row at or past the finish and the interpolated crossing time."""
    beyond = np.nonzero(position_m >= finish_m)[0]
    if len(beyond) == 0:
        return None, None
    k = int(beyond[0])
    if k == 0:
        return 0, float(time_s[0])
    x0, x1 = position_m[k - 1], position_m[k]
    fraction = (finish_m - x0) / (x1 - x0) if x1 != x0 else 1.0
    return k, float(time_s[k - 1] + fraction * (time_s[k] - time_s[k - 1]))


def _interpolate_at(time_s: np.ndarray, values: np.ndarray, at_s: float) -> float:
    return float(np.interp(at_s, time_s, values))


def _longest_run(mask: np.ndarray, time_s: np.ndarray) -> tuple[float, int | None]:
    """Longest contiguous duration [s] over which ``mask`` holds, and the index where it starts."""
    if not mask.any():
        return 0.0, None
    padded = np.concatenate([[False], mask, [False]])
    changes = np.flatnonzero(np.diff(padded.astype(np.int8)))
    starts, ends = changes[0::2], changes[1::2] - 1
    longest = int(np.argmax(time_s[ends] - time_s[starts]))
    return float(time_s[ends[longest]] - time_s[starts[longest]]), int(starts[longest])


def summarize(trajectory: Trajectory, settings: SimulationSettings | None = None,
              sig: dict[str, np.ndarray] | None = None) -> RunSummary:
    """The summary of one run, judged by ``settings`` (default: the default scenario's; ``sig``: the
    run's :func:`signals`, if already computed).

    Energies are for all motors together; window quantities over ``[0, window_s]``; the
    ``_to_cross`` energies from the start to the finish line (``None`` if it was not crossed).
    """
    settings = SimulationSettings() if settings is None else settings
    plant = trajectory.plant
    p = plant.params
    sig = signals(trajectory) if sig is None else sig
    t = sig["time_s"]
    window_end = int(np.searchsorted(t, settings.window + 1e-12, side="right") - 1)
    window = slice(0, window_end + 1)
    finish = plant.terrain.finish_m
    speed = sig["speed_mps"]
    stall_threshold = settings.stall_speed_fraction * p.rated_speed_mps
    if plant.time_indexed:
        # Time-indexed reproduction mode: the road is a function of time, so "crossing" means the
        # profile has run past (at finish / nominal speed); a stall on the way is its own flag.
        road_end = finish / plant.nominal_speed_mps
        cross_index = int(np.searchsorted(t, road_end - 1e-12)) if road_end <= t[-1] + 1e-12 else None
        cross_time = road_end if cross_index is not None else None
    else:
        cross_index, cross_time = _crossing(t, sig["position_m"], finish)
    reached = cross_time is not None and cross_time <= settings.window + 1e-12
    stall_until = cross_index if reached and cross_index is not None else window_end + 1
    stall_span, stall_start = _longest_run(np.abs(speed[:stall_until]) < stall_threshold, t[:stall_until])
    stalled = stall_span > settings.stall_duration_s
    crossed = reached
    max_speed = float(np.max(np.abs(speed[window])))
    reason = None
    if not crossed:
        reason = _reason(sig, plant, settings, stall_start if stalled else None, cross_time, window_end)
        decision = trajectory.controller_settings.get("decision")
        if isinstance(decision, str) and decision:
            reason += f" (controller: {decision})"
    step = plant.step_s
    saturation_time = float(np.sum(sig["saturated"][1 : window_end + 1]) * step)
    total_power = p.motor_count * sig["input_power_per_motor_W"]
    balance = energy_balance(trajectory)
    traction = traction_ratio(trajectory, sig)
    slipping = traction[1 : window_end + 1] > 1.0
    voltage = sig["armature_voltage_V"][: window_end + 1]
    duration = float(t[window_end]) if t[window_end] > 0 else 1.0
    variation = float(np.sum(np.abs(np.diff(voltage))) / duration)
    return RunSummary(
        scheme=trajectory.controller_name,
        manipulated_variable=trajectory.manipulated_variable.value,
        crossed=bool(crossed),
        crossing_time_s=cross_time if crossed else None,
        energy_J=float(sig["energy_J"][window_end]),
        energy_drawn_J=float(sig["energy_drawn_J"][window_end]),
        energy_to_cross_J=_interpolate_at(t, sig["energy_J"], cross_time) if crossed else None,
        energy_drawn_to_cross_J=_interpolate_at(t, sig["energy_drawn_J"], cross_time) if crossed else None,
        peak_power_W=float(np.max(total_power[1 : window_end + 1])) if window_end > 0 else 0.0,
        mean_power_W=float(sig["energy_J"][window_end] / t[window_end]) if t[window_end] > 0 else 0.0,
        max_speed_mps=max_speed,
        final_position_m=float(sig["position_m"][window_end]),
        saturation_time_s=saturation_time,
        voltage_variation_V_per_s=variation,
        slip_warning=bool(slipping.any()),
        slip_time_s=float(np.sum(slipping) * step),
        max_traction_over_adhesion=float(np.max(traction[: window_end + 1])),
        stalled=bool(stalled),
        longest_stall_s=stall_span,
        energy_balance_residual=float(balance["residual_relative"]),
        energy_balance_J={key: float(value) for key, value in balance.items() if key.endswith("_J")},
        window_s=float(t[window_end]),
        controller=trajectory.controller_settings,
        reason=reason,
        **speed_flags(crossed, stalled, max_speed, settings.speed_limit_mps),
        **controller_flags(trajectory.controller_settings),
    )


def _reason(sig: dict[str, np.ndarray], plant: Any, settings: SimulationSettings, stall_start: int | None,
            cross_time: float | None, window_end: int) -> str:
    """Why a run did not cross: where it stalled, or how far it got in the window."""
    t = sig["time_s"]
    window = settings.window
    if stall_start is not None:
        x = float(sig["position_m"][stall_start])
        where = describe_slope(float(sig["slope_deg"][stall_start]))
        if plant.time_indexed:
            return (f"stalled at t = {t[stall_start]:.2f} s on the time-indexed road's {where} "
                    f"(x = {x:.2f} m; the road moves at {plant.nominal_speed_mps:.3g} m/s whatever the robot does)")
        return f"stalled at x = {x:.2f} m on {where}"
    finish = plant.terrain.finish_m
    if plant.time_indexed:
        return (f"the time-indexed profile runs past at {finish / plant.nominal_speed_mps:.2f} s, after the "
                f"{window:g} s window")
    if cross_time is not None:
        return f"reached the finish at {cross_time:.2f} s, after the {window:g} s window"
    return (f"did not reach the finish in the {window:g} s window "
            f"(x = {float(sig['position_m'][window_end]):.2f} m of {finish:.2f} m)")


def summarize_optimum(crossing: OptimalCrossing, motor_count: int, speed_limit_mps: float | None = None) -> RunSummary:
    """The optimum as a run summary (it ends at the finish line: window quantities are to the finish).

    Without an admissible plan the energies are ``None``; a plan slower than the window keeps its
    energies (``crossed`` false, the ``_to_cross`` energies ``None``, the reason in ``reason``).
    """
    feasible = crossing.feasible
    has_plan = len(crossing.voltage_V) > 0
    power = motor_count * crossing.voltage_V * crossing.current_A
    energy = crossing.energy_J if has_plan else None
    drawn = crossing.energy_drawn_J if has_plan else None
    if feasible:
        reason = None
    elif has_plan:
        reason = "the road cannot be crossed within the window (optimum): " + "; ".join(crossing.notes)
    else:
        reason = "the road cannot be crossed (optimum): " + "; ".join(crossing.notes)
    max_speed = float(crossing.max_speed_mps) if has_plan else 0.0
    return RunSummary(
        scheme=OPTIMUM,
        manipulated_variable="voltage",
        crossed=feasible,
        crossing_time_s=crossing.crossing_time_s if feasible else None,
        energy_J=energy,
        energy_drawn_J=drawn,
        energy_to_cross_J=crossing.energy_J if feasible else None,
        energy_drawn_to_cross_J=crossing.energy_drawn_J if feasible else None,
        peak_power_W=float(np.max(power)) if len(power) else 0.0,
        mean_power_W=None,
        max_speed_mps=max_speed,
        final_position_m=float(crossing.position_m[-1]),
        saturation_time_s=0.0,
        voltage_variation_V_per_s=None,
        slip_warning=False,
        slip_time_s=0.0,
        max_traction_over_adhesion=None,
        stalled=False,
        longest_stall_s=None,
        energy_balance_residual=0.0,
        window_s=crossing.crossing_time_s if feasible else None,
        reason=reason,
        **speed_flags(feasible, False, max_speed, speed_limit_mps),
        optimum={
            "objective": crossing.objective,
            "dx_m": crossing.dx_m,
            "dv_mps": crossing.dv_mps,
            "time_multiplier_J_per_s": crossing.time_multiplier,
            "model": "quasi-static current (inductance neglected), dynamic programming over position x speed",
            "notes": list(crossing.notes),
        },
    )
