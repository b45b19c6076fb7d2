"""Energy-optimal speed planning over position: dynamic programming that its grid does not bias.

The road is cut into position steps (uniform, and split at every slope edge so that each step has
one slope); the state is the ground speed. Over a step the armature current is held and the
transition is exact (:mod:`offroad_mpc.control.planning.transitions`): the squared speed changes
linearly with distance, the time and the electrical energy follow in closed form.

The value function ``V_j(v)`` (energy, or energy drawn, of all motors to the finish, plus
``lambda`` times the time) lives on a grid of speeds and is interpolated **linearly in kinetic
energy** between nodes: the cost-to-go of a braking or coasting robot is close to linear in its
kinetic energy, and the next state of a transition is used where it lands, never rounded to a
node (rounding to a speed grid is what biased the earlier planner on the voltage limit). The
controls from each node are the admissible current interval ``[I_lo, I_hi]`` (in closed form)
sampled evenly with both ends (the strongest braking and acceleration), coasting (zero current)
and holding the speed, refined by a golden-section search around the best sample.

The feasible set at each position is an interval of speeds: the slowest speed from which the rest
of the road can be driven (a climb ahead: the robot must arrive with enough momentum) and the
fastest from which the speed limit can be kept (a drop ahead). Both boundaries and the values on
them are computed exactly step by step (the boundary trajectory is the strongest acceleration,
or the strongest braking, the limits allow), and interpolation between a boundary and the first
node inside uses the boundary's value; so a plan that arrives at a crest with just enough speed
is represented, not cut off at the next grid node.

The plan itself is made forward from the start state, choosing at each step among the same
candidate controls against the interpolated ``V_{j+1}``; the time limit is met by the multiplier
``lambda`` found by bisection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable, Literal

import numpy as np
from numba import njit

from offroad_mpc.control.planning import transitions as tr
from offroad_mpc.core.errors import InputError
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.scenario import PlanningSettings
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.physics import laws

Objective = Literal["energy", "energy_drawn"]

DEFAULT_TRACTION_MARGIN = PlanningSettings().traction_margin

MODEL = "quasi-static motor (inductance dropped), held current per step, dynamic programming over position x speed"


@dataclass(frozen=True)
class OptimalCrossing:
    """A planned crossing: speeds at the step ends, and per step the held current and voltages.

    Attributes
    ----------
    position_m, speed_mps, time_s
        At the ``N + 1`` step ends [m, m/s, s].
    current_A, voltage_V
        Per step: the held current and the mean armature voltage (per motor) [A, V].
    energy_J, energy_drawn_J
        Of all motors to the finish, a run-up included (``nan`` if not feasible) [J].
    """

    objective: str
    position_m: np.ndarray
    speed_mps: np.ndarray
    time_s: np.ndarray
    voltage_V: np.ndarray
    current_A: np.ndarray
    energy_J: float
    energy_drawn_J: float
    crossing_time_s: float
    time_multiplier: float
    dx_m: float
    dv_mps: float
    feasible: bool = True
    notes: list[str] = field(default_factory=list)
    controls: int = 0
    run_up_m: float = 0.0
    run_up: "PlannedSteps | None" = None
    """The run-up backwards (distance and speed backwards, from rest at the start to rest), if any."""
    step_energy_J: np.ndarray | None = None
    """Per step of the crossing (the run-up's excluded): energy and energy drawn of all motors [J]."""
    step_energy_drawn_J: np.ndarray | None = None
    low_speed_mps: np.ndarray | None = None
    """At the ``N + 1`` step ends: the slowest speed from which the rest of the road can be driven
    and the fastest from which the speed limit can be kept (the dynamic program's feasible
    interval; None where the plan was not made on one value function) [m/s]."""
    high_speed_mps: np.ndarray | None = None

    @property
    def max_speed_mps(self) -> float:
        return float(np.max(self.speed_mps))


@dataclass(frozen=True)
class Road:
    """A planning road: step lengths and the slope of each step (steps split at slope edges), and the
    ground under each step: the peak of its friction curve (``inf``: the rigid ground, no traction
    limit) and its rolling resistance (NaN: the robot's own)."""

    position_m: np.ndarray
    slope_rad: np.ndarray
    peak_friction: np.ndarray | None = None
    rolling_resistance: np.ndarray | None = None
    curves: np.ndarray | None = None
    """Per step Burckhardt's ``(c1, c2, c3)`` of the ground at its middle (the slip loss); NaN: rigid."""

    @property
    def steps_m(self) -> np.ndarray:
        return np.diff(self.position_m)

    @cached_property
    def elevation_m(self) -> np.ndarray:
        """Elevation at the nodes, relative to the first, from the steps' slopes [m]."""
        return np.concatenate([[0.0], np.cumsum(self.steps_m * np.sin(self.slope_rad))])

    def mean_slope_rad(self, start_m: float, end_m: float) -> float:
        """The mean slope of the stretch ``[start_m, end_m]``, ``asin(rise / length)`` [rad]: a step
        over it on that slope has the stretch's elevation change exactly."""
        rise = np.interp(end_m, self.position_m, self.elevation_m) - np.interp(start_m, self.position_m, self.elevation_m)
        return math.asin(min(max(float(rise / (end_m - start_m)), -1.0), 1.0))

    def grounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(peak_friction, rolling_resistance)`` per step, the defaults filled in (not to be modified)."""
        return self._ground_arrays

    @cached_property
    def _ground_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.slope_rad)
        peak = np.full(n, np.inf) if self.peak_friction is None else np.asarray(self.peak_friction, dtype=float)
        rolling = np.full(n, np.nan) if self.rolling_resistance is None else np.asarray(self.rolling_resistance, dtype=float)
        return np.ascontiguousarray(peak), np.ascontiguousarray(rolling)

    def curve_table(self) -> np.ndarray:
        """``(c1, c2, c3)`` per step (NaN rows: rigid; not to be modified)."""
        return self._curve_array

    @cached_property
    def _curve_array(self) -> np.ndarray:
        return np.full((len(self.slope_rad), 3), np.nan) if self.curves is None else np.asarray(self.curves, dtype=float)

    def tail(self, position_m: float, j: int) -> "Road":
        """The road from ``position_m`` inside step ``j - 1`` on."""
        peak, rolling = self.grounds()
        return Road(np.concatenate([[position_m], self.position_m[j:]]), self.slope_rad[j - 1:], peak[j - 1:],
                    rolling[j - 1:], self.curve_table()[j - 1:])

    @classmethod
    def of(cls, terrain: Terrain, start_m: float, end_m: float, dx_m: float) -> "Road":
        """The stretch ``[start_m, end_m]`` of ``terrain`` on a grid of ``dx_m`` (counted from 0 along
        the road, so that receding windows share nodes).

        Slope edges at least ``dx_m`` apart are nodes (a step then has one slope, exactly); where a
        profile's edges are closer (a rough road sampled every centimetre) the grid's steps carry
        their mean slope, ``asin(dz / ds)``, so the elevation change and the potential energy stay
        exact while the planner works at its own resolution.
        """
        first = math.floor(start_m / dx_m + 1e-9) + 1
        last = math.ceil(end_m / dx_m - 1e-9)
        grid = np.arange(first, last) * dx_m
        inside = terrain.edges_m[(terrain.edges_m > start_m + 1e-9) & (terrain.edges_m < end_m - 1e-9)]
        kept = []
        previous = start_m
        for edge in inside:
            if edge - previous >= dx_m * (1 - 1e-9) and end_m - edge >= 0.01 * dx_m:
                kept.append(edge)
                previous = edge
        kept = np.asarray(kept)
        if len(kept) and len(grid):
            # the distance of each grid node to the nearest kept edge (both neighbours in the sorted edges)
            after = np.searchsorted(kept, grid)
            left = kept[np.clip(after - 1, 0, len(kept) - 1)]
            right = kept[np.clip(after, 0, len(kept) - 1)]
            distance = np.minimum(np.abs(grid - left), np.abs(grid - right))
            grid = grid[distance >= 0.5 * dx_m]
        nodes = np.unique(np.concatenate([[start_m], grid, kept, [end_m]]))
        keep = np.concatenate([[True], np.diff(nodes) > 0.01 * dx_m])
        keep[-1] = True
        nodes = nodes[keep]
        if len(nodes) > 2 and nodes[-1] - nodes[-2] <= 0.01 * dx_m:
            nodes = np.delete(nodes, -2)
        return cls.on_nodes(terrain, nodes)

    @classmethod
    def on_nodes(cls, terrain: Terrain, nodes: np.ndarray) -> "Road":
        """The road of ``terrain`` with steps between the increasing ``nodes`` [m]: each step the
        slope at its middle, or where it spans slope edges its mean slope, and its ground
        (:meth:`of`; a plan's own nodes give the road it was planned on)."""
        nodes = np.asarray(nodes, dtype=float)
        if len(nodes) < 2 or not np.all(np.diff(nodes) > 0):
            raise InputError("road: needs at least two increasing nodes")
        midpoints = 0.5 * (nodes[1:] + nodes[:-1])
        slopes = np.asarray(terrain.slope_at(midpoints), dtype=float)
        # a step that spans edges takes the mean slope of its stretch
        index = np.searchsorted(terrain.edges_m, nodes)
        spans = index[1:] != index[:-1]
        if spans.any():
            rise = np.diff(np.asarray(terrain.elevation_at(nodes), dtype=float))
            slopes = np.where(spans, np.arcsin(np.clip(rise / np.diff(nodes), -1.0, 1.0)), slopes)
        if terrain.rigid:
            return cls(nodes, slopes)
        # the ground of each step: the least adhesion of the segments it touches, the rolling
        # resistance of the ground at its middle
        padded = terrain.padded_grounds()
        peaks = np.array([laws.burckhardt_peak(g.c1, g.c2, g.c3)[1] for g in padded])
        rollings = np.array([np.nan if g.rolling_resistance is None else g.rolling_resistance for g in padded])
        first = np.searchsorted(terrain.edges_m, nodes[:-1], side="right")
        last = np.maximum(np.searchsorted(terrain.edges_m, nodes[1:], side="left"), first)
        peak = np.array([peaks[a:b + 1].min() for a, b in zip(first, last)])
        middle = np.searchsorted(terrain.edges_m, midpoints, side="right")
        curves = np.array([[g.c1, g.c2, g.c3] for g in padded])
        return cls(nodes, slopes, peak, rollings[middle], curves[middle])


@njit(cache=True)
def _interpolate(values, speeds, dv, low_v, low_value, high_v, high_value, v):
    """``V(v)`` linear in kinetic energy between nodes and the feasibility boundaries; inf outside."""
    if v < low_v * (1.0 - 1e-9) - SPEED_TOLERANCE or v > high_v * (1.0 + 1e-9) + SPEED_TOLERANCE:
        return np.inf
    m = speeds.shape[0]
    k = int(v / dv)
    if k >= m - 1:
        k = m - 2
    if k < 0:
        k = 0
    v0, v1 = speeds[k], speeds[k + 1]
    value0, value1 = values[k], values[k + 1]
    if v0 < low_v:
        v0, value0 = low_v, low_value
    if v1 > high_v:
        v1, value1 = high_v, high_value
    if v <= v0:
        return value0
    if v >= v1:
        return value1
    if not (np.isfinite(value0) and np.isfinite(value1)):
        return np.inf
    e0, e1, e = v0 * v0, v1 * v1, v * v
    weight = (e - e0) / (e1 - e0)
    return value0 + weight * (value1 - value0)


@njit(cache=True)
def _total(c, load, step, ds, v_a, current, drawn_only, multiplier, nxt, speeds, dv, lo, lv, hi, hv):
    """Stage cost (energy or energy drawn, plus multiplier x time) and interpolated cost-to-go."""
    factor = tr.slip_speed_factor(step, tr.contact_force(c, load, step[tr.G_STATIC], c[tr.C_RATIO] * v_a, current))
    v_b, dt, energy, drawn, _, _ = tr.transition(c, load, ds, v_a, current, factor)
    if np.isnan(v_b):
        return np.inf
    return (drawn if drawn_only else energy) + multiplier * dt + _interpolate(nxt, speeds, dv, lo, lv, hi, hv, v_b)


NODE_LANDING = True

GROUND_ROWS_KEPT = 8
"""Roads whose step ground rows a planner keeps (:meth:`SpatialPlanner.ground_rows`)."""

SPEED_TOLERANCE = 1e-7
"""Speeds this close to a feasibility boundary count as on it [m/s] (a plan that brakes to rest
lands on zero up to rounding)."""

GOLDEN = 0.3819660112501051
"""2 - golden ratio: the golden-section step."""


@njit(cache=True)
def _best_control(c, load, step, ds, v_a, v_max, count, refinements, drawn_only, multiplier, nxt, speeds, dv, lo,
                  lv, hi, hv):
    """``(cost-to-go, control, kind)`` of the best step from ``v_a``: the voltage limits held
    (``kind`` 1, control in V: the exact strongest acceleration and braking), and held currents
    (``kind`` 0, control in A): ``count`` evenly spaced over the admissible interval with its
    ends, coasting, holding the speed, those that end on a grid node, then a golden-section search
    of ``refinements`` steps around the best, all within the traction of the step's ground row
    ``step`` (:func:`transitions.ground_row`), the slip loss in the energy. ``(inf, nan, 0)`` when
    none is admissible."""
    args = (drawn_only, multiplier, nxt, speeds, dv, lo, lv, hi, hv)
    static, grip = step[tr.G_STATIC], step[tr.G_GRIP]
    # the converter's limits held over the step: the exact strongest acceleration and braking
    best_voltage, best_at_voltage = np.nan, np.inf
    for voltage in (c[tr.C_VOLTAGE_LIMIT], -c[tr.C_VOLTAGE_LIMIT]):
        v_b, dt, energy, drawn, _ = tr.transition_at_voltage(c, load, ds, v_a, voltage, v_max, static, grip,
                                                             _voltage_factor(c, load, step, v_a, voltage))
        if not np.isnan(v_b):
            value = (drawn if drawn_only else energy) + multiplier * dt + _interpolate(nxt, speeds, dv, lo, lv, hi, hv, v_b)
            if value < best_at_voltage:
                best_at_voltage, best_voltage = value, voltage
    lower, upper = tr.current_bounds(c, load, ds, v_a, v_max, static, grip)
    if np.isnan(lower):
        if np.isfinite(best_at_voltage):
            return best_at_voltage, best_voltage, 1
        return np.inf, np.nan, 0
    best_value = _total(c, load, step, ds, v_a, upper, *args)
    best_current = upper
    if upper - lower <= 1e-12:
        if best_at_voltage < best_value:
            return best_at_voltage, best_voltage, 1
        return best_value, best_current, 0
    span = (upper - lower) / count
    for k in range(count):
        current = lower + span * k
        value = _total(c, load, step, ds, v_a, current, *args)
        if value < best_value:
            best_value, best_current = value, current
    w_a = c[tr.C_RATIO] * v_a
    hold = (load + c[tr.C_DAMPING] * w_a) / c[tr.C_TORQUE_CONSTANT]
    for current in (0.0, hold):
        if lower < current < upper:
            value = _total(c, load, step, ds, v_a, current, *args)
            if value < best_value:
                best_value, best_current = value, current
    # the currents that end the step on a node of the speed grid (no interpolation there)
    slowest = tr.transition(c, load, ds, v_a, lower)[0]
    fastest = tr.transition(c, load, ds, v_a, upper)[0]
    if NODE_LANDING and not np.isnan(slowest) and not np.isnan(fastest):
        first = max(int(math.ceil(slowest / dv - 1e-9)), 0)
        last = min(int(math.floor(fastest / dv + 1e-9)), speeds.shape[0] - 1)
        for k in range(first, last + 1):
            current = tr.current_for_end_speed(c, load, ds, w_a, c[tr.C_RATIO] * speeds[k])
            if lower < current < upper:
                value = _total(c, load, step, ds, v_a, current, *args)
                if value < best_value:
                    best_value, best_current = value, current
    if not np.isfinite(best_value):
        if np.isfinite(best_at_voltage):
            return best_at_voltage, best_voltage, 1
        return best_value, best_current, 0
    a = max(lower, best_current - span)
    b = min(upper, best_current + span)
    x1 = a + GOLDEN * (b - a)
    x2 = b - GOLDEN * (b - a)
    f1 = _total(c, load, step, ds, v_a, x1, *args)
    f2 = _total(c, load, step, ds, v_a, x2, *args)
    for _ in range(refinements):
        if f1 <= f2:
            b, x2, f2 = x2, x1, f1
            x1 = a + GOLDEN * (b - a)
            f1 = _total(c, load, step, ds, v_a, x1, *args)
        else:
            a, x1, f1 = x1, x2, f2
            x2 = b - GOLDEN * (b - a)
            f2 = _total(c, load, step, ds, v_a, x2, *args)
    if f1 < best_value:
        best_value, best_current = f1, x1
    if f2 < best_value:
        best_value, best_current = f2, x2
    if best_at_voltage < best_value:
        return best_at_voltage, best_voltage, 1
    return best_value, best_current, 0


@njit(cache=True)
def _voltage_factor(c, load, step, v_a, voltage):
    """The slip speed factor of a held-voltage step, at the force of its start (rigid current)."""
    if np.isnan(step[tr.G_C1]):
        return 1.0
    w_a = c[tr.C_RATIO] * v_a
    current = laws.net_armature_voltage_V(voltage, 1.0 if voltage >= 0.0 else -1.0, c[tr.C_BRUSH], 0.0)
    current = (current - c[tr.C_TORQUE_CONSTANT] * w_a) / c[tr.C_RESISTANCE]
    return tr.slip_speed_factor(step, tr.contact_force(c, load, step[tr.G_STATIC], w_a, current))


@njit(cache=True)
def _extreme_end_speed(c, load, step, ds, v_a, v_max, accelerate):
    """End speed of the strongest acceleration (or braking) from ``v_a``: the better of the
    voltage limit held and the extreme admissible held current; NaN if neither is admissible."""
    limit = c[tr.C_VOLTAGE_LIMIT] if accelerate else -c[tr.C_VOLTAGE_LIMIT]
    static, grip = step[tr.G_STATIC], step[tr.G_GRIP]
    best = tr.transition_at_voltage(c, load, ds, v_a, limit, v_max, static, grip,
                                    _voltage_factor(c, load, step, v_a, limit))[0]
    lower, upper = tr.current_bounds(c, load, ds, v_a, v_max, static, grip)
    if not np.isnan(lower):
        held = tr.transition(c, load, ds, v_a, upper if accelerate else lower)[0]
        if np.isnan(best) or (not np.isnan(held) and ((held > best) if accelerate else (held < best))):
            best = held
    return best


@njit(cache=True)
def _boundary_speed(c, load, step, ds, target, v_max, strongest):
    """Speed at the start of a step from which the strongest acceleration (``strongest``) ends
    exactly at ``target``, or the strongest braking does; by bisection (the end speed of either
    grows with the start speed)."""
    low, high = 0.0, v_max
    for _ in range(60):
        middle = 0.5 * (low + high)
        v_b = _extreme_end_speed(c, load, step, ds, middle, v_max, strongest)
        if np.isnan(v_b):
            if strongest:
                low = middle
            else:
                high = middle
            continue
        if (v_b < target) if strongest else (v_b <= target + SPEED_TOLERANCE):
            low = middle
        else:
            high = middle
    return high if strongest else low


@njit(cache=True)
def _backward(c, steps, slopes, rolling, ground, speeds, dv, v_max, drawn_only, multiplier, count, refinements,
              terminal, terminal_low, terminal_high, terminal_low_value, terminal_high_value, values, low_v, low_value,
              high_v, high_value):
    """Fill ``values[j, i]`` (``N + 1`` x nodes) and the feasibility boundaries of every position."""
    n_steps = steps.shape[0]
    m = speeds.shape[0]
    values[n_steps, :] = terminal
    low_v[n_steps], high_v[n_steps] = terminal_low, terminal_high
    low_value[n_steps] = terminal_low_value
    high_value[n_steps] = terminal_high_value
    for j in range(n_steps - 1, -1, -1):
        ds = steps[j]
        load = tr.load_torque(c, slopes[j], rolling[j])
        step = ground[j]
        nxt = values[j + 1]
        lo_next, hi_next = low_v[j + 1], high_v[j + 1]
        lv_next, hv_next = low_value[j + 1], high_value[j + 1]
        # the feasible interval at j: the slowest start that still reaches lo_next by accelerating
        # as hard as allowed, the fastest that still brakes down to hi_next (nodes outside it are
        # infeasible: only those inside are optimised)
        if not np.isfinite(lo_next) or lo_next > hi_next:
            low_v[j], high_v[j] = np.inf, -np.inf
            low_value[j] = high_value[j] = np.inf
            values[j, :] = np.inf
            continue
        low = 0.0
        reach = _extreme_end_speed(c, load, step, ds, 0.0, v_max, True)
        if np.isnan(reach) or reach < lo_next:
            low = _boundary_speed(c, load, step, ds, lo_next, v_max, True)
        high = v_max
        slowest = _extreme_end_speed(c, load, step, ds, v_max, v_max, False)
        if np.isnan(slowest) or slowest > hi_next:
            high = _boundary_speed(c, load, step, ds, hi_next, v_max, False)
        low_v[j], high_v[j] = low, high
        low_value[j] = _best_control(c, load, step, ds, low, v_max, count, refinements, drawn_only, multiplier, nxt, speeds,
                                     dv, lo_next, lv_next, hi_next, hv_next)[0]
        high_value[j] = _best_control(c, load, step, ds, high, v_max, count, refinements, drawn_only, multiplier, nxt, speeds,
                                      dv, lo_next, lv_next, hi_next, hv_next)[0]
        for i in range(m):
            if speeds[i] < low * (1.0 - 1e-9) - SPEED_TOLERANCE or speeds[i] > high * (1.0 + 1e-9) + SPEED_TOLERANCE:
                values[j, i] = np.inf
            else:
                values[j, i] = _best_control(c, load, step, ds, speeds[i], v_max, count, refinements, drawn_only, multiplier,
                                             nxt, speeds, dv, lo_next, lv_next, hi_next, hv_next)[0]


@njit(cache=True)
def _node_or(values, speeds, dv, v):
    """The value at the node nearest to ``v`` (the terminal's boundaries lie on nodes)."""
    k = int(round(v / dv))
    k = min(max(k, 0), speeds.shape[0] - 1)
    return values[k]


@njit(cache=True)
def _forward(c, steps, slopes, rolling, ground, speeds, dv, v_max, drawn_only, multiplier, count, refinements, values,
             low_v, low_value, high_v, high_value, v0, out_speed, out_time, out_current, out_voltage, out_energy, out_drawn):
    """The plan from speed ``v0`` at the first position; returns False where no control is admissible."""
    n_steps = steps.shape[0]
    v = v0
    out_speed[0] = v0
    out_time[0] = 0.0
    for j in range(n_steps):
        ds = steps[j]
        load = tr.load_torque(c, slopes[j], rolling[j])
        best, control, kind = _best_control(c, load, ground[j], ds, v, v_max, count, refinements, drawn_only, multiplier,
                                            values[j + 1], speeds, dv, low_v[j + 1], low_value[j + 1], high_v[j + 1],
                                            high_value[j + 1])
        if not np.isfinite(best):
            return False
        if kind == 1:
            v_b, dt, energy, drawn, mean_current = tr.transition_at_voltage(
                c, load, ds, v, control, v_max, ground[j, tr.G_STATIC], ground[j, tr.G_GRIP],
                _voltage_factor(c, load, ground[j], v, control))
            out_current[j] = mean_current
            out_voltage[j] = control
        else:
            factor = tr.slip_speed_factor(ground[j], tr.contact_force(c, load, ground[j, tr.G_STATIC], c[tr.C_RATIO] * v,
                                                                      control))
            v_b, dt, energy, drawn, voltage_a, voltage_b = tr.transition(c, load, ds, v, control, factor)
            out_current[j] = control
            out_voltage[j] = 0.5 * (voltage_a + voltage_b)
        out_energy[j] = energy
        out_drawn[j] = drawn
        out_time[j + 1] = out_time[j] + dt
        out_speed[j + 1] = v_b
        v = v_b
    return True


@dataclass
class ValueFunction:
    """``V_j(v)`` on a road and the feasible speed interval at each of its positions."""

    road: Road
    multiplier: float
    values: np.ndarray
    low_speed: np.ndarray
    low_value: np.ndarray
    high_speed: np.ndarray
    high_value: np.ndarray

    def feasible(self, j: int, speed: float) -> bool:
        return bool(self.low_speed[j] - 1e-9 <= speed <= self.high_speed[j] + 1e-9)


@dataclass
class PlannedSteps:
    """A plan along a road from a start speed: per node and per step, as :func:`_forward` fills it."""

    road: Road
    speed_mps: np.ndarray
    time_s: np.ndarray
    current_A: np.ndarray
    voltage_V: np.ndarray
    energy_J: np.ndarray
    energy_drawn_J: np.ndarray


class SpatialPlanner:
    """The dynamic program of the crossing: one planner for the optimum and the economic MPC.

    Parameters
    ----------
    params
        The robot.
    objective
        ``"energy_drawn"`` (no credit for regeneration: what a battery that takes no charge sees)
        or ``"energy"`` (regeneration credited).
    speed_limit_mps
        Highest speed planned [m/s].
    dx_m, dv_mps
        Position step and speed-grid step [m, m/s].
    controls
        Intervals of the even sampling of each node's admissible currents (ends included).
    refinements
        Golden-section steps around the best sample (each shrinks the bracket by 0.618).
    traction_margin
        Share of the adhesion a plan leaves unused on a slip ground: no step asks more tangential
        force of a driven wheel than ``(1 - margin) mu_peak N_d`` (:mod:`transitions`).
    """

    def __init__(self, params: RobotParams, objective: Objective, speed_limit_mps: float, dx_m: float, dv_mps: float,
                 controls: int = 12, refinements: int = 12, traction_margin: float = DEFAULT_TRACTION_MARGIN) -> None:
        if objective not in ("energy", "energy_drawn"):
            raise InputError(f"objective = {objective!r} is invalid: 'energy' or 'energy_drawn'")
        for name, value, high in (("dx_m", dx_m, 1.0), ("dv_mps", dv_mps, 1.0), ("speed_limit_mps", speed_limit_mps, 100.0)):
            if not (np.isfinite(value) and 0 < value <= high):
                raise InputError(f"{name} = {value!r} is invalid (allowed range (0, {high:g}])")
        if not 2 <= controls <= 1000:
            raise InputError(f"controls = {controls!r} is invalid (allowed range [2, 1000])")
        if not 0 <= refinements <= 100:
            raise InputError(f"refinements = {refinements!r} is invalid (allowed range [0, 100])")
        if not (np.isfinite(traction_margin) and 0 <= traction_margin < 1):
            raise InputError(f"traction_margin = {traction_margin!r} is invalid (allowed range [0, 1))")
        self.traction_margin = float(traction_margin)
        self.params = params
        self.objective = objective
        self.dx = float(dx_m)
        self.speed_limit = float(speed_limit_mps)
        count = max(1, int(math.ceil(speed_limit_mps / dv_mps - 1e-9)))
        self.dv = speed_limit_mps / count
        self.speeds = np.linspace(0.0, speed_limit_mps, count + 1)
        self.controls = int(controls)
        self.refinements = int(refinements)
        self._constants = tr.robot_constants(params)
        self._ground_rows: dict[int, tuple[Road, tuple[np.ndarray, np.ndarray]]] = {}

    @property
    def drawn_only(self) -> bool:
        return self.objective == "energy_drawn"

    def ground_rows(self, road: Road) -> tuple[np.ndarray, np.ndarray]:
        """``(rolling resistance, ground rows)`` of every step of ``road`` (:func:`transitions.ground_row`,
        what :meth:`best_control_on` reads), kept for the last :data:`GROUND_ROWS_KEPT` roads (a
        re-plan's road is read by its value function, its plans and every control step on it)."""
        kept = self._ground_rows.get(id(road))
        if kept is not None and kept[0] is road:
            return kept[1]
        peak, rolling = road.grounds()
        rows = [self._ground_row(a, mu, f, curve) for a, mu, f, curve in zip(road.slope_rad, peak, rolling, road.curve_table())]
        table = np.ascontiguousarray(np.array(rows, dtype=float).reshape(len(rows), 6))
        self._keep_ground_rows(road, (rolling, table))
        return rolling, table

    def _keep_ground_rows(self, road: Road, grounds: tuple[np.ndarray, np.ndarray]) -> None:
        if len(self._ground_rows) >= GROUND_ROWS_KEPT:
            self._ground_rows.pop(next(iter(self._ground_rows)))
        self._ground_rows[id(road)] = (road, grounds)

    def _ground_row(self, slope_rad: float, peak_friction: float, rolling_resistance: float, curve) -> np.ndarray:
        c = self._constants
        normal = laws.normal_load_N(c[tr.C_DRIVEN_WEIGHT], math.cos(slope_rad))
        return tr.ground_row(tr.static_force(c, float(slope_rad), float(rolling_resistance)),
                             tr.traction(c, float(slope_rad), float(peak_friction), self.traction_margin),
                             None if curve is None or np.isnan(curve[0]) else tuple(curve), normal)

    def values(self, road: Road, multiplier: float = 0.0, terminal: np.ndarray | None = None,
               terminal_speed_max_mps: float | None = None,
               boundary: tuple[float, float, float, float] | None = None) -> ValueFunction:
        """The value function on ``road`` with ``terminal`` values at its end (default 0: free end speed).

        ``boundary``: the terminal's feasible interval and the values on its ends, ``(low_speed,
        low_value, high_speed, high_value)``, when the terminal is another value function's first
        row (default: the interval of its finite nodes)."""
        steps = len(road.slope_rad)
        m = len(self.speeds)
        final = np.zeros(m) if terminal is None else np.asarray(terminal, dtype=float).copy()
        high = self.speed_limit
        if terminal_speed_max_mps is not None:
            high = min(high, float(terminal_speed_max_mps))
            final[self.speeds > high + 1e-12] = np.inf
        finite = np.flatnonzero(np.isfinite(final))
        if len(finite) == 0:
            raise InputError("planner: the terminal values admit no speed")
        if boundary is None:
            low = float(self.speeds[finite[0]])
            high = min(high, float(self.speeds[finite[-1]]))
            low_value = float(_node_or(final, self.speeds, self.dv, low))
            high_value = float(_node_or(final, self.speeds, self.dv, high))
        else:
            low, low_value, high, high_value = (float(b) for b in boundary)
        values = np.empty((steps + 1, m))
        arrays = [np.empty(steps + 1) for _ in range(4)]
        _backward(self._constants, np.ascontiguousarray(road.steps_m), np.ascontiguousarray(road.slope_rad),
                  *self.ground_rows(road), self.speeds,
                  self.dv, self.speed_limit, self.drawn_only, float(multiplier), self.controls, self.refinements, final, low, high,
                  low_value, high_value, values, arrays[0], arrays[1], arrays[2], arrays[3])
        return ValueFunction(road, float(multiplier), values, arrays[0], arrays[1], arrays[2], arrays[3])

    def plan(self, value: ValueFunction, start_speed_mps: float) -> PlannedSteps | None:
        """The plan from ``start_speed_mps`` at the road's first position (None if infeasible there)."""
        road = value.road
        steps = len(road.slope_rad)
        speed, time = np.empty(steps + 1), np.empty(steps + 1)
        per_step = [np.empty(steps) for _ in range(4)]
        ok = _forward(self._constants, np.ascontiguousarray(road.steps_m), np.ascontiguousarray(road.slope_rad),
                      *self.ground_rows(road), self.speeds, self.dv, self.speed_limit, self.drawn_only, value.multiplier, self.controls, self.refinements,
                      value.values, value.low_speed, value.low_value, value.high_speed, value.high_value,
                      float(start_speed_mps), speed, time, *per_step)
        if not ok:
            return None
        return PlannedSteps(road, speed, time, *per_step)

    def plan_from(self, value: ValueFunction, position_m: float, speed_mps: float) -> PlannedSteps | None:
        """The plan from a state between the road's nodes: a partial first step to the next node,
        then along the value function (None if infeasible)."""
        road = value.road
        j = int(np.searchsorted(road.position_m, position_m + 1e-9))
        if j == 0 or j >= len(road.position_m):
            return None
        tail = road.tail(position_m, j)
        rolling, table = self.ground_rows(road)  # the tail's steps are the road's from j - 1 on
        self._keep_ground_rows(tail, (np.ascontiguousarray(rolling[j - 1:]), np.ascontiguousarray(table[j - 1:])))
        arrays = [np.concatenate([a[j:j + 1], a[j:]]) for a in (value.values, value.low_speed, value.low_value,
                                                               value.high_speed, value.high_value)]
        return self.plan(ValueFunction(tail, value.multiplier, *arrays), speed_mps)

    def value_at(self, value: ValueFunction, node: int, speed_mps: float) -> float:
        """``V`` at the road's node ``node`` and a speed between the grid's nodes (inf if infeasible)."""
        return float(_interpolate(value.values[node], self.speeds, self.dv, value.low_speed[node], value.low_value[node],
                                  value.high_speed[node], value.high_value[node], float(speed_mps)))

    def step_limits(self, slope_rad: float, peak_friction: float = np.inf, rolling_resistance: float = np.nan,
                    curve=None) -> tuple[float, float, float]:
        """``(load torque, static force, traction)`` of a step on ``slope_rad`` over a ground with
        ``peak_friction`` and ``rolling_resistance`` (defaults: rigid, the robot's own)."""
        row = self._ground_row(slope_rad, peak_friction, rolling_resistance, curve)
        return tr.load_torque(self._constants, float(slope_rad), float(rolling_resistance)), row[tr.G_STATIC], row[tr.G_GRIP]

    def best_control(self, value: ValueFunction, node: int, slope_rad: float, ds: float, speed_mps: float,
                     peak_friction: float = np.inf, rolling_resistance: float = np.nan, curve=None
                     ) -> tuple[float, float, int]:
        """``(cost-to-go, control, kind)`` of the best step of length ``ds`` on ``slope_rad`` (over a
        ground with ``peak_friction``, ``rolling_resistance`` and Burckhardt ``curve``, default rigid)
        from ``speed_mps`` to the road's node ``node``: ``kind`` 0 a held current [A], 1 a held voltage
        [V] (``(inf, nan, 0)`` if none is admissible)."""
        load = tr.load_torque(self._constants, float(slope_rad), float(rolling_resistance))
        row = self._ground_row(slope_rad, peak_friction, rolling_resistance, curve)
        return self.best_control_on(value, node, load, row, ds, speed_mps)

    def best_control_on(self, value: ValueFunction, node: int, load: float, row: np.ndarray, ds: float,
                        speed_mps: float) -> tuple[float, float, int]:
        """:meth:`best_control` on a step given by its shaft ``load`` torque [N m] and its ground
        ``row`` (:meth:`ground_rows`)."""
        return _best_control(self._constants, float(load), row, float(ds), float(speed_mps), self.speed_limit, self.controls,
                             self.refinements, self.drawn_only, value.multiplier, value.values[node], self.speeds, self.dv,
                             value.low_speed[node], value.low_value[node], value.high_speed[node],
                             value.high_value[node])


def least_multiplier(duration: "Callable[[float], float]", window_s: float, start: float = 0.0,
                     slack: float = 2e-3, iterations: int = 24) -> tuple[float, bool]:
    """The smallest time multiplier ``lambda >= 0`` whose plan takes at most ``window_s`` (``start``:
    a first guess of it, e.g. from a coarser grid).

    ``duration(lambda)`` is the planned time (inf where infeasible); it falls as ``lambda`` grows, in
    steps (plans are discrete). The bracket is grown by factors of four, then closed by regula
    falsi (Illinois), each point kept at least a tenth of the bracket from its ends, until the
    plan ends within ``slack`` of the window or the bracket is 1e-4 of its upper end. Returns
    ``(lambda, found)``; not found: no multiplier up to 1e6 J/s meets the window.
    """
    low, time_low = 0.0, duration(0.0)
    if time_low <= window_s:
        return 0.0, True
    high = start if start > 0.0 else 0.05
    time_high = duration(high)
    while time_high > window_s:
        if high > 1e6:
            return high, False
        low, time_low = high, time_high
        high *= 4.0
        time_high = duration(high)
    side = 0
    for _ in range(iterations):
        if time_high >= window_s * (1.0 - slack) or high - low <= 1e-4 * high:
            break
        f_low = time_low - window_s if np.isfinite(time_low) else window_s
        f_high = time_high - window_s
        guess = high - f_high * (high - low) / (f_high - f_low) if f_high != f_low else 0.5 * (low + high)
        margin = 0.1 * (high - low)
        guess = min(max(guess, low + margin), high - margin)
        time_guess = duration(guess)
        if time_guess <= window_s:
            high, time_high = guess, time_guess
            if side == 1:
                time_low = window_s + 0.5 * (time_low - window_s)  # Illinois: halve the stale end's weight
            side = 1
        else:
            low, time_low = guess, time_guess
            side = -1
    return high, True


RUN_UPS_M = (0.5, 1.0, 2.0, 4.0, 8.0)
"""Run-ups backwards onto the level road behind the start that a crossing may begin with, tried in
this order where a crossing from rest at the start is impossible [m]."""


@dataclass
class Legs:
    """A crossing as planned: an optional run-up (driving backwards, rest to rest, in mirrored
    coordinates: distance and speed backwards) and the crossing from rest behind the start."""

    run_up_m: float
    run_up: PlannedSteps | None
    crossing: PlannedSteps
    value: ValueFunction | None = None
    """The crossing's value function (its feasible speed interval at every node)."""

    @property
    def time_s(self) -> float:
        return float((self.run_up.time_s[-1] if self.run_up is not None else 0.0) + self.crossing.time_s[-1])


def plan_legs(planner: SpatialPlanner, terrain: Terrain, run_up_m: float, multiplier: float = 0.0,
              terminal_speed_max_mps: float | None = None) -> Legs | None:
    """The plan from rest at the start with a run-up of ``run_up_m`` (0: none), None if infeasible."""
    run_up = None
    if run_up_m > 0.0:
        level = Terrain.from_segments([(run_up_m, 0.0)], name="run-up", ground=terrain.grounds[0])
        run_up = planner.plan(planner.values(Road.of(level, 0.0, run_up_m, planner.dx), multiplier,
                                             terminal_speed_max_mps=0.0), 0.0)
        if run_up is None:
            return None
    road = Road.of(terrain, -run_up_m, terrain.finish_m, planner.dx)
    value = planner.values(road, multiplier, terminal_speed_max_mps=terminal_speed_max_mps)
    crossing = planner.plan(value, 0.0)
    return None if crossing is None else Legs(run_up_m, run_up, crossing, value)


def optimal_crossing(
    params: RobotParams,
    terrain: Terrain,
    window_s: float,
    objective: Objective,
    speed_limit_mps: float,
    dx_m: float,
    dv_mps: float,
    terminal_speed_max_mps: float | None = None,
    controls: int = 12,
    refinements: int = 12,
    run_ups_m: tuple[float, ...] = RUN_UPS_M,
    multiplier_guess: float = 0.0,
    traction_margin: float = DEFAULT_TRACTION_MARGIN,
) -> OptimalCrossing:
    """Energy-optimal crossing from rest at the start to the finish line within ``window_s``.

    Where no plan from rest at the start reaches the finish, the crossing may begin with a run-up
    backwards (the shortest of ``run_ups_m`` that makes it possible). The time limit is met by the
    least multiplier on time whose plan fits (:func:`least_multiplier`, from ``multiplier_guess``).

    Raises
    ------
    InputError
        For grid steps or limits out of range.
    """
    if not (np.isfinite(window_s) and 0 < window_s <= 1e6):
        raise InputError(f"window_s = {window_s!r} is invalid (allowed range (0, 1e6] s)")
    planner = SpatialPlanner(params, objective, speed_limit_mps, dx_m, dv_mps, controls, refinements, traction_margin)
    common = dict(objective=objective, dx_m=planner.dx, dv_mps=planner.dv, controls=planner.controls)
    legs = None
    for run_up in (0.0, *run_ups_m):
        legs = plan_legs(planner, terrain, run_up, 0.0, terminal_speed_max_mps)
        if legs is not None:
            break
    if legs is None:
        return OptimalCrossing(position_m=np.array([0.0]), speed_mps=np.array([0.0]), time_s=np.array([0.0]),
                               voltage_V=np.array([]), current_A=np.array([]), energy_J=float("nan"),
                               energy_drawn_J=float("nan"), crossing_time_s=float("nan"), time_multiplier=0.0,
                               feasible=False, notes=["no admissible speed profile reaches the finish within the limits, "
                                                      f"from rest or after a run-up of up to {max(run_ups_m, default=0):g} m"],
                               **common)
    run_up = legs.run_up_m
    multiplier = 0.0
    if legs.time_s > window_s:
        plans: dict[float, Legs | None] = {}

        def duration(value: float) -> float:
            plans[value] = plan_legs(planner, terrain, run_up, value, terminal_speed_max_mps)
            return np.inf if plans[value] is None else plans[value].time_s

        multiplier, found = least_multiplier(duration, window_s, start=multiplier_guess)
        if found or plans.get(multiplier) is not None:
            legs = plans[multiplier]
    feasible = bool(legs.time_s <= window_s * (1 + 1e-9))
    notes = [] if feasible else [f"the fastest plan takes {legs.time_s:.2f} s, beyond the {window_s:g} s window"]
    back = legs.run_up
    before = float(back.time_s[-1]) if back is not None else 0.0
    if back is not None:
        notes.append(f"begins with a run-up of {run_up:g} m backwards onto the level road behind the start")
    crossing = legs.crossing
    return OptimalCrossing(
        position_m=crossing.road.position_m, speed_mps=crossing.speed_mps, time_s=before + crossing.time_s,
        voltage_V=crossing.voltage_V, current_A=crossing.current_A,
        energy_J=float(np.sum(crossing.energy_J) + (np.sum(back.energy_J) if back is not None else 0.0)),
        energy_drawn_J=float(np.sum(crossing.energy_drawn_J) + (np.sum(back.energy_drawn_J) if back is not None else 0.0)),
        crossing_time_s=legs.time_s, time_multiplier=multiplier, feasible=feasible, notes=notes, run_up_m=run_up,
        run_up=back, step_energy_J=crossing.energy_J, step_energy_drawn_J=crossing.energy_drawn_J,
        low_speed_mps=legs.value.low_speed, high_speed_mps=legs.value.high_speed, **common,
    )
