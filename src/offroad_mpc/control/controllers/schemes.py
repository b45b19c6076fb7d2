"""The named control schemes and their settings (thesis defaults), built from a scenario.

Each scheme's own settings (gains, weights, horizons) have their one default here, in its
``[schemes.<name>]`` settings model; what several schemes share (the control period, the speed
limit, the metrics window, the planning grid) comes from the scenario, so a scenario that changes
it changes it for every scheme.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from dataclasses import dataclass
from typing import Any, Callable, Literal

from pydantic import Field, ValidationError

from offroad_mpc.control.controllers.base import Controller
from offroad_mpc.control.controllers.economic_mpc import EconomicMPC
from offroad_mpc.control.controllers.open_loop import ConstantCommand
from offroad_mpc.control.controllers.pid import SpeedPID
from offroad_mpc.control.controllers.preview_mpc import MPCCurrent, MPCVoltage
from offroad_mpc.control.controllers.schedule_replay import ScheduleReplay
from offroad_mpc.control.controllers.supervisory import Supervisory
from offroad_mpc.core.errors import InputError, input_error_from_validation
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.routes import FEATURE_MERGE_M, FEATURE_SLOPE_DEG
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.core.settings import Settings
from offroad_mpc.core.schedule import Schedule
from offroad_mpc.physics.plant import Converter

TUNED_PID_RESOURCE = "tuned_pid.json"


class _Settings(Settings):
    """The settings of one scheme (a ``[schemes.<name>]`` table)."""


class ConstantVoltageSettings(_Settings):
    """Thesis 2.1.2: constant armature voltage."""

    voltage_V: float = Field(4.3, ge=-1000, le=1000, description="within the converter limit robot.voltage_limit_V")


class ConstantCurrentSettings(_Settings):
    """Thesis 2.1.3: constant armature current through the current-controlled converter."""

    current_A: float = Field(0.135, ge=-1000, le=1000, description="within the converter limit robot.current_limit_A")


class SpeedPIDSettings(_Settings):
    """Thesis 2.2.1: PID speed control by voltage (gains found by trial and error)."""

    kp: float = Field(10.0, ge=0, le=1e6)
    ki: float = Field(0.7, ge=0, le=1e6)
    kd: float = Field(0.09, ge=0, le=1e6)
    reference_wheel_speed_rad_s: float | None = Field(None, gt=0, le=1e3, description="default: rated")
    period_s: float = Field(1e-3, gt=0, le=1, description="the loop's own rate (a continuous PID in the thesis)")
    derivative_filter_N: float | None = Field(100.0, gt=0, le=1e6)
    integrator: Literal["forward_euler", "backward_euler", "trapezoidal"] = "trapezoidal"
    anti_windup: Literal["none", "clamping", "back_calculation"] = "none"


class SpeedPCurrentSettings(_Settings):
    """Thesis 2.2.2: P speed control by armature current (unity gain)."""

    gain_A_per_rad_s: float = Field(1.0, ge=0, le=1e6)
    reference_wheel_speed_rad_s: float | None = Field(None, gt=0, le=1e3, description="default: rated")
    period_s: float = Field(1e-3, gt=0, le=1)


class _PreviewMPCSettings(_Settings):
    """What MPC-V and MPC-I share: horizon, period, speed weight, terrain preview."""

    horizon_steps: int = Field(400, ge=2, le=2000, description="prediction horizon p (= m) in control periods")
    weight_speed: float = Field(0.1, ge=0, le=1e6)
    preview: bool = True
    preview_iterations: int = Field(4, ge=1, le=20)
    qp_solver: Literal["auto", "stagewise", "daqp", "osqp"] = Field(
        "auto", description="auto: the stage-wise active set where it applies (m = p), else DAQP on the condensed QP")


class MPCVoltageSettings(_PreviewMPCSettings):
    """Thesis 2.3.3 MPC-V (p = m = 400, Ts 0.02, weights V 1, w 0.1, I 0.1) with terrain preview."""

    weight_voltage: float = Field(1.0, ge=0, le=1e6)
    weight_current: float = Field(0.1, ge=0, le=1e6)
    blocking_steps: int = Field(1, ge=1, le=100, description="moves held in groups of this many steps (1: m = p)")


class MPCCurrentSettings(_PreviewMPCSettings):
    """Thesis 2.3.4 MPC-I (Porter-Bradshaw model); weights assumed as MPC-V's (the thesis gives none)."""

    weight_current: float = Field(1.0, ge=0, le=1e6)


class EconomicMPCSettings(_Settings):
    """Our economic MPC: receding-horizon spatial dynamic programming of the electrical energy."""

    horizon_s: float = Field(10.0, gt=0, le=3600, description="preview distance = horizon x rated speed")
    objective: Literal["energy", "energy_drawn"] = "energy_drawn"
    speed_margin_mps: float = Field(0.005, ge=0, le=1, description="planned below simulation.speed_limit_mps by this")
    replan_distance_m: float = Field(0.25, gt=0, le=1e4, description="re-plan when the window's end has moved this far "
                                     "(with a feature or the finish in view; everywhere if lookahead_min_m is none)")
    lookahead_min_m: float | None = Field(None, ge=0, le=1e4, description="benign road ahead: re-plan when the "
                                          "window's look-ahead falls below this (unset: as near features; long "
                                          "routes set it, see docs/routes.md)")
    tube_mps: float = Field(0.1, gt=0, le=10, description="benign road ahead: re-plan when the measured speed is "
                            "this far off the plan")


class SupervisorySettings(_Settings):
    """Thesis Figure 6-1: the tuned PID on benign ground, the economic MPC (with its own
    ``[schemes.economic_mpc]`` settings) near features."""

    feature_slope_deg: float = Field(FEATURE_SLOPE_DEG, gt=0, le=89, description="a feature is steeper than this")
    merge_m: float = Field(FEATURE_MERGE_M, ge=0, le=1e4, description="steep stretches closer than this are one")
    lead_m: float | None = Field(None, ge=0, le=1e4, description="hand over this far before a feature (default: the preview distance)")
    exit_m: float = Field(1.0, ge=0, le=1e4, description="hand back this far past a feature")
    transfer_rate_V_per_s: float = Field(10.0, gt=0, le=1e6, description="fastest voltage change after a switch")


class ScheduleSettings(_Settings):
    """Replay of a distance-indexed schedule file (``offroad-mpc schedule`` writes them)."""

    file: str = Field(..., min_length=1, description="relative to the scenario file's directory")
    encoder_resolution_m: float = Field(5e-4, gt=0, le=0.1)


def _validated(model: type[_Settings], scheme: str, values: dict[str, Any]) -> Any:
    try:
        return model(**values)
    except ValidationError as error:
        raise input_error_from_validation(error, model, prefix=f"schemes.{scheme}") from None


def _reference(params: RobotParams, wheel_speed: float | None) -> float:
    return params.rated_motor_speed_rad_s if wheel_speed is None else wheel_speed * params.gear_ratio


def _within(scheme: str, field: str, value: float, limit: float, limit_name: str) -> None:
    if abs(value) > limit:
        raise InputError(
            f"schemes.{scheme}.{field} = {value:g} is invalid: outside the converter limit "
            f"(allowed range [-{limit:g}, {limit:g}] from robot.{limit_name})"
        )


def tuned_pid_record() -> dict[str, Any]:
    """The stored result of ``offroad-mpc tune-pid`` (gains, objective, grid, provenance)."""
    try:
        text = resources.files("offroad_mpc.data").joinpath(TUNED_PID_RESOURCE).read_text()
    except FileNotFoundError:
        raise InputError(
            "pid_voltage_tuned: no tuned gains stored; run `offroad-mpc tune-pid` first"
        ) from None
    return json.loads(text)


# ---------------------------------------------------------------- settings of each scheme
def _constant_voltage(scenario: Scenario, values: dict[str, Any]) -> ConstantVoltageSettings:
    s = _validated(ConstantVoltageSettings, "open_loop_voltage", values)
    _within("open_loop_voltage", "voltage_V", s.voltage_V, scenario.robot.voltage_limit_V, "voltage_limit_V")
    return s


def _constant_current(scenario: Scenario, values: dict[str, Any]) -> ConstantCurrentSettings:
    s = _validated(ConstantCurrentSettings, "open_loop_current", values)
    _within("open_loop_current", "current_A", s.current_A, scenario.robot.current_limit_A, "current_limit_A")
    return s


def _pid_settings(scenario: Scenario, values: dict[str, Any]) -> SpeedPIDSettings:
    return _validated(SpeedPIDSettings, "pid_voltage", values)


def _tuned_pid_settings(scenario: Scenario, values: dict[str, Any]) -> SpeedPIDSettings:
    record = tuned_pid_record()
    defaults = {"anti_windup": "clamping", **record["gains"]}
    return _validated(SpeedPIDSettings, "pid_voltage_tuned", {**defaults, **values})


def _model(model: type[_Settings], name: str) -> Callable[[Scenario, dict[str, Any]], Any]:
    return lambda scenario, values: _validated(model, name, values)


# ---------------------------------------------------------------- controllers from settings
def _speed_pid(name: str, params: RobotParams, s: SpeedPIDSettings) -> SpeedPID:
    return SpeedPID(
        name,
        Converter.VOLTAGE,
        s.kp,
        s.ki,
        s.kd,
        _reference(params, s.reference_wheel_speed_rad_s),
        period_s=s.period_s,
        output_limit=params.voltage_limit_V,
        derivative_filter=s.derivative_filter_N,
        integrator=s.integrator,
        anti_windup=s.anti_windup,
    )


def _p_current(scenario: Scenario, s: SpeedPCurrentSettings) -> Controller:
    params = scenario.robot
    return SpeedPID(
        "p_current",
        Converter.CURRENT,
        s.gain_A_per_rad_s,
        0.0,
        0.0,
        _reference(params, s.reference_wheel_speed_rad_s),
        period_s=s.period_s,
        output_limit=params.current_limit_A,
        derivative_filter=None,
    )


def _mpc_voltage(scenario: Scenario, s: MPCVoltageSettings) -> Controller:
    blocks = None
    if s.blocking_steps > 1:
        whole, rest = divmod(s.horizon_steps, s.blocking_steps)
        blocks = [s.blocking_steps] * whole + ([rest] if rest else [])
    # on a slip ground the traction limit is a soft output constraint (the rigid ground: the thesis's MPC-V)
    traction = None if scenario.build_terrain().rigid else scenario.planning.traction_margin
    return MPCVoltage(scenario.robot, s.horizon_steps, scenario.simulation.control_period_s,
                      (s.weight_voltage, s.weight_speed, s.weight_current), s.preview, s.preview_iterations,
                      control_horizon=blocks, solver=s.qp_solver, traction_margin=traction)


def _mpc_current(scenario: Scenario, s: MPCCurrentSettings) -> Controller:
    # on a slip ground the traction limit is a soft output constraint, as MPC-V's (rigid: the thesis's MPC-I)
    traction = None if scenario.build_terrain().rigid else scenario.planning.traction_margin
    return MPCCurrent(scenario.robot, s.horizon_steps, scenario.simulation.control_period_s,
                      (s.weight_current, s.weight_speed), s.preview, s.preview_iterations, solver=s.qp_solver,
                      traction_margin=traction)


def _economic_mpc(scenario: Scenario, s: EconomicMPCSettings) -> Controller:
    sim = scenario.simulation
    return EconomicMPC(scenario.robot, s.horizon_s, s.objective, sim.speed_limit_mps, period_s=sim.control_period_s,
                       dx_m=scenario.planning.dx_m, dv_mps=scenario.planning.dv_mps,
                       traction_margin=scenario.planning.traction_margin,
                       speed_margin_mps=s.speed_margin_mps, window_s=sim.window, replan_distance_m=s.replan_distance_m,
                       lookahead_min_m=s.lookahead_min_m, tube_mps=s.tube_mps)


def _schedule_file(scenario: Scenario, s: ScheduleSettings) -> Path:
    file = Path(s.file)
    if not file.is_absolute() and scenario.base_directory:
        file = Path(scenario.base_directory) / file
    return file


def _schedule(scenario: Scenario, s: ScheduleSettings) -> Controller:
    return ScheduleReplay(Schedule.read(_schedule_file(scenario, s)), s.encoder_resolution_m)


def _control_period(scenario: Scenario, s: Any) -> float:
    return scenario.simulation.control_period_s


def _own_period(scenario: Scenario, s: Any) -> float:
    return s.period_s


def _schedule_period(scenario: Scenario, s: ScheduleSettings) -> float:
    return Schedule.read(_schedule_file(scenario, s)).period_s


def _supervisory(scenario: Scenario, s: SupervisorySettings) -> Controller:
    speed_loop = _speed_pid("speed_loop", scenario.robot, _tuned_pid_settings(scenario, {}))
    economic = _economic_mpc(scenario, _model(EconomicMPCSettings, "economic_mpc")(scenario, scenario.schemes.get("economic_mpc", {})))
    return Supervisory(speed_loop, economic, s.feature_slope_deg, s.merge_m, s.lead_m, s.exit_m, s.transfer_rate_V_per_s)


def _supervisory_period(scenario: Scenario, s: SupervisorySettings) -> float:
    return _tuned_pid_settings(scenario, {}).period_s  # the speed loop's: the economic MPC runs every n-th step


@dataclass(frozen=True)
class Scheme:
    """A named control scheme: its validated settings, the controller they make, its sample time.

    Attributes
    ----------
    settings
        ``settings(scenario, values)``: the ``[schemes.<name>]`` table validated (types, ranges,
        converter limits), raising :class:`InputError` with one line.
    build
        ``build(scenario, settings)``: the controller.
    period
        ``period(scenario, settings)``: the controller's sample time [s].
    """

    settings: Callable[[Scenario, dict[str, Any]], Any]
    build: Callable[[Scenario, Any], Controller]
    period: Callable[[Scenario, Any], float]


def _constant(name: str, converter: Converter, field: str) -> Callable[[Scenario, Any], Controller]:
    return lambda scenario, s: ConstantCommand(name, converter, getattr(s, field), scenario.simulation.control_period_s)


SCHEMES: dict[str, Scheme] = {
    "open_loop_voltage": Scheme(_constant_voltage, _constant("open_loop_voltage", Converter.VOLTAGE, "voltage_V"),
                                _control_period),
    "open_loop_current": Scheme(_constant_current, _constant("open_loop_current", Converter.CURRENT, "current_A"),
                                _control_period),
    "pid_voltage": Scheme(_pid_settings, lambda scenario, s: _speed_pid("pid_voltage", scenario.robot, s), _own_period),
    "pid_voltage_tuned": Scheme(_tuned_pid_settings, lambda scenario, s: _speed_pid("pid_voltage_tuned", scenario.robot, s),
                                _own_period),
    "p_current": Scheme(_model(SpeedPCurrentSettings, "p_current"), _p_current, _own_period),
    "mpc_voltage": Scheme(_model(MPCVoltageSettings, "mpc_voltage"), _mpc_voltage, _control_period),
    "mpc_current": Scheme(_model(MPCCurrentSettings, "mpc_current"), _mpc_current, _control_period),
    "economic_mpc": Scheme(_model(EconomicMPCSettings, "economic_mpc"), _economic_mpc, _control_period),
}
"""Every scheme `offroad-mpc run` knows, in report order."""


OPTIONAL_SCHEMES: dict[str, Scheme] = {
    "schedule": Scheme(_model(ScheduleSettings, "schedule"), _schedule, _schedule_period),
    "supervisory": Scheme(_model(SupervisorySettings, "supervisory"), _supervisory, _supervisory_period),
}
"""Schemes run only when asked for: ``schedule`` needs a file, ``supervisory`` is for long routes
(on a short ditch it is the economic MPC from the start)."""


def _scheme(name: str) -> Scheme:
    every = {**SCHEMES, **OPTIONAL_SCHEMES}
    if name not in every:
        raise InputError(f"scheme = {name!r} is unknown; choose from {', '.join(every)}")
    return every[name]


def scheme_settings(scheme: str, scenario: Scenario, settings: dict[str, Any] | None = None) -> Any:
    """The validated settings of ``scheme`` (default: the scenario's ``[schemes.<scheme>]`` table)."""
    values = scenario.schemes.get(scheme, {}) if settings is None else settings
    if not isinstance(values, dict):
        raise InputError(f"schemes.{scheme}: expected a table of settings, got {type(values).__name__}")
    return _scheme(scheme).settings(scenario, dict(values))


def controller_period_s(scheme: str, scenario: Scenario, settings: dict[str, Any] | None = None) -> float:
    """The sample time of ``scheme``'s controller on the scenario [s]."""
    return _scheme(scheme).period(scenario, scheme_settings(scheme, scenario, settings))


def build_controller(scheme: str, scenario: Scenario, settings: dict[str, Any] | None = None) -> Controller:
    """Instantiate a scheme by name for a scenario; ``settings`` (default: the scenario's
    ``[schemes.<scheme>]`` table) override the scheme's defaults."""
    return _scheme(scheme).build(scenario, scheme_settings(scheme, scenario, settings))
