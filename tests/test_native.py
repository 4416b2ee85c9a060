"""The native CPU kernels (`jaxmpc.native`) against their JAX counterparts and Clarabel."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _refs import in_ci
from test_qp import KEYS, clarabel_solve, ocp_qps, random_qps, solve, to_qp

from jaxmpc import native
from jaxmpc.linearize import AffineModel
from jaxmpc.ocp import LQOCP, _condense, _condense_native, condense
from jaxmpc.solvers import _active_set, _native_qp, _scaling
from jaxmpc.solvers.qp import QP, QPStatus, solve_qp

pytestmark = pytest.mark.xdist_group("test_qp")


def test_kernels_are_built():
    """In CI the install must have compiled the kernels (a silent fallback would leave every
    comparison below skipped); elsewhere a machine without a compiler skips."""
    if not native.available():
        if in_ci():
            pytest.fail("jaxmpc.native is not built: setup.py's extension failed to compile")
        pytest.skip("jaxmpc.native is not built here")
    assert native.available(np.float32)
    assert not native.available(np.float16)


needs_native = pytest.mark.skipif(not native.available(), reason="jaxmpc.native not built")


def random_ocp(rng, N, nx, nu, dtype=np.float64):
    def spd(k):
        M = rng.normal(size=(k, k))
        return M @ M.T / k + 0.1 * np.eye(k)

    A = np.eye(nx) + 0.3 * rng.normal(size=(N, nx, nx)) / np.sqrt(nx)
    fields = dict(
        model=AffineModel(A, rng.normal(size=(N, nx, nu)), 0.1 * rng.normal(size=(N, nx))),
        Q=spd(nx) + 0.2 * rng.normal(size=(nx, nx)),  # asymmetric: only its symmetric part counts
        R=spd(nu),
        P=spd(nx),
        x0=rng.normal(size=nx),
        x_ref=rng.normal(size=(N + 1, nx)),
        u_ref=rng.normal(size=(N, nu)),
        x_lower=-1 - rng.uniform(size=(N, nx)),
        x_upper=1 + rng.uniform(size=(N, nx)),
        u_lower=-1 - rng.uniform(size=(N, nu)),
        u_upper=1 + rng.uniform(size=(N, nu)),
    )
    return jax.tree.map(lambda x: jnp.asarray(x, dtype), LQOCP(**fields))


def assert_qps_close(a: QP, b: QP, rtol):
    for name, x, y in zip(QP._fields, a, b, strict=True):
        scale = max(1.0, float(jnp.max(jnp.abs(y))))
        err = float(jnp.max(jnp.abs(x - y))) / scale
        assert err <= rtol, f"{name}: relative difference {err:.2e} > {rtol:.0e}"


@needs_native
@pytest.mark.parametrize(
    "N, nx, nu, rows", [(1, 2, 1, (0,)), (7, 5, 3, (0, 1, 2)), (12, 4, 2, None), (30, 6, 3, (5, 1))]
)
def test_native_condense_equals_jax(N, nx, nu, rows):
    rng = np.random.default_rng(N + nx)
    ocp = random_ocp(rng, N, nx, nu)
    rows_t = tuple(range(nx)) if rows is None else rows
    native_qp = jax.jit(_condense_native, static_argnums=1)(ocp, rows_t)
    assert_qps_close(native_qp, jax.jit(_condense, static_argnums=1)(ocp, rows_t), 1e-12)
    # The public function takes the kernel on this CPU.
    hlo = jax.jit(condense, static_argnums=1).lower(ocp, rows).as_text()
    assert native.target("condense", np.float64) in hlo


@needs_native
def test_native_condense_batched_float32_and_tangents():
    rng = np.random.default_rng(3)
    ocps = [random_ocp(rng, 9, 4, 2) for _ in range(3)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *ocps)
    rows = (0, 2)
    stacked = jax.jit(jax.vmap(lambda o: condense(o, rows)))(batch)
    for k, o in enumerate(ocps):
        assert_qps_close(QP(*(x[k] for x in stacked)), _condense(o, rows), 1e-12)
    o32 = jax.tree.map(lambda x: x.astype(jnp.float32), ocps[0])
    q32 = jax.jit(lambda o: condense(o, rows))(o32)
    assert q32.H.dtype == jnp.float32
    assert_qps_close(q32, _condense(ocps[0], rows), 1e-4)
    # Tangents (forward and reverse) are the JAX version's.
    t = jax.tree.map(lambda x: jnp.asarray(np.random.default_rng(4).normal(size=x.shape)), ocps[0])
    _, dq = jax.jvp(lambda o: condense(o, rows), (ocps[0],), (t,))
    _, dq_ref = jax.jvp(lambda o: _condense(o, rows), (ocps[0],), (t,))
    assert_qps_close(dq, dq_ref, 1e-12)
    grad = jax.grad(lambda o: jnp.sum(condense(o, rows).H ** 2))(ocps[0])
    grad_ref = jax.grad(lambda o: jnp.sum(_condense(o, rows).H ** 2))(ocps[0])
    np.testing.assert_allclose(grad.model.A, grad_ref.model.A, rtol=1e-10)


kernel = jax.jit(_native_qp.solve, static_argnames=("tol", "max_iter"))
check = jax.jit(
    lambda qp, ws: _active_set.check(
        _active_set.prepare(qp, 1e-9),
        _active_set.Sides(ws.act_lo > 0, ws.act_hi > 0),
        ws.z,
        ws.y,
        ws.y_box,
    )  # fmt: skip
)


@needs_native
@pytest.mark.parametrize("gen", [ocp_qps, random_qps])
def test_dual_active_set_against_clarabel(gen):
    """Strictly convex QPs, with equality rows, one-sided and infinite bounds (random_qps) or
    the OCP's cumulative rows (ocp_qps): the kernel is accepted and optimal."""
    d = gen(12)
    for b in range(12):
        qp = _scaling.drop_huge_bounds(to_qp(d, b))
        ws = kernel(qp, tol=1e-9)
        assert bool(ws.ok), f"instance {b}: kernel rejected"
        z_ref = clarabel_solve(*(d[k][b] for k in KEYS))
        assert np.max(np.abs(np.asarray(ws.z) - z_ref)) <= 1e-7
        # Its own check (C++) agrees with the JAX check of the rounds.
        ref = check(qp, ws)
        assert bool(ref.ok)
        np.testing.assert_allclose(ws.primal_residual, ref.primal_residual, atol=1e-14)
        np.testing.assert_allclose(ws.dual_residual, ref.dual_residual, rtol=1e-6, atol=1e-14)
        sol = solve(to_qp(d, b))  # test_qp's jitted solve_qp (compiled once per shape)
        assert int(sol.status) == QPStatus.SOLVED
        np.testing.assert_allclose(sol.z, ws.z, atol=1e-12)


@needs_native
def test_unfinished_kernel_is_rejected_like_the_jax_check():
    """Stopped after one added side, the kernel's answer is infeasible: its check says so, as
    the JAX check does, with the same primal residual; `solve_qp` still solves."""
    d = ocp_qps(4, seed=5)
    rejected = 0
    for b in range(4):
        qp = _scaling.drop_huge_bounds(to_qp(d, b))
        full = kernel(qp, tol=1e-9)
        active = int(jnp.sum(full.act_lo) + jnp.sum(full.act_hi))
        if active < 3:
            continue
        ws = kernel(qp, tol=1e-9, max_iter=1)
        ref = check(qp, ws)
        assert not bool(ws.ok) and not bool(ref.ok)
        np.testing.assert_allclose(ws.primal_residual, ref.primal_residual, rtol=1e-12)
        rejected += 1
    assert rejected >= 2


@needs_native
def test_kernel_failures_fall_back_to_the_interior_point_method():
    """A singular Hessian (an LP) and an infeasible problem: the kernel rejects them, and
    `solve_qp` still returns the right status (the interior point method's)."""
    n = 6
    lp = QP(
        H=jnp.zeros((n, n)), g=jnp.arange(1.0, n + 1), C=jnp.ones((1, n)),
        l=jnp.array([1.0]), u=jnp.array([2.0]), lb=jnp.zeros(n), ub=jnp.ones(n),
    )  # fmt: skip
    assert not bool(kernel(lp, tol=1e-9).ok)
    sol = solve_qp(lp)
    assert int(sol.status) == QPStatus.SOLVED
    np.testing.assert_allclose(sol.z, np.eye(n)[0], atol=1e-7)  # all weight on the cheapest
    infeasible = QP(
        H=jnp.eye(2), g=jnp.zeros(2), C=jnp.array([[1.0, 1.0]]), l=jnp.array([3.0]),
        u=jnp.array([4.0]), lb=jnp.zeros(2), ub=jnp.ones(2),
    )  # fmt: skip
    assert not bool(kernel(infeasible, tol=1e-9).ok)
    assert int(solve_qp(infeasible).status) == QPStatus.PRIMAL_INFEASIBLE


@needs_native
def test_kernel_float32():
    d = ocp_qps(3, seed=6)
    for b in range(3):
        z32 = solve(to_qp(d, b, jnp.float32))
        assert z32.z.dtype == jnp.float32 and int(z32.status) == QPStatus.SOLVED
        z_ref = clarabel_solve(*(d[k][b] for k in KEYS))
        assert np.max(np.abs(np.asarray(z32.z, np.float64) - z_ref)) <= 1e-3


@needs_native
def test_kernel_is_lowered_for_the_cpu_only():
    qp = to_qp(ocp_qps(1), 0)
    traced = jax.jit(solve_qp).trace(qp)
    name = native.target("dual_active_set", np.float64)
    assert name in traced.lower().as_text()
    assert name not in traced.lower(lowering_platforms=("cuda",)).as_text()
