"""The thesis's predictive controllers of the ditch crossing, with terrain preview.

One mechanism, :class:`PreviewMPC`, parametrised twice:

* **MPC-V** (``mpc_voltage``, thesis 2.3.3): model (2-38, 2-39) with the plant's parameters
  (J_eff: the robot's inertia folded in); states [w, I_a]; V_a the MV, T_mech a previewed measured
  disturbance, V_brush an unmeasured disturbance (integrated white noise, estimated); both states
  measured. p = m = 400, Ts = 0.02 s, weights V 1, w 0.1, I 0.1, references rated speed and the
  level-road current, |V| <= 4.3 (hard), w >= 0 (soft).
* **MPC-I** (``mpc_current``, thesis 2.3.4): the Porter-Bradshaw model (2-52, 2-53); states
  chi = [S_a - L_a I_a / 0.98, w]; I_a the MV (through the current-controlled converter), T_mech
  previewed. The measured chi_1 is built as the thesis describes: the controller integrates the
  applied voltage into S_a and subtracts L_a I_a / 0.98. The thesis gives no MPC-I weights; we
  take those of MPC-V (MV 1 about the level-road current as its target, w 0.1) and leave chi_1
  unweighted (its level has no reference). |I| <= 8 A (hard), w >= 0 (soft).

On a slip ground both get the traction limit as a soft output constraint on the contact force the
rigid model predicts (:func:`~offroad_mpc.control.motor_models.with_traction_outputs`, one
mechanism): MPC-V reads the current from its state; MPC-I's current is its MV, which an output may
not feed through, so its discrete model keeps the current of the step before as a state
(:func:`~offroad_mpc.control.motor_models.with_input_memory`) and the bound is, in effect, a bound
on the MV that moves with the slope and ground ahead (normal load, friction peak).

Terrain preview: the load ahead depends on where the robot will be, which depends on the plan.
Each step the controller maps the road map onto the positions of its predicted speed profile,
solves, maps again onto the new plan's positions, and repeats (damped by half) until the plan
meets the loads it was computed with or the move to apply stops changing (to 1e-4 of its range),
or an iteration limit. It reads only the map (``Preview``) and its own
predictions, never the simulation's future. ``preview=False`` is the ablation that holds the
present load over the horizon.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from offroad_mpc.control.controllers.base import Controller, Measurement, Preview
from offroad_mpc.control.lti import StateSpace
from offroad_mpc.control.motor_models import (
    forward_brush_share,
    level_road_current,
    motor_current_model,
    motor_voltage_model,
    with_input_memory,
    with_traction_outputs,
)
from offroad_mpc.control.mpc import Constraints, MPCController, MPCModel, Weights
from offroad_mpc.core.errors import InputError
from offroad_mpc.core.params import RobotParams
from offroad_mpc.physics import laws
from offroad_mpc.physics.plant import Converter


def static_load_torque(params: RobotParams, slope_rad: np.ndarray, motor_speed_rad_s: np.ndarray) -> np.ndarray:
    """T_mech the prediction model expects on one motor shaft for slopes and planned speeds [N m].

    The plant's load law (:func:`offroad_mpc.physics.laws.shaft_load_torque_Nm`) with the sign
    rule: rolling resistance opposes the planned motion, the gearbox efficiency applies by the
    planned power flow.
    """
    p = params
    slopes, speeds = np.broadcast_arrays(np.asarray(slope_rad, dtype=float), np.asarray(motor_speed_rad_s, dtype=float))
    out = np.empty(slopes.shape)
    laws.shaft_load_torques(np.ascontiguousarray(slopes).ravel(), np.ascontiguousarray(speeds).ravel(),
                            p.weight_N * p.wheel_radius_m / p.motor_count, p.rolling_resistance, p.gear_ratio,
                            p.gearbox_efficiency, out.reshape(-1))
    return out


@njit(cache=True)
def _plan_loads(position_m, motor_speeds, ratio, period_s, edges, slope_table, wheel_scale, rolling, gear_ratio,
                efficiency, positions, loads):
    """Positions of a plan and the loads at them, the slope from ``Terrain.slope_table``."""
    _plan_positions(position_m, motor_speeds, ratio, period_s, positions)
    slopes = np.empty(positions.shape[0])
    for k in range(positions.shape[0]):
        slopes[k] = slope_table[np.searchsorted(edges, positions[k], side="right")]
    laws.shaft_load_torques(slopes, motor_speeds, wheel_scale, rolling, gear_ratio, efficiency, loads)


@njit(cache=True)
def _plan_positions(position_m, motor_speeds, ratio, period_s, out):
    """Trapezoidal integral of the planned speeds: positions at k .. k+p [m]."""
    out[0] = position_m
    travelled = 0.0
    for k in range(motor_speeds.shape[0] - 1):
        travelled += 0.5 * (motor_speeds[k + 1] + motor_speeds[k]) * ratio * period_s
        out[k + 1] = position_m + travelled


@njit(cache=True)
def _plan_grip(positions, motor_speeds, edges, sines, cosines, rolling, peaks, weight, driven_weight, radius,
               gear_ratio, efficiency, margin, loads, upper, lower):
    """On a slip ground, along a plan: the load torque with each ground's rolling resistance and the
    traction offsets ``F_static -+ F_max`` of :func:`offroad_mpc.control.motor_models.with_traction_outputs`."""
    for k in range(positions.shape[0]):
        j = np.searchsorted(edges, positions[k], side="right")
        direction = laws.regularised_sign(motor_speeds[k], 0.0)
        static = laws.static_wheel_torque_Nm(weight, rolling[j], sines[j], cosines[j], direction)
        loads[k] = laws.shaft_load_torque_Nm(static * radius, direction, efficiency, gear_ratio)
        limit = laws.traction_limit_N(peaks[j], laws.normal_load_N(driven_weight, cosines[j]), margin)
        upper[k] = static - limit
        lower[k] = static + limit


class TerrainLoadPreview:
    """The load torque along a planned speed profile, from the road map (and on a slip ground the
    traction offsets along it)."""

    def __init__(self, params: RobotParams, period_s: float, traction_margin: float = 0.0) -> None:
        self.params = params
        self.period_s = period_s
        self.ratio = params.wheel_radius_m / params.gear_ratio
        self.traction_margin = float(traction_margin)
        p = params
        self._load_terms = (p.weight_N * p.wheel_radius_m / p.motor_count, p.rolling_resistance, p.gear_ratio,
                            p.gearbox_efficiency)
        self._grounds_of: tuple[int, tuple] | None = None

    def _ground_tables(self, terrain) -> tuple:
        """Padded per-segment tables of a slip road (sines, cosines, rolling resistance, peak friction)."""
        if self._grounds_of is None or self._grounds_of[0] != id(terrain):
            _, slopes = terrain.slope_table()
            padded = terrain.padded_grounds()
            rolling = np.array([g.rolling_resistance_for(self.params.rolling_resistance) for g in padded])
            peaks = np.array([laws.burckhardt_peak(g.c1, g.c2, g.c3)[1] for g in padded])
            self._grounds_of = (id(terrain), (np.sin(slopes), np.cos(slopes), rolling, peaks))
        return self._grounds_of[1]

    def loads_and_grip(self, measurement: Measurement, preview: Preview, motor_speeds: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """On a slip road: T_mech and the traction offsets ``(F_static - F_max, F_static + F_max)`` at k..k+p."""
        p = self.params
        speeds = np.ascontiguousarray(motor_speeds, dtype=float)
        positions = self.positions(measurement.position_m, speeds)
        loads, upper, lower = (np.empty(speeds.shape[0]) for _ in range(3))
        sines, cosines, rolling, peaks = self._ground_tables(preview.terrain)
        _plan_grip(positions, speeds, preview.terrain.edges_m, sines, cosines, rolling, peaks, p.weight_N / p.motor_count,
                   p.driven_weight_share * p.weight_N / p.motor_count, p.wheel_radius_m, p.gear_ratio,
                   p.gearbox_efficiency, self.traction_margin, loads, upper, lower)
        return loads, upper, lower

    def positions(self, position_m: float, motor_speeds: np.ndarray) -> np.ndarray:
        """Positions at the sample instants k..k+p of a plan of motor speeds w(k)..w(k+p)."""
        speeds = np.ascontiguousarray(motor_speeds, dtype=float)
        out = np.empty(speeds.shape[0])
        _plan_positions(float(position_m), speeds, self.ratio, self.period_s, out)
        return out

    def loads(self, measurement: Measurement, preview: Preview, motor_speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """T_mech at k..k+p and the positions they were looked up at."""
        speeds = np.ascontiguousarray(motor_speeds, dtype=float)
        loads = np.empty(speeds.shape[0])
        if preview.road_indexing == "time":
            positions = self.positions(measurement.position_m, speeds)
            times = measurement.time_s + self.period_s * np.arange(len(speeds))
            slopes = np.ascontiguousarray(preview.slope_at_times(times), dtype=float)
            laws.shaft_load_torques(slopes, speeds, *self._load_terms, loads)
        else:  # the map lookup, in the same compiled pass (twice per control period on p + 1 points)
            positions = np.empty(speeds.shape[0])
            edges, table = preview.terrain.slope_table()
            _plan_loads(float(measurement.position_m), speeds, self.ratio, self.period_s, edges, table, *self._load_terms,
                        positions, loads)
        return loads, positions


@dataclass(frozen=True)
class PreviewMPCDesign:
    """What distinguishes MPC-V from MPC-I."""

    name: str
    converter: Converter
    model: StateSpace
    manipulated: tuple[int, ...]
    measured_disturbances: tuple[int, ...]
    unmeasured_disturbances: tuple[int, ...]
    speed_output: int
    output_weights: tuple[float, float]
    mv_weight: float
    mv_limit: float
    mv_target: float
    references: tuple[float, ...]
    measured_outputs: tuple[int, ...] | None = None
    traction_margin: float | None = None
    """Set: the traction limit is a soft output constraint (:func:`with_traction_outputs`) with this margin."""


class PreviewMPC(Controller):
    """Linear MPC of the motor with the load torque previewed from the terrain map."""

    def __init__(
        self,
        params: RobotParams,
        design: PreviewMPCDesign,
        horizon: int,
        period_s: float,
        preview: bool = True,
        preview_iterations: int = 4,
        control_horizon: int | list[int] | None = None,
        solver: str = "auto",
    ) -> None:
        if horizon < 2:
            raise InputError(f"{design.name}.horizon = {horizon!r} is invalid (allowed range >= 2 steps)")
        if preview_iterations < 1:
            raise InputError(f"{design.name}.preview_iterations must be >= 1")
        self.params = params
        self.design = design
        self.name = design.name
        self.manipulated_variable = design.converter
        self.period_s = float(period_s)
        self.horizon = int(horizon)
        self.use_preview = bool(preview)
        self.uses_preview = self.use_preview
        self.preview_iterations = int(preview_iterations)
        self.relaxation = 0.5
        self.move_tolerance = 1e-4 * design.mv_limit  # 0.43 mV for MPC-V, 0.8 mA for MPC-I
        model = MPCModel.create(design.model, sample_time=self.period_s, manipulated=list(design.manipulated),
                                measured_disturbances=list(design.measured_disturbances),
                                unmeasured_disturbances=list(design.unmeasured_disturbances),
                                measured_outputs=None if design.measured_outputs is None else list(design.measured_outputs))
        outputs = len(design.output_weights)
        y_min, y_max = [-np.inf] * outputs, [np.inf] * outputs
        y_min[design.speed_output] = 0.0
        min_ecr, max_ecr = [0.0] * outputs, [0.0] * outputs
        min_ecr[design.speed_output] = 1.0
        self.traction = design.traction_margin is not None
        upper = {}
        if self.traction:  # the last two outputs: F - F_max <= 0 and F + F_max >= 0, soft (ECR 1: as the speed's bound)
            y_max[-2], max_ecr[-2] = 0.0, 1.0
            y_min[-1], min_ecr[-1] = 0.0, 1.0
            upper = {"y_max": y_max, "y_max_ecr": max_ecr}
        self.mpc = MPCController(
            model, prediction_horizon=self.horizon, control_horizon=self.horizon if control_horizon is None else control_horizon,
            weights=Weights(outputs=list(design.output_weights), inputs=design.mv_weight, input_rates=0.0),
            constraints=Constraints(u_min=-design.mv_limit, u_max=design.mv_limit, y_min=y_min, y_min_ecr=min_ecr, **upper),
            solver=solver,
        )
        self.loads = TerrainLoadPreview(params, self.period_s, design.traction_margin or 0.0)
        self.reference = np.array(design.references)
        self.last_info = None
        self.preview_iterations_used: list[int] = []
        self.preview_converged: list[bool] = []
        self.step_solve_times: list[float] = []
        self._voltage_integral = 0.0

    def reset(self) -> None:
        self.mpc.reset(previous_input=[self.design.mv_target])
        self.last_info = None
        self.preview_iterations_used = []
        self.preview_converged = []
        self.step_solve_times = []
        self._voltage_integral = 0.0

    def update_planning_model(self, params: RobotParams, speed_margin_mps: float | None = None) -> None:
        """Preview the load from now on with ``params``'s mass and rolling resistance (an online
        estimate); the prediction model (``J_eff``, the motor) stays the design's. MPC-V and MPC-I
        have no speed-limit constraint: ``speed_margin_mps`` does not apply."""
        self.loads = TerrainLoadPreview(params, self.period_s, self.design.traction_margin or 0.0)

    def measured_outputs(self, measurement: Measurement) -> np.ndarray:
        """The outputs the design measures (MPC-V: w, I; MPC-I: chi_1, w)."""
        if self.design.converter is Converter.VOLTAGE:
            return np.array([measurement.motor_speed_rad_s, measurement.armature_current_A])
        # MPC-I: S_a = integral of the applied voltage; chi_1 = S_a - L_a I_a / (1 - brush fraction)
        self._voltage_integral += measurement.armature_voltage_V * self.period_s
        share = forward_brush_share(self.params)
        chi = self._voltage_integral - self.params.armature_inductance_H * measurement.armature_current_A / share
        return np.array([chi, measurement.motor_speed_rad_s])

    def _solve(self, y: np.ndarray, loads: np.ndarray, commit: bool):
        disturbance = loads if loads.ndim == 2 else loads[:, None]
        return self.mpc.step(measured_outputs=y, reference=self.reference, measured_disturbance=disturbance,
                             input_target=self.design.mv_target, commit=commit)

    def _previewed(self, measurement: Measurement, preview: Preview, speeds: np.ndarray) -> np.ndarray:
        """The measured disturbances along a plan: T_mech (and with the traction outputs their offsets)."""
        if self.traction and preview.road_indexing == "position":
            return np.column_stack(self.loads.loads_and_grip(measurement, preview, speeds))
        loads, _ = self.loads.loads(measurement, preview, speeds)
        if self.traction:  # time-indexed road (the plant takes it on the rigid ground only): offsets far outside
            far = 1e9
            return np.column_stack([loads, np.full(len(loads), -far), np.full(len(loads), far)])
        return loads

    def step(self, measurement: Measurement, preview: Preview) -> float:
        y = self.measured_outputs(measurement)
        p = self.horizon
        speed_output = self.design.speed_output
        if not self.use_preview:
            present = static_load_torque(self.params, np.array(preview.slope_at_positions(np.array([measurement.position_m]))[0]),
                                         np.array(measurement.motor_speed_rad_s))
            held = np.full(p + 1, float(present))
            if self.traction:
                held = self._previewed(measurement, preview, np.full(p + 1, measurement.motor_speed_rad_s))[:1].repeat(p + 1, 0)
            move, info = self._solve(y, held, True)
            self.last_info = info
            return float(move[0])
        speeds = np.full(p + 1, measurement.motor_speed_rad_s)
        if self.last_info is not None:
            planned = self.last_info.predicted_outputs[:, speed_output]  # start from the previous plan, shifted
            speeds = np.concatenate([[measurement.motor_speed_rad_s], planned[1:], planned[-1:]])
        loads = self._previewed(measurement, preview, speeds)
        converged = False
        previous_move = None
        solve_time = 0.0
        for used in range(1, self.preview_iterations + 1):
            _, trial = self._solve(y, loads, False)
            solve_time += trial.solve_time_s
            planned = np.concatenate([[measurement.motor_speed_rad_s], trial.predicted_outputs[:, speed_output]])
            planned_loads = self._previewed(measurement, preview, planned)
            # Agreement: the plan meets the loads it was computed with, or the move to apply no
            # longer changes. Only the first move is applied, and plans that differ only in when
            # they meet a slope edge far ahead can alternate for ever (a 2-cycle) with the same
            # first move: the far future of the plan is re-planned at every step anyway.
            if np.abs(planned_loads - loads).max() <= 1e-12 or (
                previous_move is not None and abs(float(trial.move[0]) - previous_move) <= self.move_tolerance
            ):
                converged = True
                break
            previous_move = float(trial.move[0])
            if used == self.preview_iterations:
                break
            # damped fixed-point step: plans that react to the load they are given tend to
            # overshoot (brake later -> faster -> the drop comes earlier -> brake earlier ...)
            speeds = self.relaxation * planned + (1.0 - self.relaxation) * speeds
            loads = self._previewed(measurement, preview, speeds)
        self.mpc.commit(trial)
        self.step_solve_times.append(solve_time)
        self.preview_iterations_used.append(used)
        self.preview_converged.append(converged)
        self.last_info = trial
        return float(trial.move[0])

    def describe(self) -> dict[str, object]:
        d = self.design
        return {
            "period_s": self.period_s,
            "horizon_steps": self.horizon,
            "horizon_s": self.horizon * self.period_s,
            "mv_weight": d.mv_weight,
            "output_weights": list(d.output_weights),
            "references": self.reference.tolist(),
            "mv_target": d.mv_target,
            "mv_limit": d.mv_limit,
            "preview": self.use_preview,
            "preview_iterations_max": self.preview_iterations,
            "mean_preview_iterations": float(np.mean(self.preview_iterations_used)) if self.preview_iterations_used else None,
            "preview_converged_fraction": float(np.mean(self.preview_converged)) if self.preview_converged else None,
            "move_tolerance": self.move_tolerance,
            "step_solve_time_median_ms": float(np.median(self.step_solve_times) * 1e3) if self.step_solve_times else None,
            "step_solve_time_max_ms": float(np.max(self.step_solve_times) * 1e3) if self.step_solve_times else None,
            "relaxation": self.relaxation,
            "qp_solver": self.mpc.solver_name,
            "traction_margin": d.traction_margin,
        }


def mpc_voltage_design(params: RobotParams, weights: tuple[float, float, float],
                       traction_margin: float | None = None) -> PreviewMPCDesign:
    """Thesis MPC-V (2.3.3). ``weights`` = (V, w, I); ``traction_margin`` set (a slip ground): the
    traction limit as a soft output constraint on the wheel's tangential force
    (:func:`offroad_mpc.control.motor_models.with_traction_outputs`)."""
    references = (params.rated_motor_speed_rad_s, level_road_current(params))
    if traction_margin is None:
        return PreviewMPCDesign(
            name="mpc_voltage", converter=Converter.VOLTAGE, model=motor_voltage_model(params),
            manipulated=(0,), measured_disturbances=(1,), unmeasured_disturbances=(2,), speed_output=0,
            output_weights=(weights[1], weights[2]), mv_weight=weights[0], mv_limit=params.voltage_limit_V,
            mv_target=0.0, references=references,
        )
    return PreviewMPCDesign(
        name="mpc_voltage", converter=Converter.VOLTAGE, model=with_traction_outputs(motor_voltage_model(params), params),
        manipulated=(0,), measured_disturbances=(1, 3, 4), unmeasured_disturbances=(2,), speed_output=0,
        output_weights=(weights[1], weights[2], 0.0, 0.0), mv_weight=weights[0], mv_limit=params.voltage_limit_V,
        mv_target=0.0, references=(*references, 0.0, 0.0), measured_outputs=(0, 1), traction_margin=float(traction_margin),
    )


def mpc_current_design(params: RobotParams, weights: tuple[float, float], traction_margin: float | None = None,
                       period_s: float | None = None) -> PreviewMPCDesign:
    """Thesis MPC-I (2.3.4) with the Porter-Bradshaw model. ``weights`` = (I about its target, w);
    ``traction_margin`` set (a slip ground, ``period_s`` then needed: the model is discretised to
    keep the applied current as a state): the traction limit as MPC-V has it, a soft output
    constraint on the contact force (:func:`offroad_mpc.control.motor_models.with_traction_outputs`)."""
    model = motor_current_model(params).model
    references = (0.0, params.rated_motor_speed_rad_s)
    if traction_margin is None:
        return PreviewMPCDesign(
            name="mpc_current", converter=Converter.CURRENT, model=model,
            manipulated=(0,), measured_disturbances=(1,), unmeasured_disturbances=(), speed_output=1,
            output_weights=(0.0, weights[1]), mv_weight=weights[0], mv_limit=params.current_limit_A,
            mv_target=level_road_current(params), references=references,
        )
    if period_s is None:
        raise InputError("mpc_current with a traction margin needs period_s (its model is discretised)")
    held = with_input_memory(model.discretize(period_s), 0, "applied_current")
    return PreviewMPCDesign(
        name="mpc_current", converter=Converter.CURRENT,
        model=with_traction_outputs(held, params, speed_state=1, current_state=2),
        manipulated=(0,), measured_disturbances=(1, 2, 3), unmeasured_disturbances=(), speed_output=1,
        output_weights=(0.0, weights[1], 0.0, 0.0), mv_weight=weights[0], mv_limit=params.current_limit_A,
        mv_target=level_road_current(params), references=(*references, 0.0, 0.0), measured_outputs=(0, 1),
        traction_margin=float(traction_margin),
    )


class MPCVoltage(PreviewMPC):
    """``mpc_voltage`` with the thesis settings (see module docstring)."""

    def __init__(self, params: RobotParams, horizon: int, period_s: float,
                 weights: tuple[float, float, float], preview: bool = True,
                 preview_iterations: int = 4, control_horizon: int | list[int] | None = None,
                 solver: str = "auto", traction_margin: float | None = None) -> None:
        super().__init__(params, mpc_voltage_design(params, weights, traction_margin), horizon, period_s, preview,
                         preview_iterations, control_horizon, solver)


class MPCCurrent(PreviewMPC):
    """``mpc_current`` (see module docstring)."""

    def __init__(self, params: RobotParams, horizon: int, period_s: float, weights: tuple[float, float],
                 preview: bool = True, preview_iterations: int = 4, solver: str = "auto",
                 traction_margin: float | None = None) -> None:
        super().__init__(params, mpc_current_design(params, weights, traction_margin, period_s), horizon, period_s,
                         preview, preview_iterations, solver=solver)
