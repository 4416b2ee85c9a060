"""The native CPU kernels (`jaxmpc.native`) against their JAX counterparts and Clarabel."""

import functools
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _refs import in_ci
from test_qp import KEYS, clarabel_solve, ocp_qps, random_qps, solve, to_qp

from jaxmpc import native
from jaxmpc.linearize import AffineModel
from jaxmpc.ocp import LQOCP, condense, condense_kernel, condense_xla

# The JAX acceptance test the C++ one mirrors (private: allowed here only, until it has a
# public name).
from jaxmpc.solvers import accept
from jaxmpc.solvers.qp import QP, QPStatus, solve_qp
from jaxmpc.solvers.settings import NO_BOUND, ROUNDOFF_EPS, TOL_FLOOR_EPS, floor_tol

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.xdist_group("test_qp")


def drop_huge_bounds(qp):
    """Bounds of magnitude >= 1e20 as none (the contract's rule, written here again)."""
    big = 1e20
    lower = lambda b: jnp.where(b <= -big, -jnp.inf, b)  # noqa: E731
    upper = lambda b: jnp.where(b >= big, jnp.inf, b)  # noqa: E731
    return qp._replace(l=lower(qp.l), u=upper(qp.u), lb=lower(qp.lb), ub=upper(qp.ub))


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
    native_qp = jax.jit(condense_kernel, static_argnums=1)(ocp, rows_t)
    assert_qps_close(native_qp, jax.jit(condense_xla, static_argnums=1)(ocp, rows_t), 1e-12)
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
        assert_qps_close(QP(*(x[k] for x in stacked)), condense_xla(o, rows), 1e-12)
    o32 = jax.tree.map(lambda x: x.astype(jnp.float32), ocps[0])
    q32 = jax.jit(lambda o: condense(o, rows))(o32)
    assert q32.H.dtype == jnp.float32
    assert_qps_close(q32, condense_xla(ocps[0], rows), 1e-4)
    # Tangents (forward and reverse) are the JAX version's.
    t = jax.tree.map(lambda x: jnp.asarray(np.random.default_rng(4).normal(size=x.shape)), ocps[0])
    _, dq = jax.jvp(lambda o: condense(o, rows), (ocps[0],), (t,))
    _, dq_ref = jax.jvp(lambda o: condense_xla(o, rows), (ocps[0],), (t,))
    assert_qps_close(dq, dq_ref, 1e-12)
    grad = jax.grad(lambda o: jnp.sum(condense(o, rows).H ** 2))(ocps[0])
    grad_ref = jax.grad(lambda o: jnp.sum(condense_xla(o, rows).H ** 2))(ocps[0])
    np.testing.assert_allclose(grad.model.A, grad_ref.model.A, rtol=1e-10)


# The kernel through its raw FFI call (as jaxmpc/solvers/_native_qp.py calls it): these tests
# hold the C++ kernel to its own contract, whatever the Python wrapper does with the outputs.


class Raw(NamedTuple):
    z: np.ndarray
    y: np.ndarray
    act_lo: np.ndarray
    act_hi: np.ndarray
    residuals: np.ndarray  # (accepted 1/0, primal residual, dual residual)
    status: int
    iterations: int

    @property
    def ok(self) -> bool:
        return bool(self.residuals[0] > 0)

    @property
    def primal_residual(self):
        return self.residuals[1]

    @property
    def dual_residual(self):
        return self.residuals[2]


def qp_solve_call(H, g, C, lo, hi, tol, max_iter, stages=1, ipm_max_iter=0):
    """One raw call of the native ``qp_solve`` target on ``H (n, n)``, ``g (n,)``, ``C (m, n)``,
    ``lo, hi (m + n,)`` (under ``jax.vmap``: the whole batch in one call); ``stages=1``: the
    active-set kernel alone, as jaxmpc/solvers/_native_qp.py's ``KERNEL``. Its seven outputs
    ``(z, y, act_lo, act_hi, residuals, status, iterations)``."""
    n, p, dtype = g.shape[-1], lo.shape[-1], g.dtype
    vec = lambda size: jax.ShapeDtypeStruct((size,), dtype)  # noqa: E731
    scalar = jax.ShapeDtypeStruct((), jnp.int32)
    call = jax.ffi.ffi_call(
        native.target("qp_solve", dtype),
        (vec(n), vec(p), vec(p), vec(p), vec(3), scalar, scalar),
        vmap_method="broadcast_all",
    )
    return call(
        H, g, C, lo, hi, tol=np.float64(tol), max_iter=np.int64(max_iter),
        ipm_max_iter=np.int64(ipm_max_iter), stages=np.int64(stages),
    )  # fmt: skip


@functools.partial(jax.jit, static_argnames=("tol", "max_iter"))
def _call(H, g, C, l, u, lb, ub, tol, max_iter):
    return qp_solve_call(H, g, C, jnp.concatenate([l, lb]), jnp.concatenate([u, ub]), tol, max_iter)


def raw(qp, tol=1e-9, max_iter=None) -> Raw:
    """One kernel call on ``qp`` as given (huge bounds are the kernel's to drop), exactly as
    jaxmpc/solvers/_native_qp.py makes it (default ``max_iter`` too)."""
    qp = QP(*(jnp.asarray(x) for x in qp))
    n, m = qp.g.shape[0], qp.C.shape[0]
    max_iter = 2 * (m + n) + 10 if max_iter is None else max_iter
    out = _call(*qp, tol=float(tol), max_iter=int(max_iter))
    z, y, act_lo, act_hi, res, status, its = (np.asarray(x) for x in out)
    return Raw(z, y, act_lo, act_hi, res, int(status), int(its))


kernel = raw
# The JAX acceptance test of a kernel answer, at the floored tol; `convex`: the kernel's
# Cholesky factorization succeeded (its status is not NUMERICAL_ERROR).
check = jax.jit(
    lambda qp, z, y, convex=True: accept(
        qp, z, y, floor_tol(1e-9, z.dtype), jnp.asarray(convex)
    )  # fmt: skip
)


def check_ws(qp, ws):
    return check(qp, jnp.asarray(ws.z), jnp.asarray(ws.y))


@needs_native
@pytest.mark.parametrize("gen", [ocp_qps, random_qps])
def test_dual_active_set_against_clarabel(gen):
    """Strictly convex QPs, with equality rows, one-sided and infinite bounds (random_qps) or
    the OCP's cumulative rows (ocp_qps): the kernel is accepted and optimal."""
    d = gen(12)
    for b in range(12):
        qp = drop_huge_bounds(to_qp(d, b))
        ws = kernel(qp, tol=1e-9)
        assert ws.ok and ws.status == QPStatus.SOLVED, f"instance {b}: kernel rejected"
        z_ref = clarabel_solve(*(d[k][b] for k in KEYS))
        assert np.max(np.abs(np.asarray(ws.z) - z_ref)) <= 1e-7
        # Its own check (C++) agrees with the JAX acceptance test.
        ref = check_ws(qp, ws)
        assert bool(ref.ok)
        np.testing.assert_allclose(ws.primal_residual, ref.primal_residual, atol=1e-14)
        np.testing.assert_allclose(ws.dual_residual, ref.dual_residual, rtol=1e-6, atol=1e-14)
        sol = solve(to_qp(d, b))  # test_qp's jitted solve_qp (compiled once per shape)
        assert int(sol.status) == QPStatus.SOLVED
        np.testing.assert_allclose(sol.z, ws.z, atol=1e-12)


@needs_native
def test_unfinished_kernel_is_rejected_like_the_jax_check():
    """Stopped after one added side, the kernel's answer is infeasible: its check (C++,
    qp_check.h) says so, as the JAX acceptance test (`jaxmpc.solvers.accept`) does, with the same
    primal and dual residuals."""
    d = ocp_qps(4, seed=5)
    rejected = 0
    for b in range(4):
        qp = drop_huge_bounds(to_qp(d, b))
        full = kernel(qp, tol=1e-9)
        active = int(jnp.sum(full.act_lo) + jnp.sum(full.act_hi))
        if active < 3:
            continue
        ws = kernel(qp, tol=1e-9, max_iter=1)
        ref = check_ws(qp, ws)
        assert not bool(ws.ok) and not bool(ref.ok)
        np.testing.assert_allclose(ws.primal_residual, ref.primal_residual, rtol=1e-12)
        np.testing.assert_allclose(ws.dual_residual, ref.dual_residual, rtol=1e-6, atol=1e-14)
        assert int(raw(qp, tol=1e-9, max_iter=1).status) == QPStatus.MAX_ITER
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
    name = native.target("qp_solve", np.float64)  # the kernel, then the C++ IPM
    assert name in traced.lower().as_text()
    assert name not in traced.lower(lowering_platforms=("cuda",)).as_text()


def box_qp(n, lb, ub, g=None, dtype=np.float64):
    return QP(
        H=np.eye(n, dtype=dtype), g=np.zeros(n, dtype) if g is None else np.asarray(g, dtype),
        C=np.zeros((0, n), dtype), l=np.zeros(0, dtype), u=np.zeros(0, dtype),
        lb=np.asarray(lb, dtype), ub=np.asarray(ub, dtype),
    )  # fmt: skip


def numpy_accepts(qp, z, y, tol):
    """The acceptance test written out in numpy (independently of qp_check.h and
    _acceptance.py): per row primal test, per column stationarity, per side complementarity."""
    H, g, C, l, u, lb, ub = (np.asarray(x, np.float64) for x in qp)
    dtype = np.asarray(qp.g).dtype
    eps = np.finfo(dtype).eps
    tol, rho = max(tol, 100 * eps), 100 * eps
    n = g.size
    A = np.vstack([C, np.eye(n)])
    lo = np.where(np.concatenate([l, lb]) <= -1e20, -np.inf, np.concatenate([l, lb]))
    hi = np.where(np.concatenate([u, ub]) >= 1e20, np.inf, np.concatenate([u, ub]))
    a, mag = A @ z, np.abs(A) @ np.abs(z)
    scale = np.minimum(1.0, np.abs(A).max(axis=1))
    y_scale = 1 + np.abs(y).max(initial=0)
    ok = True
    for bound, viol, mult in ((lo, lo - a, np.maximum(-y, 0)), (hi, a - hi, np.maximum(y, 0))):
        fin = np.isfinite(bound)
        b = np.where(fin, bound, 0)
        ok &= bool(np.all(viol[fin] <= (tol * (scale + np.abs(b)) + rho * mag)[fin]))
        slack = np.where(fin, np.maximum(-viol, 0) / (scale + np.abs(b) + mag), 1.0)
        ok &= bool(np.all(mult / y_scale * slack <= tol))
    Hs = (H + H.T) / 2
    r = Hs @ z + g + A.T @ y
    d_scale = np.maximum.reduce([np.abs(g), np.abs(Hs) @ np.abs(z), np.abs(A).T @ np.abs(y)])
    lim = tol * (1 + d_scale)
    return ok and bool(np.all(np.abs(r) <= lim))


def test_header_constants_equal_settings():
    """qp_status.h's numbers and status codes are settings.py's and status.py's."""
    text = (ROOT / "jaxmpc/native/src/qp_status.h").read_text()
    for name, value in (
        ("NO_BOUND", NO_BOUND), ("TOL_FLOOR_EPS", TOL_FLOOR_EPS), ("ROUNDOFF_EPS", ROUNDOFF_EPS)
    ):  # fmt: skip
        found = re.search(rf"constexpr double {name} = ([0-9.eE+-]+);", text)
        assert found, name
        assert float(found.group(1)) == float(value), name
    codes = dict(re.findall(r"^  ([A-Z_]+) = (\d+),", text, flags=re.M))
    assert {"SOLVED", "MAX_ITER", "NUMERICAL_ERROR"} <= set(codes)
    for name, code in codes.items():
        assert int(code) == QPStatus[name], name


@needs_native
@pytest.mark.parametrize("loose", [1e9, 1e19])
def test_loose_bound_loosens_no_other_row(loose):
    """A loose finite bound on one box side, another side violated by 0.5 (the kernel stopped
    before adding it): rejected, by the C++ test and the JAX one. Left to run, the kernel does
    not stop early either: it satisfies the violated side."""
    qp = box_qp(3, lb=[0.5, -loose, -1.0], ub=[2.0, 1.0, 1.0])
    early = raw(qp, max_iter=0)
    assert not early.ok and early.status == QPStatus.MAX_ITER
    assert not bool(check(drop_huge_bounds(qp), early.z, early.y).ok)
    full = raw(qp)
    assert full.ok and full.status == QPStatus.SOLVED
    np.testing.assert_allclose(full.z, [0.5, 0.0, 0.0], atol=1e-12)
    assert numpy_accepts(qp, full.z, full.y, 1e-9)


@needs_native
def test_infeasible_with_a_huge_box_is_not_accepted():
    """z0 + z1 in [3, 4] with z0, z1 in [0, 1]: infeasible; a third variable boxed by 1e19
    once loosened every row's limit (tol (1 + 1e19))."""
    qp = QP(
        H=np.eye(3), g=np.zeros(3), C=np.array([[1.0, 1.0, 0.0]]), l=np.array([3.0]),
        u=np.array([4.0]), lb=np.array([0.0, 0.0, -1e19]), ub=np.array([1.0, 1.0, 1e19]),
    )  # fmt: skip
    out = raw(qp)
    assert not out.ok and out.status != QPStatus.SOLVED
    assert out.residuals[1] >= 1.0 - 1e-12  # the primal residual: at least the gap
    assert not bool(check(drop_huge_bounds(qp), out.z, out.y).ok)


@needs_native
@pytest.mark.parametrize("field", ["l", "u", "lb", "ub"])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_nan_bound_is_a_numerical_error(field, dtype):
    qp = QP(
        H=np.eye(2, dtype=dtype), g=np.ones(2, dtype), C=np.ones((1, 2), dtype),
        l=np.array([-1.0], dtype), u=np.array([1.0], dtype), lb=-np.ones(2, dtype),
        ub=np.ones(2, dtype),
    )  # fmt: skip
    assert raw(qp).status == QPStatus.SOLVED
    bad = np.array(getattr(qp, field))
    bad[0] = np.nan
    out = raw(qp._replace(**{field: bad}))
    assert out.status == QPStatus.NUMERICAL_ERROR and not out.ok
    assert not bool(check(qp._replace(**{field: jnp.asarray(bad)}), out.z, out.y).ok)


@needs_native
@pytest.mark.parametrize("field", ["H", "g", "C"])
def test_nan_data_is_a_numerical_error(field):
    qp = box_qp(2, lb=[-1.0, -1.0], ub=[1.0, 1.0], g=[1.0, 1.0])._replace(C=np.ones((1, 2)))
    qp = qp._replace(l=np.array([-1.0]), u=np.array([1.0]))
    bad = np.array(getattr(qp, field), np.float64)
    bad.flat[0] = np.nan
    out = raw(qp._replace(**{field: bad}))
    assert out.status == QPStatus.NUMERICAL_ERROR and not out.ok


@needs_native
def test_indefinite_hessian_is_not_accepted():
    """H = diag(1, -1) on a box: the minimum exists (z1 at a bound) but the kernel's
    convexity proof (its Cholesky factorization) fails: NUMERICAL_ERROR, never SOLVED."""
    qp = box_qp(2, lb=[-1.0, -1.0], ub=[1.0, 1.0], g=[0.5, 0.1])._replace(H=np.diag([1.0, -1.0]))
    out = raw(qp)
    assert out.status == QPStatus.NUMERICAL_ERROR and not out.ok
    # The candidate z1 = -1 would pass every row and column test: only convexity rejects it.
    z, y = np.array([-0.5, -1.0]), np.array([0.0, -1.1])
    assert numpy_accepts(qp, z, y, 1e-9)
    assert bool(check(qp, jnp.asarray(z), jnp.asarray(y), convex=True).ok)
    assert not bool(check(qp, jnp.asarray(z), jnp.asarray(y), convex=False).ok)


def scaled_qp(seed, n=8, m=6):
    """A random strictly convex QP whose rows are scaled by 1e-6..1e6 (bounds with them)."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    H = M @ M.T / n + 0.1 * np.eye(n)
    g = rng.normal(size=n)
    s = 10.0 ** rng.uniform(-6, 6, size=m)
    C = s[:, None] * rng.normal(size=(m, n))
    z0 = rng.normal(size=n)
    cz = C @ z0
    l = cz - s * rng.uniform(0, 1, size=m)
    u = cz + s * rng.uniform(0, 1, size=m)
    l[0] = u[0] = cz[0]  # one equality row
    u[1] = np.inf  # one one-sided row
    lb, ub = z0 - rng.uniform(0, 2, size=n), z0 + rng.uniform(0, 2, size=n)
    return QP(H, g, C, l, u, lb, ub)


@needs_native
def test_scaled_rows_per_row_test_and_clarabel():
    """Rows scaled by 1e-6..1e6: every accepted answer passes the per-row test (numpy) and has
    Clarabel's objective to 1e-6 relative."""
    accepted = 0
    for seed in range(40):
        qp = scaled_qp(seed)
        out = raw(qp)
        assert out.ok == (out.status == QPStatus.SOLVED)
        if not out.ok:
            continue
        accepted += 1
        assert numpy_accepts(qp, out.z, out.y, 1e-9), f"seed {seed}"
        z_ref = clarabel_solve(*qp)
        f, f_ref = (0.5 * z @ qp.H @ z + qp.g @ z for z in (out.z, z_ref))
        assert abs(f - f_ref) <= 1e-6 * max(1.0, abs(f_ref)), f"seed {seed}"
    assert accepted >= 30, accepted


@needs_native
def test_duplicated_equality_row_float32():
    """The same equality row twice (dependent active rows) in float32 at tol=1e-9 (below the
    float32 floor): SOLVED, not MAX_ITER."""
    for seed in range(5):
        rng = np.random.default_rng(seed)
        M = rng.normal(size=(4, 4))
        row = rng.normal(size=4)
        b = rng.normal()
        qp = QP(
            H=M @ M.T / 4 + 0.1 * np.eye(4), g=10 * rng.normal(size=4),
            C=np.stack([row, row, rng.normal(size=4)]), l=np.array([b, b, -np.inf]),
            u=np.array([b, b, 0.0]), lb=-np.full(4, 10.0), ub=np.full(4, 10.0),
        )  # fmt: skip
        qp32 = QP(*(np.asarray(x, np.float32) for x in qp))
        out = raw(qp32, tol=1e-9)
        assert out.status == QPStatus.SOLVED and out.ok, (seed, out.status)
        z_ref = clarabel_solve(*qp)
        np.testing.assert_allclose(out.z, z_ref, atol=1e-3)


EMPTY_SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from jaxmpc import native
    assert native.available(), native.status()
    f = jnp.float64
    N, nx, nu, rows = 4, 3, 0, (0, 2)
    r = len(rows)
    rng = np.random.default_rng(0)
    A = rng.normal(size=(N, nx, nx))
    c, x0 = rng.normal(size=(N, nx)), rng.normal(size=nx)
    lower, upper = -np.ones((N, nx)), np.ones((N, nx))
    args = (A, np.zeros((N, nx, nu)), c, x0, np.eye(nx), np.zeros((0, 0)), np.eye(nx),
            np.zeros((N + 1, nx)), np.zeros((N, 0)), lower, upper)
    shapes = ((0, 0), (0,), (N * r, 0), (N * r,), (N * r,))
    call = jax.ffi.ffi_call(native.target("condense", f),
                            tuple(jax.ShapeDtypeStruct(s, f) for s in shapes),
                            vmap_method="broadcast_all")
    H, g, C, l, u = call(*(jnp.asarray(a, f) for a in args),
                         state_rows=np.asarray(rows, np.int64))
    assert [x.shape for x in (H, g, C, l, u)] == list(shapes)
    X, x = [], x0
    for k in range(N):
        x = A[k] @ x + c[k]
        X.append(x)
    X = np.array(X)[:, rows]
    np.testing.assert_allclose(l, (lower[:, rows] - X).ravel(), rtol=1e-12)
    np.testing.assert_allclose(u, (upper[:, rows] - X).ravel(), rtol=1e-12)
    # Batched (the batch from the leading dimension, not element_count / (N nx nu)).
    Hb, *_ , lb_ = jax.vmap(lambda a: call(a, *(jnp.asarray(v, f) for v in args[1:]),
                                             state_rows=np.asarray(rows, np.int64)))(
        jnp.stack([jnp.asarray(A, f)] * 2))
    assert Hb.shape == (2, 0, 0) and lb_.shape == (2, N * r)
    # The kernel (qp_solve, stages 1) with n = 0: rows of C with no columns.
    vec = lambda k: jax.ShapeDtypeStruct((k,), f)
    s32 = jax.ShapeDtypeStruct((), jnp.int32)
    qp = jax.ffi.ffi_call(native.target("qp_solve", f),
                          (vec(0), vec(2), vec(2), vec(2), vec(3), s32, s32),
                          vmap_method="broadcast_all")
    E = jnp.zeros((0, 0), f), jnp.zeros((0,), f), jnp.zeros((2, 0), f)
    kernel = dict(tol=1e-9, max_iter=10, ipm_max_iter=0, stages=1)
    out = qp(*E, jnp.array([-1.0, -1.0]), jnp.array([1.0, 1.0]), **kernel)
    assert out[0].shape == (0,) and float(out[4][0]) == 1.0 and int(out[5]) == 0, out
    out = qp(*E, jnp.array([-1.0, 1.0]), jnp.array([1.0, 2.0]), **kernel)
    assert float(out[4][0]) == 0.0 and int(out[5]) == 1, out
    print("EMPTY OK")
    """
)


@needs_native
def test_empty_problems_do_not_crash():
    """nu = 0 in condense and n = 0 in the kernel: empty outputs, no SIGFPE (in a
    subprocess: a crash fails this test instead of killing pytest)."""
    done = subprocess.run(
        [sys.executable, "-c", EMPTY_SCRIPT], capture_output=True, text=True, timeout=300,
        cwd=ROOT, env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )  # fmt: skip
    assert done.returncode == 0, (done.returncode, done.stderr[-3000:])
    assert "EMPTY OK" in done.stdout


_solve_jit = jax.jit(solve_qp)
_accept_jit = jax.jit(accept, static_argnums=3)


@functools.cache
def _qp_check_call(dtype, p):
    vec = lambda *shape: jax.ShapeDtypeStruct(shape, dtype)  # noqa: E731
    return jax.ffi.ffi_call(
        native.target("qp_check", dtype),
        (vec(3), vec(2, p), vec(2, p)),
        vmap_method="broadcast_all",
    )


@needs_native
@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_cpp_acceptance_test_equals_the_jax_one(dtype):
    """The C++ test alone (`qp_check`, which the JAX active-set rounds call on a CPU) against
    `jaxmpc.solvers.accept` on candidates of every kind: near-optimal, perturbed, with NaN,
    loose and infinite bounds, rows scaled over 1e-6..1e6, and `convex` off: the verdict, both
    residuals and each side's excess and limit."""
    rng = np.random.default_rng(11)
    n, m = 6, 5
    tol = floor_tol(1e-7, dtype)
    for trial in range(24):
        F = rng.normal(size=(n, n))
        d = {"H": F @ F.T + 0.1 * np.eye(n), "g": rng.normal(size=n)}
        d["C"] = rng.normal(size=(m, n)) * np.logspace(-6, 6, m)[:, None] ** (trial % 2)
        d["l"] = np.r_[-np.inf, -1.0, -1e9, 0.3, -2.0]
        d["u"] = np.r_[1.0, np.inf, 1e19, 0.3, 2.0]
        d["lb"], d["ub"] = -np.ones(n), np.r_[np.ones(n - 1), np.inf]
        qp = drop_huge_bounds(QP(*(jnp.asarray(d[k], dtype) for k in KEYS)))
        ref = _solve_jit(qp)  # a near-optimal candidate, then perturbed ones
        z = np.asarray(ref.z) + (trial % 3 > 0) * 1e-4 * rng.normal(size=n)
        y = np.concatenate([ref.y, ref.y_box]) * (1.0 + (trial % 4 == 3) * rng.normal(size=m + n))
        if trial % 6 == 5:
            z[trial % n] = np.nan
        z, y = jnp.asarray(z, dtype), jnp.asarray(y, dtype)
        convex = trial % 5 != 4
        want = _accept_jit(qp, z, y, tol, jnp.asarray(convex))
        H, g, C = qp.H, qp.g, qp.C
        lo, hi = jnp.concatenate([qp.l, qp.lb]), jnp.concatenate([qp.u, qp.ub])
        verdict, excess, limit = _qp_check_call(dtype, m + n)(
            H, g, C, lo, hi, z, y, jnp.asarray(convex, jnp.int32), tol=np.float64(tol)
        )
        assert bool(verdict[0] > 0) == bool(want.ok), trial
        rtol = 1e-10 if dtype == jnp.float64 else 1e-4
        # Residuals at roundoff level differ by the order of summation: absolute to the
        # magnitude of the products.
        an, yn = np.abs(np.nan_to_num(np.asarray(z, np.float64))), np.abs(np.asarray(y, np.float64))
        mags = [np.abs(d["H"]) @ an, np.abs(d["C"]).T @ yn[:m], np.abs(d["C"]) @ an]
        atol = 100 * float(jnp.finfo(dtype).eps) * (1.0 + max(np.max(v) for v in mags))
        for got, ref_v in [(verdict[1], want.primal_residual), (verdict[2], want.dual_residual)]:
            np.testing.assert_allclose(got, ref_v, rtol=rtol, atol=atol, equal_nan=True)
        np.testing.assert_allclose(limit, want.limit, rtol=rtol, equal_nan=True)
        fin = np.isfinite(np.asarray(want.excess))
        np.testing.assert_array_equal(np.isfinite(np.asarray(excess)), fin)
        # Each side's excess to the roundoff of its own row's product (|A_i| |z|).
        row_mag = np.concatenate([np.abs(d["C"]) @ an, an])
        side_tol = np.stack([row_mag, row_mag])[fin] * 100 * float(jnp.finfo(dtype).eps)
        side_tol += rtol * np.abs(np.asarray(want.excess)[fin])
        diff = np.abs(np.asarray(excess, np.float64)[fin] - np.asarray(want.excess)[fin])
        assert np.all(diff <= side_tol + atol), (trial, np.max(diff - side_tol))
