"""Column layout of a run's log (one row per integration sub-step, one motor), defined once.

The integration kernel writes these columns, :class:`offroad_mpc.sim.simulate.Trajectory` reads
them by name, and the energy ledger reads the cumulative energy columns.
"""

from __future__ import annotations

ENERGY_TERMS = (
    "electrical_input",
    "electrical_drawn",
    "copper_loss",
    "brush_loss",
    "damping_loss",
    "gearbox_loss",
    "rolling_loss",
    "grade_work",
    "slip_loss",
)
"""Cumulative energies of one motor [J], in column order after :data:`FIRST_ENERGY` (the slip loss
is zero on the rigid ground)."""

STATE_COLUMNS = (
    "time_s",
    "position_m",
    "motor_speed_rad_s",
    "armature_current_A",
    "armature_voltage_V",
    "slope_rad",
    "load_torque_Nm",
    "saturated",
    "vehicle_speed_mps",
    "slip",
    "contact_force_N",
    "vehicle_acceleration_mps2",
)
"""State columns. ``load_torque_Nm`` is the load on the motor shaft; ``vehicle_speed_mps`` the
ground speed of the vehicle (on the rigid ground the wheel's, ``r w / i``); ``slip`` the
longitudinal slip of :func:`offroad_mpc.physics.laws.slip_ratio` (0 on the rigid ground);
``contact_force_N`` the tangential force one driven wheel transmits to the ground (on the rigid
ground what it must transmit: grade, rolling resistance and the vehicle's inertial force)."""

LOG_COLUMNS = STATE_COLUMNS + tuple(f"{name}_J" for name in ENERGY_TERMS)
"""Every column of the log, in order."""

(TIME, POSITION, MOTOR_SPEED, CURRENT, VOLTAGE, SLOPE, LOAD_TORQUE, SATURATED, VEHICLE_SPEED, SLIP, CONTACT_FORCE,
 VEHICLE_ACCELERATION) = range(len(STATE_COLUMNS))
FIRST_ENERGY = len(STATE_COLUMNS)
"""Index of the first energy column; energy ``k`` of :data:`ENERGY_TERMS` is column ``FIRST_ENERGY + k``."""


def energy_column(name: str) -> int:
    """Column index of the cumulative energy ``name`` (one of :data:`ENERGY_TERMS`)."""
    return FIRST_ENERGY + ENERGY_TERMS.index(name)
