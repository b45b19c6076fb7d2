"""A command held for a whole control period along a planned road: shared by the economic MPC and
the plan tracker.

A controller's command is held on the converter for its period (20 ms), which at speed spans
several grid steps of the plan (3 m/s x 20 ms = 6 cm against 2 cm). Chosen for the step to the
next node only, the held command carries the robot across the plan's feasible speed interval
between the nodes: riding the speed limit down a drop into a kink, arriving at a crest with just
enough speed. The functions here plan and check the held step over the stretch the period covers:

* :func:`held_node`: the grid node nearest to where the period ends (the step is planned to it,
  over that stretch's mean slope, :meth:`Road.mean_slope_rad`);
* :func:`keep_in_interval`: the held current that keeps the speed inside the feasible interval
  at every node the period passes (the boundary current where it would leave it);
* :class:`Breakaway` and :func:`breakaway_current`: a robot at rest where its plan moves on
  (creeping to a drop's edge, the plan's step carrying its stretch's mean slope while the ground
  under the wheels is too gentle to overcome rolling resistance) breaks away on the slope under
  its wheels;
* :func:`held_voltage`: the armature voltage that gives a held current at the speed the model
  expects half a period ahead.
"""

from __future__ import annotations

import numpy as np

from offroad_mpc.control.planning import transitions as tr
from offroad_mpc.control.planning.spatial_dp import Road, SpatialPlanner
from offroad_mpc.core.params import RobotParams
from offroad_mpc.physics import laws


STOPPED_MPS = 1e-3
"""Below this ground speed the robot counts as at rest [m/s]."""

CREEP_SPEED_MPS = 0.02
"""Below this measured speed a plan that moves on gets at least the breakaway current (when set) ..."""

RELEASE_SPEED_MPS = 0.1
"""... until the robot is this fast (a hysteresis: else it creeps on at the edge of moving)."""

STUCK_PERIODS = 2
"""A robot at rest (below :data:`STOPPED_MPS`) short of the finish for this many control periods
while it plans to move on is stuck: it breaks away (:data:`STUCK_BREAKAWAY_MPS2`) even where no
breakaway is set."""

STUCK_BREAKAWAY_MPS2 = 0.1
"""Breakaway acceleration of a stuck robot, and the uncertain world's [m/s^2]. The plan's steps
carry the mean slope of their stretch: creeping to rest at a drop's edge, where the first step's
mean slope falls but the ground under the wheels is still too gentle to overcome rolling
resistance, the plan coasts and the robot stays (double-dip-2-m6.5 of the corpus: at rest 11 cm
before the edge, -0.7 deg under it, -1.4 deg over the step)."""


def same_ground(peaks: np.ndarray, rollings: np.ndarray, curves: np.ndarray, i: int, k: int) -> bool:
    """Whether steps ``i`` and ``k`` of a road lie on one ground (adhesion, rolling resistance, slip curve)."""
    same_rolling = rollings[i] == rollings[k] or (np.isnan(rollings[i]) and np.isnan(rollings[k]))
    return bool(peaks[i] == peaks[k] and same_rolling and np.array_equal(curves[i], curves[k], equal_nan=True))


def held_node(road: Road, x: float, v: float, j: int, period_s: float, peaks: np.ndarray, rollings: np.ndarray) -> int:
    """The node of ``road`` nearest to where a control period of ``period_s`` [s] from ``(x, v)``
    ends, at least ``j``, on one ground from ``x`` (a change of ground ends the stretch at its edge)."""
    positions = road.position_m
    reach = x + v * period_s
    k = int(np.searchsorted(positions, reach))
    if k >= len(positions):
        k = len(positions) - 1
    elif k > 0 and reach - positions[k - 1] < positions[k] - reach:
        k -= 1
    if k <= j:
        return j
    step = max(j - 1, 0)
    curves = road.curve_table()
    for i in range(step + 1, k):
        if not same_ground(peaks, rollings, curves, i, step):
            return max(i, j)
    return k


def keep_in_interval(planner: SpatialPlanner, constants: np.ndarray, road: Road, low_speed: np.ndarray,
                     high_speed: np.ndarray, x: float, v: float, current: float, ground, period_s: float,
                     high_slack_mps: float = 0.0) -> float | None:
    """The held current that keeps the state inside the feasible speed interval ``[low_speed,
    high_speed]`` (at ``road``'s nodes) at every node the robot passes within one control period
    of ``period_s`` from ``(x, v)`` (and where the period ends), or None if ``current`` [A]
    already does.

    At each node passed, the held current's speed (over that stretch's mean slope) is checked
    against the interval there; where it leaves it (above: by more than ``high_slack_mps``), the
    current is replaced by the one that ends that stretch on the boundary (the most restrictive
    one; keeping the upper bound comes first; within the current limit and the traction of
    ``ground``, ``(peak friction, rolling resistance, curve)`` of the step at ``x``).
    ``constants``: :func:`transitions.robot_constants` of the planner's robot.
    """
    distance = v * period_s
    positions = road.position_m
    if distance < 0.5 * planner.dx:
        return None  # within one step to the next node: the step itself is the check
    reach = x + distance
    first = int(np.searchsorted(positions, x + 1e-9))
    last = int(np.searchsorted(positions, reach))
    if first >= len(positions):
        return None
    ends = list(positions[first:min(last, len(positions) - 1) + 1])
    if reach < positions[-1] and reach not in ends:
        ends.append(reach)
    c = constants
    w = c[tr.C_RATIO] * v
    lowest, highest = -np.inf, np.inf
    for end in ends:
        stretch = end - x
        if stretch <= 1e-9:
            continue
        slope = road.mean_slope_rad(x, end)
        load = tr.load_torque(c, slope, float(ground[1]))
        low = float(np.interp(end, positions, low_speed))
        high = float(np.interp(end, positions, high_speed))
        if not (np.isfinite(low) and np.isfinite(high) and low <= high):
            continue
        after = tr.transition(c, load, stretch, v, current)[0]
        after = 0.0 if np.isnan(after) else after  # it would stop within the stretch
        if after > high + high_slack_mps + 1e-6:
            highest = min(highest, tr.current_for_end_speed(c, load, stretch, w, c[tr.C_RATIO] * high))
        elif after < low - 1e-6:
            lowest = max(lowest, tr.current_for_end_speed(c, load, stretch, w, c[tr.C_RATIO] * low))
    if not (np.isfinite(highest) or np.isfinite(lowest)):
        return None
    kept = highest if np.isfinite(highest) else lowest  # keeping the limit comes first
    load, static, grip = planner.step_limits(float(road.slope_rad[max(first - 1, 0)]), *ground)
    limit = planner.params.current_limit_A
    lower, upper = -limit, limit
    if np.isfinite(grip):
        lower = max(lower, tr.current_for_force(c, load, static, w, -grip))
        upper = min(upper, tr.current_for_force(c, load, static, w, grip))
    return min(max(float(kept), lower), upper) if np.isfinite(kept) else None


class Breakaway:
    """When a plan that moves on gets at least the breakaway current: a breakaway acceleration
    set (the uncertain world's), or a robot stuck at rest for :data:`STUCK_PERIODS` periods, until
    the robot is released (:data:`RELEASE_SPEED_MPS` where one is set, else
    :data:`CREEP_SPEED_MPS`: a stuck robot only needs to move)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.rest_periods = 0
        self.active = False
        self.count = 0
        """Breakaways begun."""

    def observe(self, at_rest: bool) -> None:
        """Count the periods the robot has been at rest short of the finish (``at_rest``)."""
        self.rest_periods = self.rest_periods + 1 if at_rest else 0

    def rate(self, acceleration_mps2: float | None) -> float | None:
        """The breakaway acceleration in force now [m/s^2]: ``acceleration_mps2`` if set, else (a
        stuck robot) :data:`STUCK_BREAKAWAY_MPS2` until it is released, else None."""
        if acceleration_mps2 is not None:
            return acceleration_mps2
        if self.active or self.rest_periods >= STUCK_PERIODS:
            return STUCK_BREAKAWAY_MPS2
        return None

    def engage(self, speed_mps: float, acceleration_mps2: float | None) -> bool:
        """Whether the robot at ``speed_mps`` breaks away now (with a rate in force: :meth:`rate`):
        below :data:`CREEP_SPEED_MPS`, and once breaking away until it is released."""
        was = self.active
        release = RELEASE_SPEED_MPS if acceleration_mps2 is not None else CREEP_SPEED_MPS
        self.active = speed_mps < (release if self.active else CREEP_SPEED_MPS)
        self.count += self.active and not was
        return self.active


def breakaway_current(params: RobotParams, constants: np.ndarray, slope_rad: float, motor_speed_rad_s: float,
                      rate_mps2: float, level_if_falling: bool = True) -> float:
    """The current that accelerates the planning robot at ``rate_mps2`` [m/s^2] from where it
    stands, at ``motor_speed_rad_s``, on ``slope_rad`` (``level_if_falling``: level where that is
    downhill, a map's slope may be wrong by more than a gentle fall) [A]."""
    p = params
    torque = (tr.load_torque(constants, max(slope_rad, 0.0) if level_if_falling else slope_rad)
              + p.damping_Nm_s_per_rad * motor_speed_rad_s
              + p.effective_inertia_kg_m2 * p.motor_speed_rad_s(rate_mps2))
    return min(torque / p.torque_constant_Nm_per_A, p.current_limit_A)


def held_voltage(params: RobotParams, current: float, motor_speed_rad_s: float, load: float, period_s: float) -> float:
    """The armature voltage that gives ``current`` [A] at the speed the model expects half a
    period ahead of ``motor_speed_rad_s`` under the model's ``load`` torque [N m], within the
    converter's limit [V]."""
    p = params
    w = motor_speed_rad_s
    w_mid = w + 0.5 * period_s * laws.shaft_acceleration(current, w, load, p.torque_constant_Nm_per_A,
                                                         p.damping_Nm_s_per_rad, p.effective_inertia_kg_m2)
    # the brush drop with the robot's own current band: a coasting (zero) current needs exactly the back-emf
    voltage = laws.quasi_static_voltage_V(current, w_mid, p.armature_resistance_ohm, p.torque_constant_Nm_per_A,
                                          p.brush_drop_fraction, p.brush_current_band_A)
    return min(max(float(voltage), -p.voltage_limit_V), p.voltage_limit_V)
