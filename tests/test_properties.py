"""Property-based tests (hypothesis) of the QP solver and of condensing, against Clarabel.

Shapes are fixed per test (one compilation each); hypothesis draws the values. Well-posed
problems must agree with Clarabel; ill-posed ones (crossed bounds, contradicting rows) must
raise in Python when concrete and return a failure status when traced.
"""

import clarabel
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxmpc.linearize import AffineModel
from jaxmpc.ocp import LQOCP, condense
from jaxmpc.solvers.qp import QP, QPStatus, solve_qp

N_VAR, N_ROW = 6, 4
SETTINGS = settings(max_examples=15, deadline=None, derandomize=True)
solve = jax.jit(lambda qp: solve_qp(qp, max_iter=100, tol=1e-10))


def reference_solve(H, g, C, l, u, lb, ub):
    """Clarabel on `l <= C z <= u`, `lb <= z <= ub`: `(status, z)`."""
    n = g.shape[0]
    A = np.vstack([C, np.eye(n)])
    lo, hi = np.concatenate([l, lb]), np.concatenate([u, ub])
    rh, rl = np.isfinite(hi), np.isfinite(lo)
    Ab = np.vstack([A[rh], -A[rl]])
    b = np.concatenate([hi[rh], -lo[rl]])
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-11
    cones = [clarabel.NonnegativeConeT(len(b))]
    r = clarabel.DefaultSolver(sp.csc_matrix(np.triu(H)), g, sp.csc_matrix(Ab), b, cones, s).solve()
    return str(r.status), np.array(r.x)


def random_qp(seed, scale):
    rng = np.random.default_rng(seed)
    n, m = N_VAR, N_ROW
    M = rng.normal(size=(n, n))
    H = scale * (M @ M.T / n + 0.05 * np.eye(n))
    g = scale * rng.normal(size=n)
    C = rng.normal(size=(m, n))
    z0 = rng.uniform(-0.5, 0.5, size=n)  # a feasible point: the problem is feasible
    l = C @ z0 - rng.uniform(0.0, 1.0, size=m)
    u = C @ z0 + rng.uniform(0.0, 1.0, size=m)
    lb, ub = z0 - rng.uniform(0.1, 2.0, size=n), z0 + rng.uniform(0.1, 2.0, size=n)
    l[rng.random(m) < 0.2] = -np.inf
    ub[rng.random(n) < 0.2] = np.inf
    return dict(H=H, g=g, C=C, l=l, u=u, lb=lb, ub=ub)


def as_qp(d):
    return QP(*(jnp.asarray(d[k]) for k in ("H", "g", "C", "l", "u", "lb", "ub")))


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), scale=st.sampled_from([1e-2, 1.0, 1e2]))
def test_well_posed_qps_agree_with_clarabel(seed, scale):
    d = random_qp(seed, scale)
    status, z_ref = reference_solve(**d)
    assert status == "Solved"
    sol = solve(as_qp(d))
    assert int(sol.status) == QPStatus.SOLVED
    np.testing.assert_allclose(np.asarray(sol.z), z_ref, atol=1e-6 * (1 + np.abs(z_ref).max()))


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), index=st.integers(0, N_VAR - 1))
def test_crossed_box_bounds_raise_eagerly_and_fail_when_traced(seed, index):
    d = random_qp(seed, 1.0)
    d["lb"][index] = 1.0
    d["ub"][index] = 0.5
    with pytest.raises(ValueError, match="qp.lb"):
        solve_qp(as_qp(d))
    assert int(solve(as_qp(d)).status) != QPStatus.SOLVED


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), gap=st.floats(0.1, 10.0))
def test_contradicting_rows_give_a_failure_status(seed, gap):
    # Rows 0 and 1 are the same functional a'z with a'z >= gap and a'z <= -gap.
    d = random_qp(seed, 1.0)
    d["C"][1] = d["C"][0]
    d["l"][0], d["u"][0] = gap, np.inf
    d["l"][1], d["u"][1] = -np.inf, -gap
    status, _ = reference_solve(**d)
    assert "Infeasible" in status
    # Any failure status will do (PRIMAL_INFEASIBLE is the precise one); never SOLVED.
    assert int(solve(as_qp(d)).status) != QPStatus.SOLVED


N, NX, NU = 4, 3, 2


def random_ocp(seed):
    rng = np.random.default_rng(seed)
    A = np.eye(NX) + 0.2 * rng.normal(size=(N, NX, NX))
    B = rng.normal(size=(N, NX, NU))
    c = 0.1 * rng.normal(size=(N, NX))
    Mq, Mr = rng.normal(size=(NX, NX)), rng.normal(size=(NU, NU))
    Q = Mq @ Mq.T / NX
    R = Mr @ Mr.T / NU + 0.1 * np.eye(NU)
    x0 = rng.normal(size=NX)
    box = rng.uniform(0.5, 2.0, size=(N, NU))
    return LQOCP(
        model=AffineModel(*(jnp.asarray(v) for v in (A, B, c))),
        Q=jnp.asarray(Q),
        R=jnp.asarray(R),
        P=jnp.asarray(2 * Q),
        x0=jnp.asarray(x0),
        x_ref=jnp.asarray(rng.normal(size=(N + 1, NX))),
        u_ref=jnp.zeros((N, NU)),
        x_lower=jnp.full((N, NX), -np.inf).at[:, 0].set(-50.0),
        x_upper=jnp.full((N, NX), np.inf).at[:, 0].set(50.0),
        u_lower=jnp.asarray(-box),
        u_upper=jnp.asarray(box),
    )


def sparse_reference(ocp):
    """Clarabel on the uncondensed OCP (states and inputs as variables, dynamics as equalities)."""
    A, B, c = (np.asarray(v) for v in ocp.model)
    Q, R, P = (np.asarray(v) for v in (ocp.Q, ocp.R, ocp.P))
    nz = N * NU + N * NX  # z = (u_0..u_{N-1}, x_1..x_N)
    H = np.zeros((nz, nz))
    q = np.zeros(nz)
    xr, x0 = np.asarray(ocp.x_ref), np.asarray(ocp.x0)
    for k in range(N):
        H[k * NU : (k + 1) * NU, k * NU : (k + 1) * NU] = 2 * R
        W = P if k == N - 1 else Q
        i = N * NU + k * NX
        H[i : i + NX, i : i + NX] = 2 * W
        q[i : i + NX] = -2 * W @ xr[k + 1]
    rows, rhs = [], []
    for k in range(N):  # x_{k+1} - A_k x_k - B_k u_k = c_k
        row = np.zeros((NX, nz))
        row[:, N * NU + k * NX : N * NU + (k + 1) * NX] = np.eye(NX)
        row[:, k * NU : (k + 1) * NU] = -B[k]
        if k > 0:
            row[:, N * NU + (k - 1) * NX : N * NU + k * NX] = -A[k]
            rhs.append(c[k])
        else:
            rhs.append(c[k] + A[0] @ x0)
        rows.append(row)
    Aeq, beq = np.vstack(rows), np.concatenate(rhs)
    lo = np.concatenate([np.asarray(ocp.u_lower).ravel(), np.asarray(ocp.x_lower).ravel()])
    hi = np.concatenate([np.asarray(ocp.u_upper).ravel(), np.asarray(ocp.x_upper).ravel()])
    I = np.eye(nz)
    fh, fl = np.isfinite(hi), np.isfinite(lo)
    Ain = np.vstack([I[fh], -I[fl]])
    bin_ = np.concatenate([hi[fh], -lo[fl]])
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-11
    cones = [clarabel.ZeroConeT(len(beq)), clarabel.NonnegativeConeT(len(bin_))]
    r = clarabel.DefaultSolver(
        sp.csc_matrix(np.triu(H)),
        q,
        sp.csc_matrix(np.vstack([Aeq, Ain])),
        np.concatenate([beq, bin_]),
        cones,
        s,
    ).solve()
    assert str(r.status) == "Solved"
    return np.array(r.x)[: N * NU]


condense_and_solve = jax.jit(lambda ocp: solve_qp(condense(ocp, (0,)), max_iter=100, tol=1e-10))


@settings(max_examples=10, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31 - 1))
def test_condensed_ocp_agrees_with_the_sparse_clarabel_solution(seed):
    ocp = random_ocp(seed)
    sol = condense_and_solve(ocp)
    assert int(sol.status) == QPStatus.SOLVED
    u_ref = sparse_reference(ocp)
    np.testing.assert_allclose(np.asarray(sol.z), u_ref, atol=1e-6 * (1 + np.abs(u_ref).max()))


@settings(max_examples=10, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31 - 1), k=st.integers(0, N - 1))
def test_crossed_ocp_bounds_raise_eagerly_and_fail_when_traced(seed, k):
    ocp = random_ocp(seed)
    bad = ocp._replace(u_lower=ocp.u_lower.at[k, 0].set(ocp.u_upper[k, 0] + 1.0))
    with pytest.raises(ValueError, match="ocp.u_lower"):
        condense(bad)
    assert int(condense_and_solve(bad).status) != QPStatus.SOLVED
