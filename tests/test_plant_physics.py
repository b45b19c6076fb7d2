"""The plant against closed forms, a tight-tolerance reference integrator, and its energy ledger.

Closed forms are derived by hand from design brief section 2 (thesis 2-1, 2-2, 2-6 with the
vehicle inertia folded into J_eff and the power-flow gearbox rule); they are computed here
independently of the plant code.
"""

import math

import numpy as np
import pytest

from offroad_mpc.control.controllers import ConstantCommand, SpeedPID
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.terrain import Terrain
from offroad_mpc.physics import laws
from offroad_mpc.physics.plant import Converter, Plant, band_depth
from offroad_mpc.physics.radau import integrate_fast, integrate_reference
from offroad_mpc.sim.metrics import energy_balance, signals
from offroad_mpc.sim.simulate import simulate
from offroad_mpc.sim.summary import summarize

G = 9.81


def constant(params, terrain, value, duration, converter=Converter.VOLTAGE):
    trajectory = simulate(Plant(params, terrain), ConstantCommand("c", converter, value, 0.02), duration)
    return trajectory, signals(trajectory)


def stall_gradeability_deg(p: RobotParams, voltage: float) -> float:
    """Slope at which the stall torque at ``voltage`` equals the uphill load (motor drives wheel)."""
    stall_current = voltage * (1 - p.brush_drop_fraction) / p.armature_resistance_ohm
    wheel_torque = p.torque_constant_Nm_per_A * stall_current * p.gear_ratio * p.gearbox_efficiency
    ratio = wheel_torque / (p.mass_kg * G * p.wheel_radius_m / 2)
    # sin a + f cos a = ratio  ->  a = asin(ratio / sqrt(1 + f^2)) - atan(f)
    f = p.rolling_resistance
    return math.degrees(math.asin(ratio / math.sqrt(1 + f * f)) - math.atan(f))


def test_stall_gradeability_closed_form_matches_the_brief(params):
    # design brief section 2: about 12.33 deg without brush drop, 12.05 deg with it
    assert stall_gradeability_deg(params.replace(brush_drop_fraction=0.0), 4.3) == pytest.approx(12.33, abs=0.01)
    assert stall_gradeability_deg(params, 4.3) == pytest.approx(12.05, abs=0.01)


@pytest.mark.parametrize("brush", [0.02, 0.0])
def test_plant_climbs_below_and_stalls_above_gradeability(params, brush):
    p = params.replace(brush_drop_fraction=brush)
    limit = stall_gradeability_deg(p, 4.3)
    for slope, climbs in ((limit - 0.2, True), (limit + 0.2, False)):
        trajectory, sig = constant(p, Terrain.from_segments([(20.0, slope)]), 4.3, 8.0)
        summary = summarize(trajectory)
        assert summary.stalled is (not climbs), slope


def test_steady_climbing_speed_matches_the_static_motor_curve(params):
    # 11 deg at 4.3 V: load torque T = (G r/2)(f cos a + sin a)/(i eta); V(1 - 0.02) = R I + K w,
    # K I = T + b w  ->  w = (V (1 - 0.02) - R T / K) / (K + R b / K)
    p = params
    a = math.radians(11.0)
    torque = p.mass_kg * G * p.wheel_radius_m / 2 * (p.rolling_resistance * math.cos(a) + math.sin(a)) / (p.gear_ratio * p.gearbox_efficiency)
    k, r, b = p.torque_constant_Nm_per_A, p.armature_resistance_ohm, p.damping_Nm_s_per_rad
    expected = (4.3 * 0.98 - r * torque / k) / (k + r * b / k)
    _, sig = constant(p, Terrain.from_segments([(50.0, 11.0)]), 4.3, 6.0)
    assert sig["motor_speed_rad_s"][-1] == pytest.approx(expected, rel=2e-3)


def test_no_load_speed_at_4_3_V(params):
    # f = 0 on a flat road: T_mech = 0, so K I = b w (I is inside the 0.05 A brush band):
    # V - 0.02 V (I / 0.05) - R I - K w = 0  ->  w = V / (K + (R + 0.02 V / 0.05) b / K)
    p = params.replace(rolling_resistance=0.0)
    k, r, b = p.torque_constant_Nm_per_A, p.armature_resistance_ohm, p.damping_Nm_s_per_rad
    expected = 4.3 / (k + (r + 0.02 * 4.3 / 0.05) * b / k)
    _, sig = constant(p, Terrain.from_segments([(1000.0, 0.0)]), 4.3, 25.0)
    assert sig["motor_speed_rad_s"][-1] == pytest.approx(expected, rel=1e-3)
    assert sig["armature_current_A"][-1] == pytest.approx(b * expected / k, rel=1e-2)


def test_stall_current_at_4_3_V(params):
    # w = 0: I = V (1 - 0.02) / R = 2.809 A
    trajectory, sig = constant(params, Terrain.from_segments([(10.0, 13.0)]), 4.3, 3.0)
    assert summarize(trajectory).stalled
    assert sig["armature_current_A"][-1] == pytest.approx(4.3 * 0.98 / 1.5, rel=1e-3)


def test_terminal_speed_on_47_deg_at_minus_4_3_V(params):
    # downhill, the wheel drives the motor: T_mech = T_w eta / i < 0, I < 0 so the brush drop is
    # +0.02 |V|: -V(1 - 0.02) - R I - K w = 0 with K I = T_mech + b w
    p = params
    a = math.radians(-47.0)
    torque = p.mass_kg * G * p.wheel_radius_m / 2 * (p.rolling_resistance * math.cos(a) + math.sin(a)) * p.gearbox_efficiency / p.gear_ratio
    k, r, b = p.torque_constant_Nm_per_A, p.armature_resistance_ohm, p.damping_Nm_s_per_rad
    w = (-4.3 * 0.98 - r * torque / k) / (k + r * b / k)
    expected = w * p.wheel_radius_m / p.gear_ratio
    assert expected == pytest.approx(2.25, abs=0.05)  # the design notes: "about 2.25 m/s"
    _, sig = constant(p, Terrain.from_segments([(100.0, -47.0)]), -4.3, 8.0)
    assert sig["speed_mps"][-1] == pytest.approx(expected, rel=1e-3)


def test_level_road_current_at_rated_speed(params):
    # T_mech = (G r / 2) f / (i eta); I = (T_mech + b w) / K = about 0.25 A
    p = params

    def level_current(w):
        rolling = p.mass_kg * G * p.wheel_radius_m / 2 * p.rolling_resistance / (p.gear_ratio * p.gearbox_efficiency)
        return (rolling + p.damping_Nm_s_per_rad * w) / p.torque_constant_Nm_per_A

    assert level_current(p.rated_motor_speed_rad_s) == pytest.approx(0.25, abs=0.01)
    # the thesis PID (no anti-windup) winds up while accelerating and settles slowly (Ki = 0.7)
    pid = SpeedPID("pid", Converter.VOLTAGE, 10, 0.7, 0.09, p.rated_motor_speed_rad_s)
    trajectory = simulate(Plant(p, Terrain.from_segments([(100.0, 0.0)])), pid, 8.0)
    sig = signals(trajectory)
    w = sig["motor_speed_rad_s"][-1]
    assert w == pytest.approx(p.rated_motor_speed_rad_s, rel=1e-2)
    assert sig["armature_current_A"][-1] == pytest.approx(level_current(w), rel=2e-3)


def test_current_converter_tracks_its_reference_and_reports_voltage_saturation(params):
    terrain = Terrain.from_segments([(100.0, 0.0)])
    trajectory, sig = constant(params, terrain, 1.0, 0.5, Converter.CURRENT)
    assert sig["armature_current_A"][-1] == pytest.approx(1.0, abs=1e-3)
    assert trajectory.column("saturated")[-1] == 0.0
    # 1 A accelerates the robot until the back-emf needs more than 4.3 V: the converter saturates
    trajectory, sig = constant(params, terrain, 1.0, 12.0, Converter.CURRENT)
    assert trajectory.column("saturated")[-1] == 1.0
    assert abs(sig["armature_voltage_V"][-1]) == pytest.approx(4.3)
    assert sig["armature_current_A"][-1] < 1.0


def test_gearbox_and_rolling_losses_are_never_negative(params):
    for slope in np.radians([-47, -13, -1, 0, 1, 13, 30]):
        for w in np.linspace(-300, 300, 121):
            state = np.array([1.0, w, 0.0])
            plant_slope = Plant(params, Terrain.from_segments([(10.0, math.degrees(slope))]))
            terms = plant_slope.power_terms(0.0, state, 0.0)
            assert terms[5] >= -1e-15 and terms[6] >= -1e-15  # gearbox, rolling


def test_load_torque_is_continuous_through_standstill(params):
    # a jump would leave the largest step between neighbouring samples unchanged under
    # refinement; a continuous (Lipschitz) torque halves it when the spacing halves
    plant = Plant(params, Terrain.from_segments([(10.0, 13.0)]))
    steps = []
    for count in (2001, 4001):
        speeds = np.linspace(-1.0, 1.0, count)
        steps.append(np.max(np.abs(np.diff(plant.load_torque(np.radians(13.0), speeds)))))
    assert steps[1] == pytest.approx(steps[0] / 2, rel=0.05)


@pytest.mark.parametrize(
    "name, terrain, voltage, duration",
    [
        # crosses all four slope edges of the ditch at full voltage
        ("ditch-open-loop", Terrain.ditch(), lambda k: 4.3, 3.0),
        # a voltage that reverses and saturates: stiff current transients every 20 ms
        ("chattering", Terrain.from_segments([(1.0, 0.0), (5.0, 8.0)]),
         lambda k: 6.0 * math.sin(0.37 * k) * (1 if (k // 7) % 2 else -1), 2.0),
    ],
)
def test_integrator_agrees_with_radau_rtol_1e8_on_energy(params, name, terrain, voltage, duration):
    plant = Plant(params, terrain)
    periods = int(round(duration / 0.02))
    fast_state, fast = integrate_fast(plant, voltage, 0.02, periods)
    ref_state, ref = integrate_reference(plant, voltage, 0.02, periods)
    # electrical input and each loss within 0.1 % (of the larger of the term and 1 % of the input)
    scale = max(abs(ref[0]), 1e-9)
    for k in range(len(ref)):
        assert abs(fast[k] - ref[k]) <= 1e-3 * max(abs(ref[k]), 0.01 * scale), (name, k, fast[k], ref[k])
    assert fast_state == pytest.approx(ref_state, rel=1e-4, abs=1e-4)


@pytest.mark.parametrize("indexing", ["position", "time"])
def test_energy_balance_closes_for_every_classical_scheme(params, ditch, indexing):
    controllers = [
        ConstantCommand("v", Converter.VOLTAGE, 4.3, 0.02),
        ConstantCommand("i", Converter.CURRENT, 0.135, 0.02),
        SpeedPID("pid", Converter.VOLTAGE, 10, 0.7, 0.09, params.rated_motor_speed_rad_s),
        SpeedPID("p", Converter.CURRENT, 1, 0, 0, params.rated_motor_speed_rad_s, output_limit=8.0, derivative_filter=None),
    ]
    plant = Plant(params, ditch, road_indexing=indexing, nominal_speed_mps=4.3 / 14)
    for controller in controllers:
        balance = energy_balance(simulate(plant, controller, 14.0))
        assert balance["residual_relative"] <= 5e-3  # the bound
        assert balance["residual_relative"] <= 1e-4  # what the integrator actually achieves
        for key in ("copper_loss_J", "brush_loss_J", "damping_loss_J", "gearbox_loss_J", "rolling_loss_J"):
            assert balance[key] >= 0.0


def test_grade_work_equals_potential_energy_on_the_position_indexed_road(params, ditch):
    trajectory, _ = constant(params, ditch, 4.3, 4.0)
    grade = params.motor_count * trajectory.column("grade_work_J")[-1]
    potential = params.mass_kg * G * ditch.elevation_at(trajectory.column("position_m")[-1])
    assert grade == pytest.approx(potential, rel=1e-5)


def test_time_indexed_road_follows_time_not_position(params, ditch):
    plant = Plant(params, ditch, road_indexing="time", nominal_speed_mps=0.5)
    trajectory = simulate(plant, ConstantCommand("i", Converter.CURRENT, 0.0, 0.02), 6.0)
    t = trajectory.time_s
    slope = np.degrees(trajectory.column("slope_rad"))
    # 1.2 m of level at 0.5 m/s: the downhill begins at 2.4 s wherever the robot is
    assert np.all(slope[(t > 0.1) & (t < 2.39)] == 0.0)
    assert np.allclose(slope[(t > 2.41) & (t < 5.39)], -47.0)


@pytest.mark.parametrize("voltage, speed", [(4.3, 0.0), (4.3, 300.0), (0.0, 300.0), (-2.0, 300.0), (-4.3, -50.0), (1.0, 200.0)])
def test_quasi_static_current_at_voltage_inverts_the_quasi_static_voltage(params, voltage, speed):
    # by hand, (2-1) with dI/dt = 0 and the brush drop opposing the current:
    # V (1 - beta sgn(I) sgn(V)) = R I + K w, tried with I > 0 and I < 0; neither: I = 0 (inside the brush dead band)
    p = params
    k, r, beta = p.torque_constant_Nm_per_A, p.armature_resistance_ohm, p.brush_drop_fraction
    expected = 0.0
    for sign in (1.0, -1.0):
        current = (voltage - beta * abs(voltage) * sign - k * speed) / r
        if current * sign > 0:
            expected = current
            break
    current = laws.quasi_static_current_at_voltage_A(voltage, speed, r, k, beta)
    assert current == pytest.approx(expected, abs=1e-12)
    if abs(current) > 0.5:  # outside the brush band the quasi-static voltage of that current is the voltage again
        assert laws.quasi_static_voltage_V(current, speed, r, k, beta, p.brush_current_band_A) == pytest.approx(voltage, rel=1e-9)


def test_a_sub_step_outside_the_bands_has_exact_energies():
    # against scipy: the affine solution by expm of the augmented matrix and each power by quad
    from scipy.integrate import quad
    from scipy.linalg import expm

    from offroad_mpc.physics.log_layout import ENERGY_TERMS

    params = RobotParams(mass_kg=2.0, armature_inductance_H=7e-4, armature_resistance_ohm=0.86,
                         torque_constant_Nm_per_A=0.019)
    plant = Plant(params, Terrain.from_segments([(5.0, -20.0)]))
    state = np.array([1.0, 40.0, 2.0, 0.0])
    log = plant.new_log(2)
    energies = np.zeros(len(ENERGY_TERMS))
    plant.advance(state.copy(), 0.0, Converter.VOLTAGE, 3.0, 1, log, 1, energies)
    # the remainder on the slope outside the bands: (w, I) affine with n = (-T_mech / J, V_net / L)
    a = plant.linear_matrix()[1:, 1:]
    torque = float(plant.load_torque(math.radians(-20.0), 40.0))
    net = laws.net_armature_voltage_V(3.0, 2.0, params.brush_drop_fraction, params.brush_current_band_A)
    augmented = np.zeros((3, 3))
    augmented[:2, :2] = a
    augmented[:2, 2] = [-torque / params.effective_inertia_kg_m2, net / params.armature_inductance_H]
    h = plant.step_s

    def y(t):
        return (expm(augmented * t) @ np.array([40.0, 2.0, 1.0]))[:2]

    def integral(f):
        return quad(lambda t: f(*y(t)), 0.0, h, epsabs=0.0, epsrel=1e-12)[0]

    assert log[1, 3] == pytest.approx(y(h)[1], rel=1e-12)  # the ETD2RK state is the exact solution
    assert energies[0] == pytest.approx(integral(lambda w, i: 3.0 * i), rel=1e-10)
    assert energies[2] == pytest.approx(integral(lambda w, i: params.armature_resistance_ohm * i * i), rel=1e-10)
    assert energies[4] == pytest.approx(integral(lambda w, i: params.damping_Nm_s_per_rad * w * w), rel=1e-10)
    ratio = params.wheel_radius_m / params.gear_ratio
    grade = laws.grade_force_N(params.weight_N / params.motor_count, math.sin(math.radians(-20.0)))
    assert energies[7] == pytest.approx(integral(lambda w, i: grade * ratio * w), rel=1e-10)


def test_a_sub_step_across_the_brush_band_is_resolved_by_its_band_steps():
    # against scipy: a reversal at the voltage limit drives the current through the brush band
    # (|I| < 0.05 A, the drop linear in I) 13 us into the sub-step; DOP853 at rtol 1e-12 on the
    # augmented system (the state and the power terms; the band's edges resolved by max_step)
    from scipy.integrate import solve_ivp

    from offroad_mpc.physics.log_layout import ENERGY_TERMS

    params = RobotParams(mass_kg=2.0, armature_inductance_H=7e-4, armature_resistance_ohm=0.86,
                         torque_constant_Nm_per_A=0.019)
    plant = Plant(params, Terrain.from_segments([(5.0, 0.0)]))
    voltage = -params.voltage_limit_V
    start = np.array([1.0, 40.0, 0.5, 0.0])
    h = plant.step_s

    def rhs(t, y):
        return np.concatenate([plant.derivatives(t, y[:3], voltage), plant.power_terms(t, y[:3], voltage)])

    reference = solve_ivp(rhs, (0.0, h), np.concatenate([start[:3], np.zeros(len(ENERGY_TERMS))]), method="DOP853",
                          rtol=1e-12, atol=1e-15, max_step=h / 4096).y[:, -1]

    def one_sub_step(depth):
        plant.band_depth = depth
        state, log, energies = start.copy(), plant.new_log(2), np.zeros(len(ENERGY_TERMS))
        plant.advance(state, 0.0, Converter.VOLTAGE, voltage, 1, log, 1, energies)
        stored = laws.kinetic_energy_J(params.effective_inertia_kg_m2, state[1]) + laws.magnetic_energy_J(
            params.armature_inductance_H, state[2])
        initial = laws.kinetic_energy_J(params.effective_inertia_kg_m2, start[1]) + laws.magnetic_energy_J(
            params.armature_inductance_H, start[2])
        ledger = energies[0] - sum(energies[2:8]) - (stored - initial)  # the level road: no grade work
        return state, energies, ledger

    state, energies, ledger = one_sub_step(band_depth(params, plant.terrain, h))
    _, coarse, coarse_ledger = one_sub_step(0)  # no band steps: the kinks inside one ETD2RK step
    assert reference[2] < -params.brush_current_band_A  # the current did cross the band
    scale = abs(reference[3])  # the sub-step's electrical input
    assert abs(ledger) <= 1e-6 * scale < 1e-3 * abs(coarse_ledger)
    for term in (0, 2, 3, 4):  # electrical input, copper, brush and damping losses
        assert abs(energies[term] - reference[3 + term]) <= 1e-4 * scale, (ENERGY_TERMS[term], energies[term])
    assert abs(coarse[0] - reference[3]) > 100 * abs(energies[0] - reference[3])  # the band steps matter
    assert state[:3] == pytest.approx(reference[:3], rel=1e-4)
