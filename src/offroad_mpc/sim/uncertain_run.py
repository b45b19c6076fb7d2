"""One run in the uncertain world: a named scheme, designed for the nominal robot, drives a true one."""

from __future__ import annotations

import math
from typing import Callable

from offroad_mpc.control.controllers.adaptive import EstimatingController
from offroad_mpc.control.controllers.base import Controller
from offroad_mpc.control.controllers.schemes import build_controller
from offroad_mpc.control.load_estimation import LoadEstimator
from offroad_mpc.control.planning.held_command import STUCK_BREAKAWAY_MPS2
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.core.uncertainty import UncertaintySettings
from offroad_mpc.physics.plant import build_plant
from offroad_mpc.sim.metrics import signals
from offroad_mpc.sim.runner import RunResult
from offroad_mpc.sim.simulate import simulate
from offroad_mpc.sim.summary import summarize
from offroad_mpc.sim.uncertain_loop import SensedLoop


def uncertain_controller(scenario: Scenario, scheme: str, true_robot: RobotParams, settings: UncertaintySettings,
                         seed: int) -> SensedLoop:
    """The scheme built for the scenario's (nominal) robot, with online estimation where it plans
    with a model (and ``settings.estimation``), inside the sensed loop."""
    controller: Controller = build_controller(scheme, scenario)
    if hasattr(controller, "breakaway_acceleration_mps2"):
        controller.breakaway_acceleration_mps2 = STUCK_BREAKAWAY_MPS2
        # at a map's edge: slow enough to stop within the shortest distance at which a face the
        # sensor can see at all (no steeper than its lowest beam) appears, h / tan(lowest beam).
        # Arriving at rest there instead made climbs whose crest hides what lies beyond too slow
        # for the window (4 of 38 eligible draws of the reference campaign not crossed)
        lowest = -float(settings.sensor.beam_angles_rad[0])
        controller.map_edge_stop_m = settings.sensor.mount_height_m / math.tan(lowest)
    if settings.estimation and hasattr(controller, "update_planning_model"):
        spread = settings.spread
        estimator = LoadEstimator(scenario.robot, spread.standard_deviation("mass"),
                                  spread.standard_deviation("rolling_resistance"), controller.period_s,
                                  current_noise_A=settings.measurement.current_noise_A)
        controller = EstimatingController(controller, scenario.robot, estimator, scenario.simulation.speed_limit_mps,
                                          base_margin_mps=float(getattr(controller, "speed_margin", 0.0)),
                                          reaction_time_s=controller.period_s + settings.measurement.command_delay_periods
                                          * scenario.simulation.control_period_s)
    return SensedLoop(controller, true_robot, scenario.robot, settings, scenario.simulation.control_period_s, seed)


def run_uncertain(scenario: Scenario, scheme: str, true_robot: RobotParams, settings: UncertaintySettings,
                  seed: int = 0, terrain: Terrain | None = None,
                  progress: Callable[[float], None] | None = None) -> RunResult:
    """Simulate ``scheme`` (designed for ``scenario.robot``) on the plant of ``true_robot``."""
    road = terrain or scenario.build_terrain()
    loop = uncertain_controller(scenario, scheme, true_robot, settings, seed)
    plant = build_plant(scenario.with_changes(robot=true_robot), road)
    trajectory = simulate(plant, loop, scenario.simulation.duration_s, progress)
    sig = signals(trajectory)
    return RunResult(scheme, trajectory, sig, summarize(trajectory, scenario.simulation, sig), controller=loop)
