"""Linear MPC with the features of the MATLAB MPC Toolbox that the thesis used (2-16, 2-17).

Cost over the prediction horizon p::

    J = sum_{i=0}^{p-1} |W_y(i+1) (y(k+i+1) - r(k+i+1))|^2 + |W_du(i) du(k+i)|^2
                        + |W_u(i) (u(k+i) - u_target(k+i))|^2  +  rho_eps eps^2

subject to, for i = 0 .. p-1, with ECR vectors V >= 0 (V = 0: hard)::

    u_min(i) - eps V_umin(i)   <= u(k+i)    <= u_max(i) + eps V_umax(i)
    du_min(i) - eps V_dumin(i) <= du(k+i)   <= du_max(i) + eps V_dumax(i)
    y_min(i) - eps V_ymin(i)   <= y(k+i+1)  <= y_max(i) + eps V_ymax(i),     eps >= 0

Weights and bounds are scalars, per-signal vectors or per-step arrays (fewer rows than p: the
last row holds). Scale factors divide the weights and multiply the ECR, as in the toolbox.
The decision variables are the input values of each move block (control horizon m, or a blocking
vector) and the slack; the input bounds are then simple bounds of the QP.

The QP method is chosen at construction from the design's structure (one MV, free moves, hard
input bounds, no rate bounds, soft output bounds: the stage-wise active set of
:mod:`offroad_mpc.control.mpc.stagewise`, O(p) for any number of active constraints; otherwise
the condensed QP, warm-started DAQP), and everything a step needs is built then. Each
:meth:`MPCController.step` checks its inputs (a non-finite value is refused before the estimator
is touched), estimates the state (steady-state Kalman filter on the plant augmented with the
disturbance model of :func:`~offroad_mpc.control.estimation.design_estimator`, unless a state is
given) and solves. Every input has a defined answer, with an :class:`MPCStatus` that says which:

* ``UNCONSTRAINED`` / ``OPTIMAL``: the QP's solution;
* ``RELAXED``: the hard constraints cannot all be met. Priority: the MV bounds (the actuator's
  limits) always hold; the hard rate and output bounds are relaxed together by the least
  possible amount, measured in scaled units (violation / scale factor, the toolbox's ECR 1 of a
  soft bound), and the move is the optimal one among those that violate them no more; the soft
  bounds keep their slack. ``StepInfo.hard_violation`` is that amount;
* ``FALLBACK``: a solver failed (iteration limit, numerical failure): the previous plan shifted
  one step, clipped to the hard MV and rate bounds.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
from scipy import linalg, optimize

from offroad_mpc.core.errors import InputError
from offroad_mpc.control.estimation import (
    DisturbanceModel, KalmanGain, PlantModel, augment_with_disturbances, design_estimator,
)
from offroad_mpc.control.lti import StateSpace, structure, velocity_form
from offroad_mpc.control.mpc.model import MPCModel
from offroad_mpc.control.mpc.prediction import Prediction, blocking_matrix, build_prediction
from offroad_mpc.control.mpc.qp import QPResult, QPSolver, make_solver
from offroad_mpc.control.mpc.stagewise import StagewiseQP, StagewiseResult, unsupported_reason

DEFAULT_ECR_WEIGHT = 1e5
"""Slack weight rho_eps (the toolbox's ``Weights.ECR`` default)."""
DEFAULT_RATE_WEIGHT = 0.1
"""The toolbox's MV-rate weight (scaled units), where the automatic rule starts."""
GAIN_MARGIN = 3.0
"""Gain margin of the automatic MV-rate weight: the unconstrained nominal loop stays stable when
the MVs act with any gain between 1/3 and 3 times the model's. A +-30 % error in R, K and J of
the thesis motor changes its acceleration per volt, K / (J R), by up to 1.3 / 0.7^2 = 2.65 times."""


HARD_ALLOWANCE = (1e-6, 1e-6)
"""Relative and absolute allowance added to the least violation of hard bounds that cannot all
hold, for the QP solvers' feasibility tolerance (the violation can exceed the least by that)."""


def per_step(value: Any, steps: int, signals: int, name: str, allow_infinite: bool = False) -> np.ndarray:
    """Broadcast a scalar, a per-signal vector or a per-step array to ``(steps, signals)``."""
    allowed = "numbers or +-inf" if allow_infinite else "finite numbers"
    if type(value) is float or type(value) is int:  # the common case, once per step: no array checks
        number = float(value)
        if number != number or (not allow_infinite and not math.isfinite(number)):
            raise InputError(f"{name} = {number!r} is invalid (allowed: {allowed})")
        return np.full((steps, signals), number)
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r} is invalid (allowed: {allowed})") from None
    if array.ndim == 0:
        array = array.reshape(1, 1).repeat(signals, axis=1)
    elif array.ndim == 1:
        if array.shape[0] != signals:
            raise InputError(f"{name}: expected {signals} value(s) per step, got {array.shape[0]}")
        array = array[None, :]
    elif array.ndim != 2 or array.shape[1] != signals:
        raise InputError(f"{name}: expected shape (steps, {signals}), got {array.shape}")
    rows = array.shape[0]
    if rows > steps:
        raise InputError(f"{name}: {rows} rows exceed the horizon {steps}")
    # one sum tells most arrays are fine: a NaN makes it NaN, an infinity infinite or NaN
    total = float(array.sum())
    if not (total == total if allow_infinite else math.isfinite(total)) and (
            bad := np.isnan(array) if allow_infinite else ~np.isfinite(array)).any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputError(f"{name}: entry {where if array.shape[0] > 1 else where[1]} = {array[where]!r} is invalid "
                         f"(allowed: {allowed})")
    if rows == steps:
        return array
    if rows == 1:
        return np.repeat(array, steps, axis=0)
    return np.concatenate([array, np.repeat(array[-1:], steps - rows, axis=0)])


class MPCStatus(enum.Enum):
    """What a step's move is (see the module docstring)."""

    UNCONSTRAINED = "unconstrained"
    OPTIMAL = "optimal"
    RELAXED = "relaxed"
    FALLBACK = "fallback"

    @property
    def success(self) -> bool:
        """Whether the move solves the stated QP."""
        return self in (MPCStatus.UNCONSTRAINED, MPCStatus.OPTIMAL)


@dataclass(frozen=True)
class Weights:
    """Tuning weights (toolbox defaults: MV 0, OV 1, ECR 1e5).

    ``input_rates="auto"`` (default) is the toolbox's 0.1 (scaled units), raised until the
    nominal unconstrained loop has a gain margin of :data:`GAIN_MARGIN` at the MVs (see
    :attr:`MPCController.tuning`); a number or array is taken as it is.
    """

    outputs: Any = 1.0
    inputs: Any = 0.0
    input_rates: Any = "auto"
    ecr: float = DEFAULT_ECR_WEIGHT


@dataclass(frozen=True)
class Constraints:
    """Bounds and ECR vectors (defaults: MVs and rates hard, outputs soft with ECR 1)."""

    u_min: Any = -np.inf
    u_max: Any = np.inf
    du_min: Any = -np.inf
    du_max: Any = np.inf
    y_min: Any = -np.inf
    y_max: Any = np.inf
    u_min_ecr: Any = 0.0
    u_max_ecr: Any = 0.0
    du_min_ecr: Any = 0.0
    du_max_ecr: Any = 0.0
    y_min_ecr: Any = 1.0
    y_max_ecr: Any = 1.0


@dataclass(frozen=True)
class MPCProblem:
    """The QP a controller solves each step, per step of the horizon (read-only view).

    Weights are divided by the scale factors and ECR multiplied by them, as the cost and the
    bounds of the module docstring use them; ``bounds`` and ``ecr`` have the keys ``u_min``,
    ``u_max``, ``du_min``, ``du_max``, ``y_min``, ``y_max`` with arrays (p, nu) or (p, ny);
    ``mv_scale`` and ``ov_scale`` are the scale factors (a hard bound's violation is measured in
    them when the hard bounds cannot all hold).
    """

    horizon: int
    blocks: tuple[int, ...]
    block_starts: np.ndarray
    output_weights: np.ndarray
    input_weights: np.ndarray
    rate_weights: np.ndarray
    bounds: dict[str, np.ndarray]
    ecr: dict[str, np.ndarray]
    ecr_weight: float
    soft: bool
    mv_scale: np.ndarray
    ov_scale: np.ndarray


@dataclass(frozen=True)
class OffsetFree:
    """Which outputs track a constant reference without offset under constant disturbances and
    model error (when the loop settles with no constraint active), and why."""

    outputs: tuple[int, ...]
    reason: str


@dataclass(frozen=True)
class Tuning:
    """The MV-rate weight the controller uses (engineering units, per MV) and how it was chosen."""

    input_rates: np.ndarray
    rule: str
    gain_margin: float | None = None


@dataclass
class StepInfo:
    """Diagnostics of one controller step; trajectories are computed on first access.

    ``status`` says what the move is (:class:`MPCStatus`), ``success`` whether it solves the
    stated QP, ``solver`` which method produced it (``stagewise``, ``daqp``, ``osqp``, ``dmc``
    for the closed form, ``fallback``), ``detail`` the solver's own word when it failed, and
    ``hard_violation`` the relaxation of the hard bounds of a ``RELAXED`` step (scaled units).
    """

    move: np.ndarray
    status: MPCStatus
    solver: str
    iterations: int
    solve_time_s: float
    slack: float
    state_estimate: np.ndarray
    detail: str = ""
    hard_violation: float = 0.0
    _controller: "MPCController" = field(repr=False, default=None)
    _decision: np.ndarray | None = field(repr=False, default=None)
    _inputs: np.ndarray | None = field(repr=False, default=None)
    _preview: np.ndarray = field(repr=False, default=None)
    _reference: np.ndarray = field(repr=False, default=None)
    _target: np.ndarray = field(repr=False, default=None)
    _previous_input: np.ndarray = field(repr=False, default=None)
    _result: QPResult | None = field(repr=False, default=None)
    _stagewise: StagewiseResult | None = field(repr=False, default=None)
    _trajectory: tuple[np.ndarray, np.ndarray] | None = field(repr=False, default=None)

    @property
    def success(self) -> bool:
        return self.status.success

    @property
    def fallback(self) -> bool:
        return self.status is MPCStatus.FALLBACK

    @property
    def unconstrained(self) -> bool:
        return self.status is MPCStatus.UNCONSTRAINED

    @property
    def active_constraints(self) -> list[tuple[str, int, int]]:
        """Active constraints as ``(kind, step, signal)``: ``u_bound``, ``du_max``, ``y_min``, ..."""
        c, result = self._controller, self._result
        if self._stagewise is not None:
            return list(self._stagewise.active)
        if result is None or not result.success:
            return []
        active = [c._row_labels[k] for k in result.active_rows]
        nu = c.model.nu
        for k in result.active_bounds:
            if k < c._nz:
                block, j = divmod(int(k), nu)
                active.append(("u_bound", int(c._starts[block]), j))
            else:
                active.append(("slack", 0, 0))
        return active

    @property
    def predicted_inputs(self) -> np.ndarray:
        """u(k) .. u(k+p-1), shape (p, nu)."""
        if self._stagewise is not None:
            return self._stagewise.inputs
        if self._inputs is None:
            c = self._controller
            self._inputs = (c._E @ self._decision[: c._nz]).reshape(c.horizon, c.model.nu)
        return self._inputs

    def _simulated(self) -> tuple[np.ndarray, np.ndarray]:
        if self._trajectory is None:
            self._trajectory = self._controller._simulate(self.state_estimate, self.predicted_inputs, self._preview)
        return self._trajectory

    @property
    def predicted_states(self) -> np.ndarray:
        """Augmented states x(k) .. x(k+p), shape (p+1, n)."""
        if self._stagewise is not None:
            return self._stagewise.states
        return self._simulated()[0]

    @property
    def predicted_outputs(self) -> np.ndarray:
        """y(k+1) .. y(k+p), shape (p, ny)."""
        if self._stagewise is not None:
            return self._stagewise.outputs
        return self._simulated()[1]

    @property
    def cost(self) -> float:
        """The cost J of (2-17) at the chosen plan, evaluated from the trajectories."""
        c = self._controller
        u = self.predicted_inputs
        du = np.diff(np.vstack([self._previous_input[None, :], u]), axis=0)
        y = self.predicted_outputs
        return float(
            np.sum((c._wy * (y - self._reference)) ** 2)
            + np.sum((c._wdu * du) ** 2)
            + np.sum((c._wu * (u - self._target)) ** 2)
            + c.weights.ecr * self.slack**2
        )


class MPCController:
    """A linear MPC controller.

    Parameters
    ----------
    model
        Plant model with signal roles.
    prediction_horizon
        p, in steps.
    control_horizon
        m (moves blocked from step m on), or a blocking vector of block lengths summing to p.
    weights, constraints
        Tuning and bounds (see module docstring).
    scale_factors
        ``{"mv": ..., "ov": ...}`` engineering ranges; weights are divided and ECR multiplied by them.
    estimator
        ``"kalman"`` (default: steady-state Kalman filter on the augmented model), ``"none"``
        (the caller passes the plant state every step), or a :class:`KalmanGain` (for the model
        augmented as ``output_disturbance`` says).
    output_disturbance
        The disturbance model (see :func:`~offroad_mpc.control.estimation.design_estimator`):
        ``"auto"`` (default: as many integrators as measured outputs, the observable set whose
        filter settles fastest), ``"toolbox"`` (the MPC Toolbox's rule), ``"none"`` or
        measured-output indices. :attr:`disturbance_model` says what was chosen and why,
        :attr:`offset_free` which outputs then track without offset.
    noise
        ``{"mv": variance, "disturbance": variance, "measurement": variance}`` for the Kalman
        design (defaults 1: unit white noise on each MV channel, each disturbance integrator and
        each measured output, in scaled units).
    solver
        ``"auto"`` (default): the stage-wise active set (:mod:`offroad_mpc.control.mpc.stagewise`, O(p)
        per iteration for any number of active constraints) when the design has its structure
        (one MV, no move blocking, hard input bounds, no rate bounds, soft output bounds), else
        DAQP on the condensed QP. ``"stagewise"`` insists on the former; ``"daqp"``, ``"osqp"``
        or a :class:`QPSolver` solve the condensed QP.
    fast_path
        Condensed QP only: return the unconstrained (DMC) solution when it satisfies every
        constraint.
    """

    def __init__(
        self,
        model: MPCModel,
        prediction_horizon: int = 10,
        control_horizon: int | Sequence[int] = 2,
        weights: Weights = Weights(),
        constraints: Constraints = Constraints(),
        scale_factors: dict[str, Any] | None = None,
        estimator: str | KalmanGain = "kalman",
        output_disturbance: str | list[int] = "auto",
        noise: dict[str, float] | None = None,
        solver: str | QPSolver = "auto",
        fast_path: bool = True,
    ) -> None:
        if not isinstance(model, MPCModel):
            raise InputError("model must be an MPCModel (use MPCModel.create)")
        p = int(prediction_horizon) if isinstance(prediction_horizon, (int, np.integer)) else -1
        if p < 1:
            raise InputError(f"prediction_horizon = {prediction_horizon!r} is invalid (allowed: integer >= 1)")
        if isinstance(control_horizon, (int, np.integer)):
            m = int(control_horizon)
            if not 1 <= m <= p:
                raise InputError(f"control_horizon = {m} is invalid (allowed range [1, {p}])")
            blocks = [1] * (m - 1) + [p - m + 1]
        else:
            blocks = [int(b) for b in control_horizon]
            if any(b < 1 for b in blocks) or sum(blocks) != p:
                raise InputError(f"blocking vector {list(control_horizon)} must have positive entries summing to p = {p}")
        if isinstance(solver, str) and solver not in ("auto", "stagewise", "daqp", "osqp"):
            raise InputError(f"solver = {solver!r} is invalid (allowed: 'auto', 'stagewise', 'daqp', 'osqp' or a QPSolver)")
        self.model = model
        self.horizon = p
        self.blocks = blocks
        self.weights = weights
        self.constraints = constraints
        self.fast_path = fast_path
        structured = isinstance(solver, str) and solver in ("auto", "stagewise")
        self.solver: QPSolver = make_solver("daqp" if structured else solver) if isinstance(solver, str) else solver
        nu, ny = model.nu, model.ny
        scale = scale_factors or {}
        self._mv_scale = per_step(scale.get("mv", 1.0), 1, nu, "scale_factors.mv")[0]
        self._ov_scale = per_step(scale.get("ov", 1.0), 1, ny, "scale_factors.ov")[0]
        if np.any(self._mv_scale <= 0) or np.any(self._ov_scale <= 0):
            raise InputError("scale_factors: values must be > 0")
        if not (isinstance(weights.ecr, (int, float)) and math.isfinite(weights.ecr) and weights.ecr > 0):
            raise InputError(f"weights.ecr = {weights.ecr!r} is invalid (allowed range > 0)")
        self._wy = per_step(weights.outputs, p, ny, "weights.outputs") / self._ov_scale
        self._wu = per_step(weights.inputs, p, nu, "weights.inputs") / self._mv_scale
        automatic_rates = isinstance(weights.input_rates, str)
        if automatic_rates and weights.input_rates != "auto":
            raise InputError(f"weights.input_rates = {weights.input_rates!r} is invalid (allowed: 'auto' or numbers >= 0)")
        rates = DEFAULT_RATE_WEIGHT if automatic_rates else weights.input_rates
        self._wdu = per_step(rates, p, nu, "weights.input_rates") / self._mv_scale
        for name, w in (("outputs", self._wy), ("inputs", self._wu), ("input_rates", self._wdu)):
            if np.any(w < 0):
                raise InputError(f"weights.{name} must be >= 0")
        self._setup_estimation(estimator, output_disturbance, noise or {})
        self._C_measured = self.dist.C_measured  # the estimator's output map, once per step
        self._D_md_measured = self.dist.D_md[self.dist.measured]
        self._check_structure()
        self._setup_constraints()
        self._E, self._starts = blocking_matrix(p, self.blocks, nu)
        self._nz = self._E.shape[1]
        reason = unsupported_reason(nu, self.blocks, self._bounds, self._ecr) if structured else "a condensed solver was chosen"
        if solver == "stagewise" and reason:
            raise InputError(f"solver = 'stagewise' cannot handle this design: {reason}")
        self.stagewise_unsupported = reason
        self.stagewise: StagewiseQP | None = None
        d = self.dist
        self._set_models([d.A] * p, [d.B_mv] * p, [d.B_md] * p, [d.C] * p, [d.D_md] * p, automatic_rates)
        self.offset_free = self._offset_free()
        self.reset()

    # ----------------------------------------------------------------------------- set-up
    def _set_models(self, A: list, B_u: list, B_v: list, C: list, D_v: list, automatic_rates: bool = False) -> None:
        """Per-stage prediction models; everything a step needs is built here."""
        self._models = (A, B_u, B_v, C, D_v)
        self._prediction_cache: Prediction | None = None
        if automatic_rates:
            self._choose_rate_weight()
        elif not hasattr(self, "tuning"):
            self.tuning = Tuning(self._wdu[0] * self._mv_scale, "as given")
        if self.stagewise_unsupported is None:
            self.stagewise = StagewiseQP(A, B_u, B_v, C, D_v, (self._wy, self._wu, self._wdu), self._bounds, self._ecr,
                                         self.weights.ecr)
            if not self.stagewise.convex:
                raise InputError(
                    "the MPC Hessian is not positive definite: give the MVs a rate or input weight > 0, "
                    "or weight outputs that every move affects"
                )
        else:
            self._build_problem(self.prediction)

    @property
    def prediction(self) -> Prediction:
        """The condensed prediction matrices (2-12) of the current models (built on first use)."""
        if self._prediction_cache is None:
            self._prediction_cache = build_prediction(*self._models)
        return self._prediction_cache

    @property
    def solver_name(self) -> str:
        """The QP method in use: ``"stagewise"`` or the condensed solver's name."""
        return "stagewise" if self.stagewise is not None else self.solver.name

    @property
    def disturbance_model(self) -> DisturbanceModel:
        """The estimator's disturbance model: ``channels``/``labels``, ``candidates``, ``reason``."""
        return self.dist

    @property
    def problem(self) -> MPCProblem:
        """The QP of each step, per step of the horizon."""
        return MPCProblem(
            horizon=self.horizon, blocks=tuple(self.blocks), block_starts=self._starts.copy(),
            output_weights=self._wy.copy(), input_weights=self._wu.copy(), rate_weights=self._wdu.copy(),
            bounds={k: v.copy() for k, v in self._bounds.items()}, ecr={k: v.copy() for k, v in self._ecr.items()},
            ecr_weight=float(self.weights.ecr), soft=self._soft, mv_scale=self._mv_scale.copy(),
            ov_scale=self._ov_scale.copy(),
        )

    def _setup_estimation(self, estimator: Any, output_disturbance: Any, noise: dict[str, float]) -> None:
        model = self.model
        system = model.system
        plant = PlantModel(
            A=model.A, B=system.B, C=model.C, D=system.D, manipulated=model.manipulated,
            measured_disturbances=model.measured_disturbances, unmeasured_disturbances=model.unmeasured_disturbances,
            measured=model.measured_outputs, input_names=system.input_names, output_names=system.output_names,
        )
        measured = np.asarray(model.measured_outputs, dtype=int)
        for key in noise:
            if key not in ("mv", "disturbance", "measurement"):
                raise InputError(f"noise.{key}: unknown entry (allowed: 'mv', 'disturbance', 'measurement')")
        variances = {key: float(noise.get(key, 1.0)) for key in ("mv", "disturbance", "measurement")}
        for key, value in variances.items():
            if not math.isfinite(value) or value < 0 or (key == "measurement" and value == 0):
                allowed = "> 0" if key == "measurement" else ">= 0"
                raise InputError(f"noise.{key} = {value!r} is invalid (allowed range {allowed})")
        mv_variance = variances["mv"] * self._mv_scale**2
        measurement_variance = variances["measurement"] * self._ov_scale[measured] ** 2
        if estimator == "none":
            if model.nd:
                raise InputError("estimator='none' with unmeasured disturbances: pass the augmented state yourself or use a Kalman filter")
            # the plant alone (no filter is designed, so an undetectable plant is no obstacle)
            self.dist = augment_with_disturbances(model.A, model.B_u, model.B_v, model.B_d, model.C, model.D_v,
                                                  model.D_d, measured, "none")
            self.estimator_gain = None
            return
        if not (isinstance(estimator, KalmanGain) or estimator == "kalman"):
            raise InputError(f"estimator = {estimator!r} is invalid (allowed: 'kalman', 'none' or a KalmanGain)")
        self.dist, gain = design_estimator(plant, output_disturbance, mv_variance, variances["disturbance"],
                                           measurement_variance)
        self.estimator_gain = estimator if isinstance(estimator, KalmanGain) else gain

    def _check_structure(self) -> None:
        """Refuse designs the controller cannot stabilise or the estimator cannot observe.

        Uncontrollable *stable* modes are allowed (the disturbance integrators are uncontrollable
        by design, and with fewer MVs than weighted outputs the velocity form (2-28) has
        uncontrollable integrators: not every output can then track without offset). The ranks
        of L_c and L_o of the velocity form are kept in :attr:`velocity_structure`.
        """
        model = self.model
        plant = structure(model.A, model.B_u, model.C)
        unstable = [m for m in plant.uncontrollable_modes if abs(m) >= 1 - 1e-9]
        if unstable:
            modes = ", ".join(f"{m:.4g}" for m in unstable)
            raise InputError(f"the plant is not stabilisable by the manipulated variables: uncontrollable modes {modes} on or outside the unit circle")
        if self.estimator_gain is not None:
            est = structure(self.dist.A, np.zeros((self.dist.states, 0)), self.dist.C_measured)
            if not est.detectable:
                modes = ", ".join(f"{m:.4g}" for m in est.unobservable_modes)
                raise InputError(f"the estimator model (plant + disturbance models) is not detectable from the measured outputs: unobservable modes {modes}")
            gain = self.estimator_gain
            if gain.filter.shape != (self.dist.states, len(self.dist.measured)):
                raise InputError(f"estimator: the KalmanGain's filter is {gain.filter.shape}, the augmented model needs "
                                 f"({self.dist.states}, {len(self.dist.measured)})")
        self.velocity_structure = structure(*velocity_form(model.A, model.B_u, model.C[np.asarray(model.measured_outputs)]))

    def _offset_free(self) -> OffsetFree:
        """The outputs tracked without offset at a settled, unconstrained steady state, and why."""
        model = self.model
        weighted = tuple(int(j) for j in np.flatnonzero(np.any(self._wy > 0, axis=0)))
        measured = set(model.measured_outputs)
        names = model.system.output_names
        listed = ", ".join(names[j] for j in weighted)
        if self.estimator_gain is None:
            return OffsetFree((), "estimator='none': the given state decides (no disturbance estimate)")
        integrators, n_measured = self.dist.integrators, len(model.measured_outputs)
        if integrators < n_measured:
            return OffsetFree((), f"the disturbance model has {integrators} integrator(s) for {n_measured} measured "
                                  "outputs: a persistent error it cannot explain leaves an offset")
        if np.any(self._wu > 0):
            return OffsetFree((), "input weights pull the MVs towards their targets: the steady state is a compromise")
        if not weighted:
            return OffsetFree((), "no output is weighted")
        if len(weighted) > model.nu:
            return OffsetFree((), f"{len(weighted)} weighted outputs ({listed}) for {model.nu} MV(s): the steady state is "
                                  "the model's weighted least-squares compromise and no output is offset-free; weight at "
                                  "most as many outputs as there are MVs")
        n = model.nx
        steady = np.block([[model.A - np.eye(n), model.B_u], [model.C[list(weighted)], np.zeros((len(weighted), model.nu))]])
        if np.linalg.matrix_rank(steady) < n + len(weighted):
            return OffsetFree((), f"the MVs cannot set the weighted outputs ({listed}) independently at steady state")
        tracked = tuple(j for j in weighted if j in measured)
        unmeasured = [names[j] for j in weighted if j not in measured]
        note = f"; {', '.join(unmeasured)} unmeasured: tracked on the model only" if unmeasured else ""
        return OffsetFree(tracked, f"{integrators} integrator(s) for {n_measured} measured output(s), the model observable, "
                                   f"{len(weighted)} weighted output(s) for {model.nu} MV(s){note}")

    def _setup_constraints(self) -> None:
        p, nu, ny = self.horizon, self.model.nu, self.model.ny
        c = self.constraints
        self._u_min = per_step(c.u_min, p, nu, "constraints.u_min", True)
        self._u_max = per_step(c.u_max, p, nu, "constraints.u_max", True)
        self._du_min = per_step(c.du_min, p, nu, "constraints.du_min", True)
        self._du_max = per_step(c.du_max, p, nu, "constraints.du_max", True)
        self._y_min = per_step(c.y_min, p, ny, "constraints.y_min", True)
        self._y_max = per_step(c.y_max, p, ny, "constraints.y_max", True)
        ecr = {}
        for name, count, scale in (("u_min", nu, self._mv_scale), ("u_max", nu, self._mv_scale), ("du_min", nu, self._mv_scale),
                                   ("du_max", nu, self._mv_scale), ("y_min", ny, self._ov_scale), ("y_max", ny, self._ov_scale)):
            value = per_step(getattr(c, f"{name}_ecr"), p, count, f"constraints.{name}_ecr")
            if np.any(value < 0):
                raise InputError(f"constraints.{name}_ecr must be >= 0")
            ecr[name] = value * scale
        self._ecr = ecr
        self._bounds = {"u_min": self._u_min, "u_max": self._u_max, "du_min": self._du_min, "du_max": self._du_max,
                        "y_min": self._y_min, "y_max": self._y_max}
        for low, high, name in ((self._u_min, self._u_max, "u"), (self._du_min, self._du_max, "du"), (self._y_min, self._y_max, "y")):
            if np.any(low > high):
                raise InputError(f"constraints: {name}_min exceeds {name}_max")
        self._soft = any(bool(np.any(ecr[k][np.isfinite(self._bounds[k])] > 0)) for k in ecr)

    # ----------------------------------------------------------------------------- analysis
    def _unconstrained_law(self, rate_weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The unconstrained first move u(k) = K_x x(k|k) + K_u u(k-1) + (reference and preview
        terms) of the condensed QP, for the controller's weights or other rate weights (p, nu)."""
        pr = self.prediction
        p, nu = self.horizon, self.model.nu
        E = self._E
        wdu = self._wdu if rate_weights is None else rate_weights
        qy, qu, qdu = (self._wy**2).ravel(), (self._wu**2).ravel(), (wdu**2).ravel()
        SuE = pr.S_u @ E
        DE = (np.eye(p * nu) - np.eye(p * nu, k=-nu)) @ E
        H = SuE.T @ (qy[:, None] * SuE) + DE.T @ (qdu[:, None] * DE) + E.T @ (qu[:, None] * E)
        F_x = (SuE.T * qy) @ pr.S_x
        F_up = -(DE.T * qdu)[:, :nu]
        solved = linalg.solve(0.5 * (H + H.T), np.hstack([F_x, F_up]), assume_a="pos")
        return -solved[:nu, : F_x.shape[1]], -solved[:nu, F_x.shape[1]:]

    def loop_matrix(self, plant: StateSpace | None = None, mv_gain: float = 1.0,
                    law: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """State matrix of the unconstrained closed loop with ``plant`` (default: the model).

        Parameters
        ----------
        plant
            A discrete model with the same sample time, inputs (MV, MD, UD) and outputs as the
            controller's model (another parameter set, say); its states are its own.
        mv_gain
            Factor on the plant's MV inputs (a gain error of the actuator).

        Returns
        -------
        numpy.ndarray
            The matrix of the loop state ``[x_plant; x(k|k-1); u(k-1)]`` (``[x_plant; u(k-1)]``
            with ``estimator='none'``, which needs the plant's own states to be the model's); the
            loop is stable while no constraint is active iff its spectral radius is below 1.
        """
        model = self.model
        plant = model.system if plant is None else StateSpace.from_any(plant)
        if not plant.is_discrete or abs(plant.dt - model.sample_time) > 1e-12 * model.sample_time:
            raise InputError(f"loop_matrix: the plant must be discrete with dt = {model.sample_time:g} s")
        if plant.inputs != model.system.inputs or plant.outputs != model.ny:
            raise InputError(f"loop_matrix: the plant needs {model.system.inputs} inputs and {model.ny} outputs like the model")
        K_x, K_u = self._unconstrained_law() if law is None else law
        nu, n_p = model.nu, plant.states
        B = plant.B[:, list(model.manipulated)] * float(mv_gain)
        if self.estimator_gain is None:
            if n_p != model.nx:
                raise InputError("loop_matrix: with estimator='none' the plant must have the model's states")
            top = np.hstack([plant.A + B @ K_x, B @ K_u])
            return np.vstack([top, np.hstack([K_x, K_u])])
        d = self.dist
        M = self.estimator_gain.filter
        C_p = plant.C[list(model.measured_outputs)]
        # x(k|k) = (I - M C) x(k|k-1) + M C_p x_p (the loop has no reference or disturbance input)
        filtered_p, filtered_e = M @ C_p, np.eye(d.states) - M @ self._C_measured
        u_p, u_e = K_x @ filtered_p, K_x @ filtered_e
        return np.block([
            [plant.A + B @ u_p, B @ u_e, B @ K_u],
            [d.A @ filtered_p + d.B_mv @ u_p, d.A @ filtered_e + d.B_mv @ u_e, d.B_mv @ K_u],
            [u_p, u_e, K_u],
        ])

    def _gain_margin_met(self, law: tuple[np.ndarray, np.ndarray], margin: float) -> bool:
        gains = np.geomspace(1.0 / margin, margin, 25)
        return all(np.max(np.abs(np.linalg.eigvals(self.loop_matrix(mv_gain=g, law=law)))) < 1.0 - 1e-9 for g in gains)

    def _choose_rate_weight(self) -> None:
        """``Weights.input_rates="auto"``: the toolbox's 0.1 (scaled), doubled until the loop
        has the gain margin :data:`GAIN_MARGIN`, then bisected (log scale) to within 10 %."""
        p, nu = self.horizon, self.model.nu

        def rates(value: float) -> np.ndarray:
            return np.full((p, nu), value) / self._mv_scale

        def met(value: float) -> bool:
            return self._gain_margin_met(self._unconstrained_law(rates(value)), GAIN_MARGIN)

        low = DEFAULT_RATE_WEIGHT
        if met(low):
            chosen = low
        else:
            high = 2.0 * low
            while not met(high):
                high *= 2.0
                if high > DEFAULT_RATE_WEIGHT * 2.0**20:
                    self._wdu = rates(DEFAULT_RATE_WEIGHT)
                    self.tuning = Tuning(self._wdu[0] * self._mv_scale,
                                         f"'auto': no rate weight up to {high / 2:g} reaches the gain margin {GAIN_MARGIN:g}; "
                                         f"the toolbox's {DEFAULT_RATE_WEIGHT:g} (scaled) is kept")
                    return
            while high / low > 1.1:
                middle = math.sqrt(low * high)
                if met(middle):
                    high = middle
                else:
                    low = middle
            chosen = high
        self._wdu = rates(chosen)
        self.tuning = Tuning(self._wdu[0] * self._mv_scale,
                             f"'auto': the smallest rate weight from {DEFAULT_RATE_WEIGHT:g} (scaled) up with which the nominal "
                             f"unconstrained loop stays stable for MV gains from 1/{GAIN_MARGIN:g} to {GAIN_MARGIN:g}",
                             GAIN_MARGIN)

    # ----------------------------------------------------------------------------- condensed QP
    def _build_problem(self, prediction: Prediction) -> None:
        """Hessian, linear-term maps, constraint rows and the DMC gain for a prediction."""
        p, nu, ny = self.horizon, self.model.nu, self.model.ny
        E, nz = self._E, self._nz  # the blocking expansion, built in __init__
        qy = (self._wy**2).ravel()
        qu = (self._wu**2).ravel()
        qdu = (self._wdu**2).ravel()
        difference = np.eye(p * nu) - np.eye(p * nu, k=-nu)  # du = D u - e u_prev
        SuE = prediction.S_u @ E
        DE = difference @ E
        H = SuE.T @ (qy[:, None] * SuE) + DE.T @ (qdu[:, None] * DE) + E.T @ (qu[:, None] * E)
        H = 0.5 * (H + H.T)
        eigenvalues = np.linalg.eigvalsh(H)
        if eigenvalues[0] <= 1e-12 * max(eigenvalues[-1], 1e-300):
            raise InputError(
                "the MPC Hessian is not positive definite: give the MVs a rate or input weight > 0, "
                "or weight outputs that every move affects"
            )
        G_y = SuE.T * qy  # E' S_u' Q_y
        self._G_y = G_y
        self._F_x = G_y @ prediction.S_x
        self._F_v = G_y @ prediction.S_v
        first = np.zeros((p * nu, nu))
        first[:nu] = np.eye(nu)
        self._F_up = -(DE.T * qdu) @ first
        self._G_t = E.T * qu
        self._G_y_constant = G_y @ np.kron(np.ones((p, 1)), np.eye(ny))
        self._G_t_constant = self._G_t @ np.kron(np.ones((p, 1)), np.eye(nu))
        self._H_inverse = np.linalg.inv(H)
        self._rows_from(prediction, SuE, DE)
        # QP: 1/2 z' (2H) z + (2f)' z, with the slack appended when a constraint is soft
        n = nz + (1 if self._soft else 0)
        H_qp = np.zeros((n, n))
        H_qp[:nz, :nz] = 2.0 * H
        if self._soft:
            H_qp[nz, nz] = 2.0 * self.weights.ecr
        self._n_qp = n
        self.solver.setup(H_qp, self._A_rows, self._z_lower, self._z_upper)
        # the least-violation LP for hard bounds that cannot all hold (its data built now, used
        # rarely): minimise e with every hard rate and output row relaxed by e times its scale
        self._relaxation: tuple[np.ndarray, np.ndarray, list[tuple[float | None, float | None]]] | None = None
        if np.any(self._row_relax > 0):
            objective = np.zeros(n + 1)
            objective[n] = 1.0
            bounds = [(None if not np.isfinite(lo) else float(lo), None if not np.isfinite(hi) else float(hi))
                      for lo, hi in zip(self._z_lower, self._z_upper)] + [(0.0, None)]
            self._relaxation = (objective, np.hstack([self._A_rows, -self._row_relax[:, None]]), bounds)

    def _rows_from(self, prediction: Prediction, SuE: np.ndarray, DE: np.ndarray) -> None:
        """Constraint rows ``A z <= c + T_free (free response) + T_up u_prev``; u bounds as bounds."""
        p, nu, ny = self.horizon, self.model.nu, self.model.ny
        nz = self._nz
        rows: list[np.ndarray] = []
        constants: list[float] = []
        free_index: list[int] = []  # index into the constrained-output free response, or -1
        free_sign: list[float] = []
        up_index: list[int] = []
        labels: list[tuple[str, int, int]] = []
        relax: list[float] = []  # scale of a hard rate or output row's relaxation, 0 for soft rows
        soft = self._soft
        width = nz + (1 if soft else 0)
        lower = np.full(width, -np.inf)
        upper = np.full(width, np.inf)
        if soft:
            lower[nz] = 0.0
        block_of_step = np.searchsorted(self._starts, np.arange(p), side="right") - 1
        # input bounds: hard -> simple bounds on the block values (tightest over the block); soft -> rows
        for i in range(p):
            for j in range(nu):
                column = block_of_step[i] * nu + j
                for bound, side in ((self._u_max, 1.0), (self._u_min, -1.0)):
                    value = bound[i, j]
                    if not np.isfinite(value):
                        continue
                    ecr = self._ecr["u_max" if side > 0 else "u_min"][i, j]
                    if ecr == 0:
                        if side > 0:
                            upper[column] = min(upper[column], value)
                        else:
                            lower[column] = max(lower[column], value)
                        continue
                    row = np.zeros(width)
                    row[column] = side
                    row[nz] = -ecr
                    rows.append(row)
                    constants.append(side * value)
                    free_index.append(-1)
                    free_sign.append(0.0)
                    up_index.append(-1)
                    labels.append(("u_max" if side > 0 else "u_min", i, j))
                    relax.append(0.0)
        # rate bounds, at the steps where a move can happen (block starts)
        for i in self._starts:
            for j in range(nu):
                for bound, side in ((self._du_max, 1.0), (self._du_min, -1.0)):
                    value = bound[i, j]
                    if not np.isfinite(value):
                        continue
                    ecr = self._ecr["du_max" if side > 0 else "du_min"][i, j]
                    row = np.zeros(width)
                    row[:nz] = side * DE[i * nu + j]
                    if ecr > 0:
                        row[nz] = -ecr
                    rows.append(row)
                    constants.append(side * value)
                    free_index.append(-1)
                    free_sign.append(0.0)
                    up_index.append(j if i == 0 else -1)
                    labels.append(("du_max" if side > 0 else "du_min", int(i), j))
                    relax.append(0.0 if ecr > 0 else float(self._mv_scale[j]))
        # output bounds on y(k+i+1)
        constrained: list[int] = []
        for i in range(p):
            for j in range(ny):
                for bound, side in ((self._y_max, 1.0), (self._y_min, -1.0)):
                    value = bound[i, j]
                    if not np.isfinite(value):
                        continue
                    flat = i * ny + j
                    if flat not in constrained:
                        constrained.append(flat)
                    ecr = self._ecr["y_max" if side > 0 else "y_min"][i, j]
                    row = np.zeros(width)
                    row[:nz] = side * SuE[flat]
                    if ecr > 0:
                        row[nz] = -ecr
                    rows.append(row)
                    constants.append(side * value)
                    free_index.append(constrained.index(flat))
                    free_sign.append(-side)
                    up_index.append(-1)
                    labels.append(("y_max" if side > 0 else "y_min", i, j))
                    relax.append(0.0 if ecr > 0 else float(self._ov_scale[j]))
        self._A_rows = np.array(rows) if rows else np.zeros((0, width))
        self._row_constant = np.array(constants)
        self._row_free_index = np.array(free_index, dtype=int)
        self._row_free_sign = np.array(free_sign)
        self._row_up_index = np.array(up_index, dtype=int)
        self._row_labels = labels
        self._row_relax = np.array(relax)
        self._constrained_outputs = np.array(constrained, dtype=int)
        self._Sx_c = prediction.S_x[self._constrained_outputs]
        self._Sv_c = prediction.S_v[self._constrained_outputs]
        self._z_lower = lower
        self._z_upper = upper
        self._has_free_rows = bool(np.any(self._row_free_index >= 0))
        self._up_rows = np.flatnonzero(self._row_up_index >= 0)
        self._up_sides = np.array([1.0 if labels[k][0] == "du_max" else -1.0 for k in self._up_rows])
        self._free_rows = np.flatnonzero(self._row_free_index >= 0)
        # warm start: constraint k at step i takes the previous solution's constraint at step i+1
        self._shift = self._shift_map(labels, block_of_step)

    def _shift_map(self, labels: list[tuple[str, int, int]], block_of_step: np.ndarray) -> np.ndarray:
        width = self._nz + (1 if self._soft else 0)
        bounds = np.arange(width)
        nu = self.model.nu
        for b in range(len(self.blocks)):
            start = self._starts[b]
            if start + 1 < self.horizon:
                target = block_of_step[start + 1]
                bounds[b * nu:(b + 1) * nu] = np.arange(target * nu, (target + 1) * nu)
        lookup = {label: k for k, label in enumerate(labels)}
        rows = np.array([lookup.get((kind, step + 1, j), k) for k, (kind, step, j) in enumerate(labels)], dtype=int)
        return np.concatenate([bounds, width + rows]) if len(rows) else bounds

    # ----------------------------------------------------------------------------- running
    def reset(self, previous_input: Any = None, state: Any = None) -> None:
        """Start from ``previous_input`` (default 0) and ``state`` (plant or augmented states)."""
        nu = self.model.nu
        u_prev = np.zeros(nu) if previous_input is None else per_step(previous_input, 1, nu, "previous_input")[0]
        x = np.zeros(self.dist.states)
        if state is not None:
            given = self._given_state(state)
            x[: given.shape[0]] = given
        self._u_prev = u_prev
        self._x = x
        self._plan: np.ndarray | None = None  # the committed plan u(k) .. u(k+p-1)
        self._last_unconstrained = True
        # stage-wise warm starts (fixed inputs, output rows, slack held): the committed plan shifted, the last trial
        self._warm: tuple[np.ndarray, np.ndarray, bool] | None = None
        self._trial: tuple[np.ndarray, np.ndarray, bool] | None = None

    def _given_state(self, state: Any) -> np.ndarray:
        model = self.model
        try:
            given = np.asarray(state, dtype=float).ravel()
        except (TypeError, ValueError):
            raise InputError(f"state = {state!r} is invalid (allowed: {model.nx} or {self.dist.states} finite numbers)") from None
        if given.shape[0] not in (model.nx, self.dist.states):
            raise InputError(f"state: expected {model.nx} or {self.dist.states} values, got {given.shape[0]}")
        if not np.all(np.isfinite(given)):
            index = int(np.flatnonzero(~np.isfinite(given))[0])
            raise InputError(f"state: entry {index} = {given[index]!r} is invalid (allowed: finite numbers)")
        return given

    @property
    def previous_input(self) -> np.ndarray:
        return self._u_prev.copy()

    @property
    def state_prior(self) -> np.ndarray:
        """x(k|k-1): the estimator's augmented state for the coming step, before its measurement."""
        return self._x.copy()

    def _preview(self, measured_disturbance: Any) -> np.ndarray:
        nv, p = self.model.nv, self.horizon
        if nv == 0:
            return np.zeros((p + 1, 0))
        if measured_disturbance is None:
            raise InputError("this model has measured disturbances: pass measured_disturbance (value or preview)")
        return per_step(measured_disturbance, p + 1, nv, "measured_disturbance")

    def step(
        self,
        measured_outputs: Any = None,
        reference: Any = 0.0,
        measured_disturbance: Any = None,
        input_target: Any = 0.0,
        state: Any = None,
        commit: bool = True,
    ) -> tuple[np.ndarray, StepInfo]:
        """One receding-horizon step: estimate, optimise, return the move u(k) and diagnostics.

        Parameters
        ----------
        measured_outputs
            y_m(k) (ignored when ``state`` is given).
        reference
            Output references r(k+1) .. r(k+p): scalar, per output, or a trajectory (rows = steps).
        measured_disturbance
            v(k) .. v(k+p): the preview of the measured disturbances (a constant or fewer rows hold).
        input_target
            u_target over the horizon (used with input weights).
        state
            Custom state estimate x(k|k) (plant states, or the full augmented state).
        commit
            ``False`` plans without advancing the estimator or the previous input: a trial solve
            (used to iterate a preview that depends on the plan). The step that is applied must be
            committed.

        Raises
        ------
        InputError
            A value that is not a finite number (or of the wrong shape), before anything changes.
        """
        started = time.perf_counter()
        model = self.model
        p, nu = self.horizon, model.nu
        preview = self._preview(measured_disturbance)
        references = per_step(reference, p, model.ny, "reference")
        targets = per_step(input_target, p, nu, "input_target")
        # --- state estimate x(k|k)
        if state is not None:
            given = self._given_state(state)
            x = self._x.copy()
            x[: given.shape[0]] = given
        else:
            if self.estimator_gain is None:
                raise InputError("estimator='none': pass state= every step")
            y = per_step(measured_outputs, 1, len(model.measured_outputs), "measured_outputs")[0]
            innovation = y - (self._C_measured @ self._x + self._D_md_measured @ preview[0])
            x = self._x + self.estimator_gain.filter @ innovation
        stagewise: StagewiseResult | None = None
        result: QPResult | None = None
        decision, inputs, detail, violation = None, None, "", 0.0
        if self.stagewise is not None:
            stagewise = self._solve_stagewise(x, preview, references, targets, commit)
            if stagewise.success:
                status = MPCStatus.OPTIMAL if stagewise.constrained else MPCStatus.UNCONSTRAINED
                solver, iterations, slack = "stagewise", stagewise.iterations, stagewise.slack
            else:
                detail = f"stagewise: {stagewise.status}"
                iterations = stagewise.iterations
                stagewise = None
        else:
            decision, result, status, violation = self._solve_condensed(x, preview, references, targets)
            iterations = 0 if result is None else result.iterations
            if decision is not None:
                solver = "dmc" if status is MPCStatus.UNCONSTRAINED else self.solver.name
                slack = float(decision[self._nz]) if self._soft else 0.0
            else:
                detail = f"{self.solver.name}: {result.status}"
        if stagewise is None and decision is None:
            status, solver, slack = MPCStatus.FALLBACK, "fallback", 0.0
            inputs = self._fallback_plan()
            result = None
        move = stagewise.inputs[0].copy() if stagewise is not None else (
            inputs[0].copy() if inputs is not None else decision[:nu].copy())
        info = StepInfo(
            move=move, status=status, solver=solver, iterations=iterations, solve_time_s=time.perf_counter() - started,
            slack=slack, state_estimate=x, detail=detail, hard_violation=violation, _controller=self,
            _decision=decision, _inputs=inputs, _preview=preview, _reference=references, _target=targets,
            _previous_input=self._u_prev.copy(), _result=result, _stagewise=stagewise,
        )
        if commit:
            self.commit(info)
        return move, info

    def _solve_stagewise(self, x: np.ndarray, preview: np.ndarray, references: np.ndarray, targets: np.ndarray,
                         commit: bool) -> StagewiseResult:
        """Warm start: the last trial at this instant, else the committed plan shifted one step."""
        start = self._trial if self._trial is not None else self._warm
        if start is None:
            start = (np.zeros(self.horizon, dtype=np.int64), None, True)
        result = self.stagewise.solve(x, self._u_prev, preview, references, targets, *start)
        if result.success:
            self._trial = None if commit else (result.fixed, result.rows, result.slack_fixed)
        return result

    def _solve_condensed(self, x: np.ndarray, preview: np.ndarray, references: np.ndarray,
                         targets: np.ndarray) -> tuple[np.ndarray | None, QPResult | None, MPCStatus, float]:
        """The condensed QP: DMC closed form when it is feasible, else the QP solver; hard bounds
        that cannot be met are relaxed by the least amount. Returns (decision or None, the QP
        result, status, hard violation)."""
        model = self.model
        # --- linear term
        f = self._F_x @ x + self._F_up @ self._u_prev
        if model.nv:
            f += self._F_v @ preview.ravel()
        if np.all(references == references[0]):
            f -= self._G_y_constant @ references[0]
        else:
            f -= self._G_y @ references.ravel()
        if np.any(self._wu):
            f -= self._G_t_constant @ targets[0] if np.all(targets == targets[0]) else self._G_t @ targets.ravel()
        # --- constraint right-hand sides
        b = self._row_constant.copy()
        if self._has_free_rows:
            free = self._Sx_c @ x
            if model.nv:
                free += self._Sv_c @ preview.ravel()
            b[self._free_rows] += self._row_free_sign[self._free_rows] * free[self._row_free_index[self._free_rows]]
        if len(self._up_rows):
            b[self._up_rows] += self._up_sides * self._u_prev[self._row_up_index[self._up_rows]]
        # --- unconstrained (DMC) solution first
        nz = self._nz
        # the DMC check costs two matrix-vector products; after a constrained step the next one is
        # almost always constrained too, so the check is skipped then (the QP gives the same answer)
        if self.fast_path and self._last_unconstrained:
            z_free = -(self._H_inverse @ f)
            feasible = np.all(z_free <= self._z_upper[:nz] + 1e-12) and np.all(z_free >= self._z_lower[:nz] - 1e-12)
            if feasible and len(b):
                feasible = bool(np.all(self._A_rows[:, :nz] @ z_free <= b + 1e-9 * (1 + np.abs(b))))
            if feasible:
                return (np.concatenate([z_free, [0.0]]) if self._soft else z_free), None, MPCStatus.UNCONSTRAINED, 0.0
        f_qp = 2.0 * np.concatenate([f, [0.0]]) if self._soft else 2.0 * f
        result = self.solver.solve(f_qp, b, self._shift)
        if result.success and np.all(np.isfinite(result.z)):
            quiet = len(result.active_rows) == 0 and len(result.active_bounds) == 0
            return result.z, result, MPCStatus.UNCONSTRAINED if quiet else MPCStatus.OPTIMAL, 0.0
        if not result.infeasible or self._relaxation is None:
            return None, result, MPCStatus.FALLBACK, 0.0
        # --- hard bounds that cannot all hold: the least violation (an LP, HiGHS), then the best
        # move among those that violate them no more (the QP with the hard rows relaxed by it)
        objective, rows, bounds = self._relaxation
        least = optimize.linprog(objective, A_ub=rows, b_ub=b, bounds=bounds, method="highs")
        if least.status != 0:
            return None, result, MPCStatus.FALLBACK, 0.0
        allowance = float(least.x[-1]) * (1 + HARD_ALLOWANCE[0]) + HARD_ALLOWANCE[1]
        relaxed = self.solver.solve(f_qp, b + self._row_relax * allowance, self._shift)
        if not relaxed.success or not np.all(np.isfinite(relaxed.z)):
            return None, relaxed, MPCStatus.FALLBACK, 0.0
        hard = self._row_relax > 0
        excess = (self._A_rows[hard] @ relaxed.z - b[hard]) / self._row_relax[hard]
        return relaxed.z, relaxed, MPCStatus.RELAXED, max(float(np.max(excess)), 0.0)

    def commit(self, info: StepInfo) -> None:
        """Apply a (trial) step: advance the estimator to x(k+1|k) with its move and preview.

        ``step(..., commit=True)`` does this itself; call it after trial solves
        (``commit=False``) to apply the one that was chosen without solving again.
        """
        move = info.move
        preview = info._preview
        self._x = self.dist.A @ info.state_estimate + self.dist.B_mv @ move + (
            self.dist.B_md @ preview[0] if self.model.nv else 0.0
        )
        self._u_prev = move.copy()
        self._plan = info.predicted_inputs.copy()
        self._trial = None
        solved = info._stagewise
        # the plan one step on: its last input and rows at the end of the horizon carry on
        self._warm = None if solved is None else (
            np.concatenate([solved.fixed[1:], solved.fixed[-1:]]), self.stagewise.shifted_rows(solved.rows),
            solved.slack_fixed,
        )
        self._last_unconstrained = info.status in (MPCStatus.UNCONSTRAINED, MPCStatus.FALLBACK)

    def _fallback_plan(self) -> np.ndarray:
        """The previous plan shifted one step (the last input held), or the previous input held,
        within the hard MV bounds of each step and the hard rate bounds of the first."""
        p, nu = self.horizon, self.model.nu
        if self._plan is None:
            plan = np.tile(self._u_prev, (p, 1))
        else:
            plan = np.vstack([self._plan[1:], self._plan[-1:]])
        def hard(name: str, unbounded: float) -> np.ndarray:
            return np.where(self._ecr[name] > 0, unbounded, self._bounds[name])

        u_min, u_max = hard("u_min", -np.inf), hard("u_max", np.inf)
        plan = np.clip(plan, u_min, u_max)
        low = np.maximum(u_min[0], self._u_prev + hard("du_min", -np.inf)[0])
        high = np.minimum(u_max[0], self._u_prev + hard("du_max", np.inf)[0])
        plan[0] = np.clip(plan[0], np.minimum(low, high), np.maximum(low, high))  # the MV bounds win a conflict
        return plan

    def _simulate(self, x: np.ndarray, inputs: np.ndarray, preview: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted states x(k) .. x(k+p) and outputs y(k+1) .. y(k+p) of a plan."""
        p = self.horizon
        if self._prediction_cache is not None:
            pr = self._prediction_cache
            states = pr.state_x @ x + pr.state_u @ inputs.ravel() + pr.state_v @ preview.ravel()
            outputs = pr.S_x @ x + pr.S_u @ inputs.ravel() + pr.S_v @ preview.ravel()
            return states.reshape(p + 1, -1), outputs.reshape(p, -1)
        A, B_u, B_v, C, D_v = self._models
        states = np.empty((p + 1, x.shape[0]))
        outputs = np.empty((p, C[0].shape[0]))
        states[0] = x
        for i in range(p):
            states[i + 1] = A[i] @ states[i] + B_u[i] @ inputs[i] + B_v[i] @ preview[i]
            outputs[i] = C[i] @ states[i + 1] + D_v[i] @ preview[i + 1]
        return states, outputs

    # ----------------------------------------------------------------------------- LTV
    def set_prediction_models(
        self,
        A: Sequence[np.ndarray],
        B_u: Sequence[np.ndarray],
        B_v: Sequence[np.ndarray],
        C: Sequence[np.ndarray] | None = None,
        D_v: Sequence[np.ndarray] | None = None,
    ) -> None:
        """Use time-varying plant matrices over the coming horizon (LTV MPC).

        ``A, B_u, B_v`` for steps 0..p-1 and ``C, D_v`` for steps 1..p, on the plant states; the
        disturbance-model states keep their dynamics. The QP is rebuilt (the estimator keeps the
        nominal model).
        """
        p = self.horizon
        if len(A) != p or len(B_u) != p or len(B_v) != p:
            raise InputError(f"LTV models: need {p} matrices each for A, B_u, B_v")
        d = self.dist
        n = d.plant_states
        C = C if C is not None else [self.model.C] * p
        D_v = D_v if D_v is not None else [self.model.D_v] * p
        for name, matrices in (("A", A), ("B_u", B_u), ("B_v", B_v), ("C", C), ("D_v", D_v)):
            if not all(np.all(np.isfinite(np.asarray(matrix, dtype=float))) for matrix in matrices):
                raise InputError(f"LTV models: {name} has non-finite entries (allowed: finite numbers)")
        As, Bus, Bvs, Cs = [], [], [], []
        for i in range(p):
            Ai = d.A.copy()
            Ai[:n, :n] = A[i]
            As.append(Ai)
            Bu = d.B_mv.copy()
            Bu[:n] = B_u[i]
            Bus.append(Bu)
            Bv = d.B_md.copy()
            Bv[:n] = B_v[i]
            Bvs.append(Bv)
            Ci = d.C.copy()
            Ci[:, :n] = C[i]
            Cs.append(Ci)
        self._set_models(As, Bus, Bvs, Cs, list(D_v))
        self._warm = self._trial = None
