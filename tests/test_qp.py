"""Tests of jaxmpc.solvers.qp.solve_qp against Clarabel, across jit/vmap/grad, float32/64."""

import clarabel
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp
from _refs import ipm_ran

from jaxmpc.solvers import QP, ActiveSetOptions, QPSolution, QPStatus, solve_qp

# One worker runs this module: its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("test_qp")

KEYS = ("H", "g", "C", "l", "u", "lb", "ub")


def ocp_qps(B, seed=0, N=30, nu=3):
    """Random QPs of the planar-arm OCP's shape: n = m = N * nu, cumulative-sum rows."""
    rng = np.random.default_rng(seed)
    n = N * nu
    S = 0.1 * np.kron(np.tril(np.ones((N, N))), np.eye(nu))
    J = rng.normal(size=(B, 2, nu))
    JJ = np.einsum("bai,baj->bij", J, J)
    W = np.einsum("kl,bij->bkilj", np.eye(N), JJ).reshape(B, n, n)
    H = 0.1 * (S.T @ S + S.T @ W @ S) + 0.01 * np.eye(n)  # (B, n, n): matmul broadcasts
    G = rng.normal(size=(B, 10, n)) / np.sqrt(n)
    H = H + 0.01 * np.einsum("bki,bkj->bij", G, G)
    H = 0.5 * (H + np.swapaxes(H, 1, 2))
    zt = rng.uniform(-0.5, 0.5, size=(B, n))
    g = -np.einsum("bij,bj->bi", H, zt) + 0.01 * rng.normal(size=(B, n))
    C = np.broadcast_to(S, (B, n, n)).copy()
    u = np.tile(rng.uniform(0.05, 0.8, size=(B, nu)), (1, N))
    l = -np.tile(rng.uniform(0.05, 0.8, size=(B, nu)), (1, N))
    ub = np.full((B, n), np.pi / 16)
    return dict(H=H, g=g, C=C, l=l, u=u, lb=-ub, ub=ub)


def random_qps(B, seed=1, n=30, m=20):
    """Fully random dense QPs with equalities and infinite bounds."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(B, n, n))
    H = np.einsum("bki,bkj->bij", M, M) / n + 0.1 * np.eye(n)
    g = rng.normal(size=(B, n))
    C = rng.normal(size=(B, m, n))
    z0 = rng.normal(size=(B, n))
    cz = np.einsum("bij,bj->bi", C, z0)
    l = cz - rng.uniform(0, 1, size=(B, m))
    u = cz + rng.uniform(0, 1, size=(B, m))
    lb = z0 - rng.uniform(0, 2, size=(B, n))
    ub = z0 + rng.uniform(0, 2, size=(B, n))
    l[:, :3] = u[:, :3] = cz[:, :3]
    l[:, 3:6] = -np.inf
    ub[:, :4] = np.inf
    return dict(H=H, g=g, C=C, l=l, u=u, lb=lb, ub=ub)


def to_qp(d, b=None, dtype=jnp.float64):
    return QP(*(jnp.asarray(d[k] if b is None else d[k][b], dtype) for k in KEYS))


def clarabel_solve(H, g, C, l, u, lb, ub, tol=1e-13):
    n = g.shape[0]
    A = np.vstack([C, np.eye(n)])
    lo, hi = np.concatenate([l, lb]), np.concatenate([u, ub])
    eq = lo == hi
    re, rh, rl = (
        np.where(eq)[0],
        np.where(~eq & np.isfinite(hi))[0],
        np.where(~eq & np.isfinite(lo))[0],
    )
    Ab = np.vstack([A[re], A[rh], -A[rl]])
    b = np.concatenate([hi[re], hi[rh], -lo[rl]])
    cones = ([clarabel.ZeroConeT(len(re))] if len(re) else []) + [
        clarabel.NonnegativeConeT(len(rh) + len(rl))
    ]
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = s.tol_ktratio = tol
    s.max_iter = 500
    r = clarabel.DefaultSolver(sp.csc_matrix(np.triu(H)), g, sp.csc_matrix(Ab), b, cones, s).solve()
    assert str(r.status) == "Solved"
    return np.array(r.x)


batched = jax.jit(jax.vmap(solve_qp))
solve = jax.jit(solve_qp, static_argnames=("max_iter", "tol"))


@pytest.mark.slow
@pytest.mark.parametrize("gen", [ocp_qps, random_qps])
def test_against_clarabel(gen):
    d = gen(100)
    sol = batched(to_qp(d))
    assert np.all(np.asarray(sol.status) == QPStatus.SOLVED)
    err = [
        np.max(np.abs(np.asarray(sol.z[b]) - clarabel_solve(*(d[k][b] for k in KEYS))))
        for b in range(100)
    ]
    err = np.asarray(err)
    print(f"{gen.__name__}: max err {err.max():.2e}, 99th pct {np.quantile(err, 0.99):.2e}")
    # Known gap: one of 200 random dense QPs (degenerate) ended at ~3e-5 (seed 1).
    assert np.quantile(err, 0.99) <= 1e-6
    assert err.max() <= 1e-4


def infeasible_qps():
    rng = np.random.default_rng(5)
    n, m = 10, 6
    base = dict(
        H=np.eye(n),
        g=rng.normal(size=n),
        C=rng.normal(size=(m, n)),
        l=-np.ones(m),
        u=np.ones(m),
        lb=-np.ones(n),
        ub=np.ones(n),
    )
    cases = []
    c = {k: v.copy() for k, v in base.items()}  # contradicting rows: c'z >= 1 and c'z <= -1
    c["C"][1] = c["C"][0]
    c["l"][0], c["u"][1], c["l"][1] = 1.0, -1.0, -np.inf
    c["lb"][:], c["ub"][:] = -np.inf, np.inf
    cases.append(c)
    c = {k: v.copy() for k, v in base.items()}  # box vs row: sum z >= 2n with |z| <= 1
    c["C"][0] = 1.0
    c["l"][0], c["u"][0] = 2.0 * n, np.inf
    cases.append(c)
    for _ in range(20):  # random: rows C z in [l, u] with l > max of C z over the box
        c = {k: v.copy() for k, v in base.items()}
        c["C"] = rng.normal(size=(m, n))
        i = rng.integers(m)
        c["l"][i] = np.abs(c["C"][i]).sum() + rng.uniform(0.1, 2.0)
        c["u"][i] = np.inf
        cases.append(c)
    return cases


def test_infeasible():
    for c in infeasible_qps():
        sol = solve(to_qp(c))
        assert int(sol.status) == QPStatus.PRIMAL_INFEASIBLE, int(sol.status)


def test_nan_and_vmap_isolation():
    d = random_qps(4)
    d["g"][1, 0] = np.nan
    d["H"][2, 0, 0] = np.inf
    sol = batched(to_qp(d))
    st = np.asarray(sol.status)
    assert st[1] == st[2] == QPStatus.NUMERICAL_ERROR
    assert st[0] == st[3] == QPStatus.SOLVED


@pytest.mark.slow
def test_vmap_equals_loop():
    d = ocp_qps(256, seed=3)
    sol = batched(to_qp(d))
    one = jax.jit(solve_qp)
    for b in range(0, 256, 8):
        s = one(to_qp(d, b))
        np.testing.assert_allclose(np.asarray(sol.z[b]), np.asarray(s.z), atol=1e-9)
        assert int(sol.status[b]) == int(s.status)


@pytest.mark.slow
@pytest.mark.parametrize("field", ["g", "l", "u", "lb", "ub", "H", "C"])
def test_gradients_fd(field):
    rng = np.random.default_rng(7)
    n, m = 6, 4
    M = rng.normal(size=(n, n))
    d = dict(
        H=M.T @ M + np.eye(n),
        g=3 * rng.normal(size=n),
        C=rng.normal(size=(m, n)),
        l=-0.5 * np.ones(m),
        u=0.5 * np.ones(m),
        lb=-np.ones(n),
        ub=np.ones(n),
    )
    qp = to_qp(d)
    sol = solve(qp, tol=1e-12)
    assert int(sol.status) == 0
    n_act = np.sum(np.abs(np.asarray(jnp.concatenate([sol.y, sol.y_box]))) > 1e-6)
    assert 0 < n_act < n + m  # active and inactive constraints present
    w = jnp.asarray(rng.normal(size=n))

    @jax.jit
    def f(x):
        s = solve_qp(qp._replace(**{field: x}), tol=1e-12)
        return jnp.dot(w, s.z) + jnp.sum(s.y**2)

    x0 = getattr(qp, field)
    grad = jax.grad(f)(x0)
    v = jnp.asarray(rng.normal(size=x0.shape))
    if field == "H":
        v = 0.5 * (v + v.T)
    h = 1e-5  # FD noise ~ solution accuracy (1e-11) / h; truncation ~ h^2
    fd = (f(x0 + h * v) - f(x0 - h * v)) / (2 * h)
    _, jvp = jax.jvp(f, (x0,), (v,))
    assert abs(jnp.vdot(grad, v) - fd) <= 1e-5 * max(1.0, abs(fd))
    assert abs(jvp - fd) <= 1e-5 * max(1.0, abs(fd))


def test_no_recompile():
    traces = []

    def f(qp):
        traces.append(1)
        return solve_qp(qp)

    jf = jax.jit(f)
    d = random_qps(2)
    jf(to_qp(d, 0)).z.block_until_ready()
    jf(to_qp(d, 1)).z.block_until_ready()
    assert len(traces) == 1


def test_warm_start_and_float32():
    d = ocp_qps(3, seed=9)
    qp = to_qp(d, 0)
    cold = solve(qp)
    qp2 = qp._replace(g=qp.g * 1.01)
    c2 = solve(qp2)
    w2 = jax.jit(lambda q, w: solve_qp(q, warm_start=w))(qp2, cold)
    assert int(w2.status) == 0
    assert int(w2.iterations) <= int(c2.iterations)
    np.testing.assert_allclose(w2.z, c2.z, atol=1e-6)
    s32 = solve(to_qp(d, 0, jnp.float32))
    assert s32.z.dtype == jnp.float32 and int(s32.status) == 0
    np.testing.assert_allclose(np.asarray(s32.z), np.asarray(cold.z), atol=3e-3)


def test_bad_input():
    d = random_qps(1)
    qp = to_qp(d, 0)
    with pytest.raises(ValueError, match="qp.H"):
        solve_qp(qp._replace(H=qp.H[:3]))
    with pytest.raises(ValueError, match="qp.l"):
        solve_qp(qp._replace(l=qp.u + 1.0))
    with pytest.raises(TypeError, match="qp.g"):
        solve_qp(qp._replace(g=jnp.ones(qp.g.shape, jnp.int32)))
    with pytest.raises(ValueError, match="warm_start.z"):
        solve_qp(qp, warm_start=QPSolution(*solve_qp(qp))._replace(z=jnp.zeros(2)))


def test_status_vocabulary():
    """QPStatus and OCPStatus are views of the one table in solvers/status.py."""
    from jaxmpc import OCPStatus
    from jaxmpc.solvers.status import CODES, QP_CODES

    assert [(s.name, int(s)) for s in QPStatus] == [(CODES[k][0], k) for k in QP_CODES]
    assert [int(s) for s in OCPStatus] == sorted(CODES)
    assert [s.name for s in OCPStatus] == [CODES[k][0] for k in sorted(CODES)]
    for s in OCPStatus:
        assert s.remedy == CODES[int(s)][1]
        assert (s.remedy == "") == (s == 0)
        if int(s) >= 5:
            assert s.name == CODES[int(s)][0]


# The warm active-set path (solvers/_active_set.py): tried first when a warm start is given.
warm = jax.jit(lambda q, w: solve_qp(q, warm_start=w))


def _shift(v, k):
    """`v` advanced by one stage of `k` entries, zero-padded (the controllers' shift)."""
    return jnp.concatenate([v[k:], jnp.zeros((k,), v.dtype)])


def test_warm_path_loop_against_clarabel():
    """A loop of OCP-shaped QPs whose target moves one stage per step, each warm-started from
    the previous solution shifted by one stage: all SOLVED, equal to Clarabel, and most
    accepted by the active-set step (no interior point method run)."""
    d = ocp_qps(1, seed=4)
    nu, n = 3, d["g"].shape[1]
    rng = np.random.default_rng(4)
    H = d["H"][0]
    signal = np.repeat(0.4 * np.sin(0.15 * np.arange(n // nu + 12))[:, None], nu, 1)
    signal = (signal + 0.05 * rng.normal(size=signal.shape)).reshape(-1)
    prev, no_ipm = None, []
    for k in range(10):
        dk = {key: v[0].copy() for key, v in d.items()}
        dk["g"] = -H @ signal[k * nu : k * nu + n]
        qp = to_qp(dk)
        if prev is None:
            sol = solve(qp)
        else:
            w = prev._replace(z=_shift(prev.z, nu), y=_shift(prev.y, nu))
            w = w._replace(y_box=_shift(prev.y_box, nu))
            sol, ran = ipm_ran(lambda qp=qp, w=w: warm(qp, w))
            no_ipm.append(not ran)
        assert int(sol.status) == QPStatus.SOLVED
        ref = clarabel_solve(*(dk[key] for key in KEYS))
        np.testing.assert_allclose(np.asarray(sol.z), ref, atol=1e-6)
        prev = sol
    assert sum(no_ipm) >= len(no_ipm) // 2, no_ipm


def _wrong_active_sets(sol: QPSolution):
    """Warm starts from `sol` with a wrong active set: signs flipped, the most active row
    dropped, an inactive row with a finite upper side added."""
    y = np.asarray(sol.y)
    drop = y.copy()
    drop[np.argmax(np.abs(y))] = 0.0
    add = y.copy()
    add[np.flatnonzero(y == 0)[0]] = 1.0
    flipped = sol._replace(y=-sol.y, y_box=-sol.y_box)
    return [flipped, sol._replace(y=jnp.asarray(drop)), sol._replace(y=jnp.asarray(add))]


@pytest.fixture(scope="module")
def ocp_case():
    d = ocp_qps(2, seed=9)
    qp, qp2 = to_qp(d, 0), to_qp(d, 0)._replace(g=to_qp(d, 0).g * 1.001)
    return d, qp, qp2, solve(qp)


def test_warm_path_accepts_and_falls_back(ocp_case):
    d, qp, qp2, cold = ocp_case
    assert np.sum(np.asarray(cold.y) != 0) > 0 and np.sum(np.asarray(cold.y) == 0) > 0
    ref = clarabel_solve(*(np.asarray(getattr(qp2, k)) for k in KEYS))
    w, ran = ipm_ran(lambda: warm(qp2, cold))  # same active set: accepted at once
    assert int(w.status) == QPStatus.SOLVED and not ran
    np.testing.assert_allclose(np.asarray(w.z), ref, atol=1e-7)
    assert float(w.primal_residual) <= 1e-9 and float(w.dual_residual) <= 1e-9
    # Rejected by the check (the interior point method then solves it; its own warm polish
    # may still finish at iteration 0) or, at a degenerate vertex, still optimal: never wrong.
    for bad in _wrong_active_sets(cold):
        s = warm(qp2, bad)
        assert int(s.status) == QPStatus.SOLVED
        np.testing.assert_allclose(np.asarray(s.z), ref, atol=1e-6)


def test_warm_path_rejects_wrong_sign_and_infeasible():
    """Two warm starts whose active-set step is wrong in one way only: z0 forced to its upper
    bound (feasible, complementary, box multiplier -1: wrong sign) and the active row
    dropped (the dual holds, the row is violated). The check rejects both (and accepts the
    right one); the IPM then solves."""
    d = dict(H=np.eye(2), g=-np.ones(2), C=np.ones((1, 2)), l=np.array([-np.inf]),
             u=np.ones(1), lb=-np.ones(2), ub=np.ones(2))  # fmt: skip
    qp = to_qp(d)
    ref = np.array([0.5, 0.5])  # the row z0 + z1 <= 1 is active (y = 0.5), the box is not
    one_round = ActiveSetOptions(warm_rounds=1)
    cases = (([0.5], [0.0, 0.0], True), ([1.0], [1.0, 0.0], False), ([0.0], [0.0, 0.0], False))
    for y, yb, accept in cases:
        y, yb = jnp.asarray(y), jnp.asarray(yb)
        w0 = QPSolution(jnp.zeros(2), y, yb, *solve(qp)[3:])
        step = solve_qp(qp, warm_start=w0, method="active_set", options=one_round)
        assert (int(step.status) == QPStatus.SOLVED) == accept
        s = warm(qp, QPSolution(jnp.zeros(2), y, yb, *solve(qp)[3:]))
        assert int(s.status) == QPStatus.SOLVED
        np.testing.assert_allclose(np.asarray(s.z), ref, atol=1e-7)


def test_warm_path_float32(ocp_case):
    """float32: from a clean active set (the float64 solution) the active-set step accepts;
    from float32's own interior point solution (every multiplier nonzero, some active rows
    too weak to tell) it may fall back; both SOLVED and near Clarabel."""
    d, qp, qp2, cold = ocp_case
    q32, q32b = (jax.tree.map(lambda x: x.astype(jnp.float32), q) for q in (qp, qp2))
    ref = clarabel_solve(*(np.asarray(getattr(qp2, k)) for k in KEYS))
    clean = jax.tree.map(lambda x: x.astype(jnp.float32) if x.dtype == jnp.float64 else x, cold)
    for w0, iters in ((clean, 0), (solve(q32), None)):
        w = warm(q32b, w0)
        assert w.z.dtype == jnp.float32 and int(w.status) == QPStatus.SOLVED
        assert iters is None or int(w.iterations) == iters
        np.testing.assert_allclose(np.asarray(w.z), ref, atol=1e-3)  # KKT to 1.2e-5 relative


def test_warm_path_vmap_and_grad(ocp_case):
    d, qp, qp2, cold = ocp_case
    bad = _wrong_active_sets(cold)[0]
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), cold, bad)
    qps = jax.tree.map(lambda x: jnp.stack([x, x]), qp2)
    batch = jax.jit(jax.vmap(lambda q, w: solve_qp(q, warm_start=w)))
    # No interior point iteration for the exact warm start (on a CPU the kernel answers both).
    sol, ran = ipm_ran(lambda: batch(qps, both), lambda out: out.iterations[0])
    assert np.all(np.asarray(sol.status) == QPStatus.SOLVED)
    assert not ran
    np.testing.assert_allclose(np.asarray(sol.z[0]), np.asarray(sol.z[1]), atol=1e-7)
    v = jnp.asarray(np.random.default_rng(2).normal(size=qp.g.shape))

    def f(g, w):
        s = solve_qp(qp2._replace(g=g), warm_start=w)
        return jnp.dot(v, s.z)  # not y: this vertex is degenerate (dependent active rows)

    g_warm = jax.jit(jax.grad(f))(qp2.g, cold)
    g_cold = jax.jit(jax.grad(lambda g: f(g, None)))(qp2.g)
    np.testing.assert_allclose(np.asarray(g_warm), np.asarray(g_cold), rtol=1e-6, atol=1e-8)
    # Batched, the interior point method runs alone (qp._solve_warm's vmap rule): same result.
    g_b = jax.jit(jax.vmap(jax.grad(f), in_axes=(None, 0)))(qp2.g, both)
    np.testing.assert_allclose(np.asarray(g_b[0]), np.asarray(g_warm), rtol=1e-6, atol=1e-8)
    h = 1e-6
    fd = (f(qp2.g + h * v, cold) - f(qp2.g - h * v, cold)) / (2 * h)
    assert abs(jnp.vdot(g_warm, v) - fd) <= 1e-5 * max(1.0, abs(fd))


def test_select_method_states_the_rule(native):
    """On a CPU with the kernels: the kernel first, cold or warm in float64; a warm start's
    own round before it in float32 (the arm's float32 SQP needs it,
    `test_controllers.py::test_float32_closed_loop_runs_in_float32`); without the kernels the
    JAX rounds. The dtype and shapes decide, never values."""
    from jaxmpc.solvers import select_method

    d = dict(H=np.eye(2), g=-np.ones(2), C=np.ones((1, 2)), l=np.array([-np.inf]),
             u=np.ones(1), lb=-np.ones(2), ub=np.ones(2))  # fmt: skip
    q64, q32 = to_qp(d), to_qp(d, dtype=jnp.float32)
    warm = solve_qp(q64)
    kernel = native == "native"
    native_ = ["native", "native_ipm"]
    assert select_method(q64) == (native_ if kernel else ["active_set", "ipm"])
    assert select_method(q64, warm) == (native_ if kernel else ["warm_round", "active_set", "ipm"])
    assert select_method(q32, warm) == (
        ["warm_round", *native_] if kernel else ["warm_round", "active_set", "ipm"]
    )
