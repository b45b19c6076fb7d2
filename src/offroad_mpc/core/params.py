"""Robot and motor parameters (thesis Table 2-1 plus the assumed values stated in docs/model.md).

All quantities are SI; the unit is part of every field name. Values are validated on
construction: a bad value raises :class:`offroad_mpc.core.errors.InputError` naming the field, the
value and the allowed range.
"""

from __future__ import annotations

from typing import Any

from pydantic import ConfigDict, Field, ValidationError, model_validator

from offroad_mpc.core.errors import InputError, input_error_from_validation
from offroad_mpc.core.settings import STRICT, Settings

GRAVITY_MPS2 = 9.81


class RobotParams(Settings):
    """Parameters of the two-motor robot.

    Defaults are the thesis's Table 2-1 (Dr Robot X80 with Canon FP-38 motors), with the
    damping ``b`` (not given in the thesis) assumed 1e-6 N m s/rad, and the regularisation bands
    of docs/model.md for the sign functions of rolling resistance and brush drop.
    """

    model_config = ConfigDict(**STRICT, frozen=True)

    mass_kg: float = Field(5.0, gt=0, le=1e4, description="gross mass m (3.5 kg curb + 1.5 kg payload)")
    rolling_resistance: float = Field(0.02, ge=0, lt=1, description="rolling resistance coefficient f")
    wheel_radius_m: float = Field(0.089, gt=0, le=5, description="dynamic wheel radius r_d")
    wheelbase_m: float = Field(
        0.25,
        gt=0,
        le=10,
        description=(
            "longitudinal distance between the drive axle and the caster contact; only used to smooth sampled "
            "profiles into the slope the chassis feels (core.terrain_generators.seen_by_robot). Assumed, not "
            "measured: neither the thesis nor its references give it (the X80's round body is roughly 0.4 m across)"
        ),
    )
    gear_ratio: float = Field(12.5, gt=0, le=1e4, description="reduction i (motor turns per wheel turn)")
    gearbox_efficiency: float = Field(0.85, gt=0, le=1, description="gearbox efficiency eta")
    mass_factor: float = Field(1.05, ge=1, le=3, description="mass factor Theta_0 (rotating masses)")
    motor_inertia_kg_m2: float = Field(
        9e-6, gt=0, le=10, description="J: motor + wheel assembly inertia on the motor side"
    )
    armature_inductance_H: float = Field(7e-4, gt=0, le=10, description="L_a")
    armature_resistance_ohm: float = Field(1.5, gt=0, le=1e3, description="R_a")
    torque_constant_Nm_per_A: float = Field(0.0167, gt=0, le=100, description="K_a (also V s/rad)")
    damping_Nm_s_per_rad: float = Field(1e-6, ge=0, le=10, description="viscous damping b (assumed)")
    brush_drop_fraction: float = Field(
        0.02, ge=0, lt=1, description="brush drop as a fraction of |V_a| (from 2-42)"
    )
    brush_current_band_A: float = Field(
        0.05, gt=0, le=10, description="current band over which the brush drop changes sign"
    )
    rolling_speed_band_mps: float = Field(
        1e-3,
        gt=0,
        le=1,
        description=(
            "speed band over which rolling resistance and gearbox efficiency change sign; 0.01 m/s "
            "would be a common choice, but inside the band the regularisation lets a stalled robot creep at "
            "up to the band speed, which would hide stalls (threshold 1 % of rated = 4.7 mm/s)"
        ),
    )
    voltage_limit_V: float = Field(4.3, gt=0, le=1000, description="converter output limit |V_a|")
    current_limit_A: float = Field(8.0, gt=0, le=1000, description="motor current limit |I_a|")
    battery_voltage_V: float = Field(7.2, gt=0, le=1000, description="battery voltage")
    rated_wheel_speed_rad_s: float = Field(5.3, gt=0, le=1e3, description="thesis reference speed")
    motor_count: int = Field(2, ge=1, le=16, description="identical driven wheels/motors")
    adhesion_coefficient: float = Field(
        0.23,
        gt=0,
        le=3,
        description=(
            "tyre-ground adhesion for the slip warning; 0.23 = f + tan(12 deg): the thesis (3.3) found "
            "the robot's gradeability limited by adhesion to about 12 deg"
        ),
    )
    gravity_mps2: float = Field(GRAVITY_MPS2, gt=0, le=100, description="gravitational acceleration")

    @model_validator(mode="after")
    def _limits_consistent(self) -> "RobotParams":
        if self.voltage_limit_V > self.battery_voltage_V:
            raise ValueError(
                f"voltage_limit_V = {self.voltage_limit_V} exceeds battery_voltage_V = "
                f"{self.battery_voltage_V}; the converter cannot apply more than the battery voltage"
            )
        return self

    @classmethod
    def create(cls, **values: Any) -> "RobotParams":
        """Validate ``values`` and build parameters, raising :class:`InputError` on bad input."""
        try:
            return cls(**values)
        except ValidationError as error:
            raise input_error_from_validation(error, cls, prefix="robot") from None

    def replace(self, **changes: Any) -> "RobotParams":
        """A validated copy with some fields changed."""
        return RobotParams.create(**{**self.model_dump(), **changes})

    # Derived quantities -------------------------------------------------------------------
    @property
    def weight_N(self) -> float:
        """Gross weight G = m g [N]."""
        return self.mass_kg * self.gravity_mps2

    @property
    def effective_inertia_kg_m2(self) -> float:
        """J_eff = J + Theta_0 m r_d^2 / (motor_count i^2): vehicle inertia on one motor shaft [kg m^2]."""
        return self.motor_inertia_kg_m2 + self.mass_factor * self.mass_kg * self.wheel_radius_m**2 / (
            self.motor_count * self.gear_ratio**2
        )

    @property
    def rated_motor_speed_rad_s(self) -> float:
        """Reference speed on the motor side [rad/s] (5.3 rad/s x 12.5 = 66.25 rad/s)."""
        return self.rated_wheel_speed_rad_s * self.gear_ratio

    @property
    def rated_speed_mps(self) -> float:
        """Reference ground speed [m/s]."""
        return self.rated_wheel_speed_rad_s * self.wheel_radius_m

    @property
    def electrical_time_constant_s(self) -> float:
        """L_a / R_a [s]."""
        return self.armature_inductance_H / self.armature_resistance_ohm

    def ground_speed_mps(self, motor_speed_rad_s: float) -> float:
        """v = r_d w / i [m/s]."""
        return self.wheel_radius_m * motor_speed_rad_s / self.gear_ratio

    def motor_speed_rad_s(self, ground_speed_mps: float) -> float:
        """w = i v / r_d [rad/s]."""
        return self.gear_ratio * ground_speed_mps / self.wheel_radius_m


def load_robot(values: dict[str, Any] | None) -> RobotParams:
    """Build :class:`RobotParams` from a mapping (e.g. the ``[robot]`` table of a scenario)."""
    if values is None:
        return RobotParams()
    if not isinstance(values, dict):
        raise InputError(f"robot: expected a table of parameters, got {type(values).__name__}")
    return RobotParams.create(**values)


__all__ = ["GRAVITY_MPS2", "InputError", "RobotParams", "load_robot"]
