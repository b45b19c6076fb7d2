"""Signals of a run and its energy ledger (docs/model.md), from the physics laws."""

from __future__ import annotations

import numpy as np

from offroad_mpc.physics import laws
from offroad_mpc.physics.log_layout import (
    CURRENT,
    ENERGY_TERMS,
    MOTOR_SPEED,
    POSITION,
    VEHICLE_SPEED,
    energy_column,
)
from offroad_mpc.sim.simulate import Trajectory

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
    acceleration = trajectory.column("vehicle_acceleration_mps2")
    return {
        "time_s": t,
        "position_m": trajectory.column("position_m"),
        "speed_mps": trajectory.column("vehicle_speed_mps"),
        "wheel_speed_mps": ratio * w,
        "slip": trajectory.column("slip"),
        "contact_force_per_wheel_N": trajectory.column("contact_force_N"),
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
        "slip_energy_J": n * trajectory.column("slip_loss_J"),
    }


BALANCE_FLOOR_J = 1e-6
"""Smallest energy throughput the relative residual is divided by [J]."""


def traction_ratio(trajectory: Trajectory, sig: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """Tangential force of a driven wheel over the adhesion its ground gives, per sample.

    The force is the one the contact transmits (with slip) or must transmit (rigid: grade, rolling
    resistance and the body's inertial force); the adhesion ``mu_peak N_d`` is the peak of the
    ground's friction curve times the normal load on the driven wheel, ``share (m g / n) cos(a)``.
    On the rigid ground the curve is the rigid ground's ``warning_ground`` (the thesis's uncoated
    ramp): above 1 the wheels would slip there, which the rigid plant does not model.
    """
    plant = trajectory.plant
    p = plant.params
    sig = sig if sig is not None else signals(trajectory)
    slope = np.radians(sig["slope_deg"])
    _, peak = plant.peak_friction()
    mu = peak[plant.road_indices(sig["time_s"], sig["position_m"])]
    share = p.driven_weight_share * p.weight_N / p.motor_count
    return np.abs(sig["contact_force_per_wheel_N"]) / (mu * _normal_load(share, np.cos(slope)))


def slipping(trajectory: Trajectory, sig: dict[str, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(spinning, locked)`` per sample on a slip ground: the slip beyond the peak of the ground's
    curve (where the contact is unstable and the wheel runs away), driving or braking; all False on
    the rigid ground."""
    plant = trajectory.plant
    sig = sig if sig is not None else signals(trajectory)
    s = sig["slip"]
    if not plant.slip:
        return np.zeros(len(s), dtype=bool), np.zeros(len(s), dtype=bool)
    peak_slip, _ = plant.peak_friction()
    limit = peak_slip[plant.road_indices(sig["time_s"], sig["position_m"])]
    return s > limit, s < -limit


def energy_balance(trajectory: Trajectory, end_index: int | None = None) -> dict[str, float]:
    """Energy ledger of the run up to ``end_index`` (default: the end), all motors [J].

    ``electrical_input = copper + brush + damping + gearbox + rolling + slip + kinetic + potential
    + magnetic``; the residual is what the integration leaves unexplained. The kinetic energy is
    the wheels' and the vehicle's (:meth:`Plant.kinetic_energy`); potential energy is the elevation
    change on the position-indexed road, and the integrated work against the grade in the
    time-indexed mode (where the grade is no function of position).
    """
    plant = trajectory.plant
    p = plant.params
    n = p.motor_count
    index = len(trajectory.log) - 1 if end_index is None else end_index
    row = trajectory.log[index]
    first = trajectory.log[0]
    names = {name: trajectory.log[:, energy_column(name)] for name in ENERGY_TERMS}
    kinetic = n * (plant.kinetic_energy(row[MOTOR_SPEED], row[VEHICLE_SPEED])
                   - plant.kinetic_energy(first[MOTOR_SPEED], first[VEHICLE_SPEED]))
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
        "slip_loss_J": n * names["slip_loss"][index],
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
