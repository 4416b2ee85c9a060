"""The C++ interior point method (``native/src/interior_point.h``, the ``qp_solve`` target)
and its certificate tests (``src/qp_certificate.h``): against Clarabel and closed forms, and
the C++ certificates against the JAX ones (`jaxmpc.solvers.primal_certificate`, ...).

Each SOLVED answer is checked row by row (every side's excess over its own limit of the
acceptance test at most 0) and against Clarabel's objective; each infeasibility status by
the JAX certificate test on the returned ray. One vmapped call per dtype and shape (cheap to
compile)."""

import functools
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_native import qp_solve_call
from test_qp_hard import D_INF, KEYS, P_INF, S, clarabel_reference, hard_qps, objective, rel_gap

import jaxmpc
from jaxmpc import native
from jaxmpc.solvers import (
    QP,
    QPStatus,
    accept,
    dtype_settings,
    dual_certificate,
    floor_tol,
    is_convex,
    primal_certificate,
    select_method,
    solve_qp,
)

pytestmark = pytest.mark.skipif(not native.available(), reason="jaxmpc.native not built")

TOL = 1e-9
IPM_ALONE, KERNEL_THEN_IPM = 2, 3  # qp_solve's stages (src/qp_solve_ffi.cc)
LP_LIKE = ("lp", "lp_degenerate", "singular_H", "degenerate", "dependent_eq", "mixed")


def sanitize(b):
    """Bounds of magnitude >= 1e20 are none (as `solve_qp` does before every method)."""
    b = np.asarray(b, np.float64)
    return np.where(b >= 1e20, np.inf, np.where(b <= -1e20, -np.inf, b))


@functools.partial(jax.jit, static_argnames=("stages", "max_iter"))
def qp_solve(H, g, C, lo, hi, stages=IPM_ALONE, max_iter=50):
    """The ``qp_solve`` target, batched over a leading axis: ``(z, y, status, iterations)``."""
    kernel_max_iter = 2 * lo.shape[-1] + 10
    one = lambda *a: qp_solve_call(*a, TOL, kernel_max_iter, stages, max_iter)  # noqa: E731
    z, y, _, _, _, status, its = jax.vmap(one)(H, g, C, lo, hi)
    return z, y, status, its


def solve_cases(cases, dtype, stages=IPM_ALONE):
    """``qp_solve`` on a list of problem dicts of one shape: numpy ``(z, y, status, its)``."""
    arr = {k: np.stack([c[k] for c in cases]) for k in KEYS}
    lo = np.concatenate([arr["l"], arr["lb"]], axis=1)
    hi = np.concatenate([arr["u"], arr["ub"]], axis=1)
    out = qp_solve(*(jnp.asarray(a, dtype) for a in (arr["H"], arr["g"], arr["C"], lo, hi)),
                   stages=stages)  # fmt: skip
    return tuple(np.asarray(a) for a in out)


_accept = jax.jit(accept, static_argnums=3)
_primal = jax.jit(primal_certificate)
_dual = jax.jit(dual_certificate)


def check_answer(c, z, y, status, dtype, expected=None, ref=None):
    """The contract on one answer: SOLVED passes every row's test and the JAX acceptance test
    at the floored tol and matches Clarabel's objective (on `ref`, the same problem in a form
    Clarabel solves reliably, where given); an infeasibility status carries a ray the JAX
    certificate test accepts. Returns the problem of the first failure or None."""
    d = {k: np.asarray(c[k], np.float64) for k in KEYS}
    d.update({k: sanitize(d[k]) for k in ("l", "u", "lb", "ub")})
    qp = QP(*(jnp.asarray(d[k], dtype) for k in KEYS))
    lo, hi = jnp.concatenate([qp.l, qp.lb]), jnp.concatenate([qp.u, qp.ub])
    if expected is not None and status != expected:
        return ("status", int(status), int(expected))
    if status == S:
        v = _accept(qp, jnp.asarray(z, dtype), jnp.asarray(y, dtype), floor_tol(TOL, dtype), True)
        if not np.all(np.asarray(v.excess) <= 0.0):  # per row: each side within its own limit
            return ("row", float(np.max(v.excess)))
        if not bool(v.ok):
            return ("accept", float(v.primal_residual), float(v.dual_residual))
        ref = clarabel_reference(*((c if ref is None else ref)[k] for k in KEYS))
        gap = rel_gap(objective(c, np.asarray(z, np.float64)), ref[2])
        if gap > (1e-6 if dtype == jnp.float64 else 1e-3):
            return ("objective", gap)
    if status == P_INF and not bool(_primal(qp.C, lo, hi, jnp.asarray(y, dtype))):
        return ("primal certificate",)
    if status == D_INF and not bool(_dual(qp.H, qp.g, qp.C, lo, hi, jnp.asarray(z, dtype))):
        return ("dual certificate",)
    return None


@pytest.fixture(scope="module")
def hard():
    return hard_qps(seed=3, per_kind=2)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_hard_instances_against_clarabel(hard, dtype):
    """The hard-instance generator (LPs, singular H, duplicated and dependent equality rows,
    rows and columns scaled 1e-3..1e3, free variables, bounds 1e6..1e21, degenerate vertices,
    primal and dual infeasible): each gets its expected status with a checked answer or
    certificate, in float64 and float32 (the method computes in double either way); LP-like
    ones within twice Clarabel's iterations (float64)."""
    z, y, status, its = solve_cases([c for _, _, c in hard], dtype)
    bad, slow = [], []
    for i, (kind, expected, c) in enumerate(hard):
        why = check_answer(c, z[i], y[i], status[i], dtype, expected)
        if why:
            bad.append((i, kind, why))
        if dtype == jnp.float64 and kind in LP_LIKE:
            ref_its = clarabel_reference(*(c[k] for k in KEYS))[3]
            if its[i] > 2 * ref_its:
                slow.append((kind, int(its[i]), ref_its))
    assert not bad, bad
    assert not slow, slow


def _random_feasible(rng, n=8, m=6, rank=3, scale=False):
    """A feasible QP with a rank-`rank` (0: an LP) Hessian, two duplicated equality rows and
    bounds around an interior point; rows and columns scaled 1e-6..1e6 where `scale`: ``(the
    problem, the unscaled one)``, the same objective at corresponding points (``z = c x``)."""
    z0 = rng.uniform(-0.5, 0.5, n)
    G = rng.normal(size=(rank, n))
    H = G.T @ G
    C = rng.normal(size=(m, n))
    C[1] = C[0]
    cz = C @ z0
    l, u = cz - rng.uniform(0.1, 1, m), cz + rng.uniform(0.1, 1, m)
    l[:2] = u[:2] = cz[:2]
    d = ref = dict(H=H, g=rng.normal(size=n), C=C, l=l, u=u, lb=z0 - 1.0, ub=z0 + 1.0)
    if scale:
        r, c = 10.0 ** rng.uniform(-6, 6, m), 10.0 ** rng.uniform(-6, 6, n)
        d = dict(H=c[:, None] * H * c[None, :], g=c * d["g"], C=r[:, None] * C * c[None, :],
                 l=r * l, u=r * u, lb=d["lb"] / c, ub=d["ub"] / c)  # fmt: skip
    return d, ref


def test_random_singular_lps_scaled_and_loose_bounds():
    """Random feasible QPs with singular H and LPs, duplicated equality rows, rows and columns
    scaled over 1e-6..1e6, and loose finite bounds (1e6, 1e9, 1e19: constraints, honoured):
    all SOLVED, each row feasible, Clarabel's objective (float64). Clarabel's own answers on
    these forms are off (0.2-0.5 relative, or a wrong status): its reference is the unscaled
    problem, and for the loose bounds (on a strictly convex problem, inactive there) the
    problem without them."""
    rng = np.random.default_rng(5)
    cases, refs = [], []
    for k in range(12):
        loose = k % 4 == 2
        d, ref = _random_feasible(rng, rank=8 if loose else (0, 3, 6)[k % 3], scale=k % 2 == 1)
        if loose:
            d["ub"][::2], d["l"][3] = (1e6, 1e9, 1e19, 1e19), -1e19
            ref = dict(ref, ub=np.where(d["ub"] >= 1e9, np.inf, d["ub"]))
            ref["l"] = np.where(d["l"] <= -1e9, -np.inf, d["l"])
        cases.append(d), refs.append(ref)
    z, y, status, _ = solve_cases(cases, jnp.float64)
    bad = [(i, why) for i, c in enumerate(cases)
           if (why := check_answer(c, z[i], y[i], status[i], jnp.float64, S, refs[i]))]  # fmt: skip
    assert not bad, bad


def test_duplicated_equality_rows_float32():
    """Duplicated equality rows in float32 (the issue's 5 of 10 at MAX_ITER): SOLVED, rows
    feasible, Clarabel's objective to 1e-3."""
    rng = np.random.default_rng(7)
    cases = [_random_feasible(rng, rank=(0, 4)[k % 2])[0] for k in range(10)]
    z, y, status, _ = solve_cases(cases, jnp.float32)
    bad = [(i, why) for i, c in enumerate(cases)
           if (why := check_answer(c, z[i], y[i], status[i], jnp.float32, S))]  # fmt: skip
    assert not bad, bad


def _small(**kw):
    """A 3-variable LP (min -z_0 - z_1 over a row and a box), fields overridden by `kw`."""
    d = dict(H=np.zeros((3, 3)), g=np.array([-1.0, -1.0, 0.0]), C=np.array([[1.0, 1.0, 0.0]]),
             l=np.array([-np.inf]), u=np.array([1.5]), lb=-np.ones(3), ub=np.ones(3))  # fmt: skip
    d.update(kw)
    return d


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_statuses_of_the_contract(dtype):
    """NaN in each of l, u, lb, ub (and in H): NUMERICAL_ERROR; an indefinite H: NOT_CONVEX,
    as the JAX method reports it; an infeasible row against a box of 1e19 (a constraint, not
    'none'): PRIMAL_INFEASIBLE with a checked certificate; an LP unbounded along a free
    variable: DUAL_INFEASIBLE with a checked ray; the feasible LP: SOLVED at its vertex."""
    nan = np.array([np.nan])
    cases = {
        "l": (_small(l=nan), QPStatus.NUMERICAL_ERROR),
        "u": (_small(u=nan), QPStatus.NUMERICAL_ERROR),
        "lb": (_small(lb=np.r_[-1.0, np.nan, -1.0]), QPStatus.NUMERICAL_ERROR),
        "ub": (_small(ub=np.r_[np.nan, 1.0, 1.0]), QPStatus.NUMERICAL_ERROR),
        "H": (_small(H=np.diag([np.nan, 0.0, 0.0])), QPStatus.NUMERICAL_ERROR),
        "indefinite": (_small(H=np.diag([1.0, -0.5, 1.0])), QPStatus.NOT_CONVEX),
        "infeasible": (
            _small(
                l=np.array([3e19 + 5.0]),
                u=np.array([np.inf]),
                lb=-np.full(3, 1e19),
                ub=np.full(3, 1e19),
            ),
            QPStatus.PRIMAL_INFEASIBLE,
        ),  # fmt: skip
        "unbounded": (
            _small(
                g=np.array([-1.0, -1.0, -1.0]),
                lb=np.r_[-1.0, -1.0, -np.inf],
                ub=np.r_[1.0, 1.0, np.inf],
            ),
            QPStatus.DUAL_INFEASIBLE,
        ),  # fmt: skip
        "feasible": (_small(), QPStatus.SOLVED),
    }
    names = list(cases)
    z, y, status, _ = solve_cases([cases[k][0] for k in names], dtype)
    for i, name in enumerate(names):
        c, expected = cases[name]
        assert status[i] == expected, (name, int(status[i]))
        assert check_answer(c, z[i], y[i], status[i], dtype) is None, name
    np.testing.assert_allclose(z[names.index("feasible")][:2].sum(), 1.5, atol=1e-5)
    # The JAX interior point method reports the same for the indefinite H.
    c = cases["indefinite"][0]
    jax_ipm = solve_qp(QP(*(jnp.asarray(c[k], dtype) for k in KEYS)), method="ipm")
    assert int(jax_ipm.status) == QPStatus.NOT_CONVEX


def test_no_rows_closed_form():
    """m = 0: an LP over a box has the closed form ``z = lb`` where ``g > 0``, ``ub`` where
    ``g < 0``; a singular QP over a box ``clip(-g / h)`` where ``h > 0``."""
    g = np.array([1.0, -2.0, 0.5, -0.1])
    lb, ub = -np.arange(1.0, 5.0), np.arange(1.0, 5.0)
    e = np.zeros((0,))
    lp = dict(H=np.zeros((4, 4)), g=g, C=np.zeros((0, 4)), l=e, u=e, lb=lb, ub=ub)
    h = np.array([2.0, 0.0, 1.0, 0.0])
    qp = dict(lp, H=np.diag(h))
    z, y, status, _ = solve_cases([lp, qp], jnp.float64)
    assert list(status) == [S, S]
    np.testing.assert_allclose(z[0], np.where(g > 0, lb, ub), atol=1e-8)
    want = np.where(h > 0, np.clip(-g / np.where(h > 0, h, 1.0), lb, ub), np.where(g > 0, lb, ub))
    np.testing.assert_allclose(z[1], want, atol=1e-8)
    np.testing.assert_allclose(y[0], -g, atol=1e-8)  # stationarity: g + y_box = 0


@functools.cache
def _certificate_call(dtype):
    vec = jax.ShapeDtypeStruct((3,), jnp.int32)
    return jax.jit(jax.vmap(jax.ffi.ffi_call(native.target("qp_certificate", dtype), vec,
                                             vmap_method="broadcast_all")))  # fmt: skip


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_cpp_certificates_equal_the_jax_ones(dtype):
    """`qp_certificate` (C++ `is_convex`, `primal_certificate`, `dual_certificate`) against the
    JAX functions on random and adversarial inputs: real Farkas rays and unbounded rays,
    their perturbations, random vectors, zero, NaN, mass on an infinite side, infinite and
    loose bounds, slightly indefinite and NaN Hessians."""
    rng = np.random.default_rng(13)
    n, m, trials = 5, 4, 48
    Hs, gs, Cs, los, his, ys, ds = [], [], [], [], [], [], []
    for t in range(trials):
        F = rng.normal(size=(n, n))
        H = F @ F.T * (t % 3 > 0) + np.diag(rng.uniform(0, 1, n)) * (t % 2)
        C = rng.normal(size=(m, n)) * 10.0 ** rng.uniform(-3, 3, (m, 1)) ** (t % 2)
        g = rng.normal(size=n)
        lo = np.r_[rng.uniform(-2, -1, m), -np.ones(n)]
        hi = np.r_[rng.uniform(1, 2, m), np.ones(n) * (1e19 if t % 5 == 1 else 1.0)]
        y, d = rng.normal(size=m + n), rng.normal(size=n)
        kind, j = t % 4, t % n
        if kind == 0:  # row 0 beyond the box's reach: -e_0 is a Farkas ray
            lo[0], hi[0] = np.abs(C[0]) @ np.maximum(-lo[m:], hi[m:]) + 1.0, np.inf
            y = -np.eye(m + n)[0] * 10.0 ** rng.uniform(-3, 3)
            y += (t % 8 == 4) * 1e-3 * rng.normal(size=m + n)  # perturbed: either answer
            if t % 16 == 8:  # plus mass on an infinite side: no certificate
                hi[1], y[1] = np.inf, 0.5 * abs(y[0])
            if t % 16 == 0:  # variable j unboxed with (A'y)_j != 0: no certificate
                lo[m + j] = -np.inf
        elif kind == 1:  # variable j in no row, not in H, open above, lowering the cost
            C[:, j], H[j, :], H[:, j], g[j], hi[m + j] = 0.0, 0.0, 0.0, -1.0, np.inf
            d = np.eye(n)[j] * 10.0 ** rng.uniform(-3, 3)
            d += (t % 8 == 5) * 1e-6 * rng.normal(size=n)
        elif kind == 3:  # mass on an infinite side, a ray against a finite side
            lo[1] = -np.inf
            y, d = -np.eye(m + n)[1], -np.eye(n)[j]
        if t % 7 == 3:  # slightly indefinite
            H -= (np.min(np.linalg.eigvalsh(H)) + 10.0 ** rng.uniform(-12, -2)) * np.eye(n)
        if t % 11 == 5:
            H[0, 1] = np.nan
        if t % 9 == 8:
            y[:] = 0.0
        if t % 13 == 7:
            y[t % (m + n)] = np.nan
        if t % 10 == 9:
            d[0] = np.nan
        Hs.append(H), gs.append(g), Cs.append(C), los.append(lo), his.append(hi)
        ys.append(y), ds.append(d)
    arrs = [jnp.asarray(np.stack(a), dtype) for a in (Hs, gs, Cs, los, his, ys, ds)]
    got = np.asarray(_certificate_call(dtype)(*arrs))
    H, g, C, lo, hi, y, d = arrs
    want = np.stack(
        [
            np.asarray(jax.vmap(is_convex)(H)),
            np.asarray(jax.vmap(primal_certificate)(C, lo, hi, y)),
            np.asarray(jax.vmap(dual_certificate)(H, g, C, lo, hi, d)),
        ],
        axis=1,
    )
    np.testing.assert_array_equal(got.astype(bool), want)
    # The inputs reach both answers of every test.
    assert all(0 < np.sum(want[:, k]) < trials for k in range(3)), np.sum(want, axis=0)


def test_auto_on_a_cpu_is_one_native_call():
    """One problem through ``solve_qp`` (``"auto"``) on a CPU with the kernels: its program
    holds no loop (the JAX interior point method is a ``while_loop``: not in the executable);
    a strictly convex QP is answered by the kernel (no interior point solve), an LP by the C++
    interior point method in the same call (the counter moves by one), SOLVED."""
    if jax.default_backend() != "cpu":
        pytest.skip("the native path is the CPU's")
    lp = QP(*(jnp.asarray(_small()[k]) for k in KEYS))
    assert select_method(lp) == ["native", "native_ipm"]
    f = jax.jit(solve_qp)
    assert "while" not in f.lower(lp).as_text()
    strictly = lp._replace(H=jnp.eye(3))
    before = jaxmpc.native.ipm_solves()
    assert int(f(strictly).status) == QPStatus.SOLVED
    assert jaxmpc.native.ipm_solves() == before
    sol = f(lp)
    assert int(sol.status) == QPStatus.SOLVED and int(sol.iterations) > 0
    assert jaxmpc.native.ipm_solves() == before + 1
    np.testing.assert_allclose(float(sol.z[0] + sol.z[1]), 1.5, atol=1e-8)


def test_cpp_constants_equal_the_settings():
    """The certificate tolerance and the convexity shift of ``src/qp_certificate.h`` are
    `jaxmpc.solvers.settings`' (float64 and float32)."""
    text = (Path(native.__file__).parent / "src" / "qp_certificate.h").read_text()
    for name in ("eps_inf", "convex_shift"):
        pattern = rf"{name}\(\) {{\s*return sizeof\(T\) >= 8 \? T\(([^)]+)\) : T\(([^)]+)\);"
        found = re.search(pattern, text)
        assert found, name
        f64, f32 = (getattr(dtype_settings(d), name) for d in (jnp.float64, jnp.float32))
        assert (float(found[1]), float(found[2])) == (f64, f32), name
