"""The plant: two identical PM DC motors with gearboxes driving the robot along a terrain profile.

Per motor (thesis 2-1, 2-2, 2-6 with the vehicle inertia folded in; docs/model.md)::

    L_a dI/dt   = V_a - V_brush - R_a I - K_a w,        V_brush = 0.02 |V_a| s_I(I)
    J_eff dw/dt = K_a I - b w - T_mech
    dx/dt       = r_d w / i
    T_w         = (G r_d / n)(f cos(alpha(x)) s(v) + sin(alpha(x)))   wheel torque to hold speed
    T_mech      = T_w g / i,  g = 1/eta when power flows motor -> wheel (T_w w > 0), g = eta when
                  the wheel drives the motor, blended linearly inside the speed band of s(v)

Both motors receive the same command and see the same load on a straight path, so one motor is
integrated and every energy is multiplied by ``motor_count``. The thesis divided by eta in both
directions, which creates energy downhill; the power-flow rule here never does.

On a slip ground (any ground but ``rigid``, :mod:`offroad_mpc.core.grounds`) the wheel and the
vehicle are separate bodies coupled by the friction-slip curve of the ground, integrated by
:mod:`offroad_mpc.physics.slip_integrator`; on the ``rigid`` ground (the default, the thesis's
plant) the kernel of :mod:`offroad_mpc.physics.integrator` above runs unchanged. The state is
``[x, w, I, v]`` in both (on the rigid ground ``v = r w / i``).

Two converters feed the armature: a voltage source (PWM, ``|V_a| <= voltage_limit_V``) and a
current-controlled source (reference limited to ``current_limit_A``, realised by a dead-beat
current loop at the integration sub-step, output limited to ``voltage_limit_V``). Both report the
time they spend at a limit.
"""

from __future__ import annotations

import math
from enum import Enum
from typing import Literal

import numpy as np
from scipy.linalg import expm

from offroad_mpc.core.errors import InputError
from offroad_mpc.core.grounds import ground
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.scenario import Scenario, SimulationSettings
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.physics import integrator, laws, slip_integrator
from offroad_mpc.physics.log_layout import (
    CONTACT_FORCE,
    ENERGY_TERMS,
    LOAD_TORQUE,
    LOG_COLUMNS,
    SLOPE,
    VEHICLE_ACCELERATION,
)

DEFAULT_STEP_S = SimulationSettings().integration_step_s

_SLIP_CACHES: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
"""The slip kernel's propagator caches by (parameters, step, grids): a plant is built per run."""
_LADDERS: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
"""The rigid kernel's propagator ladders by (linear part, step, levels): a plant is built per run."""


def integration_step_s(params: RobotParams, requested_s: float = DEFAULT_STEP_S) -> float:
    """The integration sub-step for a robot [s]: ``requested_s`` halved until the robot's time
    constants are resolved.

    The power quadrature needs the current transient resolved: a motor whose electrical time
    constant L_a/R_a is shorter than the step gets the step halved until it is not (a 0.2 ms
    motor at 0.25 ms closed its energy ledger to 2.6 % only). Halving keeps every period that is
    a multiple of ``requested_s`` a multiple of the step.
    """
    step = float(requested_s)
    while step > params.electrical_time_constant_s:
        step /= 2.0
    return step


BAND_RESOLUTION = 64
"""Finest band steps per band time constant (:func:`band_depth`)."""


def band_time_constants(params: RobotParams, terrain: Terrain) -> tuple[float, float]:
    """``(current band, speed band)`` time constants of the rigid plant [s].

    Inside the brush current band the brush drop ``beta |V| I / I_band`` is a resistance ``beta
    V_lim / I_band`` at the converter limit: ``tau_I = L I_band / (beta V_lim)``. Inside the rolling
    speed band the load torque is linear in the speed: the rolling resistance ``f G r^2 / (n i^2
    v_eps)`` and the gearbox factor's blend, ``(r/i)^2 |F_static| (1/eta - 1) / v_eps`` with the
    steepest static force of the road: ``tau_v = J_eff / (their sum)``.
    """
    p = params
    brush = p.brush_drop_fraction * p.voltage_limit_V / p.brush_current_band_A
    tau_current = math.inf if brush == 0.0 else p.armature_inductance_H / brush
    steepest = float(np.max(np.abs(np.sin(terrain.slopes_rad)))) if len(terrain.slopes_rad) else 0.0
    static = p.weight_N / p.motor_count * (p.rolling_resistance + steepest)
    ratio = (p.wheel_radius_m / p.gear_ratio) ** 2 / p.rolling_speed_band_mps
    driving = laws.gearbox_factor(1.0, 1.0, p.gearbox_efficiency)  # 1/eta: the motor drives the wheel
    stiffness = ratio * (p.rolling_resistance * p.weight_N / p.motor_count * driving + static * (driving - 1.0))
    tau_speed = math.inf if stiffness == 0.0 else p.effective_inertia_kg_m2 / stiffness
    return tau_current, tau_speed


def band_depth(params: RobotParams, terrain: Terrain, step_s: float) -> int:
    """Halvings of the sub-step down to the finest band step: the fewest that make ``step_s /
    2^depth`` at most the shortest band time constant over :data:`BAND_RESOLUTION`
    (:func:`offroad_mpc.physics.integrator.band_step` halves only the steps that need it)."""
    shortest = min(band_time_constants(params, terrain))
    depth = 0
    while step_s / 2**depth > shortest / BAND_RESOLUTION:
        depth += 1
    return depth


class Converter(str, Enum):
    """Which quantity the power converter imposes on the armature."""

    VOLTAGE = "voltage"
    CURRENT = "current"


RoadIndexing = Literal["position", "time"]


class Plant:
    """Motor + vehicle dynamics on a terrain, integrated by an exponential Runge-Kutta method.

    Parameters
    ----------
    params
        Robot and motor parameters.
    terrain
        Road profile.
    step_s
        Integration sub-step [s]; halved until it is at most the electrical time constant.
    road_indexing
        ``"position"`` (physical: the slope is looked up at the robot's position) or ``"time"``
        (reproduction aid for the thesis's Simulink "Road data" block: the slope is a function of
        time, ``alpha(nominal_speed * t)``, whatever the robot does).
    nominal_speed_mps
        Speed that maps time to road position in ``"time"`` mode [m/s]; default the rated speed.
    """

    def __init__(
        self,
        params: RobotParams,
        terrain: Terrain,
        step_s: float = DEFAULT_STEP_S,
        road_indexing: RoadIndexing = "position",
        nominal_speed_mps: float | None = None,
    ) -> None:
        if not (np.isfinite(step_s) and 0 < step_s <= 0.02):
            raise InputError(f"step_s = {step_s!r} is invalid (allowed range (0, 0.02] s)")
        if road_indexing not in ("position", "time"):
            raise InputError(f"road_indexing = {road_indexing!r} is invalid: use 'position' or 'time'")
        if road_indexing == "time" and not terrain.rigid:
            # the time-indexed road reproduces the thesis's Simulink model (rigid contact); a ground
            # under the wheel that follows the clock instead of the position is no ground at all
            slip = sorted({g.name for g in terrain.grounds if not g.rigid})
            raise InputError(f"road_indexing = 'time' (the thesis's time-indexed road) takes the rigid ground only, "
                             f"not {', '.join(slip)}; use road_indexing = 'position' on slip grounds")
        nominal = params.rated_speed_mps if nominal_speed_mps is None else float(nominal_speed_mps)
        if not (np.isfinite(nominal) and nominal > 0):
            raise InputError(f"nominal_speed_mps = {nominal_speed_mps!r} is invalid (allowed range > 0)")
        self.params = params
        self.terrain = terrain
        self.step_s = integration_step_s(params, step_s)
        self.road_indexing: RoadIndexing = road_indexing
        self.nominal_speed_mps = nominal
        self._p = integrator.parameter_vector(params, nominal)
        self._edges = np.ascontiguousarray(terrain.edges_m, dtype=float)
        self.slip = not terrain.rigid
        if self.slip:
            _, padded = terrain.slope_table()
            self._sines = np.ascontiguousarray(np.sin(padded))
            self._cosines = np.ascontiguousarray(np.cos(padded))
            self._grounds = np.ascontiguousarray([
                [g.rolling_resistance_for(params.rolling_resistance), g.c1, g.c2, g.c3] for g in terrain.padded_grounds()
            ], dtype=float)
            self._build_slip_propagators()
        else:
            self._sines = np.ascontiguousarray(np.sin(terrain.slopes_rad))
            self._cosines = np.ascontiguousarray(np.cos(terrain.slopes_rad))
            self.band_depth = band_depth(params, terrain, self.step_s)
            self._ladder, self._spreads = self._propagator_ladder(max(integrator.NANO_LEVEL, self.band_depth) + 1)

    # ------------------------------------------------------------------ model
    def linear_matrix(self) -> np.ndarray:
        """The linear part A of d(x, w, I)/dt (kinematics, damping, back-emf, resistance)."""
        p = self.params
        j = p.effective_inertia_kg_m2
        return np.array(
            [
                [0.0, p.wheel_radius_m / p.gear_ratio, 0.0],
                [0.0, -p.damping_Nm_s_per_rad / j, p.torque_constant_Nm_per_A / j],
                [0.0, -p.torque_constant_Nm_per_A / p.armature_inductance_H, -p.armature_resistance_ohm / p.armature_inductance_H],
            ]
        )

    def second_moment_propagator(self, h: float) -> np.ndarray:
        """``S = int_0^h exp(t (B (+) B)) dt`` (4 x 4, row-major vec of a 2 x 2 matrix): the integral
        of ``exp(tB) X exp(tB^T)`` over a sub-step is ``S vec(X)``, ``B`` the (w, I) block of
        :meth:`linear_matrix` (the exact energy quadrature of
        :func:`offroad_mpc.physics.integrator.exact_energies`)."""
        block = self.linear_matrix()[1:, 1:]
        kronecker_sum = np.kron(block, np.eye(2)) + np.kron(np.eye(2), block)
        _, integral, _ = self._propagators(h, kronecker_sum)
        return integral

    def _propagators(self, h: float, matrix: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """exp(hA), h phi1(hA), h phi2(hA) from one block matrix exponential (A may be singular;
        default A: :meth:`linear_matrix`)."""
        a = self.linear_matrix() if matrix is None else matrix
        n = a.shape[0]
        block = np.zeros((3 * n, 3 * n))
        block[:n, :n] = a * h
        block[:n, n : 2 * n] = np.eye(n)
        block[n : 2 * n, 2 * n :] = np.eye(n)
        exponential = expm(block)
        phi0 = exponential[:n, :n]
        phi1 = exponential[:n, n : 2 * n] * h
        phi2 = exponential[:n, 2 * n :] * h
        return np.ascontiguousarray(phi0), np.ascontiguousarray(phi1), np.ascontiguousarray(phi2)

    def _propagator_ladder(self, levels: int) -> tuple[np.ndarray, np.ndarray]:
        """The kernel's propagators of the steps ``h / 2^level``, ``level < levels``: the stacks
        (exp(hA), h phi1(hA), h phi2(hA), exp(hA/2), h/2 phi1(hA/2)) and the second-moment
        propagators (:meth:`second_moment_propagator`); shared by the plants of one robot and step."""
        key = (self.linear_matrix().tobytes(), self.step_s, levels)
        if key not in _LADDERS:
            if len(_LADDERS) > 16:
                _LADDERS.clear()
            exact = [self._propagators(self.step_s / 2**level) for level in range(levels + 1)]
            stacks = [np.stack([*exact[level], exact[level + 1][0], exact[level + 1][1]]) for level in range(levels)]
            spreads = [self.second_moment_propagator(self.step_s / 2**level) for level in range(levels)]
            _LADDERS[key] = (np.ascontiguousarray(np.stack(stacks)), np.ascontiguousarray(np.stack(spreads)))
        return _LADDERS[key]

    def _build_slip_propagators(self) -> None:
        """The slip kernel's grids of stiffness and its propagator cache (shared by the plants of
        one robot, step and grid; filled by the kernel as stiffness values are met)."""
        p = self._p
        i = integrator
        # |dF/dD| <= max |mu'| N_d / v_eps (the slip's denominator is at least the band), with a
        # factor 2; beyond the peak the slope is at least -c3
        scale = 2.0 * p[i.P_ND] / p[i.P_SBAND]
        largest = scale * max(c1 * c2 - c3 for _, c1, c2, c3 in self._grounds)
        most_negative = scale * max(c3 for _, _, _, c3 in self._grounds)
        steepest_static = p[i.P_G_OVER_N] * (1.0 + max(f for f, _, _, _ in self._grounds))
        largest_gear = 2.0 * p[i.P_R_OVER_I] ** 2 * steepest_static * (1.0 / p[i.P_ETA] - 1.0) / p[i.P_VEPS]
        largest_roll = 2.0 * max(f for f, _, _, _ in self._grounds) * p[i.P_G_OVER_N] / p[i.P_VEPS]
        grid = slip_integrator.stiffness_grid(p, self.step_s, largest, most_negative, largest_gear, largest_roll)
        key = (tuple(p.tolist()), self.step_s, tuple(grid.tolist()))
        if key not in _SLIP_CACHES:
            if len(_SLIP_CACHES) > 16:
                _SLIP_CACHES.clear()
            _SLIP_CACHES[key] = slip_integrator.new_cache(grid)
        self._cache = _SLIP_CACHES[key]
        self._grid = grid

    # ------------------------------------------------------------------ integration
    @property
    def time_indexed(self) -> bool:
        return self.road_indexing == "time"

    def substeps(self, period_s: float) -> int:
        """Number of integration sub-steps in ``period_s``; the period must be a multiple of the step."""
        count = round(period_s / self.step_s)
        if count < 1 or abs(count * self.step_s - period_s) > 1e-9 * max(1.0, period_s):
            raise InputError(
                f"period {period_s:g} s is not a whole multiple of the integration step {self.step_s:g} s"
            )
        return int(count)

    def advance(
        self,
        state: np.ndarray,
        time_s: float,
        converter: Converter,
        command: float,
        substeps: int,
        log: np.ndarray,
        row: int,
        energies: np.ndarray,
    ) -> float:
        """Advance ``state`` (in place) by ``substeps`` sub-steps with ``command`` held.

        Parameters
        ----------
        state
            ``[position_m, motor_speed_rad_s, armature_current_A]``, modified in place.
        time_s
            Time at the start [s].
        converter
            Voltage source (command in V) or current-controlled source (command in A).
        command
            Converter reference; it is limited by the converter, never rejected.
        substeps
            Number of sub-steps of :attr:`step_s`.
        log
            Array with :data:`LOG_COLUMNS` columns; rows ``row .. row + substeps - 1`` are written.
        row
            First log row to write.
        energies
            Cumulative energies of one motor (:data:`ENERGY_TERMS`), updated in place.

        Returns
        -------
        float
            Time spent at a converter limit [s].
        """
        if not math.isfinite(command):
            raise ValueError(f"converter command must be finite, got {command!r}")
        mode = integrator.MODE_VOLTAGE if converter is Converter.VOLTAGE else integrator.MODE_CURRENT
        if self.slip:
            return slip_integrator.advance(
                state, float(time_s), int(substeps), self.step_s,
                *self._cache, self._grid,
                self._p, self._edges, self._sines, self._cosines, self._grounds, self.time_indexed,
                mode, float(command), log, int(row), energies,
            )
        saturated = integrator.advance(
            state, float(time_s), int(substeps), self.step_s,
            self._ladder, self._spreads, self.band_depth,
            self._p, self._edges, self._sines, self._cosines, self.time_indexed,
            mode, float(command), log, int(row), energies,
        )
        if state.shape[0] > 3:
            state[3] = self._p[integrator.P_R_OVER_I] * state[1]  # the rigid contact: v = r w / i
        return saturated

    @property
    def state_size(self) -> int:
        """Integrated states: (x, w, I) on the rigid ground, (x, w, I, v) with slip."""
        return 4 if self.slip else 3

    def new_state(self) -> np.ndarray:
        """The state at rest at the start, ``[x, w, I, v]``."""
        return np.zeros(4)

    def initial_log_row(self, log: np.ndarray) -> None:
        """Row 0 of a log: at rest at the start (the static load of the slope there; with slip the
        wheel is unloaded until the slip builds up)."""
        log[0, :] = 0.0
        slope = float(self.terrain.slope_at(0.0))
        log[0, SLOPE] = slope
        p = self._p
        grade = laws.grade_force_N(p[integrator.P_G_OVER_N], math.sin(slope))  # at rest: no rolling resistance
        if self.slip:
            log[0, VEHICLE_ACCELERATION] = -grade / p[integrator.P_MV]
            return
        log[0, LOAD_TORQUE] = float(self.load_torque(slope, 0.0))
        acceleration = p[integrator.P_R_OVER_I] * laws.shaft_acceleration(0.0, 0.0, log[0, LOAD_TORQUE], p[integrator.P_K],
                                                                           p[integrator.P_B], p[integrator.P_J])
        log[0, CONTACT_FORCE] = laws.required_contact_force_N(grade, p[integrator.P_MV], acceleration)
        log[0, VEHICLE_ACCELERATION] = acceleration

    def kinetic_energy(self, motor_speed_rad_s: float, vehicle_speed_mps: float) -> float:
        """Kinetic energy of one motor's share [J]: with slip the wheel (``J w^2 / 2``, motor side)
        and the vehicle (``m_v v^2 / 2``) apart, on the rigid ground ``J_eff w^2 / 2``."""
        p = self._p
        if self.slip:
            return (laws.kinetic_energy_J(p[integrator.P_JM], motor_speed_rad_s)
                    + laws.kinetic_energy_J(p[integrator.P_MV], vehicle_speed_mps))
        return laws.kinetic_energy_J(p[integrator.P_J], motor_speed_rad_s)

    def adhesion_grounds(self) -> tuple:
        """The ground whose friction curve judges the contact at each padded road index (before the
        start, each segment, from the finish on): the ground itself with slip, the rigid ground's
        ``warning_ground`` (default the thesis's uncoated ramp) on the rigid ground."""
        grounds = self.terrain.padded_grounds()
        if self.slip:
            return grounds
        table = {g.name: g for g in grounds}
        return tuple(table.get(g.warning_ground) or ground(g.warning_ground or "ramp_uncoated") for g in grounds)

    def peak_friction(self) -> tuple[np.ndarray, np.ndarray]:
        """``(s_peak, mu_peak)`` of :meth:`adhesion_grounds` per padded road index."""
        peaks = [laws.burckhardt_peak(g.c1, g.c2, g.c3) for g in self.adhesion_grounds()]
        return np.array([s for s, _ in peaks]), np.array([m for _, m in peaks])

    def road_indices(self, time_s: np.ndarray, position_m: np.ndarray) -> np.ndarray:
        """Padded road index of samples (position, or time on the time-indexed road)."""
        coordinate = self.nominal_speed_mps * np.asarray(time_s) if self.time_indexed else np.asarray(position_m)
        return np.searchsorted(self.terrain.edges_m, coordinate, side="right")

    def derivatives(self, time_s: float, state: np.ndarray, voltage: float) -> np.ndarray:
        """d(x, w, I)/dt (rigid) or d(x, w, I, v)/dt (slip) at ``state`` with armature voltage
        ``voltage`` (for reference integrators)."""
        if self.slip:
            return np.array(slip_integrator.derivatives(
                self._p, self._edges, self._sines, self._cosines, self._grounds, self.time_indexed,
                float(time_s), float(state[0]), float(state[1]), float(state[2]), float(state[3]), float(voltage)))
        return np.array(
            integrator.derivatives(
                self._p, self._edges, self._sines, self._cosines, self.time_indexed,
                float(time_s), float(state[0]), float(state[1]), float(state[2]), float(voltage),
            )
        )

    def power_terms(self, time_s: float, state: np.ndarray, voltage: float) -> np.ndarray:
        """The power terms of one motor (:data:`ENERGY_TERMS` order) [W]."""
        out = np.empty(len(ENERGY_TERMS))
        coordinate = self.nominal_speed_mps * time_s if self.time_indexed else float(state[0])
        if self.slip:
            slip_integrator.powers(self._p, self._edges, self._sines, self._cosines, self._grounds, coordinate,
                                   float(state[1]), float(state[2]), float(state[3]), float(voltage), out)
            return out
        integrator.powers(
            self._p, self._edges, self._sines, self._cosines, coordinate,
            float(state[1]), float(state[2]), float(voltage), out,
        )
        return out

    def load_torque(self, slope_rad: np.ndarray, motor_speed_rad_s: np.ndarray) -> np.ndarray:
        """The rigid contact's T_mech on one motor shaft [N m] for arrays of slope and motor speed
        (the robot's rolling resistance)."""
        slopes = np.broadcast_to(np.asarray(slope_rad, dtype=float), np.shape(motor_speed_rad_s))
        speeds = np.asarray(motor_speed_rad_s, dtype=float)
        out = np.empty(speeds.shape)
        for index in np.ndindex(speeds.shape):
            out[index] = integrator.load_terms(
                self._p, np.sin(slopes[index]), np.cos(slopes[index]), speeds[index]
            )[0]
        return out

    def new_log(self, rows: int) -> np.ndarray:
        """An empty log with ``rows`` rows."""
        return np.empty((rows, len(LOG_COLUMNS)))

    def elevation(self, position_m: float) -> float:
        """Elevation at a position [m] (position-indexed road)."""
        return float(self.terrain.elevation_at(position_m))


def build_plant(scenario: Scenario, terrain: Terrain | None = None) -> Plant:
    """The plant of a scenario (its robot, road and simulation settings) on ``terrain`` (default: its road)."""
    road = terrain or scenario.build_terrain()
    return Plant(
        scenario.robot,
        road,
        step_s=scenario.simulation.integration_step_s,
        road_indexing=scenario.simulation.road_indexing,
        nominal_speed_mps=scenario.nominal_speed(road),
    )
