"""Dual active-set QP on the stage-wise (banded) MPC problem, one input per stage (numba).

Problem, for stages t = 0 .. p-1 with state z_t (N) and input u_t (scalar)::

    minimise   sum_t [ 1/2 z_t' Q_t z_t + q_t' z_t + 1/2 R_t u_t^2 + r_t u_t + u_t S_t' z_t ]
               + 1/2 z_p' Q_p z_p + q_p' z_p
    subject to z_{t+1} = A_t z_t + B_t u_t + c_t,   z_0 = (x_0, eps) with x_0 given,
               lo_t <= u_t <= hi_t,
               g_l = a_l' z_{j_l} + h_l >= 0   (output rows, stage j_l >= 1),   eps >= 0.

The soft-constraint slack eps is the last state component when the problem has output rows:
it is constant along the horizon (its row of A_t is the unit vector, of B_t and c_t zero), its
value is chosen at stage 0, and its weight rho sits in Q_0. So every constraint is stage-wise:
an input bound at stage t, an output row on z_j, the slack bound at stage 0.

**Equality-constrained problem of a working set** (inputs fixed at a bound, output rows held at
g = 0, eps fixed at 0 or free): one backward Riccati recursion that carries the rows it has not
yet satisfied as constraints on the state (Laine & Tomlin, "Efficient computation of feedback
control for equality-constrained LQR", ICRA 2019). At stage t the pending rows G z_{t+1} + g = 0
become G A z_t + G B u_t + (G c + g) = 0: a free input with G B != 0 is determined by one of them
(the pivot; u_t = K' z_t + k), the others are reduced so that they no longer involve u_t, and all
that remain are passed on as constraints on z_t, together with the rows of stage t. At stage 0 the
slack is determined by the last pending row, or minimises the value function. The number of rows
costs nothing beyond the pending set (at most N rows, more are linearly dependent): O(p N^3) for
any number of active rows. The multipliers come from one backward pass for the costates and
one forward pass that undoes the row reductions (:func:`_multipliers`).

**Method**: a few primal-dual active-set rounds (Hintermueller, Ito & Kunisch 2002) revise the
working set guessed from the previous solution (inputs beyond a bound are fixed, fixed inputs
and rows with a wrong-signed multiplier freed, violated rows held: all behind a free input, the
most violated one behind saturated inputs, where the rows weigh on the slack alone); when they
settle, their point satisfies every optimality condition. Otherwise the dual active-set method of
Goldfarb & Idnani (1983) finishes from the round whose point violated the fewest conditions, its
working set first reduced (every negative multiplier dropped at once, until none is left). It
adds one violated constraint at a time, dropping the constraints whose multipliers reach zero on
the way (partial steps). Termination (GI, section 4): the dual objective grows strictly with
every constraint added (by 1/2 t (-g_c) > 0, t > 0 the multiplier at which the violated
constraint c holds) and never falls in a partial step; its value at an addition is that of the
working set's equality problem, so no working set recurs at an addition, and between two
additions there are at most as many partial steps as constraints in the set. Hence it ends after
finitely many steps, degenerate ones (t = 0, ties) included: no anti-cycling rule is needed. A
constraint whose normal the working set already spans moves no primal variable and only drops
constraints (GI's pure dual step); a working set that is dependent anyway (the rounds can make
one) loses the dependent rows before it is solved.
"""

from __future__ import annotations

import numpy as np
from numba import njit

SOLVED = 0
ITERATION_LIMIT = 1
NUMERICAL_FAILURE = 2

FREE = 0
FIXED = 1
PIVOT = 2
INVALID = 2
"""Marks a snapshot that no factorisation matches (no input is fixed at 2)."""
NOT_CONVEX = -2
INDEPENDENCE = 1e-9
"""A pending row whose part outside the span of the others is below this fraction of its size
depends on them."""

# constraint kinds (GI's added constraint)
INPUT_HIGH = 1
INPUT_LOW = 2
ROW = 3
EPS = 4


@njit(cache=True)
def factorisation(p, N, m):
    """Storage of one factorisation (kept between solves of the same matrices)."""
    return (np.empty((p + 1, N, N)),  # 0 P: value Hessian of stage t
            np.empty((p, N)),  # 1 Hzu
            np.empty(p),  # 2 Huu
            np.zeros((p, N)),  # 3 K: u_t = K' z_t + k_t (free and pivot stages)
            np.zeros(p, dtype=np.int64),  # 4 kind: FREE, FIXED, PIVOT
            np.ones(p),  # 5 v of the pivot row
            np.zeros(p, dtype=np.int64),  # 6 pivot: its index in pending(t+1)
            np.zeros((p, N)),  # 7 v_i = G_i B of pending(t+1)
            np.zeros((p, N)),  # 8 alpha_i = v_i / v_pivot
            np.zeros(p + 1, dtype=np.int64),  # 9 number of pending rows of stage t
            np.zeros((p + 1, N, N)),  # 10 G: pending rows (constraints on z_t)
            np.zeros((p + 1, N), dtype=np.int64),  # 11 identity: the output row each pending row started as
            np.zeros((p + 1, N), dtype=np.int64),  # 12 origin: index in pending(t+1), -1 for a row of stage t
            np.full(p, INVALID, dtype=np.int64),  # 13 snapshot of the fixed set
            np.zeros(m, dtype=np.bool_),  # 14 snapshot of the rows
            np.full(1, -1, dtype=np.int64),  # 15 stage-0 pivot for eps (-1: none)
            np.ones((p + 1, N)),  # 16 norms of the pending rows
            np.full(1, -1, dtype=np.int64))  # 17 highest stage rebuilt since the caller last reset it (-1: none)


@njit(cache=True, inline="always")
def _accept(G, norms, t, k, vector, reference, basis, residual):
    """Whether ``vector`` is independent of the pending rows ``G[t, :k]`` (orthonormal
    ``basis[:k]``); if so it becomes row k (its norm in ``norms[t, k]``) and its normalised
    remainder joins the basis (``residual``: scratch). ``reference`` < 0: the vector's own norm."""
    N = vector.shape[0]
    size = 0.0
    for a in range(N):
        residual[a] = vector[a]
        size += vector[a] * vector[a]
    size = np.sqrt(size)
    if reference < 0.0:
        reference = size
    norm = size
    if k > 0:
        for i in range(k):
            dot = 0.0
            for a in range(N):
                dot += basis[i, a] * residual[a]
            for a in range(N):
                residual[a] -= dot * basis[i, a]
        norm = 0.0
        for a in range(N):
            norm += residual[a] * residual[a]
        norm = np.sqrt(norm)
    if not norm > INDEPENDENCE * reference or k == N:
        return False
    inverse = 1.0 / norm
    for a in range(N):
        G[t, k, a] = vector[a]
        basis[k, a] = residual[a] * inverse
    norms[t, k] = size
    return True


@njit(cache=True, inline="always")
def _times_A(G, s, i, factor, j, A, t, dyn, has_eps, out):
    """(G[s, i] - factor G[s, j]) A[t] (the slack's row and column of A are unit vectors)."""
    N = G.shape[2]
    for c in range(dyn):
        acc = 0.0
        for a in range(dyn):
            acc += (G[s, i, a] - factor * G[s, j, a]) * A[t, a, c]
        out[c] = acc
    if has_eps:
        out[N - 1] = G[s, i, N - 1] - factor * G[s, j, N - 1]


@njit(cache=True)
def factorise(A, B, Q, S, R, row_stage, row_first, row_coef, fixed, in_w, eps_free, has_eps, f):
    """Make ``f`` the factorisation of the working set (``fixed``, rows ``in_w``, ``eps_free``).

    Stage t of the recursion depends on the working set from stage t on only, so the stages
    from the highest change down are redone. Returns -1, or the index of an output row that
    depends on the rest of the working set (the caller removes it), or NOT_CONVEX.
    """
    P, Hzu, Huu, K, kind, vpiv, piv, vvec, alpha, pk, G, pid, porig, snap_fixed, snap_rows, piv0, Gn, rebuilt = f
    p, N = B.shape
    m = row_stage.shape[0]
    top = -1
    if snap_fixed[0] == INVALID:
        top = p
    else:
        for t in range(p - 1, -1, -1):
            if fixed[t] != snap_fixed[t]:
                top = t
                break
        for l in range(m - 1, -1, -1):  # rows are sorted by stage: the last change is the highest
            if in_w[l] != snap_rows[l]:
                if row_stage[l] > top:
                    top = row_stage[l]
                break
    basis = np.empty((N, N))
    vector = np.empty(N)
    residual = np.empty(N)
    PA = np.empty((N, N))
    PB = np.empty(N)
    if top > rebuilt[0]:
        rebuilt[0] = top
    if top >= 0:
        snap_fixed[0] = INVALID  # until the rebuild is complete
        if top == p:
            for a in range(N):
                for b in range(N):
                    P[p, a, b] = Q[p, a, b]
            k = 0
            for l in range(row_first[p], row_first[p + 1]):
                if in_w[l]:
                    for a in range(N):
                        vector[a] = row_coef[l, a]
                    if not _accept(G, Gn, p, k, vector, -1.0, basis, residual):
                        return l
                    pid[p, k] = l
                    porig[p, k] = -1
                    k += 1
            pk[p] = k
        # the slack's row and column of A are the unit vector and its entry of B is 0: the
        # products below skip them (dyn: the states with dynamics)
        dyn = N - 1 if has_eps else N
        for t in range(min(top, p - 1), -1, -1):
            for a in range(N):
                acc = 0.0
                for b in range(dyn):
                    acc += P[t + 1, a, b] * B[t, b]
                PB[a] = acc
                for c in range(dyn):
                    acc = 0.0
                    for b in range(dyn):
                        acc += P[t + 1, a, b] * A[t, b, c]
                    PA[a, c] = acc
                if has_eps:
                    PA[a, N - 1] = P[t + 1, a, N - 1]
            huu = R[t]
            for a in range(dyn):
                huu += B[t, a] * PB[a]
            Huu[t] = huu
            for c in range(dyn):
                acc = S[t, c]
                for a in range(dyn):
                    acc += A[t, a, c] * PB[a]
                Hzu[t, c] = acc
            if has_eps:
                Hzu[t, N - 1] = S[t, N - 1] + PB[N - 1]
            for a in range(N):  # Hzz into P[t]
                for c in range(a, N):
                    acc = Q[t, a, c]
                    if a < dyn:
                        for b in range(dyn):
                            acc += A[t, b, a] * PA[b, c]
                    else:
                        acc += PA[N - 1, c]
                    P[t, a, c] = acc
                    P[t, c, a] = acc
            k1 = pk[t + 1]
            Bnorm = 0.0
            if k1 > 0:
                for a in range(dyn):
                    Bnorm += B[t, a] * B[t, a]
                Bnorm = np.sqrt(Bnorm)
            best = -1
            best_ratio = 0.0
            for i in range(k1):
                acc = 0.0
                for a in range(dyn):
                    acc += G[t + 1, i, a] * B[t, a]
                vvec[t, i] = acc
                # the pivot: the row whose direction B moves most (|v| / |G_i|, relative to |B|)
                ratio = abs(acc) / (Gn[t + 1, i] * Bnorm + 1e-300)
                if ratio > best_ratio:
                    best_ratio = ratio
                    best = i
            if fixed[t] != 0:
                kind[t] = FIXED
            elif best >= 0 and best_ratio > INDEPENDENCE:
                kind[t] = PIVOT
                piv[t] = best
                vp = vvec[t, best]
                vpiv[t] = vp
                inverse = 1.0 / vp
                for i in range(k1):
                    alpha[t, i] = vvec[t, i] * inverse
                _times_A(G, t + 1, best, 0.0, best, A, t, dyn, has_eps, vector)
                for c in range(N):  # K = -(G_pivot A) / v_pivot
                    K[t, c] = -vector[c] * inverse
                for a in range(N):
                    for c in range(a, N):
                        value = P[t, a, c] + Hzu[t, a] * K[t, c] + K[t, a] * Hzu[t, c] + huu * K[t, a] * K[t, c]
                        P[t, a, c] = value
                        P[t, c, a] = value
            else:
                if not huu > 0.0:
                    return NOT_CONVEX
                kind[t] = FREE
                for c in range(N):
                    K[t, c] = -Hzu[t, c] / huu
                for a in range(N):
                    for c in range(a, N):
                        value = P[t, a, c] - Hzu[t, a] * Hzu[t, c] / huu
                        P[t, a, c] = value
                        P[t, c, a] = value
            # pending rows of stage t: those of stage t+1 not used by the pivot, reduced, times A
            # (a row is independent if its part outside the others' span is not mere rounding of
            # the terms it was made of: their size bounds it)
            k = 0
            carried = k1 - (1 if kind[t] == PIVOT else 0)
            size_A = 0.0
            if carried > 0:
                for a in range(N):
                    for c in range(N):
                        size_A += A[t, a, c] * A[t, a, c]
                size_A = np.sqrt(size_A)
            for i in range(k1):
                if kind[t] == PIVOT and i == piv[t]:
                    continue
                factor = alpha[t, i] if kind[t] == PIVOT else 0.0
                _times_A(G, t + 1, i, factor, piv[t] if kind[t] == PIVOT else i, A, t, dyn, has_eps, vector)
                size = (Gn[t + 1, i] + (abs(factor) * Gn[t + 1, piv[t]] if kind[t] == PIVOT else 0.0)) * size_A
                if not _accept(G, Gn, t, k, vector, size, basis, residual):
                    return pid[t + 1, i]
                pid[t, k] = pid[t + 1, i]
                porig[t, k] = i
                k += 1
            for l in range(row_first[t], row_first[t + 1]):
                if in_w[l]:
                    for a in range(N):
                        vector[a] = row_coef[l, a]
                    if not _accept(G, Gn, t, k, vector, -1.0, basis, residual):
                        return l
                    pid[t, k] = l
                    porig[t, k] = -1
                    k += 1
            pk[t] = k
        for t in range(p):
            snap_fixed[t] = fixed[t]
        for l in range(m):
            snap_rows[l] = in_w[l]
    # stage 0: x_0 is given, so a pending row there is a constraint on eps alone
    piv0[0] = -1
    k0 = pk[0]
    if k0 == 0:
        return -1
    if not (has_eps and eps_free):
        return pid[0, 0]
    best = -1
    best_ratio = 0.0
    for i in range(k0):
        ratio = abs(G[0, i, N - 1]) / (Gn[0, i] + 1e-300)
        if ratio > best_ratio:
            best_ratio = ratio
            best = i
    if not best_ratio > INDEPENDENCE:
        return pid[0, 0]
    for i in range(k0):
        if i != best:
            return pid[0, i]
    piv0[0] = best
    return -1


@njit(cache=True)
def _solve(A, B, c, q, r, row_h, ufix, x0, eps_free, has_eps, f, s, kff, pm, z, u, stale):
    """The working set's solution for the data c, q, r, h, the fixed values ``ufix`` and the
    start x0 (its eps entry is ignored); ``f`` factorises the working set. Returns eps.

    The backward pass (``s``, ``kff``, ``pm``) of stage t depends on the factorisation and the
    data from stage t on only: ``stale`` is the highest stage where either changed since these
    arrays last held this working set's pass (``p`` or more: every stage), the stages above it
    are kept as they are.
    """
    P, Hzu, Huu, K, kind, vpiv, piv, vvec, alpha, pk, G, pid, porig, snap_fixed, snap_rows, piv0, Gn, rebuilt = f
    p, N = B.shape
    w = np.empty(N)
    hz = np.empty(N)
    const = np.empty(N)
    if stale >= p:
        for a in range(N):
            s[p, a] = q[p, a]
        for i in range(pk[p]):
            pm[p, i] = row_h[pid[p, i]]
    dyn = N - 1 if has_eps else N  # the slack: no dynamics, no offset, no input (see factorise)
    for t in range(min(stale, p - 1), -1, -1):
        for a in range(N):
            acc = s[t + 1, a]
            for b in range(dyn):
                acc += P[t + 1, a, b] * c[t, b]
            w[a] = acc
        hu = r[t]
        for a in range(dyn):
            hu += B[t, a] * w[a]
        for a in range(dyn):
            acc = q[t, a]
            for b in range(dyn):
                acc += A[t, b, a] * w[b]
            hz[a] = acc
        if has_eps:
            hz[N - 1] = q[t, N - 1] + w[N - 1]
        k1 = pk[t + 1]
        for i in range(k1):
            acc = pm[t + 1, i]
            for a in range(dyn):
                acc += G[t + 1, i, a] * c[t, a]
            const[i] = acc
        if kind[t] == FIXED:
            value = ufix[t]
            kff[t] = 0.0
            for a in range(N):
                s[t, a] = hz[a] + Hzu[t, a] * value
            for i in range(k1):
                const[i] += vvec[t, i] * value
        elif kind[t] == PIVOT:
            ip = piv[t]
            value = -const[ip] / vpiv[t]
            kff[t] = value
            total = hu + Huu[t] * value
            for a in range(N):
                s[t, a] = hz[a] + Hzu[t, a] * value + K[t, a] * total
            for i in range(k1):
                if i != ip:
                    const[i] -= alpha[t, i] * const[ip]
        else:
            value = -hu / Huu[t]
            kff[t] = value
            for a in range(N):
                s[t, a] = hz[a] + Hzu[t, a] * value
        for i in range(pk[t]):
            o = porig[t, i]
            pm[t, i] = const[o] if o >= 0 else row_h[pid[t, i]]
    eps = 0.0
    if has_eps and eps_free:
        if piv0[0] >= 0:
            i = piv0[0]
            acc = pm[0, i]
            for a in range(N - 1):
                acc += G[0, i, a] * x0[a]
            eps = -acc / G[0, i, N - 1]
        else:
            acc = s[0, N - 1]
            for a in range(N - 1):
                acc += P[0, N - 1, a] * x0[a]
            eps = -acc / P[0, N - 1, N - 1]
    for a in range(N):
        z[0, a] = x0[a]
    if has_eps:
        z[0, N - 1] = eps
    for t in range(p):
        if kind[t] == FIXED:
            value = ufix[t]
        else:
            value = kff[t]
            for a in range(N):
                value += K[t, a] * z[t, a]
        u[t] = value
        for a in range(dyn):
            acc = c[t, a] + B[t, a] * value
            for b in range(dyn):
                acc += A[t, a, b] * z[t, b]
            z[t + 1, a] = acc
        if has_eps:
            z[t + 1, N - 1] = z[t, N - 1]
    return eps


@njit(cache=True)
def _multipliers(A, B, Q, S, R, q, r, fixed, eps_free, has_eps, f, z, u, ell, beta, phipiv, phi, mu_row, mu_u):
    """Multipliers (>= 0 at a dual-feasible point) of the working set at its solution z, u.

    Costates lambda_t = ell_t + G_t' phi_t, with ell from the stage costs and the pivot rows'
    multipliers (found backward, where each pivot row fixed its input) and phi the multipliers of
    the rows still pending at stage t (found forward, from the slack at stage 0, by undoing the
    reductions). Writes ``mu_row`` (rows in the working set), ``mu_u`` (fixed inputs); returns
    the slack bound's multiplier (0 when eps is free).
    """
    P, Hzu, Huu, K, kind, vpiv, piv, vvec, alpha, pk, G, pid, porig, snap_fixed, snap_rows, piv0, Gn, rebuilt = f
    p, N = B.shape
    for a in range(N):
        acc = q[p, a]
        for b in range(N):
            acc += Q[p, a, b] * z[p, b]
        ell[p, a] = acc
    dyn = N - 1 if has_eps else N  # the slack: no dynamics, no input, weighted at stage 0 only
    for t in range(p - 1, -1, -1):
        u_t = u[t]
        acc = R[t] * u_t + r[t]
        for a in range(dyn):
            acc += S[t, a] * z[t, a] + B[t, a] * ell[t + 1, a]
        beta[t] = acc
        pivot = kind[t] == PIVOT
        pivot_force = 0.0
        if pivot:
            phipiv[t] = -acc / vpiv[t]
            pivot_force = phipiv[t] * vpiv[t]
        for a in range(dyn):
            acc = q[t, a] + S[t, a] * u_t
            for b in range(dyn):
                acc += Q[t, a, b] * z[t, b]
            for b in range(dyn):
                acc += A[t, b, a] * ell[t + 1, b]
            if pivot:
                acc -= pivot_force * K[t, a]  # the pivot row G A = -v K
            ell[t, a] = acc
        if has_eps:
            acc = q[t, N - 1] + S[t, N - 1] * u_t
            for b in range(dyn):
                acc += Q[t, N - 1, b] * z[t, b]
            acc += ell[t + 1, N - 1] + Q[t, N - 1, N - 1] * z[t, N - 1]
            if pivot:
                acc -= pivot_force * K[t, N - 1]
            ell[t, N - 1] = acc
    for i in range(pk[0]):
        phi[0, i] = 0.0
    mu_eps = 0.0
    if has_eps:
        if eps_free:
            if piv0[0] >= 0:
                phi[0, piv0[0]] = -ell[0, N - 1] / G[0, piv0[0], N - 1]
        else:
            mu_eps = ell[0, N - 1]
    phip = np.empty(N)
    for t in range(p):
        k1 = pk[t + 1]
        for i in range(k1):
            phip[i] = 0.0
        for i in range(pk[t]):
            o = porig[t, i]
            if o < 0:
                mu_row[pid[t, i]] = -phi[t, i]
            else:
                phip[o] = phi[t, i]
        if kind[t] == PIVOT:
            ip = piv[t]
            acc = phipiv[t]
            for i in range(k1):
                if i != ip:
                    acc -= alpha[t, i] * phip[i]
            phip[ip] = acc
        elif kind[t] == FIXED:
            acc = beta[t]
            for i in range(k1):
                acc += vvec[t, i] * phip[i]
            mu_u[t] = -acc if fixed[t] > 0 else acc
        for i in range(k1):
            phi[t + 1, i] = phip[i]
    for i in range(pk[p]):
        mu_row[pid[p, i]] = -phi[p, i]
    return mu_eps


@njit(cache=True)
def _workspace(p, N, m):
    """Arrays of one solution of a working set (primal and dual)."""
    return (np.empty((p + 1, N)), np.empty(p), np.empty((p + 1, N)), np.empty((p + 1, N)), np.empty(p),
            np.empty((p + 1, N)), np.empty(p), np.empty(p), np.empty((p + 1, N)), np.zeros(m), np.zeros(p))


@njit(cache=True)
def _full_solution(A, B, Q, S, R, c, q, r, row_h, ufix, x0, fixed, eps_free, has_eps, f, ws, stale):
    """Primal and dual solution of the factorised working set into ``ws``; returns (eps, mu_eps).
    ``stale``: see :func:`_solve`."""
    s, kff, pm, z, u, ell, beta, phipiv, phi, mu_row, mu_u = ws
    eps = _solve(A, B, c, q, r, row_h, ufix, x0, eps_free, has_eps, f, s, kff, pm, z, u, stale)
    mu_eps = _multipliers(A, B, Q, S, R, q, r, fixed, eps_free, has_eps, f, z, u, ell, beta, phipiv, phi, mu_row, mu_u)
    return eps, mu_eps


@njit(cache=True)
def _row_value(l, row_stage, row_coef, row_h, z, with_constant):
    acc = row_h[l] if with_constant else 0.0
    for a in range(row_coef.shape[1]):
        acc += row_coef[l, a] * z[row_stage[l], a]
    return acc


@njit(cache=True)
def _clean_factorise(A, B, Q, S, R, row_stage, row_first, row_coef, fixed, in_w, eps_free, has_eps, f, removed):
    """Factorise, removing (and marking in ``removed``) output rows that depend on the rest of
    the working set; False if the problem is not convex on it."""
    for _ in range(row_stage.shape[0] + 1):
        dependent = factorise(A, B, Q, S, R, row_stage, row_first, row_coef, fixed, in_w, eps_free, has_eps, f)
        if dependent == NOT_CONVEX:
            return False
        if dependent < 0:
            return True
        in_w[dependent] = False
        removed[dependent] = True
    return False


@njit(cache=True)
def _fixed_values(lo, hi, fixed, ufix):
    for t in range(fixed.shape[0]):
        ufix[t] = hi[t] if fixed[t] > 0 else (lo[t] if fixed[t] < 0 else 0.0)


@njit(cache=True)
def _add_force(kind, index, amount, row_stage, row_coef, q, r):
    """Add ``amount`` times the linear term -grad g of a constraint to the data q, r."""
    N = q.shape[1]
    if kind == ROW:
        for a in range(N):
            q[row_stage[index], a] -= amount * row_coef[index, a]
    elif kind == EPS:
        q[0, N - 1] -= amount
    elif kind == INPUT_HIGH:
        r[index] += amount  # g = hi - u
    else:
        r[index] -= amount  # g = u - lo


@njit(cache=True)
def _stage(kind, index, row_stage):
    """The stage whose data the linear term of a constraint enters (see :func:`_add_force`)."""
    if kind == ROW:
        return row_stage[index]
    if kind == EPS:
        return 0
    return index


@njit(cache=True)
def _constraint(kind, index, lo, hi, row_stage, row_coef, row_h, z, u, with_constant):
    """g of a constraint at (z, u) (without its constant: the rate along a direction)."""
    N = z.shape[1]
    if kind == ROW:
        return _row_value(index, row_stage, row_coef, row_h, z, with_constant)
    if kind == EPS:
        return z[0, N - 1]
    if kind == INPUT_HIGH:
        return (hi[index] if with_constant else 0.0) - u[index]
    return u[index] - (lo[index] if with_constant else 0.0)


@njit(cache=True)
def scratch(p, N, m):
    """Work arrays of :func:`solve` (the caller keeps them between solves)."""
    return (_workspace(p, N, m), _workspace(p, N, m), np.zeros((p, N)), np.zeros(m), np.zeros(N), np.zeros(p),
            np.zeros((p + 1, N)), np.zeros(p), np.zeros(p))


@njit(cache=True)
def solve(A, B, c, Q, S, R, q, r, lo, hi, row_stage, row_first, row_coef, row_h, has_eps, x0, f, work, fixed_start,
          rows_start, eps_fixed_start, iteration_limit, dual_tolerance, rounds):
    """Solve the QP from the working set guessed by ``fixed_start`` (+1 / -1 / 0 per input),
    ``rows_start`` (bool per output row) and ``eps_fixed_start``.

    ``f`` (:func:`factorisation`) holds the factorisation of the last solve's working set and is
    left holding that of this one; ``work`` is :func:`scratch`. Returns (u, z, eps, fixed, rows
    (bool), eps_fixed, status, iterations), iterations counting the rounds and the dual method's
    steps.
    """
    p, N = B.shape
    m = row_stage.shape[0]
    fixed = fixed_start.copy()
    in_w = rows_start.copy()
    eps_free = has_eps and not eps_fixed_start
    base, direction, zero_c, zero_h, zero_x, zero_r, force_q, force_r, ufix = work
    q_w = q.copy()  # the data with the force of a constraint being added
    r_w = r.copy()
    left = np.zeros(m, dtype=np.bool_)
    scale = 1.0
    for t in range(p):
        if np.isfinite(lo[t]):
            scale = max(scale, abs(lo[t]))
        if np.isfinite(hi[t]):
            scale = max(scale, abs(hi[t]))
    input_tolerance = 1e-12 * scale
    iterations = 0
    eps = 0.0
    z, u, mu_row, mu_u = base[3], base[4], base[9], base[10]
    # the highest stage of each workspace's backward pass that the factorisation or the data
    # changed since that pass (p: all of them; the data are new at every solve)
    rebuilt = f[17]
    rebuilt[0] = -1
    base_stale = p
    direction_stale = p
    force_stage = -1  # where the direction's data (a constraint's force) were last

    # --- primal-dual active-set rounds from the guess; the working set whose solution violated
    # the fewest optimality conditions is where the exact method starts if they do not settle
    best_fixed = fixed.copy()
    best_rows = in_w.copy()
    best_eps_free = eps_free
    best_count = p + m + 2
    g_rows = np.empty(m)
    # a round's working set (and the rows that left) as it began: a round that ends where it
    # began would repeat itself to the last round (it is a function of them), best set included
    round_fixed = np.empty(p, dtype=np.int64)
    round_rows = np.empty(m, dtype=np.bool_)
    round_left = np.empty(m, dtype=np.bool_)
    for _ in range(rounds):
        iterations += 1
        round_fixed[:] = fixed
        round_rows[:] = in_w
        round_left[:] = left
        round_eps_free = eps_free
        if not _clean_factorise(A, B, Q, S, R, row_stage, row_first, row_coef, fixed, in_w, eps_free, has_eps, f, left):
            return u.copy(), z.copy(), eps, fixed, in_w, not eps_free, NUMERICAL_FAILURE, iterations
        base_stale = max(base_stale, rebuilt[0])
        direction_stale = max(direction_stale, rebuilt[0])
        rebuilt[0] = -1
        _fixed_values(lo, hi, fixed, ufix)
        eps, mu_eps = _full_solution(A, B, Q, S, R, c, q, r, row_h, ufix, x0, fixed, eps_free, has_eps, f, base,
                                     base_stale)
        base_stale = -1
        # the optimality conditions this solution violates (the rows' values computed once)
        largest = 1.0
        for t in range(p):
            if fixed[t] != 0:
                largest = max(largest, abs(mu_u[t]))
        largest_rows = 1.0
        for l in range(m):
            if in_w[l]:
                largest_rows = max(largest_rows, abs(mu_row[l]))
        count = 0
        for t in range(p):
            if fixed[t] == 0:
                count += u[t] > hi[t] + input_tolerance or u[t] < lo[t] - input_tolerance
            else:
                count += mu_u[t] < -dual_tolerance * largest
        for l in range(m):
            if in_w[l]:
                count += mu_row[l] < -dual_tolerance * largest_rows
            else:
                g_rows[l] = _row_value(l, row_stage, row_coef, row_h, z, True)
                count += g_rows[l] < -1e-9 * (1.0 + abs(row_h[l]))
        if has_eps:
            count += (eps_free and eps < -1e-12) or (not eps_free and mu_eps < -dual_tolerance * largest_rows)
        if count == 0:
            return u.copy(), z.copy(), eps, fixed, in_w, not eps_free, SOLVED, iterations
        if count <= best_count:
            best_count = count
            best_fixed[:] = fixed
            best_rows[:] = in_w
            best_eps_free = eps_free
        changed = False
        for t in range(p):
            if fixed[t] == 0:
                if u[t] > hi[t] + input_tolerance:
                    fixed[t] = 1
                    changed = True
                elif u[t] < lo[t] - input_tolerance:
                    fixed[t] = -1
                    changed = True
            elif mu_u[t] < -dual_tolerance * largest:
                fixed[t] = 0
                changed = True
        moved = changed
        # rows: those with a negative multiplier leave and do not come back in these rounds (two
        # rows could take turns); every violated row whose stage has a free input before it joins
        # (on an arc of the bound each row fixes the input before it), and behind inputs at a
        # bound, where the rows all weigh on the slack alone and only the most violated of them
        # binds, that one replaces those held there
        worst = -1
        need = 0.0
        for l in range(m):
            if in_w[l]:
                if mu_row[l] < -dual_tolerance * largest_rows:
                    in_w[l] = False
                    left[l] = True
                    changed = True
            elif g_rows[l] < -1e-9 * (1.0 + abs(row_h[l])):
                if fixed[row_stage[l] - 1] == 0:
                    if not left[l]:
                        in_w[l] = True
                        changed = True
                elif -g_rows[l] / row_coef[l, N - 1] > need:
                    need = -g_rows[l] / row_coef[l, N - 1]
                    worst = l
        if worst >= 0 and not moved:
            # once the bounds have settled: it replaces the rows held behind saturated inputs (at
            # most one of them binds), or joins them if it was held before (two bind, and would
            # take turns)
            if not left[worst]:
                for l in range(m):
                    if in_w[l] and fixed[row_stage[l] - 1] != 0:
                        in_w[l] = False
                        left[l] = True
            in_w[worst] = True
            changed = True
        if has_eps:
            if eps_free and eps < -1e-12:
                eps_free = False
                changed = True
            elif not eps_free and mu_eps < -dual_tolerance * largest_rows:
                eps_free = True
                changed = True
        if not changed:
            break  # only rows that left before are violated: the exact method takes over
        if (eps_free == round_eps_free and np.array_equal(fixed, round_fixed) and np.array_equal(in_w, round_rows)
                and np.array_equal(left, round_left)):
            break  # the round ended where it began (a row joined that depends on the others, and the
            # factorisation dropped it again): every round left would repeat it

    # --- Goldfarb-Idnani from the rounds' best working set, first reduced until it is dual feasible
    if rounds > 0:
        fixed[:] = best_fixed
        in_w[:] = best_rows
        eps_free = best_eps_free
    status = ITERATION_LIMIT
    adding = 0  # kind of the constraint being added (0: none)
    index = -1
    t_c = 0.0  # its multiplier so far (its force is in q_w, r_w)
    started = False  # constraints are only dropped by partial steps once the first is added
    steps = 0
    while steps <= iteration_limit:
        if not _clean_factorise(A, B, Q, S, R, row_stage, row_first, row_coef, fixed, in_w, eps_free, has_eps, f, left):
            status = NUMERICAL_FAILURE
            break
        base_stale = max(base_stale, rebuilt[0])
        direction_stale = max(direction_stale, rebuilt[0])
        rebuilt[0] = -1
        _fixed_values(lo, hi, fixed, ufix)
        eps, mu_eps = _full_solution(A, B, Q, S, R, c, q_w, r_w, row_h, ufix, x0, fixed, eps_free, has_eps, f, base,
                                     base_stale)
        base_stale = -1
        if adding == 0:
            if not started:
                largest = 1.0
                for t in range(p):
                    if fixed[t] != 0:
                        largest = max(largest, abs(mu_u[t]))
                largest_rows = 1.0
                for l in range(m):
                    if in_w[l]:
                        largest_rows = max(largest_rows, abs(mu_row[l]))
                # every constraint with a negative multiplier leaves (the set shrinks each time)
                dropped = False
                for t in range(p):
                    if fixed[t] != 0 and mu_u[t] / largest < -dual_tolerance:
                        fixed[t] = 0
                        dropped = True
                for l in range(m):
                    if in_w[l] and mu_row[l] / largest_rows < -dual_tolerance:
                        in_w[l] = False
                        dropped = True
                if has_eps and not eps_free and mu_eps / largest_rows < -dual_tolerance:
                    eps_free = True
                    dropped = True
                if dropped:
                    iterations += 1
                    steps += 1
                    continue
            # the most violated constraint: an input beyond a bound (relative to the bounds'
            # size), else the row that needs the largest slack, else eps < 0
            worst = 0.0
            for t in range(p):
                if fixed[t] == 0:
                    if u[t] - hi[t] > input_tolerance and (u[t] - hi[t]) / scale > worst:
                        worst = (u[t] - hi[t]) / scale
                        adding = INPUT_HIGH
                        index = t
                    elif lo[t] - u[t] > input_tolerance and (lo[t] - u[t]) / scale > worst:
                        worst = (lo[t] - u[t]) / scale
                        adding = INPUT_LOW
                        index = t
            if adding == 0:
                for l in range(m):
                    if not in_w[l]:
                        g = _row_value(l, row_stage, row_coef, row_h, z, True)
                        if g < -1e-9 * (1.0 + abs(row_h[l])) and -g / row_coef[l, N - 1] > worst:
                            worst = -g / row_coef[l, N - 1]
                            adding = ROW
                            index = l
            if adding == 0 and has_eps and eps_free and eps < -1e-12:
                adding = EPS
            if adding == 0:
                status = SOLVED
                break
            started = True
            t_c = 0.0
        iterations += 1
        steps += 1
        # the response to the added constraint's multiplier: linear term -grad g_c alone
        stage = _stage(adding, index, row_stage)
        _add_force(adding, index, 1.0, row_stage, row_coef, force_q, force_r)
        _, d_mu_eps = _full_solution(A, B, Q, S, R, zero_c, force_q, force_r, zero_h, zero_r, zero_x, fixed, eps_free,
                                     has_eps, f, direction, max(direction_stale, force_stage, stage))
        _add_force(adding, index, -1.0, row_stage, row_coef, force_q, force_r)
        direction_stale = -1
        force_stage = stage
        g_now = _constraint(adding, index, lo, hi, row_stage, row_coef, row_h, z, u, True)
        rate = _constraint(adding, index, lo, hi, row_stage, row_coef, row_h, direction[3], direction[4], False)
        step_full = np.inf
        if rate > 0.0:
            step_full = -g_now / rate
        step_partial = np.inf
        drop_kind = 0
        drop = -1
        d_mu_row, d_mu_u = direction[9], direction[10]
        for t in range(p):
            if fixed[t] != 0 and d_mu_u[t] < 0.0:
                step = max(mu_u[t], 0.0) / -d_mu_u[t]
                if step < step_partial:
                    step_partial = step
                    drop_kind = INPUT_HIGH
                    drop = t
        for l in range(m):
            if in_w[l] and d_mu_row[l] < 0.0:
                step = max(mu_row[l], 0.0) / -d_mu_row[l]
                if step < step_partial:
                    step_partial = step
                    drop_kind = ROW
                    drop = l
        if has_eps and not eps_free and d_mu_eps < 0.0:
            step = max(mu_eps, 0.0) / -d_mu_eps
            if step < step_partial:
                step_partial = step
                drop_kind = EPS
        if step_full == np.inf and step_partial == np.inf:
            status = NUMERICAL_FAILURE  # nothing can give way: infeasible (a soft problem is not)
            break
        if step_full <= step_partial:
            # full step: the constraint joins, and its multiplier replaces the force
            _add_force(adding, index, -t_c, row_stage, row_coef, q_w, r_w)
            base_stale = max(base_stale, stage)
            if adding == ROW:
                in_w[index] = True
            elif adding == EPS:
                eps_free = False
            else:
                fixed[index] = 1 if adding == INPUT_HIGH else -1
            adding = 0
            continue
        # partial step: the constraint whose multiplier reaches zero leaves
        t_c += step_partial
        _add_force(adding, index, step_partial, row_stage, row_coef, q_w, r_w)
        base_stale = max(base_stale, stage)
        if drop_kind == INPUT_HIGH:
            fixed[drop] = 0
        elif drop_kind == ROW:
            in_w[drop] = False
        else:
            eps_free = True
    return u.copy(), z.copy(), eps, fixed, in_w, not eps_free, status, iterations
