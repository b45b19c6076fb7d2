"""MPC of the ditch crossing with the armature voltage as MV (thesis 2.3.3), with terrain preview.

Prediction model (2-38, 2-39) with the plant's parameters (J_eff: the robot's inertia folded in):
states [w, I_a]; inputs V_a (MV), T_mech (measured disturbance, previewed) and V_brush
(unmeasured disturbance, estimated by the Kalman filter through its integrated-white-noise
model); both states measured. Thesis settings: p = m = 400, Ts = 0.02 s, weights V 1, w 0.1,
I 0.1, references the rated speed and the level-road current at rated speed, |V| <= 4.3 (hard),
w >= 0 (soft).

Terrain preview: the load ahead depends on where the robot will be, which depends on the plan.
Each step the controller maps the road map onto the positions of its predicted speed profile,
solves, maps again onto the new plan's positions, and repeats until the positions agree (or an
iteration limit). It reads only the map (``Preview``) and its own predictions, never the
simulation's future. ``preview=False`` is the ablation that holds the present load over the
horizon.
"""

from __future__ import annotations

import numpy as np

from offroad_mpc.controllers.base import Controller, Measurement, Preview
from offroad_mpc.errors import InputError
from offroad_mpc.lti import motor_voltage_model
from offroad_mpc.mpc import Constraints, MPCController, MPCModel, Weights
from offroad_mpc.params import RobotParams
from offroad_mpc.plant import Converter


def static_load_torque(params: RobotParams, slope_rad: np.ndarray, motor_speed_rad_s: np.ndarray) -> np.ndarray:
    """T_mech the plant model predicts on one motor shaft for slopes and planned speeds [N m].

    Rolling resistance opposes the planned motion (its sign, not the plant's smooth band), the
    gearbox efficiency applies by the planned power flow, as in :mod:`offroad_mpc.plant`.
    """
    p = params
    direction = np.where(motor_speed_rad_s >= 0, 1.0, -1.0)
    wheel = p.weight_N * p.wheel_radius_m / p.motor_count * (
        p.rolling_resistance * np.cos(slope_rad) * direction + np.sin(slope_rad)
    )
    driving = wheel * direction >= 0
    return np.where(driving, wheel / (p.gear_ratio * p.gearbox_efficiency), wheel * p.gearbox_efficiency / p.gear_ratio)


class TerrainLoadPreview:
    """The load torque along a planned speed profile, from the road map."""

    def __init__(self, params: RobotParams, period_s: float) -> None:
        self.params = params
        self.period_s = period_s
        self.ratio = params.wheel_radius_m / params.gear_ratio

    def positions(self, position_m: float, motor_speeds: np.ndarray) -> np.ndarray:
        """Positions at the sample instants k..k+p of a plan of motor speeds w(k)..w(k+p)."""
        increments = 0.5 * (motor_speeds[1:] + motor_speeds[:-1]) * self.ratio * self.period_s
        return position_m + np.concatenate([[0.0], np.cumsum(increments)])

    def loads(self, measurement: Measurement, preview: Preview, motor_speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """T_mech at k..k+p and the positions they were looked up at."""
        positions = self.positions(measurement.position_m, motor_speeds)
        if preview.road_indexing == "time":
            times = measurement.time_s + self.period_s * np.arange(len(motor_speeds))
            slopes = preview.slope_at_times(times)
        else:
            slopes = preview.slope_at_positions(positions)
        return static_load_torque(self.params, slopes, motor_speeds), positions


class MPCVoltage(Controller):
    """Thesis MPC-V on the ditch (``mpc_voltage``).

    Parameters
    ----------
    params
        Robot parameters (the prediction model uses them).
    horizon
        Prediction = control horizon [steps] (thesis 400 = 8 s).
    period_s
        Sample time [s] (thesis 0.02).
    weights
        (V, w, I) weights (thesis 1, 0.1, 0.1).
    preview
        Map the terrain onto the plan (True) or hold the present load (ablation).
    preview_iterations
        Most plan/position iterations per step.
    position_tolerance_m
        Positions agree when no predicted position moves more than this between iterations.
    """

    name = "mpc_voltage"
    manipulated_variable = Converter.VOLTAGE

    def __init__(
        self,
        params: RobotParams,
        horizon: int = 400,
        period_s: float = 0.02,
        weights: tuple[float, float, float] = (1.0, 0.1, 0.1),
        preview: bool = True,
        preview_iterations: int = 4,
        position_tolerance_m: float = 5e-3,
        name: str | None = None,
    ) -> None:
        if horizon < 2:
            raise InputError(f"mpc_voltage.horizon = {horizon!r} is invalid (allowed range >= 2 steps)")
        if preview_iterations < 1:
            raise InputError("mpc_voltage.preview_iterations must be >= 1")
        self.params = params
        self.period_s = float(period_s)
        self.horizon = int(horizon)
        self.use_preview = bool(preview)
        self.preview_iterations = int(preview_iterations)
        self.position_tolerance_m = float(position_tolerance_m)
        if name:
            self.name = name
        model = MPCModel.create(motor_voltage_model(params), sample_time=self.period_s, manipulated=[0],
                                measured_disturbances=[1], unmeasured_disturbances=[2])
        v_weight, w_weight, i_weight = weights
        self.mpc = MPCController(
            model, prediction_horizon=self.horizon, control_horizon=self.horizon,
            weights=Weights(outputs=[w_weight, i_weight], inputs=v_weight, input_rates=0.0),
            constraints=Constraints(u_min=-params.voltage_limit_V, u_max=params.voltage_limit_V,
                                    y_min=[0.0, -np.inf], y_min_ecr=[1.0, 0.0]),
        )
        self.loads = TerrainLoadPreview(params, self.period_s)
        level = static_load_torque(params, np.array(0.0), np.array(params.rated_motor_speed_rad_s))
        self.reference = np.array([
            params.rated_motor_speed_rad_s,
            float((level + params.damping_Nm_s_per_rad * params.rated_motor_speed_rad_s) / params.torque_constant_Nm_per_A),
        ])
        self.last_info = None
        self.preview_iterations_used: list[int] = []

    def reset(self) -> None:
        self.mpc.reset()
        self.last_info = None
        self.preview_iterations_used = []

    def step(self, measurement: Measurement, preview: Preview) -> float:
        y = np.array([measurement.motor_speed_rad_s, measurement.armature_current_A])
        p = self.horizon
        if not self.use_preview:
            present = static_load_torque(self.params, np.array(preview.slope_at_positions(np.array([measurement.position_m]))[0]),
                                         np.array(measurement.motor_speed_rad_s))
            move, info = self.mpc.step(measured_outputs=y, reference=self.reference,
                                       measured_disturbance=np.full((p + 1, 1), float(present)))
            self.last_info = info
            return float(move[0])
        speeds = np.full(p + 1, measurement.motor_speed_rad_s)
        if self.last_info is not None:
            # start from the previous plan, shifted by one step
            planned = self.last_info.predicted_outputs[:, 0]
            speeds = np.concatenate([[measurement.motor_speed_rad_s], planned[1:], planned[-1:]])
        loads, positions = self.loads.loads(measurement, preview, speeds)
        used = 0
        for used in range(1, self.preview_iterations):
            _, trial = self.mpc.step(measured_outputs=y, reference=self.reference,
                                     measured_disturbance=loads[:, None], commit=False)
            speeds = np.concatenate([[measurement.motor_speed_rad_s], trial.predicted_outputs[:, 0]])
            new_loads, new_positions = self.loads.loads(measurement, preview, speeds)
            converged = np.max(np.abs(new_positions - positions)) <= self.position_tolerance_m
            if converged:
                break  # the plan's positions reproduce the loads it was computed with
            loads, positions = new_loads, new_positions
        move, info = self.mpc.step(measured_outputs=y, reference=self.reference, measured_disturbance=loads[:, None])
        self.preview_iterations_used.append(used)
        self.last_info = info
        return float(move[0])

    def describe(self) -> dict[str, object]:
        return {
            "period_s": self.period_s,
            "horizon_steps": self.horizon,
            "horizon_s": self.horizon * self.period_s,
            "weights_V_w_I": [float(self.mpc.weights.inputs), *map(float, np.ravel(self.mpc.weights.outputs))],
            "references": self.reference.tolist(),
            "preview": self.use_preview,
            "preview_iterations_max": self.preview_iterations,
            "mean_preview_iterations": float(np.mean(self.preview_iterations_used)) if self.preview_iterations_used else None,
        }
