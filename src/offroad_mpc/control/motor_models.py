"""The thesis's linear motor models for MPC (2-38 .. 2-53), built from the physics laws.

The brush drop enters the linear models as the share of a positive voltage that reaches the
armature while the current is positive (:func:`forward_brush_share`, ``1 - 0.02``), the load
torque as a measured disturbance computed by :func:`offroad_mpc.physics.laws.shaft_load_torque_Nm`.
"""

from __future__ import annotations

import numpy as np

from offroad_mpc.control.lti import PorterBradshaw, StateSpace, porter_bradshaw
from offroad_mpc.core.errors import InputError
from offroad_mpc.core.params import RobotParams
from offroad_mpc.physics import laws


def forward_brush_share(params: RobotParams) -> float:
    """``(V_a - V_brush) / V_a`` for a positive voltage and current (the brush law with the sign rule)."""
    return laws.net_armature_voltage_V(1.0, 1.0, params.brush_drop_fraction, 0.0)


def level_road_load_torque(params: RobotParams, motor_speed_rad_s: float) -> float:
    """T_mech on a level road at a forward motor speed (the sign rule) [N m]."""
    p = params
    direction = laws.regularised_sign(motor_speed_rad_s, 0.0)
    wheel = laws.static_wheel_torque_Nm(p.weight_N * p.wheel_radius_m / p.motor_count, p.rolling_resistance, 0.0, 1.0,
                                        direction)
    return laws.shaft_load_torque_Nm(wheel, direction, p.gearbox_efficiency, p.gear_ratio)


def level_road_current(params: RobotParams) -> float:
    """Current that holds the rated speed on a level road [A] (about 0.25 A)."""
    p = params
    w = p.rated_motor_speed_rad_s
    return laws.quasi_static_current_A(level_road_load_torque(p, w), w, 0.0, p.torque_constant_Nm_per_A,
                                       p.damping_Nm_s_per_rad, p.effective_inertia_kg_m2)


def motor_voltage_model(params: RobotParams, inertia_kg_m2: float | None = None) -> StateSpace:
    """MPC-V prediction model (2-38, 2-39): states [w, I_a], inputs [V_a, T_mech, V_brush].

    ``inertia_kg_m2`` defaults to the plant's J_eff (motor + folded vehicle inertia); the thesis's
    (5-1) uses J of Table 2-1.
    """
    p = params
    J = p.effective_inertia_kg_m2 if inertia_kg_m2 is None else inertia_kg_m2
    L, R, K, b = p.armature_inductance_H, p.armature_resistance_ohm, p.torque_constant_Nm_per_A, p.damping_Nm_s_per_rad
    A = [[-b / J, K / J], [-K / L, -R / L]]
    B = [[0.0, -1.0 / J, 0.0], [1.0 / L, 0.0, -1.0 / L]]
    return StateSpace(A, B, np.eye(2), np.zeros((2, 3)), None,
                      state_names=("motor_speed", "armature_current"),
                      input_names=("armature_voltage", "load_torque", "brush_drop"),
                      output_names=("motor_speed", "armature_current"))


def motor_current_model(params: RobotParams, inertia_kg_m2: float | None = None) -> PorterBradshaw:
    """MPC-I model (2-46 .. 2-53): states [S_a, w], inputs [I_a, T_mech] with an I_a derivative.

    From (2-45), ``dS_a/dt = (L_a dI/dt + R_a I + K_a w) / 0.98``; Porter-Bradshaw removes the
    derivative, leaving ``chi = [S_a - L_a I_a / 0.98, w]``. The thesis takes chi itself as the
    output (2-53, D = 0): the controller is fed the signal ``S_a - L_a I_a / 0.98``.
    """
    p = params
    J = p.effective_inertia_kg_m2 if inertia_kg_m2 is None else inertia_kg_m2
    L, R, K, b = p.armature_inductance_H, p.armature_resistance_ohm, p.torque_constant_Nm_per_A, p.damping_Nm_s_per_rad
    share = forward_brush_share(p)
    A = [[0.0, K / share], [0.0, -b / J]]
    B1 = [[R / share, 0.0], [K / J, -1.0 / J]]
    B2 = [[L / share, 0.0], [0.0, 0.0]]
    result = porter_bradshaw(
        A, B1, B2, np.eye(2), None,
        state_names=("voltage_integral_minus_inductive", "motor_speed"),
        input_names=("armature_current", "load_torque"),
        output_names=("voltage_integral_minus_inductive", "motor_speed"),
    )
    # (2-53): the output is chi, not x; drop the C B2 feedthrough that y = x would carry
    model = result.model
    return PorterBradshaw(StateSpace(model.A, model.B, model.C, np.zeros_like(model.D), None,
                                     model.state_names, model.input_names, model.output_names), result.B2)


def with_input_memory(model: StateSpace, input_index: int, name: str) -> StateSpace:
    """A discrete model with one more state that holds the last value of an input,
    ``x_new(k+1) = u_j(k)``, so that an output can read the input applied over the step before it
    without feeding it through (the MPC's models may not: the MPC Toolbox's rule). The other
    states' dynamics are unchanged; the new state is unobservable and its mode at 0 (detectable)."""
    if not model.is_discrete:
        raise InputError("with_input_memory needs a discrete model (discretise it first)")
    n, m = model.states, model.B.shape[1]
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = model.A
    B = np.zeros((n + 1, m))
    B[:n] = model.B
    B[n, input_index] = 1.0
    C = np.hstack([model.C, np.zeros((model.C.shape[0], 1))])
    return StateSpace(A, B, C, model.D, model.dt, state_names=(*model.state_names, name),
                      input_names=model.input_names, output_names=model.output_names)


def with_traction_outputs(model: StateSpace, params: RobotParams, speed_state: int = 0,
                          current_state: int = 1) -> StateSpace:
    """A motor model with the traction limit as two outputs (issue 16).

    The tangential force a driven wheel must transmit, ``F = F_static + m_v (r/i) dw/dt`` with
    ``dw/dt = (K I - b w - T_mech) / J_eff`` (:func:`offroad_mpc.physics.laws.required_contact_force_N`),
    is linear in the motor speed and current states and the load torque; the known parts along the
    horizon (``F_static`` and the limit ``F_max = (1 - margin) mu_peak N_d`` at each planned position)
    enter as two measured disturbances, ``F_static - F_max`` and ``F_static + F_max``, so that the
    outputs ``F - F_max <= 0`` and ``F + F_max >= 0`` have fixed bounds. ``speed_state`` and
    ``current_state`` say where w and I are in the model's state: MPC-V's [w, I] (the defaults), or
    MPC-I's [chi_1, w, I held] (:func:`with_input_memory`: the current, its MV, over the step before).
    Inputs: the model's and ``F_static - F_max``, ``F_static + F_max``; outputs: the model's and
    ``F - F_max``, ``F + F_max``. The load torque is the model's second input (both designs).
    """
    p = params
    J = p.effective_inertia_kg_m2
    K, b = p.torque_constant_Nm_per_A, p.damping_Nm_s_per_rad
    scale = p.mass_factor * p.mass_kg / p.motor_count * p.wheel_radius_m / p.gear_ratio / J  # m_v (r/i) / J_eff
    n, m, ny = model.states, model.B.shape[1], model.C.shape[0]
    force = np.zeros(n)
    force[speed_state] = -scale * b
    force[current_state] = scale * K
    B = np.hstack([model.B, np.zeros((n, 2))])
    C = np.vstack([model.C, force, force])
    D = np.zeros((ny + 2, m + 2))
    D[:ny, :m] = model.D
    D[ny, 1] = D[ny + 1, 1] = -scale
    D[ny, m] = D[ny + 1, m + 1] = 1.0
    return StateSpace(model.A, B, C, D, model.dt, state_names=model.state_names,
                      input_names=(*model.input_names, "static_force_minus_traction", "static_force_plus_traction"),
                      output_names=(*model.output_names, "contact_force_over_traction", "contact_force_under_traction"))
