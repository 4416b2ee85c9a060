"""Tests of the batched QP method (`solve_qp(..., method="admm")`) against Clarabel, across
jit/vmap/grad, float64 and float32, with infeasible, unbounded and non-finite problems."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_qp import KEYS, clarabel_solve, ocp_qps, random_qps, to_qp

from jaxmpc.solvers import admm
from jaxmpc.solvers.qp import QP, QPStatus, solve_qp

# One worker runs this module: its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("test_qp_batched")

B = 12
batched = jax.jit(jax.vmap(lambda q: solve_qp(q, max_iter=2000, method="admm")))
single = jax.jit(lambda q: solve_qp(q, max_iter=2000, method="admm"))


@pytest.fixture(scope="module", params=["ocp", "random"])
def problems(request):
    d = ocp_qps(B) if request.param == "ocp" else random_qps(B)
    ref = np.stack([clarabel_solve(*(d[k][b] for k in KEYS)) for b in range(B)])
    return request.param, d, ref


@pytest.mark.parametrize("dtype, bound", [(jnp.float64, 1e-6), (jnp.float32, 1e-3)])
def test_against_clarabel(problems, dtype, bound):
    name, d, ref = problems
    sol = batched(to_qp(d, dtype=dtype))
    status = np.asarray(sol.status)
    assert np.all(status == QPStatus.SOLVED), (name, status)
    err = np.max(np.abs(np.asarray(sol.z, np.float64) - ref))
    print(f"{name} {jnp.dtype(dtype).name}: max |z - clarabel| {err:.2e}")
    assert err <= bound
    # SOLVED means the KKT check passed: stationarity and feasibility to tol (relative).
    assert np.all(np.asarray(sol.dual_residual) <= 1e-4 * (1 + np.abs(d["g"]).max()))
    assert np.all(np.asarray(sol.primal_residual) <= 1e-4)


def test_single_matches_vmap():
    d = ocp_qps(2, seed=3)
    both = batched(to_qp(d))
    one = single(to_qp(d, 1))
    assert int(one.status) == QPStatus.SOLVED
    np.testing.assert_allclose(np.asarray(one.z), np.asarray(both.z[1]), atol=1e-9)


def test_multipliers_match_ipm():
    d = random_qps(1, seed=5)
    qp = to_qp(d, 0)
    a = single(qp)
    b = jax.jit(solve_qp)(qp)
    assert int(a.status) == int(b.status) == QPStatus.SOLVED
    np.testing.assert_allclose(np.asarray(a.y), np.asarray(b.y), atol=1e-6)
    np.testing.assert_allclose(np.asarray(a.y_box), np.asarray(b.y_box), atol=1e-6)


def test_gradient_against_finite_differences():
    d = ocp_qps(1, seed=7)
    qp = to_qp(d, 0)
    w = jnp.asarray(np.random.default_rng(0).normal(size=qp.g.shape))

    def f(g, u):
        return jnp.dot(w, single(qp._replace(g=g, u=u)).z)

    dg, du = jax.grad(f, argnums=(0, 1))(qp.g, qp.u)
    rng = np.random.default_rng(1)
    for direction in range(2):
        vg = jnp.asarray(rng.normal(size=qp.g.shape))
        vu = jnp.asarray(rng.normal(size=qp.u.shape)) * direction
        h = 1e-6
        fd = (f(qp.g + h * vg, qp.u + h * vu) - f(qp.g - h * vg, qp.u - h * vu)) / (2 * h)
        an = jnp.dot(dg, vg) + jnp.dot(du, vu)
        np.testing.assert_allclose(float(an), float(fd), rtol=1e-4, atol=1e-7)


def _box_qp(n=4, m=2):
    return QP(
        H=jnp.eye(n),
        g=jnp.ones(n),
        C=jnp.ones((m, n)),
        l=jnp.zeros(m),
        u=jnp.ones(m),
        lb=-jnp.ones(n),
        ub=jnp.ones(n),
    )


def test_primal_infeasible():
    qp = _box_qp()._replace(l=jnp.array([5.0, 0.0]), u=jnp.array([6.0, 1.0]))  # sum z <= 4
    assert int(single(qp).status) == QPStatus.PRIMAL_INFEASIBLE


def test_dual_infeasible():
    n = 4
    qp = _box_qp(n)._replace(H=jnp.zeros((n, n)), lb=jnp.full(n, -jnp.inf), ub=jnp.full(n, jnp.inf))
    qp = qp._replace(C=jnp.ones((2, n)) * jnp.array([[1.0], [0.0]]), l=-jnp.ones(2) * jnp.inf)
    assert int(single(qp).status) == QPStatus.DUAL_INFEASIBLE


def test_non_finite_data():
    qp = _box_qp()
    bad = single(qp._replace(g=qp.g.at[1].set(jnp.nan)))
    assert int(bad.status) == QPStatus.NUMERICAL_ERROR
    assert int(single(qp).status) == QPStatus.SOLVED


def test_bad_method_and_options():
    with pytest.raises(ValueError, match="method"):
        solve_qp(_box_qp(), method="osqp")
    with pytest.raises(TypeError, match="options"):
        admm.solve(_box_qp(), options={"rho": 1.0})
    with pytest.raises(ValueError, match="check_every"):
        admm.solve(_box_qp(), options=admm.ADMMOptions(check_every=1))


def test_block_inverse_matches_cholesky():
    rng = np.random.default_rng(2)
    M = rng.normal(size=(40, 40))
    K = jnp.asarray(M @ M.T + 0.5 * np.eye(40))
    ref = np.linalg.inv(np.asarray(K))
    for method in ("cholesky", "block"):
        np.testing.assert_allclose(np.asarray(admm.spd_inverse(K, method)), ref, atol=1e-9)
