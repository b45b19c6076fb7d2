"""The controller's QP in stage-wise (banded) form, solved by a structured dual active set.

The condensed QP of :mod:`offroad_mpc.control.mpc.controller` has p dense variables per input; its
factorisation and every active-set update cost O(p^2) or more. Kept in stage-wise form the same
problem factorises by a Riccati recursion in O(p) (see :mod:`offroad_mpc.control.mpc._active_set_kernel`).
Stage k carries the state x_k (the plant states the input can move, and u_{k-1} when the rate is
weighted) and the input u_k. States that no input can move (the disturbance integrators of the
estimator) are not variables: their trajectory over the horizon is known from the estimate and
enters as an offset. The toolbox's single slack is one more state, constant along the horizon, so
that every soft output row is a constraint of its own stage and any number of them can be active
at O(p) cost per working set (no cap on the active rows; the controller never has to fall back to
another method).

Supported structure (otherwise the controller keeps the condensed QP): one manipulated
variable, no move blocking (control horizon = prediction horizon), hard input bounds, no rate
bounds, soft output bounds (ECR > 0).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from numba import njit

from offroad_mpc.control.mpc import _active_set_kernel as kernel

STATUS = {kernel.SOLVED: "optimal", kernel.ITERATION_LIMIT: "iteration limit",
          kernel.NUMERICAL_FAILURE: "numerical failure"}


@dataclass
class StagewiseResult:
    """Solution of one stage-wise QP."""

    inputs: np.ndarray  # (p, 1)
    states: np.ndarray  # (p + 1, n_augmented): the estimator's augmented states
    outputs: np.ndarray  # (p, ny): y(k+1) .. y(k+p)
    slack: float
    status: str
    success: bool
    iterations: int
    solve_time_s: float
    fixed: np.ndarray  # +1 / -1 / 0 per stage: input at its upper / lower bound, free
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # output rows held
    slack_fixed: bool = True  # the slack held at 0 in the working set
    labels: list[tuple[str, int, int]] = field(default_factory=list, repr=False)  # of every output row

    @property
    def constrained(self) -> bool:
        """Whether any bound is active (else the solution is the unconstrained one)."""
        return len(self.rows) > 0 or bool(self.fixed.any())

    @property
    def active(self) -> list[tuple[str, int, int]]:
        """Active constraints as ``(kind, step, signal)``: ``u_bound``, ``y_min``, ``y_max``."""
        return [("u_bound", int(i), 0) for i in np.flatnonzero(self.fixed)] + [self.labels[int(l)] for l in self.rows]


def unsupported_reason(nu: int, blocks: Sequence[int], bounds: dict[str, np.ndarray], ecr: dict[str, np.ndarray]) -> str | None:
    """Why a design cannot use the stage-wise solver, or None."""
    if nu != 1:
        return "more than one manipulated variable"
    if any(b != 1 for b in blocks):
        return "move blocking"
    if np.any(np.isfinite(bounds["du_min"])) or np.any(np.isfinite(bounds["du_max"])):
        return "rate bounds"
    for name in ("u_min", "u_max"):
        if np.any(ecr[name][np.isfinite(bounds[name])] > 0):
            return "soft input bounds"
    for name in ("y_min", "y_max"):
        if np.any(ecr[name][np.isfinite(bounds[name])] <= 0):
            return "hard output bounds"
    return None


def autonomous_states(A: Sequence[np.ndarray], B: Sequence[np.ndarray]) -> np.ndarray:
    """Indices of states that no input reaches at any stage (their trajectory is input-free)."""
    reach = (np.abs(np.asarray(A, dtype=float)) > 0).any(axis=0)
    driven = (np.abs(np.asarray(B, dtype=float)) > 0).any(axis=(0, 2))
    changed = True
    while changed:  # a state is driven if an input or a driven state enters it
        grown = driven | np.any(reach[:, driven], axis=1)
        changed = bool(np.any(grown != driven))
        driven = grown
    return np.flatnonzero(~driven)


@njit(cache=True, inline="always")
def _two_products(M, m, a, ka, N, n, b, kb, row):
    """Row ``row`` of M[m] a[ka] + N[n] b[kb] (small matrices, inside the per-stage loops; indexed
    in place: a slice per stage would cost more than the products)."""
    value = 0.0
    for j in range(a.shape[1]):
        value += M[m, row, j] * a[ka, j]
    for j in range(b.shape[1]):
        value += N[n, row, j] * b[kb, j]
    return value


@njit(cache=True)
def _problem(x_full, autonomous, driven, u_prev, has_uprev, preview, references, targets, q_u, rows_start, A_xd, A_dd,
             B_vx, B_vd, C_d, D_v, C_x, q_y, row_stage, row_output, row_side, row_constant, c, offsets, d_traj, q, h, r,
             x0, in_rows):
    """The step's data: disturbance-state trajectory, dynamics offsets c_k, output offsets of
    y(k+1)..y(k+p), the linear state and input terms q and r, the row constants h, the start
    x0 (driven states, previous input) and the guessed rows as a mask ``in_rows``."""
    p = c.shape[0]
    for i in range(autonomous.shape[0]):
        d_traj[0, i] = x_full[autonomous[i]]
    x0[:] = 0.0
    for i in range(driven.shape[0]):
        x0[i] = x_full[driven[i]]
    if has_uprev:
        x0[driven.shape[0]] = u_prev[0]
    for k in range(p):
        r[k] = -2.0 * q_u[k] * targets[k, 0]
    in_rows[:] = False
    for l in rows_start:
        in_rows[l] = True
    c[:] = 0.0
    for k in range(p):
        for i in range(d_traj.shape[1]):
            d_traj[k + 1, i] = _two_products(A_dd, k, d_traj, k, B_vd, k, preview, k, i)
        for i in range(A_xd.shape[1]):
            c[k, i] = _two_products(A_xd, k, d_traj, k, B_vx, k, preview, k, i)
        for i in range(offsets.shape[1]):
            offsets[k, i] = _two_products(C_d, k, d_traj, k + 1, D_v, k, preview, k + 1, i)
    # half form: q_{k+1} = 2 C_x' W_y (offset - reference), h = side * offset + constant
    q[:] = 0.0
    for k in range(p):
        for i in range(C_x.shape[2]):
            acc = 0.0
            for j in range(C_x.shape[1]):
                acc += C_x[k, j, i] * (q_y[k, j] * (offsets[k, j] - references[k, j]))
            q[k + 1, i] = 2.0 * acc
    for l in range(row_stage.shape[0]):
        h[l] = row_side[l] * offsets[row_stage[l] - 1, row_output[l]] + row_constant[l]


@njit(cache=True)
def _shifted_rows(rows, row_shift, row_stage, horizon):
    """The rows ``row_shift`` of ``rows`` and those of the last stage, sorted, each once."""
    keep = np.zeros(row_shift.shape[0], dtype=np.bool_)
    for l in rows:
        if row_shift[l] >= 0:
            keep[row_shift[l]] = True
        if row_stage[l] == horizon:
            keep[l] = True
    return np.flatnonzero(keep)


@njit(cache=True)
def _trajectories(C_x, x, offsets, d_traj, driven, autonomous, out, states):
    """y(k+1)..y(k+p) of the driven-state trajectory x (stages 0..p) into ``out``, and the
    augmented states (driven from x, autonomous from ``d_traj``) into ``states``."""
    for k in range(out.shape[0]):
        for j in range(out.shape[1]):
            acc = 0.0
            for i in range(C_x.shape[2]):
                acc += C_x[k, j, i] * x[k + 1, i]
            out[k, j] = acc + offsets[k, j]
    for k in range(states.shape[0]):
        for i in range(driven.shape[0]):
            states[k, driven[i]] = x[k, i]
        for i in range(autonomous.shape[0]):
            states[k, autonomous[i]] = d_traj[k, i]


class StagewiseQP:
    """Build once per prediction model; :meth:`solve` once per step.

    Parameters
    ----------
    A, B_u, B_v
        Augmented (estimator) model matrices for the stages 0 .. p-1.
    C, D_v
        Output matrices for the stages 1 .. p (y(k+1) .. y(k+p)).
    weights
        ``(w_y (p, ny), w_u (p, 1), w_du (p, 1))``, already divided by the scale factors.
    bounds, ecr
        Per-step bounds ``{"u_min": (p, 1), ..., "y_max": (p, ny)}`` and their ECR arrays
        (see :func:`unsupported_reason` for what is allowed).
    ecr_weight
        rho_eps.
    iteration_limit
        Safety limit on the dual active-set steps (the method terminates finitely; see
        :mod:`offroad_mpc.control.mpc._active_set_kernel`). Default ``10 (p + rows)``: from the
        guessing rounds' working set the method needs a few steps; from a cold start on a
        degenerate problem (60 stages, rows behind saturated inputs) it took 487.
    guess_rounds
        Primal-dual rounds on the warm-start guess before the exact method.

    Attributes
    ----------
    keep_factorisation
        Keep the Riccati factorisation of the last working set and redo only the stages below
        its last change (default); ``False`` factorises every solve afresh (same results).
    """

    def __init__(self, A, B_u, B_v, C, D_v, weights, bounds: dict[str, np.ndarray], ecr: dict[str, np.ndarray],
                 ecr_weight: float, iteration_limit: int | None = None, dual_tolerance: float = 1e-10,
                 guess_rounds: int = 20) -> None:
        p = len(A)
        nv, ny = B_v[0].shape[1], C[0].shape[0]
        self.horizon, self.ny, self.nv = p, ny, nv
        rows = int(np.isfinite(np.stack([bounds["y_min"], bounds["y_max"]])).sum())
        self.iteration_limit = int(iteration_limit or 10 * (p + rows))
        self.dual_tolerance = float(dual_tolerance)
        self.guess_rounds = int(guess_rounds)
        self.keep_factorisation = True
        autonomous = autonomous_states(A, B_u)
        driven = np.setdiff1d(np.arange(A[0].shape[0]), autonomous)
        self.autonomous, self.driven, self.augmented_states = autonomous, driven, A[0].shape[0]
        nx = len(driven)
        w_y, w_u, w_du = (np.asarray(w, dtype=float) for w in weights)
        self.has_uprev = bool(np.any(w_du > 0))
        n = nx + (1 if self.has_uprev else 0)
        self.n, self.nx = n, nx

        def stack(mats: Sequence[np.ndarray], rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
            """Per-stage sub-matrices (p, len(rows), len(cols))."""
            every = np.asarray(mats, dtype=float)
            return np.ascontiguousarray(every[:, rows[:, None], cols[None, :]]).reshape(len(mats), len(rows), len(cols))

        all_v = np.arange(nv)
        self._A_xd = stack(A, driven, autonomous)
        self._A_dd = stack(A, autonomous, autonomous)
        self._B_vx = stack(B_v, driven, all_v)
        self._B_vd = stack(B_v, autonomous, all_v)
        outputs = np.arange(ny)
        self._C_x = stack(C, outputs, driven)  # stage k + 1 at index k
        self._C_d = stack(C, outputs, autonomous)
        self._D_v = np.array(D_v, dtype=float).reshape(p, ny, nv)
        self._build_rows(bounds, ecr)
        # the slack is the last state when there are soft rows: constant, weighted at stage 0
        self.has_slack = len(self._row_stage) > 0
        N = n + (1 if self.has_slack else 0)
        self.N = N
        self._A = np.zeros((p, N, N))
        self._A[:, :nx, :nx] = stack(A, driven, driven)
        self._B = np.zeros((p, N))
        self._B[:, :nx] = np.array([b[driven, 0] for b in B_u])
        if self.has_uprev:
            self._B[:, nx] = 1.0
        # half form: J = 1/2 z' H z + ..., so the squared weights appear doubled
        self._q_y = w_y**2
        self._q_u = w_u[:, 0] ** 2
        q_du = w_du[:, 0] ** 2
        Q = np.zeros((p + 1, N, N))
        Q[1:, :nx, :nx] = 2.0 * np.einsum("kji,kj,kjl->kil", self._C_x, self._q_y, self._C_x)
        self._R = 2.0 * (self._q_u + q_du)
        self._S = np.zeros((p, N))
        if self.has_uprev:
            self._S[:, nx] = -2.0 * q_du
            Q[:p, nx, nx] += 2.0 * q_du
        if self.has_slack:
            self._A[:, N - 1, N - 1] = 1.0
            Q[0, N - 1, N - 1] = 2.0 * float(ecr_weight)
        self._Q = Q
        self._lo = np.ascontiguousarray(bounds["u_min"][:, 0], dtype=float)
        self._hi = np.ascontiguousarray(bounds["u_max"][:, 0], dtype=float)
        coefficients = np.zeros((len(self._row_stage), N))
        coefficients[:, :nx] = self._row_coef_x
        if self.has_slack:
            coefficients[:, N - 1] = self._row_ecr
        self._row_coef = coefficients
        # the factorisation of the last solve's working set, reused by the next
        self._factorisation = kernel.factorisation(p, N, len(self._row_stage))
        self._work = kernel.scratch(p, N, len(self._row_stage))
        rows = len(self._row_stage)
        self._data = (np.zeros((p, N)), np.empty((p, ny)), np.empty((p + 1, len(autonomous))), np.zeros((p + 1, N)),
                      np.empty(rows), np.empty(p), np.zeros(N), np.zeros(rows, dtype=np.bool_))
        self._no_rows = np.zeros(0, dtype=np.int64)
        every_free = np.zeros(p, dtype=np.int64)
        no_rows = np.zeros(len(self._row_stage), dtype=np.bool_)
        self.convex = kernel.factorise(self._A, self._B, self._Q, self._S, self._R, self._row_stage, self._row_first,
                                        self._row_coef, every_free, no_rows, False, self.has_slack,
                                        self._factorisation) == -1
        if not self.convex:
            self._factorisation[13][:] = kernel.INVALID

    def _build_rows(self, bounds: dict[str, np.ndarray], ecr: dict[str, np.ndarray]) -> None:
        """Soft output rows g = a' x_{k+1} + h + e eps >= 0, with h = side * offset + constant."""
        p, ny, nx = self.horizon, self.ny, len(self.driven)
        names, signs = ("y_min", "y_max"), np.array([1.0, -1.0])
        values = np.stack([bounds["y_min"], bounds["y_max"]], axis=2)  # (p, ny, 2): rows in (k, j, bound) order
        finite = np.isfinite(values)
        k, j, which = np.nonzero(finite)
        sign = signs[which]
        self._row_stage = (k + 1).astype(np.int64)
        self._row_first = np.searchsorted(self._row_stage, np.arange(p + 2)).astype(np.int64)
        self._row_coef_x = sign[:, None] * self._C_x[k, j]
        self._row_constant = -sign * values[finite]
        self._row_output = j.astype(np.int64)
        self._row_side = sign
        self._row_ecr = np.stack([ecr["y_min"], ecr["y_max"]], axis=2)[finite].astype(float)
        self._labels = [(names[b], step, signal) for step, signal, b in zip(k.tolist(), j.tolist(), which.tolist())]
        # a warm start one step later: the row of (bound, step k, output j) becomes that of step k - 1
        index = np.full(values.shape, -1, dtype=np.int64)
        index[finite] = np.arange(len(k))
        self._row_shift = np.where(k >= 1, index[np.maximum(k - 1, 0), j, which], -1).astype(np.int64)

    @property
    def rows(self) -> int:
        """Number of soft output rows over the horizon."""
        return len(self._row_stage)

    def shifted_rows(self, rows: np.ndarray) -> np.ndarray:
        """Output rows of a solution, one step later: the rows of its first step leave, and a
        row of its last step also stays there (an arc of the bound that reaches the end of the
        horizon most likely goes on)."""
        return _shifted_rows(np.asarray(rows, dtype=np.int64), self._row_shift, self._row_stage, self.horizon)

    def solve(self, x_full: np.ndarray, u_prev: np.ndarray, preview: np.ndarray, references: np.ndarray,
              targets: np.ndarray, fixed_start: np.ndarray, rows_start: np.ndarray | None = None,
              slack_fixed_start: bool = True) -> StagewiseResult:
        """Solve for the augmented estimate ``x_full``, previous input, preview v(k)..v(k+p),
        references r(k+1)..r(k+p) and input targets, from the working set guessed by
        ``fixed_start`` (+1 / -1 / 0: inputs at their upper / lower bound, free), the output
        rows ``rows_start`` (indices, e.g. :meth:`shifted_rows` of the last solution) and
        whether the slack is held at 0."""
        started = time.perf_counter()
        p, ny = self.horizon, self.ny
        c, offsets, d_traj, q, h, r, x0, in_rows = self._data  # the step's data: overwritten every solve
        _problem(np.ascontiguousarray(x_full, dtype=float), self.autonomous, self.driven,
                 np.ascontiguousarray(u_prev, dtype=float), self.has_uprev,
                 np.ascontiguousarray(preview, dtype=float).reshape(p + 1, self.nv),
                 np.ascontiguousarray(references, dtype=float), np.ascontiguousarray(targets, dtype=float), self._q_u,
                 self._no_rows if rows_start is None else np.asarray(rows_start, dtype=np.int64), self._A_xd,
                 self._A_dd, self._B_vx, self._B_vd, self._C_d, self._D_v, self._C_x, self._q_y, self._row_stage,
                 self._row_output, self._row_side, self._row_constant, c, offsets, d_traj, q, h, r, x0, in_rows)
        if not self.keep_factorisation:
            self._factorisation[13][:] = kernel.INVALID
        u, z, slack, fixed, in_w, slack_fixed, code, iterations = kernel.solve(
            self._A, self._B, c, self._Q, self._S, self._R, q, r, self._lo, self._hi, self._row_stage, self._row_first,
            self._row_coef, h, self.has_slack, x0, self._factorisation, self._work, np.asarray(fixed_start, dtype=np.int64),
            in_rows, bool(slack_fixed_start or not self.has_slack), self.iteration_limit, self.dual_tolerance,
            self.guess_rounds,
        )
        success = code == kernel.SOLVED and math.isfinite(u.sum())
        states = np.empty((p + 1, self.augmented_states))
        outputs = np.empty((p, ny))
        _trajectories(self._C_x, z, offsets, d_traj, self.driven, self.autonomous, outputs, states)
        return StagewiseResult(
            inputs=u[:, None], states=states, outputs=outputs, slack=float(slack), status=STATUS[int(code)],
            success=success, iterations=int(iterations), solve_time_s=time.perf_counter() - started, fixed=fixed,
            rows=np.flatnonzero(in_w), slack_fixed=bool(slack_fixed), labels=self._labels,
        )
