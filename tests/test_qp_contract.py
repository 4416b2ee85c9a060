"""The QP contract through every method of `solve_qp`: never a wrong SOLVED, never an
infeasibility status without a certificate, the right status for bad data.

Adversarial classes (one QP at a time, so the CPU kernel runs, and under vmap): loose finite
bounds 1e6..1e19 on feasible and infeasible problems; rows and columns scaled over 1e-6..1e6;
NaN in each of l, u, lb, ub; an indefinite H; duplicated equality rows in float32. Every
SOLVED answer is checked row by row here, in numpy (independently of `solvers._acceptance`),
and against Clarabel's objective; every certificate is checked in numpy too.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_qp import KEYS, clarabel_solve

import jaxmpc.native
from jaxmpc.solvers import QP, QPStatus, solve_qp

pytestmark = pytest.mark.xdist_group("test_qp_contract")

N, M = 6, 4  # one shape for every case: one compilation per method and transformation
METHODS = ["auto", "ipm", "active_set", "admm"] + (["native"] if jaxmpc.native.available() else [])
SOLVE = {m: jax.jit(lambda q, m=m: solve_qp(q, method=m, max_iter=2000 if m == "admm" else 100))
         for m in METHODS}  # fmt: skip
BATCHED = {m: jax.jit(jax.vmap(SOLVE[m])) for m in METHODS}
# The independent check's tolerance (the solves run at tol 1e-9).
CHECK_TOL = {np.float64: 1e-7, np.float32: 1e-3}


def row_violations(d, z, tol):
    """Per-row excess over ``tol (min(1, |A_i|_inf) + |b_i|) + 1e3 eps |A_i| |z|``, in numpy;
    bounds of magnitude >= 1e20 are none."""
    z = np.asarray(z, np.float64)
    A = np.vstack([d["C"], np.eye(N)])
    lo = np.concatenate([d["l"], d["lb"]]).astype(np.float64)
    hi = np.concatenate([d["u"], d["ub"]]).astype(np.float64)
    lo[lo <= -1e20], hi[hi >= 1e20] = -np.inf, np.inf
    a, mag = A @ z, np.abs(A) @ np.abs(z)
    base = tol * np.minimum(1.0, np.abs(A).max(axis=1)) + 1e3 * np.finfo(z.dtype).eps * mag
    with np.errstate(invalid="ignore"):
        ex_lo = np.where(np.isfinite(lo), lo - a - base - tol * np.abs(lo), -np.inf)
        ex_hi = np.where(np.isfinite(hi), a - hi - base - tol * np.abs(hi), -np.inf)
    return np.maximum(ex_lo, ex_hi)


def objective(d, z):
    z = np.asarray(z, np.float64)
    return 0.5 * z @ d["H"] @ z + d["g"] @ z


def farkas_ok(d, y):
    """numpy: ``y = [y_C; y_box]`` proves ``lo <= [C; I] z <= hi`` empty: any feasible z has
    ``y'Az <= support`` and ``y'Az >= -sum_j |A'y|_j max|box_j|``."""
    y = np.asarray(y, np.float64)
    n, m = len(d["g"]), len(d["l"])
    A = np.vstack([d["C"], np.eye(n)])
    lo, hi = np.concatenate([d["l"], d["lb"]]), np.concatenate([d["u"], d["ub"]])
    lo, hi = np.where(lo <= -1e20, -np.inf, lo), np.where(hi >= 1e20, np.inf, hi)
    yp, ym = np.maximum(y, 0), np.maximum(-y, 0)
    if np.any(yp[~np.isfinite(hi)] > 0) or np.any(ym[~np.isfinite(lo)] > 0):
        return False
    support = np.sum(np.where(yp > 0, hi, 0) * yp) - np.sum(np.where(ym > 0, lo, 0) * ym)
    r = A.T @ y
    box = np.maximum(np.abs(lo[m:]), np.abs(hi[m:]))
    boxed = np.isfinite(box)
    reach = np.sum(np.abs(r[boxed]) * box[boxed])
    open_ok = np.all(np.abs(r[~boxed]) <= 1e-6 * (np.abs(A).T @ np.abs(y))[~boxed])
    return bool(open_ok and support + reach < 0)


def base_problem(seed, scale_rows=False, scale_cols=False):
    """A random strictly convex QP with an equality row, two-sided rows and a box."""
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(N, N))
    H = G @ G.T / N + 0.1 * np.eye(N)
    C = rng.normal(size=(M, N))
    z0 = rng.normal(size=N)
    cz = C @ z0
    d = dict(H=H, g=rng.normal(size=N) * 3, C=C, l=cz - rng.uniform(0, 0.5, M),
             u=cz + rng.uniform(0, 0.5, M), lb=z0 - rng.uniform(0, 1, N),
             ub=z0 + rng.uniform(0, 1, N))  # fmt: skip
    d["l"][0] = d["u"][0] = cz[0]
    if scale_rows:
        r = 10.0 ** rng.uniform(-6, 6, M)
        d["C"], d["l"], d["u"] = r[:, None] * d["C"], r * d["l"], r * d["u"]
    if scale_cols:
        c = 10.0 ** rng.uniform(-3, 3, N)  # z = c x: the problem in x
        d["H"], d["g"], d["C"] = c[:, None] * d["H"] * c, c * d["g"], d["C"] * c
        d["lb"], d["ub"] = d["lb"] / c, d["ub"] / c
    return d


def loose(seed, big, feasible):
    """A box bound of 1 on most variables, ``big`` on the others (as a user writes "none");
    the cost pulls every variable to 5. Feasible: the optimum sits on the unit bounds.
    Infeasible: a row asks for the unit-bounded variables' sum above their count."""
    d = base_problem(seed)
    d["H"] = np.eye(N)
    d["g"] = -5.0 * np.ones(N)
    d["lb"], d["ub"] = -np.ones(N), np.ones(N)
    d["lb"][:2], d["ub"][:2] = -big, big
    d["C"] = np.zeros((M, N))
    d["C"][0, 2:] = 1.0
    d["l"], d["u"] = -big * np.ones(M), big * np.ones(M)
    if not feasible:
        d["l"][0] = N - 2 + 1.0
    return d


def clarabel_or_none(d, tol=1e-10):
    """Clarabel's solution, or None where it reports no solution (infeasible)."""
    try:
        return clarabel_solve(*(d[key] for key in KEYS), tol=tol)
    except AssertionError:
        return None


def to_qp(d, dtype=jnp.float64):
    return QP(*(jnp.asarray(d[k], dtype) for k in KEYS))


def check_answer(d, s, tol, ref=None):
    """Every SOLVED answer row-feasible and (given Clarabel's ``ref``) optimal; every
    PRIMAL_INFEASIBLE with a Farkas certificate."""
    status = int(s.status)
    if status == QPStatus.SOLVED:
        v = row_violations(d, s.z, tol)
        assert np.all(v <= 0), f"SOLVED with rows violated beyond the test: {v.max():.3g}"
        if ref is not None:
            f, f_ref = objective(d, s.z), objective(d, ref)
            assert abs(f - f_ref) <= 1e-5 * (1 + abs(f_ref)), (f, f_ref)
    if status == QPStatus.PRIMAL_INFEASIBLE:
        assert farkas_ok(d, np.concatenate([s.y, s.y_box]))
    return status


BATCH = 12
"""Every batch is padded to this size (repeats of its first case): one compiled batched solve
per method and dtype serves every test."""


def run_all(method, cases, dtype=jnp.float64):
    """The solutions of ``cases`` one at a time (jit) and as one vmapped batch."""
    qps = [to_qp(d, dtype) for d in cases]
    single = [SOLVE[method](q) for q in qps]
    assert len(qps) <= BATCH
    padded = qps + [qps[0]] * (BATCH - len(qps))
    batch = BATCHED[method](jax.tree.map(lambda *x: jnp.stack(x), *padded))
    batched = [jax.tree.map(lambda x, i=i: x[i], batch) for i in range(len(cases))]
    return single, batched


@pytest.mark.parametrize("method", METHODS)
def test_loose_finite_bounds_are_honoured(method):
    """Bounds of 1e6..1e19 are constraints: feasible problems come back SOLVED within every
    row's own bound (the unit box is not loosened by the big ones) or not SOLVED at all;
    infeasible ones never SOLVED, and infeasible with a certificate where they say so."""
    bigs = (1e6, 1e9, 1e12, 1e19)
    cases = [loose(k, big, True) for k, big in enumerate(bigs)]
    cases += [loose(k, big, False) for k, big in enumerate(bigs)]
    for sols in run_all(method, cases):
        for k, (d, s) in enumerate(zip(cases, sols, strict=True)):
            ref = np.array([5.0, 5.0, 1, 1, 1, 1]) if k < len(bigs) else None  # closed form
            status = check_answer(d, s, CHECK_TOL[np.float64], ref)
            if k >= len(bigs):
                assert status != QPStatus.SOLVED, f"infeasible (bound {bigs[k - 4]:g}) SOLVED"
            elif method in ("auto", "ipm"):
                assert status == QPStatus.SOLVED


@pytest.mark.parametrize("method", METHODS)
def test_scaled_rows_and_columns(method):
    """Rows scaled over 1e-6..1e6 and columns over 1e-3..1e3: every SOLVED answer holds each
    row to its own scale and matches Clarabel's objective."""
    cases = [base_problem(s, scale_rows=True, scale_cols=s % 2 == 1) for s in range(12)]
    solved = 0
    for sols in run_all(method, cases):
        for d, s in zip(cases, sols, strict=True):
            ref = clarabel_solve(*(d[key] for key in KEYS))
            solved += check_answer(d, s, CHECK_TOL[np.float64], ref) == QPStatus.SOLVED
    if method in ("auto", "ipm"):
        # of 24 (12 single, 12 batched): seeds 6 and 8 end MAX_ITER (rows of 1e6 at tol
        # 1e-9); seed 0 sits at the test's edge and flips, single and batched, with rounding
        # (the suite's code generation: MAX_ITER in both; XLA's defaults: SOLVED in both).
        assert solved >= 18, solved


@pytest.mark.parametrize("method", METHODS)
def test_nan_bounds_are_numerical_errors(method):
    cases = []
    for key in ("l", "u", "lb", "ub"):
        d = base_problem(1)
        d[key] = d[key].copy()
        d[key][1] = np.nan
        cases.append(d)
    for sols in run_all(method, cases):
        assert [int(s.status) for s in sols] == [QPStatus.NUMERICAL_ERROR] * 4


@pytest.mark.parametrize("method", METHODS)
def test_indefinite_hessian_is_not_solved(method):
    """An indefinite H with z = 0 a stationary saddle point: NOT_CONVEX (the native kernel,
    which needs H positive definite: NUMERICAL_ERROR), never SOLVED."""
    d = base_problem(2)
    d["H"] = np.diag([1.0, -1.0, 1.0, 2.0, 1.0, 1.0])
    d["g"] = np.zeros(N)
    d["C"], d["l"], d["u"] = np.zeros((M, N)), -np.ones(M), np.ones(M)
    d["lb"], d["ub"] = -np.ones(N), np.ones(N)
    expected = QPStatus.NUMERICAL_ERROR if method == "native" else QPStatus.NOT_CONVEX
    for sols in run_all(method, [d, d]):
        assert [int(s.status) for s in sols] == [expected] * 2


@pytest.mark.parametrize("method", METHODS)
def test_no_variables(method):
    """n = 0 (an OCP with nu = 0 condenses to this): z = () is the only point, so SOLVED
    exactly where every row holds 0, else PRIMAL_INFEASIBLE with a ray on the violated sides;
    a NaN bound NUMERICAL_ERROR."""
    empty = {"H": np.zeros((0, 0)), "g": np.zeros(0), "C": np.zeros((3, 0)), "lb": np.zeros(0)}
    empty["ub"] = np.zeros(0)
    cases = [
        {**empty, "l": np.array([-1.0, -np.inf, 0.0]), "u": np.array([1.0, 2.0, 0.0])},
        {**empty, "l": np.array([-1.0, 0.5, -1.0]), "u": np.array([1.0, 1.0, 1.0])},
        {**empty, "l": np.array([-1.0, -1.0, -1.0]), "u": np.array([1.0, -1e-3, 1.0])},
        {**empty, "l": np.array([-1.0, np.nan, -1.0]), "u": np.ones(3)},
    ]
    expected = [QPStatus.SOLVED, QPStatus.PRIMAL_INFEASIBLE, QPStatus.PRIMAL_INFEASIBLE]
    expected += [QPStatus.NUMERICAL_ERROR]
    for sols in run_all(method, cases):
        assert [int(s.status) for s in sols] == expected
        assert sols[0].z.shape == (0,) and float(jnp.max(jnp.abs(sols[0].y))) == 0.0
        for d, s in zip(cases[1:3], sols[1:3], strict=True):
            assert farkas_ok(d, np.concatenate([np.asarray(s.y), np.asarray(s.y_box)]))


@pytest.mark.parametrize("method", METHODS)
def test_duplicated_equality_rows_float32(method):
    """float32, the equality row twice: SOLVED (the floored tolerance), rows held to it."""
    cases = []
    for seed in range(3):
        d = base_problem(seed)
        d["C"][1], d["l"][1], d["u"][1] = d["C"][0], d["l"][0], d["u"][0]
        cases.append(d)
    for sols in run_all(method, cases, jnp.float32):
        for d, s in zip(cases, sols, strict=True):
            assert s.z.dtype == jnp.float32
            ref = clarabel_solve(*(d[key] for key in KEYS))
            status = check_answer(d, s, CHECK_TOL[np.float32], None)
            if method != "active_set":
                assert status == QPStatus.SOLVED, QPStatus(status).name
                np.testing.assert_allclose(np.asarray(s.z), ref, atol=2e-3)


def test_infeasibility_statuses_carry_certificates():
    """The interior point method on infeasible problems of three kinds: PRIMAL_INFEASIBLE with
    a Farkas certificate that numpy confirms; an unbounded LP: DUAL_INFEASIBLE with a ray."""
    cases = [loose(0, 1e19, False), loose(1, 1e6, False)]
    d = base_problem(3)
    d["C"][2], d["l"][2], d["u"][2] = d["C"][3], d["u"][3] + 1.0, d["u"][3] + 2.0
    d["C"][3] = d["C"][2]  # the same row asked to be both below and above a level
    cases.append(d)
    for d in cases:
        s = SOLVE["ipm"](to_qp(d))
        assert int(s.status) == QPStatus.PRIMAL_INFEASIBLE
        assert farkas_ok(d, np.concatenate([s.y, s.y_box]))
    lp = base_problem(4)
    lp["H"] = np.zeros((N, N))
    lp["g"] = -np.ones(N)
    lp["ub"] = np.full(N, np.inf)
    lp["C"], lp["l"], lp["u"] = np.zeros((M, N)), -np.ones(M), np.ones(M)
    s = SOLVE["ipm"](to_qp(lp))
    assert int(s.status) == QPStatus.DUAL_INFEASIBLE
    ray = np.asarray(s.z)
    assert lp["g"] @ ray < 0 and np.all(ray >= -1e-9 * np.abs(ray).max())


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    row_exp=st.floats(-6, 6),
    big=st.sampled_from([1e6, 1e9, 1e15, 1e19, 1e20, np.inf]),
    infeasible=st.booleans(),
)
def test_property_against_clarabel(seed, row_exp, big, infeasible):
    """Drawn problems (a scaled row, loose bounds, sometimes infeasible by construction: one
    row asked to equal a level and to stay 2-3 below it): our `auto` and `ipm` answers are
    never SOLVED where the problem is infeasible (Clarabel agrees where it converges), and
    every SOLVED one is row-feasible and as good as Clarabel's where Clarabel solved."""
    d = base_problem(seed % 1000)
    r = 10.0**row_exp
    d["C"][2], d["l"][2], d["u"][2] = r * d["C"][2], r * d["l"][2], r * d["u"][2]
    d["lb"][0], d["ub"][0] = -big, big
    if infeasible:
        d["l"][3], d["u"][3] = d["u"][3] + 1.0, d["u"][3] + 1.0
        d["C"][3] = d["C"][1]
        d["l"][1], d["u"][1] = d["l"][3] - 3.0, d["l"][3] - 2.0
    ref = clarabel_or_none(d)
    assert not (infeasible and ref is not None), "Clarabel solved an infeasible problem"
    for method in ("auto", "ipm"):
        s = SOLVE[method](to_qp(d))
        status = check_answer(d, s, CHECK_TOL[np.float64], ref)
        if infeasible:
            assert status != QPStatus.SOLVED


def test_certificate_tests_against_closed_form():
    """`primal_certificate` and `dual_certificate` on closed-form rays: the ray of two
    contradicting rows passes; scaled by -1, moved onto an open side, or with a support that
    a feasible point could reach, it fails. The unbounded LP's ray passes; one that raises the
    cost, or leaves a bound, fails."""
    from jaxmpc.solvers import dual_certificate, primal_certificate

    C = jnp.asarray([[1.0, 1.0], [1.0, 1.0]])
    box = jnp.asarray([1.0, 1.0])
    lo = jnp.concatenate([jnp.asarray([2.0, -jnp.inf]), -box])  # z1 + z2 >= 2 ...
    hi = jnp.concatenate([jnp.asarray([jnp.inf, 1.0]), box])  # ... and <= 1
    y = jnp.asarray([-1.0, 1.0, 0.0, 0.0])
    assert bool(primal_certificate(C, lo, hi, y))
    assert not bool(primal_certificate(C, lo, hi, -y))
    assert not bool(primal_certificate(C, lo, hi.at[1].set(jnp.inf), y))  # open side
    assert not bool(primal_certificate(C, lo.at[0].set(0.5), hi, y))  # now feasible
    # Box rows only: z1 >= 2 is outside the box [-1, 1] -> y on the row and on the box.
    lo2 = jnp.concatenate([jnp.asarray([2.0, -jnp.inf]), -box])
    C2 = jnp.asarray([[1.0, 0.0], [0.0, 0.0]])
    assert bool(primal_certificate(C2, lo2, hi, jnp.asarray([-1.0, 0.0, 1.0, 0.0])))
    assert not bool(primal_certificate(C2, lo2.at[0].set(0.5), hi, jnp.asarray([-1.0, 0, 1, 0])))
    # A ray whose residual A'y the box can absorb: z1 >= 0.5 is feasible in the box, though
    # y = -e_row has a negative support (what the reach over the box rules out).
    assert not bool(primal_certificate(C2, lo2.at[0].set(0.5), hi, jnp.asarray([-1.0, 0, 0, 0])))
    H, g = jnp.zeros((2, 2)), jnp.asarray([-1.0, 0.0])
    lo3 = jnp.asarray([-jnp.inf, -jnp.inf, 0.0, -1.0])
    hi3 = jnp.asarray([jnp.inf, jnp.inf, jnp.inf, 1.0])
    C3 = jnp.zeros((2, 2))
    d = jnp.asarray([1.0, 0.0])
    assert bool(dual_certificate(H, g, C3, lo3, hi3, d))
    assert not bool(dual_certificate(H, -g, C3, lo3, hi3, d))  # the cost rises along d
    assert not bool(dual_certificate(H, g, C3, lo3, hi3.at[2].set(5.0), d))  # leaves a bound
    assert not bool(dual_certificate(jnp.eye(2), g, C3, lo3, hi3, d))  # curvature along d
