"""The active-set rounds of `solve_qp` (solvers/_active_set_iter.py) against Clarabel: warm
corrections, the cold start, their fallback to the interior point method, vmap and grad."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _refs import ipm_ran
from test_qp import KEYS, clarabel_solve, ocp_qps, to_qp

import jaxmpc
from jaxmpc.solvers import QP, ActiveSetOptions, QPSolution, QPStatus, solve_qp

COLD_ROUNDS = ActiveSetOptions().cold_rounds

# One worker runs this module: its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("test_active_set")

cold = jax.jit(solve_qp)
warm = jax.jit(lambda q, w: solve_qp(q, warm_start=w))


@jax.jit
def rounds(q, y, yb):
    """At most 6 active-set rounds from the active set of ``y, yb`` (``method="active_set"``):
    ``(solution, rounds run)``."""
    zero = jnp.zeros((), jnp.int32)
    w = QPSolution(jnp.zeros_like(q.g), y, yb, zero, zero, zero * 0.0, zero * 0.0)
    s = solve_qp(q, warm_start=w, method="active_set", options=ActiveSetOptions(warm_rounds=6))
    return s, s.iterations


@pytest.fixture(scope="module")
def case():
    """A small OCP-shaped QP (N = 10, n = m = 30) with active rows and boxes, its Clarabel
    solution, and a cold `solve_qp` solution."""
    d = ocp_qps(2, seed=3, N=10)
    d["l"], d["u"] = 0.2 * d["l"], 0.2 * d["u"]  # tighter rows: some active
    qp = to_qp(d, 0)
    ref = clarabel_solve(*(d[k][0] for k in KEYS))
    sol, ran = ipm_ran(lambda: cold(qp))
    assert np.sum(np.asarray(sol.y) != 0) > 0 and np.sum(np.asarray(sol.y_box) != 0) > 0
    return d, qp, ref, sol, ran


def test_cold_start_is_accepted_and_optimal(case):
    """Cold, the active set (the C++ kernel on a CPU, else the rounds from the equality rows
    alone) finds the optimum: SOLVED with no interior point method run, equal to Clarabel."""
    d, qp, ref, sol, ran = case
    assert int(sol.status) == QPStatus.SOLVED and not ran
    np.testing.assert_allclose(np.asarray(sol.z), ref, atol=1e-8)
    assert float(sol.primal_residual) <= 1e-9 and float(sol.dual_residual) <= 1e-9


def test_warm_rounds_correct_a_wrong_active_set(case):
    """Warm starts with a wrong active set (the most active row dropped; an inactive row and a
    free variable's box added): the first round is rejected, later rounds correct the set and
    the result equals Clarabel; `solve_qp` returns it with no interior point method run."""
    d, qp, ref, sol, _ = case
    y, yb = np.asarray(sol.y), np.asarray(sol.y_box)
    drop = y.copy()
    drop[np.argmax(np.abs(y))] = 0.0
    add_row, add_box = y.copy(), yb.copy()
    add_row[np.flatnonzero(y == 0)[:2]] = 1.0
    add_box[np.flatnonzero(yb == 0)[0]] = 1.0
    for y0, yb0 in ((drop, yb), (add_row, yb), (y, add_box)):
        ws, k = rounds(qp, jnp.asarray(y0), jnp.asarray(yb0))
        assert int(ws.status) == QPStatus.SOLVED and 1 < int(k) <= 6, int(k)
        np.testing.assert_allclose(np.asarray(ws.z), ref, atol=1e-8)
        w = sol._replace(y=jnp.asarray(y0), y_box=jnp.asarray(yb0))
        s, ran = ipm_ran(lambda w=w: warm(qp, w))
        assert int(s.status) == QPStatus.SOLVED and not ran
        np.testing.assert_allclose(np.asarray(s.z), ref, atol=1e-8)


def test_rejected_rounds_fall_back_with_certificates():
    """Where no active set passes the check, the interior point method decides: an infeasible
    problem is PRIMAL_INFEASIBLE, an unbounded LP DUAL_INFEASIBLE, cold and warm."""
    f64 = jnp.float64
    infeasible = QP(
        jnp.eye(2, dtype=f64), jnp.zeros(2, f64), jnp.ones((1, 2), f64), jnp.asarray([3.0]),
        jnp.asarray([4.0]), -jnp.ones(2, f64), jnp.ones(2, f64),
    )  # fmt: skip
    unbounded = QP(
        jnp.zeros((2, 2), f64), jnp.asarray([-1.0, 0.0]), jnp.asarray([[0.0, 1.0]]),
        jnp.asarray([-1.0]), jnp.asarray([1.0]), jnp.full(2, -jnp.inf), jnp.full(2, jnp.inf),
    )  # fmt: skip
    for qp, status in (
        (infeasible, QPStatus.PRIMAL_INFEASIBLE),
        (unbounded, QPStatus.DUAL_INFEASIBLE),
    ):
        assert int(cold(qp).status) == status
        zero = QPSolution(jnp.zeros(2), jnp.zeros(1), jnp.zeros(2), *cold(qp)[3:])
        assert int(warm(qp, zero).status) == status
    # More corrections than the cap allows: cold rounds are rejected, the IPM solves it.
    assert COLD_ROUNDS >= 2


def test_vmap_and_grad(case):
    """Batched (the vmap rule: the kernel for the batch on a CPU, else the interior point
    method): same optimum to the tolerance. The implicit derivative of the cold active-set
    answer matches central differences and the batched one."""
    d, qp, ref, sol, _ = case
    qps = to_qp(d)
    bat, ran = ipm_ran(lambda: jax.jit(jax.vmap(solve_qp))(qps))
    kernel = jaxmpc.native.available() and jax.default_backend() == "cpu"
    assert np.all(np.asarray(bat.status) == QPStatus.SOLVED)
    assert ran != kernel  # the kernel answers the batch; elsewhere the interior point method
    if kernel:  # its iterations: the sides it added
        assert int(bat.iterations[0]) > 0
    np.testing.assert_allclose(np.asarray(bat.z[0]), ref, atol=1e-8)
    v = jnp.asarray(np.random.default_rng(1).normal(size=qp.g.shape))

    def f(g, q=qp):
        return jnp.dot(v, solve_qp(q._replace(g=g)).z)

    grad = jax.jit(jax.grad(f))(qp.g)
    g_bat = jax.jit(jax.vmap(jax.grad(f), in_axes=(0, 0)))(qps.g, qps)
    np.testing.assert_allclose(np.asarray(g_bat[0]), np.asarray(grad), rtol=1e-6, atol=1e-8)
    h = 1e-6
    fd = (f(qp.g + h * v) - f(qp.g - h * v)) / (2 * h)
    assert abs(jnp.vdot(grad, v) - fd) <= 1e-5 * max(1.0, abs(fd))


def test_box_sides_alone_are_solved_in_closed_form():
    """No row active at the optimum (loose rows, some boxes binding): `min 1/2 ||z - c||^2`
    has the optimum `clip(c, lb, ub)` in closed form. Cold, the rounds find it (the unconstrained
    round, then the violated boxes fixed) with no interior point iteration; warm from its own
    multipliers, the first round is accepted."""
    n = 6
    c = jnp.array([2.0, -3.0, 0.5, 0.1, -0.2, 1.5])
    lb, ub = -jnp.ones(n), jnp.ones(n)
    C = jnp.tril(jnp.ones((3, n)))
    qp = QP(jnp.eye(n), -c, C, -100.0 * jnp.ones(3), 100.0 * jnp.ones(3), lb, ub)
    expected = np.clip(np.asarray(c), -1.0, 1.0)
    sol, ran = ipm_ran(lambda: cold(qp))
    assert int(sol.status) == QPStatus.SOLVED and not ran
    np.testing.assert_allclose(np.asarray(sol.z), expected, atol=1e-12)
    np.testing.assert_allclose(np.asarray(sol.y), 0.0, atol=0.0)
    # Box multipliers: y_box = -(z - c) = c - z on the binding sides.
    np.testing.assert_allclose(np.asarray(sol.y_box), np.asarray(c) - expected, atol=1e-12)
    ws, k = rounds(qp, sol.y, sol.y_box)
    assert int(ws.status) == QPStatus.SOLVED and int(k) == 1
    np.testing.assert_allclose(np.asarray(ws.z), expected, atol=1e-12)
