"""Condensing against rollouts, the OCP cost and a sparse clarabel formulation; QP derivatives."""

import re

import clarabel
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

from jaxmpc import linalg
from jaxmpc.linearize import AffineModel
from jaxmpc.ocp import (
    LQOCP,
    Prediction,
    check_ocp,
    condense,
    cost,
    expand,
    prediction_matrices,
    shift_solution,
)
from jaxmpc.solvers.qp import QPStatus, solve_qp

N, NX, NU = 6, 3, 2
ACTIVE = dict(u_box=0.4, x_box=2.0)  # bounds that bind at the seeds used below


def _solve(ocp, x0, tol=1e-12):
    return solve_qp(condense(ocp._replace(x0=x0)), tol=tol)


# Module level, the OCP an argument: one compilation serves every test.
_SOLVE = jax.jit(_solve)
_CONDENSE = jax.jit(condense, static_argnums=1)


def _ocp(seed, u_box=np.inf, x_box=np.inf) -> LQOCP:
    rng = np.random.default_rng(seed)
    A = np.eye(NX) + 0.3 * rng.normal(size=(N, NX, NX))  # time-varying, some unstable
    B = rng.normal(size=(N, NX, NU))
    c = 0.1 * rng.normal(size=(N, NX))
    M = rng.normal(size=(NX, NX))
    Q = M @ M.T / NX + 0.1 * np.eye(NX)
    R = np.diag(rng.uniform(0.2, 1.0, NU))
    P = 3.0 * Q
    return LQOCP(
        model=AffineModel(*(jnp.asarray(v) for v in (A, B, c))),
        Q=jnp.asarray(Q),
        R=jnp.asarray(R),
        P=jnp.asarray(P),
        x0=jnp.asarray(rng.normal(size=NX)),
        x_ref=jnp.asarray(rng.normal(size=(N + 1, NX))),
        u_ref=jnp.asarray(0.1 * rng.normal(size=(N, NU))),
        x_lower=jnp.full((N, NX), -x_box),
        x_upper=jnp.full((N, NX), x_box),
        u_lower=jnp.full((N, NU), -u_box),
        u_upper=jnp.full((N, NU), u_box),
    )


def _loop_rollout(ocp, z):
    A, B, c = (np.asarray(v) for v in ocp.model)
    us = np.asarray(z).reshape(N, NU)
    xs = [np.asarray(ocp.x0)]
    for k in range(N):
        xs.append(A[k] @ xs[-1] + B[k] @ us[k] + c[k])
    return np.stack(xs)


def test_condensed_plan_reproduces_rollout():
    ocp = _ocp(0)
    X_free, S = prediction_matrices(ocp.model, ocp.x0)
    assert X_free.shape == (N, NX) and S.shape == (N, NX, N, NU)
    rng = np.random.default_rng(1)
    for _ in range(5):
        z = rng.normal(size=N * NU)
        xs = _loop_rollout(ocp, z)
        predicted = np.asarray(X_free) + np.einsum("kinj,nj->ki", S, z.reshape(N, NU))
        np.testing.assert_allclose(predicted, xs[1:], atol=1e-10)
        pred = expand(ocp, jnp.asarray(z))
        np.testing.assert_allclose(pred.xs, xs, atol=1e-10)
        np.testing.assert_allclose(pred.us, z.reshape(N, NU), rtol=0)
    # Causality: u_j does not affect x_k for k <= j (S[k, j] = 0 for j > k - 1).
    for k in range(N):
        np.testing.assert_array_equal(S[k, :, k + 1 :], 0.0)


@pytest.mark.parametrize("branch", ["bidiagonal_solve", "doubling_solve"])
@pytest.mark.parametrize("stages", [1, 2, 7, 16, 30])
def test_bidiagonal_solve_equals_dense_solve(branch, stages):
    # The CPU runs the scan branch of `bidiagonal_solve`; the doubling one (other platforms)
    # is called directly. Reference: numpy's dense solve of (I - L) X = Y.
    solve = getattr(linalg, branch)
    rng = np.random.default_rng(stages)
    n, c = 4, 6
    A = rng.normal(size=(stages, n, n)) * 0.7
    Y = rng.normal(size=(stages, n, c))
    M = np.eye(stages * n)
    for k in range(1, stages):
        M[k * n : (k + 1) * n, (k - 1) * n : k * n] = -A[k]
    expected = np.linalg.solve(M, Y.reshape(stages * n, c)).reshape(stages, n, c)
    np.testing.assert_allclose(solve(jnp.asarray(A), jnp.asarray(Y)), expected, atol=1e-12)


@jax.jit
def _planned_cost(ocp, z):
    return cost(ocp, expand(ocp, z))


def test_condensed_cost_equals_ocp_cost():
    ocp = _ocp(2)
    qp = _CONDENSE(ocp)
    z0 = jnp.zeros(N * NU)
    const = float(_planned_cost(ocp, z0))
    rng = np.random.default_rng(3)
    for _ in range(10):
        z = jnp.asarray(rng.normal(size=N * NU))
        xs = _loop_rollout(ocp, z)
        dx, du = xs - np.asarray(ocp.x_ref), np.asarray(z).reshape(N, NU) - np.asarray(ocp.u_ref)
        Q, R, P = (np.asarray(v) for v in (ocp.Q, ocp.R, ocp.P))
        by_hand = sum(d @ Q @ d for d in dx[:-1]) + sum(d @ R @ d for d in du) + dx[-1] @ P @ dx[-1]
        np.testing.assert_allclose(_planned_cost(ocp, z), by_hand, rtol=1e-12)
        given = Prediction(jnp.asarray(xs) + 0.1, z.reshape(N, NU))  # states off the model
        dx = dx + 0.1
        off = sum(d @ Q @ d for d in dx[:-1]) + sum(d @ R @ d for d in du) + dx[-1] @ P @ dx[-1]
        np.testing.assert_allclose(cost(ocp, given), off, rtol=1e-12)
        condensed = 0.5 * z @ qp.H @ z + qp.g @ z + const
        np.testing.assert_allclose(condensed, by_hand, rtol=1e-11)
    np.testing.assert_allclose(qp.H, qp.H.T, rtol=0)
    hess = jax.jit(jax.hessian(_planned_cost, argnums=1))(ocp, z0)
    np.testing.assert_allclose(qp.H, hess, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("weight", ["Q", "R", "P"])
def test_condensed_cost_with_nonsymmetric_weight(weight):
    ocp = _ocp(2)
    value = getattr(ocp, weight)
    skew = jnp.zeros_like(value).at[0, 1].set(0.5)  # x'(W + skew)x - x'Wx = 0.5 x0 x1
    ocp = ocp._replace(**{weight: value + skew})
    qp = _CONDENSE(ocp)
    const = float(_planned_cost(ocp, jnp.zeros(N * NU)))
    z = jnp.asarray(np.random.default_rng(3).normal(size=N * NU))
    np.testing.assert_allclose(0.5 * z @ qp.H @ z + qp.g @ z + const, _planned_cost(ocp, z))


@pytest.mark.parametrize("rows", [None, (0, 2)])
def test_condensed_rows_are_state_bounds(rows):
    ocp = _ocp(4, u_box=1.0, x_box=2.0)
    rng = np.random.default_rng(5)
    ocp = ocp._replace(
        x_lower=jnp.asarray(rng.uniform(-3, -1, (N, NX))),
        x_upper=jnp.asarray(rng.uniform(1, 3, (N, NX))),
    )
    qp = _CONDENSE(ocp, rows)
    idx = list(range(NX)) if rows is None else list(rows)
    assert qp.C.shape == (N * len(idx), N * NU)
    np.testing.assert_array_equal(qp.lb, -1.0)
    np.testing.assert_array_equal(qp.ub, 1.0)
    for _ in range(5):
        z = rng.normal(size=N * NU)
        X = _loop_rollout(ocp, z)[1:, idx]
        Cz = np.asarray(qp.C @ z).reshape(N, len(idx))
        np.testing.assert_allclose(
            Cz - np.asarray(qp.l).reshape(N, -1), X - ocp.x_lower[:, idx], atol=1e-10
        )
        np.testing.assert_allclose(
            np.asarray(qp.u).reshape(N, -1) - Cz, ocp.x_upper[:, idx] - X, atol=1e-10
        )


def _clarabel(P, q, A_eq, b_eq, A_in, b_in, require_solved=True):
    """`min 1/2 w'Pw + q'w` s.t. `A_eq w = b_eq`, `A_in w <= b_in` (finite rows only)."""
    keep = np.isfinite(b_in)
    A = np.vstack([A_eq, A_in[keep]])
    b = np.concatenate([b_eq, b_in[keep]])
    cones = [clarabel.ZeroConeT(len(b_eq))] if len(b_eq) else []
    cones.append(clarabel.NonnegativeConeT(int(keep.sum())))
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-12
    settings.tol_ktratio = 1e-10
    solver = clarabel.DefaultSolver(
        sp.csc_matrix(np.triu(P)), np.asarray(q), sp.csc_matrix(A), b, cones, settings
    )
    sol = solver.solve()
    if require_solved:
        assert str(sol.status) == "Solved", sol.status
        return np.asarray(sol.x)
    return str(sol.status), np.asarray(sol.x)


def _clarabel_condensed(qp, require_solved=True):
    H, g, C, l, u, lb, ub = (np.asarray(v) for v in qp)
    n = g.size
    A_in = np.vstack([C, -C, np.eye(n), -np.eye(n)])
    b_in = np.concatenate([u, -l, ub, -lb])
    return _clarabel(H, g, np.zeros((0, n)), np.zeros(0), A_in, b_in, require_solved)


def _clarabel_sparse(ocp, rows):
    """States as variables `w = (x_1..x_N, u_0..u_{N-1})`, dynamics as equalities."""
    A, B, c = (np.asarray(v) for v in ocp.model)
    Q, R, P = (np.asarray(v) for v in (ocp.Q, ocp.R, ocp.P))
    nxs, nus = N * NX, N * NU
    W = np.zeros((nxs + nus, nxs + nus))
    q = np.zeros(nxs + nus)
    for k in range(N):
        Wk = P if k == N - 1 else Q
        sx = slice(k * NX, (k + 1) * NX)
        su = slice(nxs + k * NU, nxs + (k + 1) * NU)
        W[sx, sx], W[su, su] = 2 * Wk, 2 * R
        q[sx] = -2 * Wk @ np.asarray(ocp.x_ref[k + 1])
        q[su] = -2 * R @ np.asarray(ocp.u_ref[k])
    A_eq = np.zeros((nxs, nxs + nus))
    b_eq = np.zeros(nxs)
    for k in range(N):
        r = slice(k * NX, (k + 1) * NX)
        A_eq[r, r] = np.eye(NX)
        A_eq[r, nxs + k * NU : nxs + (k + 1) * NU] = -B[k]
        if k == 0:
            b_eq[r] = A[0] @ np.asarray(ocp.x0) + c[0]
        else:
            A_eq[r, (k - 1) * NX : k * NX] = -A[k]
            b_eq[r] = c[k]
    sel = np.zeros((N * len(rows), nxs + nus))
    for k in range(N):
        for j, i in enumerate(rows):
            sel[k * len(rows) + j, k * NX + i] = 1.0
    Iu = np.hstack([np.zeros((nus, nxs)), np.eye(nus)])
    A_in = np.vstack([sel, -sel, Iu, -Iu])
    xl, xu = np.asarray(ocp.x_lower)[:, rows].ravel(), np.asarray(ocp.x_upper)[:, rows].ravel()
    b_in = np.concatenate(
        [xu, -xl, np.asarray(ocp.u_upper).ravel(), -np.asarray(ocp.u_lower).ravel()]
    )
    w = _clarabel(W, q, A_eq, b_eq, A_in, b_in)
    return w[nxs:], w[:nxs].reshape(N, NX)


@pytest.mark.parametrize("case", ["inactive", "active"])
def test_condensed_qp_equals_sparse_formulation(case):
    ocp = _ocp(6, **(ACTIVE if case == "active" else {}))
    rows = (0, 1, 2)
    qp = _CONDENSE(ocp, rows)
    z_condensed = _clarabel_condensed(qp)
    z_sparse, xs_sparse = _clarabel_sparse(ocp, rows)
    np.testing.assert_allclose(z_condensed, z_sparse, atol=1e-6)
    np.testing.assert_allclose(_loop_rollout(ocp, z_sparse)[1:], xs_sparse, atol=1e-6)
    sol = _SOLVE(ocp, ocp.x0)
    assert int(sol.status) == QPStatus.SOLVED
    np.testing.assert_allclose(sol.z, z_sparse, atol=1e-6)
    active = np.abs(np.concatenate([np.asarray(sol.y), np.asarray(sol.y_box)])) > 1e-8
    assert active.any() == (case == "active")


def test_check_ocp_names_the_field():
    ocp = _ocp(7)
    A, B, c = ocp.model
    bad = {
        "model.A": ocp._replace(model=AffineModel(A[0], B, c)),
        "model.B": ocp._replace(model=AffineModel(A, B[:, :2], c)),
        "model.c": ocp._replace(model=AffineModel(A, B, c[:-1])),
    }
    for name in ("Q", "R", "P", "x0", "x_ref", "u_ref", "x_lower", "x_upper", "u_lower", "u_upper"):
        value = getattr(ocp, name)
        bad[name] = ocp._replace(**{name: value[..., :-1]})
    for name, broken in bad.items():
        with pytest.raises(ValueError, match="^" + re.escape(name) + " must have shape"):
            check_ocp(broken)
        with pytest.raises(ValueError, match="^" + re.escape(name) + " must have shape"):
            condense(broken)
    check_ocp(ocp)  # the intact one passes


def _solution(ocp, x0):
    return _solve(ocp, x0).z


_SOLUTION = jax.jit(_solution)
_JAC_FWD = jax.jit(jax.jacfwd(_solution, argnums=1))
_JAC_REV = jax.jit(jax.jacrev(_solution, argnums=1))


@pytest.mark.parametrize("case", ["inactive", "active"])
def test_qp_solution_gradient_wrt_x0_equals_finite_differences(case):
    ocp = _ocp(8, **(ACTIVE if case == "active" else {}))
    x0 = ocp.x0
    sol = _SOLVE(ocp, x0)
    assert int(sol.status) == QPStatus.SOLVED
    y = np.concatenate([np.asarray(sol.y), np.asarray(sol.y_box)])
    n_active = int(np.sum(np.abs(y) > 1e-6))
    assert (n_active > 0) == (case == "active")
    assert n_active < N * NU  # not a vertex: the Jacobian is not trivially zero
    J_fwd = np.asarray(_JAC_FWD(ocp, x0))
    J_rev = np.asarray(_JAC_REV(ocp, x0))
    # z(x0) is piecewise affine: central differences are exact while the active set holds.
    h = 1e-4
    J_fd = np.stack(
        [
            (np.asarray(_SOLUTION(ocp, x0 + h * e)) - np.asarray(_SOLUTION(ocp, x0 - h * e)))
            / (2 * h)
            for e in np.eye(NX)
        ],
        axis=1,
    )
    scale = np.linalg.norm(J_fd)
    assert scale > 1e-3
    assert np.linalg.norm(J_fwd - J_fd) <= 1e-5 * scale
    assert np.linalg.norm(J_rev - J_fd) <= 1e-5 * scale
    if case == "inactive":  # closed form z = -H^{-1} g(x0), g affine in x0
        H = np.asarray(_CONDENSE(ocp).H)
        dg = jax.jacfwd(lambda x0: condense(ocp._replace(x0=x0)).g)(x0)
        np.testing.assert_allclose(J_fwd, -np.linalg.solve(H, dg), atol=1e-9)


def test_shift_solution_moves_whole_stages_of_the_condensed_layout():
    ocp = _ocp(5, **ACTIVE)
    rows = (0, 2)
    qp = _CONDENSE(ocp, rows)
    B, C = np.asarray(ocp.model.B), np.asarray(qp.C)
    # The layout shift_solution assumes: row r of C is state row rows[r % 2] of stage r // 2,
    # which depends on the inputs u_0..u_k only, through B_k on u_k.
    for r in range(C.shape[0]):
        k, j = divmod(r, len(rows))
        np.testing.assert_array_equal(C[r, (k + 1) * NU :], 0.0)
        np.testing.assert_allclose(C[r, k * NU : (k + 1) * NU], B[k, rows[j]], rtol=1e-14)
    sol = solve_qp(qp, tol=1e-12)
    assert int(sol.status) == QPStatus.SOLVED
    # Some state rows and some inputs are active (the shift moves nonzero multipliers).
    assert np.sum(np.abs(np.asarray(sol.y)) > 1e-6) >= 2
    assert np.sum(np.abs(np.asarray(sol.y_box)) > 1e-6) >= 2
    for steps in (0, 2, N + 3):
        shifted = jax.jit(shift_solution, static_argnums=2)(sol, steps, N)
        for name, width in (("z", NU), ("y", len(rows)), ("y_box", NU)):
            v = np.asarray(getattr(sol, name)).reshape(N, width)
            expected = np.stack([v[min(k + steps, N - 1)] for k in range(N)]).reshape(-1)
            np.testing.assert_array_equal(np.asarray(getattr(shifted, name)), expected)
        assert int(shifted.status) == int(sol.status)


def _status_and_solution(ocp, x0, solve=_solve):
    sol = solve(ocp, x0)
    return sol.z, sol.status


def _objective(qp, z):
    return 0.5 * z @ qp.H @ z + qp.g @ z


def _solve_default_tol(ocp, x0):
    return _solve(ocp, x0, tol=1e-9)  # solve_qp's default


def test_vmap_over_initial_states_equals_loop():
    # Under vmap `solve_qp` runs the interior point alone; one solve tries the active set
    # first: different paths to the same optimum. Where the optimum is not unique their
    # solutions may differ (one instance here: 2e-3 apart, both within 1e-10 of Clarabel's
    # objective), so the objectives are compared, and the solutions are checked for optimality.
    # The default tolerance (1e-9): at this module's 1e-12 the interior point method stalls on
    # that degenerate instance (MAX_ITER at 50 and 100 iterations, SOLVED at 113; the batch's
    # composition changes its rounding and so its path).
    ocp = _ocp(9, **ACTIVE)
    x0s = np.random.default_rng(10).normal(size=(256, NX))
    batched = jax.jit(
        jax.vmap(lambda o, x: _status_and_solution(o, x, _solve_default_tol), (None, 0))
    )
    zs, statuses = batched(ocp, jnp.asarray(x0s))
    single = jax.jit(_solve_default_tol)
    for i in range(256):
        sol = single(ocp, x0s[i])
        z, status = sol.z, sol.status
        assert int(statuses[i]) == int(status), i
        if int(status) == QPStatus.SOLVED:
            qp = _CONDENSE(ocp._replace(x0=jnp.asarray(x0s[i])))
            f_batched, f_single = _objective(qp, zs[i]), _objective(qp, z)
            assert abs(f_batched - f_single) <= 1e-8 * (1 + abs(f_single)), i
            for w in (zs[i], z):  # both feasible to the solver tolerance
                Cw = qp.C @ w
                assert np.all(Cw >= qp.l - 1e-7) and np.all(Cw <= qp.u + 1e-7), i
                assert np.all(w >= qp.lb - 1e-7) and np.all(w <= qp.ub + 1e-7), i
    statuses = np.asarray(statuses)
    assert set(np.unique(statuses)) <= {QPStatus.SOLVED, QPStatus.PRIMAL_INFEASIBLE}
    assert np.mean(statuses == QPStatus.SOLVED) > 0.8
    # The statuses agree with clarabel (some initial states cannot meet the state bounds).
    for i in range(0, 256, 8):
        qp = _CONDENSE(ocp._replace(x0=jnp.asarray(x0s[i])))
        status, z = _clarabel_condensed(qp, require_solved=False)
        if int(statuses[i]) == QPStatus.SOLVED:
            assert status == "Solved"
            f_ref = _objective(qp, z)
            assert abs(_objective(qp, zs[i]) - f_ref) <= 1e-7 * (1 + abs(f_ref)), i
            np.testing.assert_allclose(zs[i], z, atol=1e-6)
        else:
            assert status == "PrimalInfeasible", (i, status)
