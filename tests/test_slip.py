"""Wheel slip (issue 16): closed forms, the thesis's adhesion observation, the rigid limit, the Radau
reference and the ledger.

The closed forms are derived here by hand from the contact model of docs/model.md ("Wheel-ground
contact"): Burckhardt's curve mu(s) = c1 (1 - exp(-c2 s)) - c3 s (peak where c1 c2 exp(-c2 s) =
c3), the normal load share W cos(alpha) on the driven wheels, the motor's steady state.
"""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from offroad_mpc.control.controllers import ConstantCommand
from offroad_mpc.core.grounds import Ground, ground
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.terrain import Terrain, parse_terrain
from offroad_mpc.physics import laws
from offroad_mpc.physics.log_layout import CURRENT, MOTOR_SPEED, POSITION
from offroad_mpc.physics.plant import Converter, Plant
from offroad_mpc.physics.radau import integrate_fast, integrate_reference
from offroad_mpc.sim.metrics import energy_balance, slipping
from offroad_mpc.sim.simulate import simulate
from offroad_mpc.sim.summary import summarize

G = 9.81


def mu(s: float, g: Ground) -> float:
    """Burckhardt's curve for 0 <= s <= 1 (Kiencke & Nielsen, Automotive Control Systems, 2005)."""
    return g.c1 * (1.0 - math.exp(-g.c2 * s)) - g.c3 * s


def peak_friction(g: Ground) -> float:
    return mu(math.log(g.c1 * g.c2 / g.c3) / g.c2, g)


def adhesion_gradeability_deg(p: RobotParams, g: Ground) -> float:
    """Steepest climb the contact holds: mu_peak share W cos(a) = W (sin(a) + f cos(a))."""
    f = g.rolling_resistance_for(p.rolling_resistance)
    return math.degrees(math.atan(peak_friction(g) * p.driven_weight_share - f))


def run(params, terrain, volts, duration):
    return simulate(Plant(params, terrain), ConstantCommand("c", Converter.VOLTAGE, volts, 0.02), duration)


def climb_outcome(params, g, slope_deg, volts):
    """(final vehicle speed, the wheels spun on the slope) after 8 s at ``volts`` from a 1.2 m run-up
    onto a long climb (the thesis's robot met its uphill coming off the drop, not from rest)."""
    trajectory = run(params, Terrain.from_segments([(1.2, 0.0), (30.0, slope_deg)], ground=g), volts, 8.0)
    spinning, _ = slipping(trajectory)
    on_slope = trajectory.column("position_m") > 1.25
    return trajectory.column("vehicle_speed_mps")[-1], bool((spinning & on_slope).any())


class ScheduleCommand(ConstantCommand):
    """The voltage of period k (as the reference experiment holds it)."""

    def __init__(self, voltage):
        super().__init__("schedule", Converter.VOLTAGE, 0.0, 0.02)
        self.voltage, self.k = voltage, 0

    def reset(self):
        self.k = 0

    def step(self, measurement, preview):
        value = float(self.voltage(self.k))
        self.k += 1
        return value


# ---------------------------------------------------------------------------- slip definition
def test_slip_is_regular_at_standstill_and_through_reversal(params):
    band = params.slip_speed_band_mps
    assert laws.slip_ratio(0.0, 0.0, band) == 0.0
    # a wheel spinning on a vehicle at rest is full driving slip, a locked wheel full braking slip
    assert laws.slip_ratio(1.0, 0.0, band) == pytest.approx(1.0)
    assert laws.slip_ratio(0.0, -1.0, band) == pytest.approx(1.0)
    assert laws.slip_ratio(0.0, 1.0, band) == pytest.approx(-1.0)
    # continuous through standstill and reversal of either body: small steps give small changes
    speeds = np.linspace(-3 * band, 3 * band, 2001)
    for vehicle in (-2 * band, -0.3 * band, 0.0, 0.4 * band, 2 * band):
        s = np.array([laws.slip_ratio(w, vehicle, band) for w in speeds])
        assert np.all(np.isfinite(s)) and np.max(np.abs(s)) <= 2.0
        assert np.max(np.abs(np.diff(s))) < 0.01
    # the friction is odd: reversing the slip reverses the force
    g = ground("gravel")
    for s in (0.05, 0.3, 1.0, 1.5):
        assert laws.burckhardt_friction(-s, g.c1, g.c2, g.c3) == -laws.burckhardt_friction(s, g.c1, g.c2, g.c3)


def test_reversing_from_standstill_on_sand_is_smooth_and_closes_the_ledger(params):
    """Backwards 1 s, then forwards through standstill on loose sand (f = 0.15): speeds stay finite,
    the slip follows the drive's sign (negative backwards, positive forwards), the ledger closes."""
    terrain = Terrain.from_segments([(2.0, 0.0), (2.0, 0.0)], ground="sand_loose")
    trajectory = simulate(Plant(params, terrain), ScheduleCommand(lambda k: -3.0 if k < 50 else 3.0), 3.0)
    t, v, s = trajectory.column("time_s"), trajectory.column("vehicle_speed_mps"), trajectory.column("slip")
    assert np.all(np.isfinite(trajectory.log))
    assert v[t < 1.0].min() < -0.02 and v[-1] > 0.02
    assert s[(t > 0.5) & (t < 1.0)].max() < 0.0 and s[t > 2.0].min() > 0.0
    assert energy_balance(trajectory)["residual_relative"] <= 1e-6


# ---------------------------------------------------------------------------- closed forms
def test_adhesion_gradeability_closed_form(params):
    """tan(alpha) = mu_peak share - f: just below the robot climbs at 7.2 V with gripping wheels,
    just above its wheels spin and it does not climb (the motor could: it stalls at 21.3 deg)."""
    strong = params.replace(voltage_limit_V=7.2)
    g = ground("ramp_uncoated")
    limit = adhesion_gradeability_deg(params, g)
    assert limit == pytest.approx(12.5, abs=0.01)  # the calibration (data/grounds.toml)
    speed, spun = climb_outcome(strong, g, limit - 0.5, 7.2)
    assert speed > 0.5 and not spun
    speed, spun = climb_outcome(strong, g, limit + 0.5, 7.2)
    assert speed < 0.0 and spun


def test_thesis_observation_adhesion_at_duty_1_stall_at_duty_0_6(params):
    """Thesis 3.3: at full battery voltage on the uncoated ramp the wheels slip above about 12 deg;
    at duty 0.6 (4.32 V) the motor's stall (12.05 deg) comes first; on the coated uphill the robot
    climbs what its motor allows."""
    full, duty = params.replace(voltage_limit_V=7.2), params.replace(voltage_limit_V=4.32)
    uncoated, coated = ground("ramp_uncoated"), ground("ramp_coated")
    # duty 1: grips and climbs at 12 deg, spins above
    assert climb_outcome(full, uncoated, 12.0, 7.2)[1] is False
    for slope in (13.0, 14.0):
        speed, spun = climb_outcome(full, uncoated, slope, 7.2)
        assert spun and speed < 0.0, slope
    # duty 0.6: climbs 11.5 deg, stalls (no spin, no climb) at 12.5 and 13 deg: the motor limits
    speed, spun = climb_outcome(duty, uncoated, 11.5, 4.32)
    assert speed > 0.05 and not spun
    for slope in (12.5, 13.0):
        speed, spun = climb_outcome(duty, uncoated, slope, 4.32)
        assert abs(speed) < 5e-3 and not spun, slope
    # coated: 20 deg at full voltage without a spin (stall 21.3 deg), where the uncoated ramp spins
    speed, spun = climb_outcome(full, coated, 20.0, 7.2)
    assert speed > 0.1 and not spun


def test_terminal_braking_speed_within_adhesion(params):
    """0 V on 20 deg of dry asphalt: the back-emf brakes the robot to a terminal speed. Motor:
    -(K^2/R + b) w = (r/i) eta F_static (the wheel drives the motor); contact: mu(s) N_d = -F_static
    with s = (v_w - v)/|v| (the vehicle faster than the wheel)."""
    p = params
    g = ground("asphalt_dry")
    a = math.radians(-20.0)
    share = p.weight_N / p.motor_count
    static = share * (g.rolling_resistance * math.cos(a) + math.sin(a))
    k, r, b, i, rw = p.torque_constant_Nm_per_A, p.armature_resistance_ohm, p.damping_Nm_s_per_rad, p.gear_ratio, p.wheel_radius_m
    w = -(rw / i) * p.gearbox_efficiency * static / (k * k / r + b)
    wheel_speed = rw / i * w
    normal = p.driven_weight_share * share * math.cos(a)
    s = -brentq(lambda x: mu(x, g) * normal + static, 0.0, 0.1)
    expected = wheel_speed / (1.0 + s)
    trajectory = run(p, Terrain.from_segments([(120.0, -20.0)], ground=g), 0.0, 12.0)  # 12 s: 7 time constants
    assert trajectory.column("vehicle_speed_mps")[-1] == pytest.approx(expected, rel=1e-4)
    assert trajectory.column("slip")[-1] == pytest.approx(s, rel=1e-3)
    assert expected > wheel_speed  # the wheel turns slower than the vehicle moves


def test_sliding_beyond_adhesion_has_no_terminal_speed(params):
    """-4.3 V on 47 deg of wet asphalt: the braking the rigid plant applies (terminal 2.25 m/s)
    needs mu share = 1.04 > 0.72; the wheels lock towards s = -1 and the vehicle accelerates at
    g (sin|a| - f cos a - mu(1) share cos a) / Theta_0 while the wheel settles to its own terminal
    speed. There is no terminal sliding speed: the sliding friction does not grow with speed."""
    p = params
    g = ground("asphalt_wet")
    a = math.radians(47.0)
    sliding = mu(1.0, g)
    expected = G * (math.sin(a) - g.rolling_resistance * math.cos(a) - sliding * p.driven_weight_share * math.cos(a)) / p.mass_factor
    trajectory = run(p, Terrain.from_segments([(200.0, -47.0)], ground=g), -4.3, 6.0)
    t, v = trajectory.column("time_s"), trajectory.column("vehicle_speed_mps")
    late = t > 4.0
    acceleration = np.polyfit(t[late], v[late], 1)[0]
    # the slip approaches -1 as v_w / v: mu(s) - mu(-1) <= c3 v_w / v
    wheel = p.wheel_radius_m / p.gear_ratio * trajectory.column("motor_speed_rad_s")[-1]
    allowance = g.c3 * p.driven_weight_share * math.cos(a) * G / p.mass_factor * abs(wheel / v[-1])
    assert abs(acceleration - expected) <= allowance + 1e-3 * expected
    assert trajectory.column("slip")[-1] < -0.8
    _, locked = slipping(trajectory)
    assert locked[late].all()
    assert summarize(trajectory).wheels_locked


# ---------------------------------------------------------------------------- rigid limit
def test_rigid_ground_is_the_no_slip_plant(params):
    """The ground `rigid` runs today's plant: the explicit ground equals the default bit for bit (the
    pinned default run, tests/data/default_run.json, checks the default against the old plant)."""
    default = run(params, Terrain.ditch(), 4.3, 6.0)
    explicit = run(params, parse_terrain("ditch:-47,13:rigid"), 4.3, 6.0)
    assert np.array_equal(default.log, explicit.log)
    assert np.allclose(default.column("vehicle_speed_mps"),
                       params.wheel_radius_m / params.gear_ratio * default.column("motor_speed_rad_s"))


def test_slip_plant_approaches_the_rigid_plant_as_adhesion_grows(params):
    """Dry asphalt's curve scaled by lambda (c1, c3: the peak x lambda, the shape kept) with the robot's
    rolling resistance, 6 s at 4.3 V over the default ditch: the deviation from the rigid plant falls
    as 1/lambda, to 3e-5 at lambda = 1000 (the current; the position to 3e-6). The rigid plant runs
    without its band steps, as the slip kernel does (docs/model.md): with them the current after its
    first sub-step, where it rises through the brush band, is 0.9 % lower (1.1654 A against 1.1760 A),
    a difference of the band's integration, not of the contact."""
    rigid_plant = Plant(params, Terrain.ditch())
    rigid_plant.band_depth = 0
    rigid = simulate(rigid_plant, ConstantCommand("c", Converter.VOLTAGE, 4.3, 0.02), 6.0)
    deviations = []
    for scale in (1.0, 10.0, 100.0, 1000.0):
        g = Ground("scaled", "", "slip", 1.2801 * scale, 23.99, 0.52 * scale, None, None, "test")
        slip = run(params, Terrain.ditch(ground=g), 4.3, 6.0)
        columns = (POSITION, MOTOR_SPEED, CURRENT)
        deviation = max(np.max(np.abs(slip.log[:, c] - rigid.log[:, c])) / np.max(np.abs(rigid.log[:, c])) for c in columns)
        energy = abs(slip.column("electrical_input_J")[-1] / rigid.column("electrical_input_J")[-1] - 1.0)
        deviations.append(max(deviation, energy))
        assert energy_balance(slip)["residual_relative"] <= 1e-6
    assert all(later < 0.2 * earlier for earlier, later in zip(deviations, deviations[1:])), deviations
    assert deviations[-1] < 5e-5 and deviations[0] > 1e-2


# ---------------------------------------------------------------------------- reference
REFERENCE_CASES = {
    # the default ditch at 4.3 V on gravel (5 s: over the drop and the climb)
    "ditch-gravel": (lambda: parse_terrain("ditch:-47,13:gravel"), lambda k: 4.3, 250),
    # braking on the 47 deg drop on wet asphalt: the back-emf at 0 V, then -3 V (the wheels lock)
    "brake-47-wet": (lambda: Terrain.from_segments([(3.0, -47.0), (1.0, 0.0)], ground="asphalt_wet"),
                     lambda k: 0.0 if k < 15 else -3.0, 60),
    # reversing at standstill on loose sand: backwards 1 s, then forwards through standstill
    "reverse-sand": (lambda: Terrain.from_segments([(2.0, 0.0)], ground="sand_loose"),
                     lambda k: -3.0 if k < 50 else 3.0, 150),
}


@pytest.mark.parametrize("name", list(REFERENCE_CASES))
def test_slip_plant_agrees_with_radau(params, name):
    make, voltage, periods = REFERENCE_CASES[name]
    plant = Plant(params, make())
    fast, reference = [], []
    integrate_fast(plant, voltage, 0.02, periods, fast)
    integrate_reference(plant, voltage, 0.02, periods, history=reference)
    states = np.array([s for s, _ in fast]), np.array([s for s, _ in reference])
    scale = np.max(np.abs(states[1]), axis=0)
    # position, motor speed, current, vehicle speed within 1e-4 of their range, every 20 ms
    assert np.max(np.abs(states[0] - states[1]) / scale) <= 1e-4
    electrical = np.array([e[0] for _, e in fast]), np.array([e[0] for _, e in reference])
    assert np.max(np.abs(electrical[0] - electrical[1])) <= 1e-4 * np.max(np.abs(electrical[1]))
    slip_energy = fast[-1][1][-1], reference[-1][1][-1]
    assert slip_energy[0] == pytest.approx(slip_energy[1], rel=1e-3, abs=1e-6)
    # the simulated run (same plant, same command) closes its ledger
    trajectory = simulate(plant, ScheduleCommand(voltage), periods * 0.02)
    assert energy_balance(trajectory)["residual_relative"] <= 1e-6
