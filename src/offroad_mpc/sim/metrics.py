"""Signals of a run and its energy ledger (docs/model.md), from the physics laws."""

from __future__ import annotations

import numpy as np

from offroad_mpc.physics import laws
from offroad_mpc.physics.log_layout import (
    CURRENT,
    ENERGY_TERMS,
    MOTOR_SPEED,
    POSITION,
    energy_column,
)
from offroad_mpc.sim.simulate import Trajectory

_shaft_acceleration = laws.elementwise(laws.shaft_acceleration)
_regularised_sign = laws.elementwise(laws.regularised_sign)
_rolling_force = laws.elementwise(laws.rolling_resistance_force_N)
_grade_force = laws.elementwise(laws.grade_force_N)
_normal_load = laws.elementwise(laws.normal_load_N)


def signals(trajectory: Trajectory) -> dict[str, np.ndarray]:
    """Every signal of the thesis's ten-panel figure plus position, speed and cumulative energy.

    Per-motor quantities carry ``per_motor`` in their name; energies are for all motors together.
    """
    plant = trajectory.plant
    p = plant.params
    n = p.motor_count
    t = trajectory.column("time_s")
    w = trajectory.column("motor_speed_rad_s")
    current = trajectory.column("armature_current_A")
    voltage = trajectory.column("armature_voltage_V")
    load = trajectory.column("load_torque_Nm")
    ratio = p.wheel_radius_m / p.gear_ratio
    acceleration = ratio * _shaft_acceleration(current, w, load, p.torque_constant_Nm_per_A, p.damping_Nm_s_per_rad,
                                                p.effective_inertia_kg_m2)
    return {
        "time_s": t,
        "position_m": trajectory.column("position_m"),
        "speed_mps": ratio * w,
        "slope_deg": np.degrees(trajectory.column("slope_rad")),
        "load_torque_Nm": load,
        "motor_speed_rad_s": w,
        "output_power_per_wheel_W": load * w,
        "normalized_acceleration": acceleration / p.gravity_mps2,
        "armature_voltage_V": voltage,
        "armature_current_A": current,
        "back_emf_V": p.torque_constant_Nm_per_A * w,
        "input_power_per_motor_W": voltage * current,
        "electromagnetic_torque_Nm": p.torque_constant_Nm_per_A * current,
        "command": trajectory.command,
        "saturated": trajectory.column("saturated"),
        "energy_J": n * trajectory.column("electrical_input_J"),
        "energy_drawn_J": n * trajectory.column("electrical_drawn_J"),
    }


BALANCE_FLOOR_J = 1e-6
"""Smallest energy throughput the relative residual is divided by [J]."""


def traction_ratio(trajectory: Trajectory, sig: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """Tangential force a driven wheel must transmit over what adhesion allows, per sample.

    The contact force per wheel carries the grade, the rolling resistance and the translational
    inertia of the body: ``F = (m/n)(g (f cos(a) s(v) + sin(a)) + dv/dt)``; adhesion allows
    ``mu (m g / n) cos(a)`` (the weight on the driven wheels). Above 1 the wheels would slip, which
    the plant does not model: the summary reports it as a warning.
    """
    p = trajectory.plant.params
    sig = sig if sig is not None else signals(trajectory)
    slope = np.radians(sig["slope_deg"])
    direction = _regularised_sign(sig["speed_mps"], p.rolling_speed_band_mps)
    share = p.weight_N / p.motor_count
    inertial = p.mass_kg / p.motor_count * sig["normalized_acceleration"] * p.gravity_mps2
    force = _rolling_force(share, p.rolling_resistance, np.cos(slope), direction) + _grade_force(share, np.sin(slope)) + inertial
    return np.abs(force) / (p.adhesion_coefficient * _normal_load(share, np.cos(slope)))


def energy_balance(trajectory: Trajectory, end_index: int | None = None) -> dict[str, float]:
    """Energy ledger of the run up to ``end_index`` (default: the end), all motors [J].

    ``electrical_input = copper + brush + damping + gearbox + rolling + kinetic + potential +
    magnetic``; the residual is what the integration leaves unexplained. Potential energy is the
    elevation change on the position-indexed road, and the integrated work against the grade in
    the time-indexed mode (where the grade is no function of position).
    """
    plant = trajectory.plant
    p = plant.params
    n = p.motor_count
    index = len(trajectory.log) - 1 if end_index is None else end_index
    row = trajectory.log[index]
    first = trajectory.log[0]
    names = {name: trajectory.log[:, energy_column(name)] for name in ENERGY_TERMS}
    kinetic = n * (laws.kinetic_energy_J(p.effective_inertia_kg_m2, row[MOTOR_SPEED])
                   - laws.kinetic_energy_J(p.effective_inertia_kg_m2, first[MOTOR_SPEED]))
    magnetic = n * (laws.magnetic_energy_J(p.armature_inductance_H, row[CURRENT])
                    - laws.magnetic_energy_J(p.armature_inductance_H, first[CURRENT]))
    if plant.time_indexed:
        potential = n * names["grade_work"][index]
    else:
        potential = p.mass_kg * p.gravity_mps2 * (plant.elevation(row[POSITION]) - plant.elevation(first[POSITION]))
    terms = {
        "electrical_input_J": n * names["electrical_input"][index],
        "copper_loss_J": n * names["copper_loss"][index],
        "brush_loss_J": n * names["brush_loss"][index],
        "damping_loss_J": n * names["damping_loss"][index],
        "gearbox_loss_J": n * names["gearbox_loss"][index],
        "rolling_loss_J": n * names["rolling_loss"][index],
        "kinetic_energy_change_J": kinetic,
        "potential_energy_change_J": potential,
        "magnetic_energy_change_J": magnetic,
    }
    explained = sum(value for key, value in terms.items() if key != "electrical_input_J")
    residual = terms["electrical_input_J"] - explained
    # relative to the energy that flowed (half the sum of all magnitudes: sources = sinks); a
    # micro-joule floor keeps a robot that hardly moved from dividing rounding noise by zero
    throughput = 0.5 * sum(abs(value) for value in terms.values())
    terms["residual_J"] = residual
    terms["residual_relative"] = abs(residual) / max(throughput, BALANCE_FLOOR_J)
    return terms
