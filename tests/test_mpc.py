"""The MPC engine against published examples, an independent CVXPY formulation and closed forms."""

import numpy as np
import pytest

from offroad_mpc.control.lti import StateSpace
from offroad_mpc.control.mpc import Constraints, MPCController, MPCModel, MPCStatus, Weights
from offroad_mpc.control.mpc.cvxpy_reference import least_hard_violation, solve_reference
from offroad_mpc.control.mpc.qp import DAQPSolver
from offroad_mpc.core.errors import InputError


def test_mpt3_regulation_example():
    # python-control control/tests/optimal_test.py::test_finite_horizon_simple, source
    # https://www.mpt3.org/UI/RegulationProblem: x+ = [[1, 1], [0, 1]] x + [1, 0.5] u,
    # |x| <= 5, |u| <= 1, Q = I, R = 1, 5 time points, terminal cost Q: u = [-1, -1, 0.1393,
    # 0.3361, 0] and cost 32.4898 (the cost includes x0' Q x0 = 16)
    model = MPCModel.create(StateSpace([[1, 1], [0, 1]], [[1], [0.5]], np.eye(2), np.zeros((2, 1)), dt=1.0))
    for solver in ("daqp", "osqp"):
        controller = MPCController(
            model, prediction_horizon=4, control_horizon=4,
            weights=Weights(outputs=1.0, inputs=1.0, input_rates=0.0),
            constraints=Constraints(u_min=-1, u_max=1, y_min=-5, y_max=5, y_min_ecr=0, y_max_ecr=0),
            estimator="none", solver=solver,
        )
        move, info = controller.step(state=[4.0, 0.0])
        np.testing.assert_almost_equal(info.predicted_inputs.ravel(), [-1, -1, 0.1393, 0.3361], decimal=4)
        assert info.cost + 16.0 == pytest.approx(32.4898, rel=1e-5)
        assert ("u_bound", 0, 0) in info.active_constraints


def dc_servomotor():
    # MathWorks, Model Predictive Control Toolbox example "DC Servomotor with Constraint on Unmeasured Output" (mpcmotormodel)
    length, d, shear, JM, BM, R, KT, gear = 1.0, 0.02, 81.5e9, 0.5, 0.1, 20.0, 10.0, 20.0
    k_theta = shear * (np.pi / 32) * d**4 / length
    J_shaft = 7850 * np.pi * (d / 2) ** 2 * length * (d / 2) ** 2 / 2
    JL, BL = 50 * JM + J_shaft, 25.0
    A = np.array([
        [0, 1, 0, 0],
        [-k_theta / JL, -BL / JL, k_theta / (gear * JL), 0],
        [0, 0, 0, 1],
        [k_theta / (JM * gear), 0, -k_theta / (JM * gear**2), -(BM + KT**2 / R) / JM],
    ])
    B = np.array([[0], [0], [0], [KT / (R * JM)]])
    C = np.array([[1, 0, 0, 0], [k_theta, 0, -k_theta / gear, 0]])
    return StateSpace(A, B, C, np.zeros((2, 1))), 50e6 * np.pi * d**3 / 16


def test_matlab_dc_servomotor_with_constraint_on_unmeasured_output():
    plant, tau = dc_servomotor()
    assert tau == pytest.approx(78.54, abs=0.01)
    poles = np.sort_complex(plant.poles())
    # documented open-loop poles: about 0; -0.705 +- 7.31i; -9.79
    assert np.allclose(poles, np.sort_complex([-9.79, -0.705 + 7.31j, -0.705 - 7.31j, 0.0]), atol=0.01)
    model = MPCModel.create(plant, sample_time=0.1, measured_outputs=[0])
    y_min = np.full((4, 2), -np.inf)
    y_max = np.full((4, 2), np.inf)
    y_min[:3, 1], y_max[:3, 1] = -tau, tau  # torque bounds on the first 3 prediction steps only
    controller = MPCController(
        model, prediction_horizon=10, control_horizon=2,
        weights=Weights(outputs=[0.1, 0.0], inputs=0.0, input_rates=0.1),
        constraints=Constraints(u_min=-220, u_max=220, y_min=y_min, y_max=y_max),
        scale_factors={"mv": 440.0, "ov": [2 * np.pi, 2 * tau]},
    )
    discrete = model.system
    x = np.zeros(4)
    angles, torques, voltages = [], [], []
    for _ in range(80):  # 8 s
        y = discrete.C @ x
        u, info = controller.step(measured_outputs=[y[0]], reference=[np.pi, 0.0])
        assert not info.fallback
        angles.append(y[0])
        torques.append(y[1])
        voltages.append(u[0])
        x = discrete.A @ x + discrete.B @ u
    assert max(np.abs(voltages)) <= 220 + 1e-9
    assert max(np.abs(voltages)) == pytest.approx(220.0)  # the voltage limit is reached
    # the torque bound (soft, ECR 1, rho 1e5) holds up to the relaxation the slack allows
    assert max(np.abs(torques)) <= tau * (1 + 1e-6)
    assert angles[-1] == pytest.approx(np.pi, abs=2e-3)
    # without the torque bound the same controller twists the shaft far beyond tau: the bound is
    # what shapes the response
    free = MPCController(
        model, prediction_horizon=10, control_horizon=2,
        weights=Weights(outputs=[0.1, 0.0], inputs=0.0, input_rates=0.1),
        constraints=Constraints(u_min=-220, u_max=220), scale_factors={"mv": 440.0, "ov": [2 * np.pi, 2 * tau]},
    )
    x = np.zeros(4)
    free_torques = []
    for _ in range(80):
        y = discrete.C @ x
        u, _ = free.step(measured_outputs=[y[0]], reference=[np.pi, 0.0])
        free_torques.append(y[1])
        x = discrete.A @ x + discrete.B @ u
    assert max(np.abs(free_torques)) > 1.5 * tau


def random_problem(seed: int, solver="auto"):
    rng = np.random.default_rng(seed)
    n, nu, nv, ny = 3, 2, 1, 2
    A = rng.normal(size=(n, n))
    A *= 0.97 / max(abs(np.linalg.eigvals(A)))
    B = rng.normal(size=(n, nu + nv))
    C = rng.normal(size=(ny, n))
    D = np.zeros((ny, nu + nv))
    D[:, nu:] = rng.normal(size=(ny, nv)) * 0.3
    model = MPCModel.create(StateSpace(A, B, C, D, dt=0.1), measured_disturbances=[2])
    p = 8
    horizon = [2, 3, 3] if seed % 2 else 3
    constraints = Constraints(
        u_min=[-0.6, -1.0], u_max=[0.8, 1.0],
        du_min=[-0.5, -0.3], du_max=[0.5, 0.3], du_min_ecr=[0.0, 0.5], du_max_ecr=[0.0, 0.5],
        y_min=[-0.4, -np.inf], y_max=[0.5, 4.0], y_min_ecr=[1.0, 0.0], y_max_ecr=[1.0, 0.0],
        u_max_ecr=[0.0, 0.2 if seed % 3 == 0 else 0.0],
    )
    weights = Weights(outputs=rng.uniform(0.5, 2.0, size=(p, ny)), inputs=[0.1, 0.0], input_rates=rng.uniform(0.05, 0.5, size=nu))
    estimator = "kalman" if seed % 2 == 0 else "none"
    controller = MPCController(model, p, horizon, weights, constraints, estimator=estimator, solver=solver)
    state = rng.normal(size=n) * 2
    reference = rng.normal(size=(p, ny))
    preview = rng.normal(size=(p + 1, nv))
    target = rng.normal(size=(p, nu))
    previous = rng.uniform(-0.5, 0.5, size=nu)
    return controller, state, reference, preview, target, previous


@pytest.mark.parametrize("seed", range(24))
def test_constrained_moves_equal_an_independent_cvxpy_clarabel_solve(seed):
    controller, state, reference, preview, target, previous = random_problem(seed)
    controller.reset(previous_input=previous)
    if controller.estimator_gain is None:
        move, info = controller.step(state=state, reference=reference, measured_disturbance=preview, input_target=target)
    else:
        move, info = controller.step(measured_outputs=controller.model.C @ state, reference=reference,
                                     measured_disturbance=preview, input_target=target)
    expected, slack, status = solve_reference(controller, info.state_estimate, previous, preview, reference, target)
    if status == "infeasible":
        # hard bounds that cannot all be met: the engine says so, stays within the MV bounds and
        # gives the least-violating plan, as an independent CVXPY + Clarabel statement of it does
        # (the least violation of the hard rate and output bounds first, then the cost)
        assert info.status is MPCStatus.RELAXED and not info.success
        assert np.all(move <= np.array([0.8, 1.0]) + 1e-12) and np.all(move >= np.array([-0.6, -1.0]) - 1e-12)
        violation, expected, slack, status = least_hard_violation(controller, info.state_estimate, previous, preview,
                                                                  reference, target)
        assert status == "optimal" and violation > 0
        # the engine allows 1e-6 of the violation (+ 1e-6) more for the solvers' tolerance, and
        # the reference's plan the same; late moves are loose where the cost is flat in them (it
        # is dominated by rho * slack^2), so the applied move and the slack are compared
        assert violation * (1 - 1e-9) <= info.hard_violation <= violation * (1 + 1e-6) + 1e-6 + 1e-9
        np.testing.assert_allclose(move, expected[0], atol=1e-6)
        assert info.slack == pytest.approx(slack, abs=1e-6)
        return
    assert status == "optimal"
    assert not info.fallback
    np.testing.assert_allclose(info.predicted_inputs, expected, atol=1e-6)
    assert info.slack == pytest.approx(slack, abs=1e-6)


def test_random_problems_exercise_the_constraints():
    """Guard that the randomized comparison is not only unconstrained cases."""
    kinds = set()
    constrained = 0
    for seed in range(24):
        controller, state, reference, preview, target, previous = random_problem(seed)
        controller.reset(previous_input=previous)
        if controller.estimator_gain is None:
            _, info = controller.step(state=state, reference=reference, measured_disturbance=preview, input_target=target)
        else:
            _, info = controller.step(measured_outputs=controller.model.C @ state, reference=reference, measured_disturbance=preview, input_target=target)
        constrained += not info.unconstrained and not info.fallback
        kinds |= {kind for kind, _, _ in info.active_constraints}
    assert constrained >= 18
    assert {"u_bound", "y_max", "y_min", "du_max", "du_min"} <= kinds


def test_unconstrained_controller_equals_the_dmc_closed_form_2_15():
    rng = np.random.default_rng(5)
    A = np.array([[0.9, 0.2], [-0.1, 0.7]])
    B = np.array([[0.5], [1.0]])
    C = np.array([[1.0, 0.3]])
    M = 12  # optimisation horizon (p), N = M control moves
    q, r = 2.0, 0.3
    model = MPCModel.create(StateSpace(A, B, C, np.zeros((1, 1)), dt=0.05))
    controller = MPCController(model, M, M, Weights(outputs=np.sqrt(q), inputs=np.sqrt(r), input_rates=0.0), estimator="none")
    x = rng.normal(size=2)
    W = rng.normal(size=M)
    _, info = controller.step(state=x, reference=W[:, None])
    # (2-12) with the usual alignment (u_k drives y_{k+1}) and (2-15)
    T = np.vstack([C @ np.linalg.matrix_power(A, i) for i in range(1, M + 1)])
    S = np.zeros((M, M))
    for i in range(M):
        for j in range(i + 1):
            S[i, j] = (C @ np.linalg.matrix_power(A, i - j) @ B)[0, 0]
    Q_hat, R_hat = q * np.eye(M), r * np.eye(M)
    U = np.linalg.solve(R_hat + S.T @ Q_hat @ S, S.T @ Q_hat @ (W - T @ x))
    assert info.unconstrained
    np.testing.assert_allclose(info.predicted_inputs.ravel(), U, rtol=1e-9, atol=1e-12)
    assert controller.prediction.T == pytest.approx(T) and controller.prediction.S == pytest.approx(S)


def test_offset_free_tracking_under_a_constant_unmeasured_disturbance():
    # plant with an unmeasured input disturbance: the default disturbance model (integrated white
    # noise) makes the steady-state error vanish
    A = np.array([[0.8, 0.1], [0.0, 0.9]])
    B = np.array([[0.0, 0.0], [0.5, 0.5]])
    C = np.array([[1.0, 0.0]])
    model = MPCModel.create(StateSpace(A, B, C, np.zeros((1, 2)), dt=0.1), unmeasured_disturbances=[1])
    controller = MPCController(model, 20, 3, Weights(outputs=1.0, inputs=0.0, input_rates=0.1))
    x = np.zeros(2)
    for k in range(200):
        y = C @ x
        u, _ = controller.step(measured_outputs=y, reference=1.0)
        disturbance = 0.7 if k >= 50 else 0.0
        x = A @ x + B @ np.array([u[0], disturbance])
    assert (C @ x)[0] == pytest.approx(1.0, abs=1e-6)


def test_move_blocking_holds_the_input_within_blocks():
    model = MPCModel.create(StateSpace([[0.9]], [[1.0]], [[1.0]], [[0.0]], dt=1.0))
    controller = MPCController(model, 9, [2, 3, 4], Weights(outputs=1.0, input_rates=0.1), estimator="none")
    _, info = controller.step(state=[3.0], reference=0.0)
    u = info.predicted_inputs.ravel()
    assert u[0] == u[1] and u[2] == u[3] == u[4] and u[5] == u[6] == u[7] == u[8]
    controller = MPCController(model, 9, 3, Weights(outputs=1.0, input_rates=0.1), estimator="none")
    _, info = controller.step(state=[3.0], reference=0.0)
    u = info.predicted_inputs.ravel()
    assert np.all(u[2:] == u[2]) and u[0] != u[1]


def test_ltv_prediction_with_constant_models_equals_lti():
    controller, state, reference, preview, target, previous = random_problem(1)
    controller.reset(previous_input=previous)
    _, lti = controller.step(state=state, reference=reference, measured_disturbance=preview, input_target=target)
    model = controller.model
    p = controller.horizon
    controller.set_prediction_models([model.A] * p, [model.B_u] * p, [model.B_v] * p)
    controller.reset(previous_input=previous)
    _, ltv = controller.step(state=state, reference=reference, measured_disturbance=preview, input_target=target)
    np.testing.assert_allclose(ltv.predicted_inputs, lti.predicted_inputs, atol=1e-9)


def test_solver_failure_falls_back_to_the_shifted_plan_within_bounds():
    controller, state, reference, preview, target, previous = random_problem(3, DAQPSolver(iteration_limit=1))
    controller.reset(previous_input=previous)
    move, info = controller.step(state=state, reference=reference * 10, measured_disturbance=preview, input_target=target)
    assert info.status is MPCStatus.FALLBACK and not info.success and info.detail == "daqp: iteration limit"
    assert np.all(np.isfinite(move))
    assert np.all(move <= np.array([0.8, 1.0]) + 1e-12) and np.all(move >= np.array([-0.6, -1.0]) - 1e-12)
    assert np.all(np.abs(move - previous) <= np.array([0.5, 0.3]) + 1e-12)


def test_a_given_state_needs_no_observable_plant():
    # estimator='none': the second state is unobservable from y, but the state is given
    hidden = StateSpace(np.diag([0.5, 0.9]), [[1.0], [1.0]], [[1.0, 0.0]], [[0.0]], dt=1.0)
    controller = MPCController(MPCModel.create(hidden), 5, 5, Weights(outputs=1.0, input_rates=0.1), estimator="none")
    _, info = controller.step(state=[1.0, 2.0], reference=0.0)
    assert info.success and controller.offset_free.outputs == ()


def test_designs_that_cannot_work_are_refused():
    unstable = StateSpace(np.diag([0.5, 1.1]), [[1.0], [0.0]], [[1.0, 1.0]], [[0.0]], dt=1.0)
    with pytest.raises(InputError, match="not stabilisable"):
        MPCController(MPCModel.create(unstable), 5, 2)
    hidden = StateSpace(np.diag([0.5, 1.0]), [[1.0], [1.0]], [[1.0, 0.0]], [[0.0]], dt=1.0)
    with pytest.raises(InputError, match="not detectable"):
        MPCController(MPCModel.create(hidden), 5, 2, output_disturbance="none")


@pytest.mark.parametrize(
    "arguments, needle",
    [
        ({"prediction_horizon": 0}, "prediction_horizon"),
        ({"control_horizon": 7}, "control_horizon"),
        ({"control_horizon": [2, 2]}, "blocking vector"),
        ({"weights": Weights(outputs=[1.0, 2.0])}, "weights.outputs"),
        ({"weights": Weights(outputs=1.0, inputs=0.0, input_rates=0.0)}, None),
        ({"constraints": Constraints(u_min=1.0, u_max=0.0)}, "u_min exceeds u_max"),
        ({"weights": Weights(input_rates=-1.0)}, "input_rates"),
    ],
)
def test_bad_designs_give_clear_errors(arguments, needle):
    model = MPCModel.create(StateSpace([[0.9]], [[1.0]], [[1.0]], [[0.0]], dt=1.0))
    settings = {"prediction_horizon": 5, "control_horizon": 2, **arguments}
    if needle is None:
        MPCController(model, **settings)  # output weight alone keeps the Hessian positive definite
        with pytest.raises(InputError, match="not positive definite"):
            MPCController(model, **{**settings, "weights": Weights(outputs=0.0, inputs=0.0, input_rates=0.0)})
        return
    with pytest.raises(InputError, match=needle):
        MPCController(model, **settings)


def test_trial_then_commit_equals_a_committed_step():
    runs = []
    for mode in ("direct", "trial"):
        controller, state, reference, preview, target, previous = random_problem(2)
        controller.reset(previous_input=previous)
        y = controller.model.C @ state
        if mode == "direct":
            controller.step(measured_outputs=y, reference=reference, measured_disturbance=preview, input_target=target)
        else:
            controller.step(measured_outputs=y, reference=reference * 3, measured_disturbance=preview, input_target=target, commit=False)
            _, info = controller.step(measured_outputs=y, reference=reference, measured_disturbance=preview, input_target=target, commit=False)
            controller.commit(info)
        move, _ = controller.step(measured_outputs=y, reference=reference, measured_disturbance=preview, input_target=target)
        runs.append(move)
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-9)


# ------------------------------------------------------------------ issue 15: offset-free, defined answers
def motor_mpc(params, horizon=50, control_horizon=None, **settings):
    """The thesis motor (states w, I; MV V, previewed T_mech, unmeasured V_brush) tracking speed."""
    from offroad_mpc.control.motor_models import motor_voltage_model

    model = MPCModel.create(motor_voltage_model(params), sample_time=0.02, manipulated=[0], measured_disturbances=[1],
                            unmeasured_disturbances=[2])
    settings.setdefault("weights", Weights(outputs=[1.0, 0.0]))
    settings.setdefault("constraints", Constraints(u_min=-4.3, u_max=4.3))
    return MPCController(model, horizon, control_horizon or horizon, **settings)


def corner_plant(params, factors):
    """The motor with R, K and J (J_eff) multiplied by ``factors``, discretised like the model."""
    from offroad_mpc.control.motor_models import motor_voltage_model

    R, K, J = factors
    changed = params.replace(armature_resistance_ohm=params.armature_resistance_ohm * R,
                             torque_constant_Nm_per_A=params.torque_constant_Nm_per_A * K)
    return motor_voltage_model(changed, inertia_kg_m2=params.effective_inertia_kg_m2 * J).discretize(0.02)


def speed_run(controller, plant, seconds=30.0, reference=40.0):
    """Speed tracking with a load step at 5 s (0.0041 -> 0.02 N m, previewed); speeds per step."""
    p = controller.horizon
    steps = int(seconds / 0.02)
    load = np.full(steps + p + 1, 0.0041)
    load[int(5.0 / 0.02):] = 0.02
    x, speeds = np.zeros(2), []
    for k in range(steps):
        y = plant.C @ x
        u, info = controller.step(measured_outputs=y, reference=[reference, 0.0], measured_disturbance=load[k:k + p + 1, None])
        assert info.success
        speeds.append(y[0])
        x = plant.A @ x + plant.B @ np.array([u[0], load[k], 0.0])
    return np.array(speeds)


CORNERS = [(R, K, J) for R in (0.7, 1.3) for K in (0.7, 1.3) for J in (0.7, 1.3)] + [(1.3, 1 / 1.3, 1.3), (0.7, 1 / 0.7, 0.7)]


@pytest.mark.parametrize("horizons", [(50, 50), (10, 2)], ids=["stagewise p=50", "condensed p=10 m=2"])
@pytest.mark.parametrize("corner", CORNERS, ids=[f"R{R:.2f}-K{K:.2f}-J{J:.2f}" for R, K, J in CORNERS])
def test_default_settings_track_speed_offset_free_at_the_corners(params, corner, horizons):
    # the plant with R, K, J at the corners of +-30 % (and the issue's R x1.3, K / 1.3, J x1.3 and
    # its opposite) against the nominal model; default disturbance model, noise and rate weight,
    # the speed weighted alone: after the load step the speed settles on the reference to 1e-6
    # rad/s (the issue's bound) and stays there (no limit cycle)
    controller = motor_mpc(params, *horizons)
    assert controller.offset_free.outputs == (0,)
    plant = corner_plant(params, corner)
    speeds = speed_run(controller, plant)
    assert np.max(np.abs(speeds[-250:] - 40.0)) <= 1e-6
    # the unconstrained loop with this plant is stable (its spectral radius, checked against the
    # closed loop in the test below)
    assert np.max(np.abs(np.linalg.eigvals(controller.loop_matrix(plant)))) < 0.9


def test_the_toolbox_defaults_leave_the_offset_and_the_limit_cycle_of_issue_15(params):
    # the issue's measurements, reproduced with the old defaults (the toolbox's disturbance model,
    # rate weight 0.1): -0.26 rad/s after 30 s at R x1.3, K / 1.3, J x1.3 ...
    old = {"output_disturbance": "toolbox", "weights": Weights(outputs=[1.0, 0.0], input_rates=0.1)}
    speeds = speed_run(motor_mpc(params, **old), corner_plant(params, (1.3, 1 / 1.3, 1.3)))
    assert speeds[-1] - 40.0 == pytest.approx(-0.26, abs=0.005)
    # ... and a limit cycle of about +-5 rad/s or more at the opposite corner
    speeds = speed_run(motor_mpc(params, **old), corner_plant(params, (0.7, 1 / 0.7, 0.7)), seconds=10.0)
    assert np.ptp(speeds[-100:]) > 10.0


def test_loop_matrix_is_the_closed_loop_of_the_unconstrained_controller(params):
    # the loop state [x_plant, x(k|k-1), u(k-1)] of the controller's own steps (no constraint
    # active, zero reference and load) follows the loop matrix exactly
    controller = motor_mpc(params, constraints=Constraints())
    plant = corner_plant(params, (1.3, 0.7, 0.7))
    F = controller.loop_matrix(plant)
    x = np.array([3.0, -0.5])
    loop = np.concatenate([x, np.zeros(controller.dist.states), np.zeros(1)])
    for _ in range(40):
        u, info = controller.step(measured_outputs=plant.C @ x, reference=0.0, measured_disturbance=0.0)
        assert info.status is MPCStatus.UNCONSTRAINED
        x = plant.A @ x + plant.B @ np.array([u[0], 0.0, 0.0])
        loop = F @ loop
        np.testing.assert_allclose(loop, np.concatenate([x, controller.state_prior, controller.previous_input]), rtol=1e-9, atol=1e-9)


def test_the_automatic_rate_weight_gives_the_stated_gain_margin(params):
    from offroad_mpc.control.mpc.controller import GAIN_MARGIN

    controller = motor_mpc(params)
    tuning = controller.tuning
    assert tuning.gain_margin == GAIN_MARGIN == 3.0 and "1/3" in tuning.rule
    radius = lambda c, g: np.max(np.abs(np.linalg.eigvals(c.loop_matrix(mv_gain=g))))  # noqa: E731
    for gain in np.geomspace(1 / 3, 3, 9):
        assert radius(controller, gain) < 1
    # the toolbox's 0.1 does not have it (the loop is unstable at 3 times the MV gain), and the
    # rule keeps the smallest weight that does (to 10 %)
    toolbox = motor_mpc(params, weights=Weights(outputs=[1.0, 0.0], input_rates=0.1))
    assert radius(toolbox, 3.0) > 1
    smaller = motor_mpc(params, weights=Weights(outputs=[1.0, 0.0], input_rates=tuning.input_rates[0] / 1.1))
    assert max(radius(smaller, g) for g in np.geomspace(1 / 3, 3, 25)) >= 1 - 1e-9
    # explicit weights are taken as they are (the thesis MPC-V and MPC-I give theirs)
    assert toolbox.tuning.rule == "as given" and toolbox.tuning.input_rates[0] == 0.1


@pytest.mark.parametrize("field, call", [
    ("state", lambda c: c.step(state=[np.nan, 0.0, 0.0, 0.0], measured_disturbance=0.004)),
    ("measured_outputs", lambda c: c.step(measured_outputs=[np.inf, 0.2], measured_disturbance=0.004)),
    ("measured_disturbance", lambda c: c.step(measured_outputs=[1.0, 0.2], measured_disturbance=np.r_[[0.004] * 3, np.nan][:, None])),
    ("reference", lambda c: c.step(measured_outputs=[1.0, 0.2], reference=[np.nan, 0.0], measured_disturbance=0.004)),
    ("input_target", lambda c: c.step(measured_outputs=[1.0, 0.2], input_target=np.inf, measured_disturbance=0.004)),
    ("previous_input", lambda c: c.reset(previous_input=np.nan)),
    ("state", lambda c: c.reset(state=[0.0, np.nan])),
])
@pytest.mark.parametrize("horizons", [(30, 30), (10, 2)], ids=["stagewise", "condensed"])
def test_non_finite_inputs_are_refused_and_leave_the_controller_intact(params, field, call, horizons):
    # the refused call raises one clear line naming the field and what is allowed, and changes
    # nothing: the following steps equal, bit for bit, those of a twin that never saw it
    controllers = [motor_mpc(params, *horizons) for _ in range(2)]
    for controller in controllers:
        for k in range(5):
            controller.step(measured_outputs=[1.0 + k, 0.2], reference=[40.0, 0.0], measured_disturbance=0.004)
    with pytest.raises(InputError, match=rf"^{field}.*(allowed: finite numbers|allowed: numbers)") as error:
        call(controllers[0])
    assert "\n" not in str(error.value)
    moves = [[controller.step(measured_outputs=[6.0 + k, 0.2], reference=[40.0, 0.0], measured_disturbance=0.004)[0][0]
              for k in range(5)] for controller in controllers]
    assert moves[0] == moves[1]


def test_hard_output_bounds_that_cannot_hold_give_the_least_violating_move():
    # x+ = x + u, |u| <= 1 (hard), y = x <= 0 (hard) over 3 steps from x = 5: by hand, y(k+1) =
    # 5 + u(k) >= 4, so the least violation of the output bound is 4 (scale factor 1), reached
    # with u(k) = -1 at the MV bound; the cost (y^2) then wants every later y as low as it goes
    model = MPCModel.create(StateSpace([[1.0]], [[1.0]], [[1.0]], [[0.0]], dt=1.0))
    controller = MPCController(model, 3, 3, Weights(outputs=1.0, input_rates=0.1),
                               Constraints(u_min=-1.0, u_max=1.0, y_max=0.0, y_max_ecr=0.0), estimator="none")
    move, info = controller.step(state=[5.0], reference=0.0)
    assert info.status is MPCStatus.RELAXED and not info.success and info.solver == "daqp"
    assert move[0] == pytest.approx(-1.0, abs=1e-9)
    assert 4.0 - 1e-12 <= info.hard_violation <= 4.0 * (1 + 1e-6) + 1e-6 + 1e-12  # the least, with the allowance
    np.testing.assert_allclose(info.predicted_outputs.ravel(), [4.0, 3.0, 2.0], atol=1e-6)


@pytest.mark.parametrize("mv_scale", [1.0, 2.0])
def test_a_rate_bound_that_cannot_hold_keeps_the_mv_bound(mv_scale):
    # the previous input 3 lies outside u_max = 1 with |du| <= 0.5 (hard): the MV bound holds, so
    # u(k) = 1 and the rate bound is violated by 1.5, i.e. 1.5 / scale factor in scaled units
    model = MPCModel.create(StateSpace([[0.5]], [[1.0]], [[1.0]], [[0.0]], dt=1.0))
    controller = MPCController(model, 4, 4, Weights(outputs=1.0, input_rates=0.1),
                               Constraints(u_min=-1.0, u_max=1.0, du_min=-0.5, du_max=0.5),
                               scale_factors={"mv": mv_scale}, estimator="none")
    controller.reset(previous_input=3.0)
    move, info = controller.step(state=[0.0], reference=0.0)
    assert info.status is MPCStatus.RELAXED
    # the relaxation allows 1e-6 of the least violation + 1e-6 (scaled) for the solvers'
    # tolerance: the cost, which wants u lower, takes it
    allowance = (1.5 / mv_scale * 1e-6 + 1e-6) * mv_scale
    assert 1.0 - allowance - 1e-12 <= move[0] <= 1.0
    least = 1.5 / mv_scale
    assert least - 1e-12 <= info.hard_violation <= least * (1 + 1e-6) + 1e-6 + 1e-12


def test_statuses_say_what_the_move_is(params):
    controller = motor_mpc(params, 20)
    _, quiet = controller.step(state=[40.0, 0.25], reference=[40.0, 0.0], measured_disturbance=0.004, commit=False)
    assert quiet.status is MPCStatus.UNCONSTRAINED and quiet.success and not quiet.fallback
    _, pushed = controller.step(state=[0.0, 0.0], reference=[400.0, 0.0], measured_disturbance=0.004)
    assert pushed.status is MPCStatus.OPTIMAL and pushed.success and ("u_bound", 0, 0) in pushed.active_constraints
    assert {status.value for status in MPCStatus} == {"unconstrained", "optimal", "relaxed", "fallback"}
    assert [status.success for status in MPCStatus] == [True, True, False, False]


def test_nothing_is_built_inside_a_step(params, monkeypatch):
    # every structure a step can need exists after construction: with the builders disabled,
    # steps still run through the stage-wise QP, its failure, the condensed QP, its failure and
    # the relaxation of infeasible hard bounds
    from offroad_mpc.control.mpc import controller as module, qp, stagewise

    binding = motor_mpc(params, 60, constraints=Constraints(u_min=-4.3, u_max=4.3, y_max=[30.0, np.inf]))
    condensed = motor_mpc(params, 10, 2)
    infeasible = MPCController(MPCModel.create(StateSpace([[1.0]], [[1.0]], [[1.0]], [[0.0]], dt=1.0)), 3, 3,
                               Weights(outputs=1.0, input_rates=0.1),
                               Constraints(u_min=-1.0, u_max=1.0, y_max=0.0, y_max_ecr=0.0), estimator="none")
    failing = random_problem(3, DAQPSolver(iteration_limit=1))

    def refuse(*args, **kwargs):
        raise AssertionError("built inside a step")

    for target, name in ((module, "build_prediction"), (qp.DAQPSolver, "setup"), (qp.OSQPSolver, "setup"),
                         (stagewise.StagewiseQP, "__init__"), (stagewise.kernel, "factorisation"),
                         (module, "design_estimator")):
        monkeypatch.setattr(target, name, refuse)
    for k in range(5):
        _, info = binding.step(state=[25.0 + k, 0.25], reference=[60.0, 0.0], measured_disturbance=0.004)
        assert info.status is MPCStatus.OPTIMAL
    assert sum(kind == "y_max" for kind, _, _ in info.active_constraints) > 48
    binding.stagewise.iteration_limit = binding.stagewise.guess_rounds = 0
    _, info = binding.step(state=[0.0, 0.0], reference=[60.0, 0.0], measured_disturbance=0.004)
    assert info.status is MPCStatus.FALLBACK
    _, info = condensed.step(measured_outputs=[0.0, 0.0], reference=[400.0, 0.0], measured_disturbance=0.004)
    assert info.status is MPCStatus.OPTIMAL
    _, info = infeasible.step(state=[5.0], reference=0.0)
    assert info.status is MPCStatus.RELAXED
    controller, state, reference, preview, target, previous = failing
    _, info = controller.step(state=state, reference=reference * 10, measured_disturbance=preview, input_target=target)
    assert info.status is MPCStatus.FALLBACK
