"""Hard QP instances against Clarabel at tight tolerance (issue 13, acceptance 3).

``hard_qps(seed)`` returns a seeded list of ``(kind, expected, qp_dict)`` of one shape
(``n = 20`` variables, ``m = 16`` rows), so one compiled ``vmap(solve_qp)`` serves them all.
Kinds: LPs (H = 0), singular PSD Hessians, duplicated and dependent equality rows, rows and
columns scaled over 1e-6..1e6, free variables, huge finite bounds (1e20, meaning none),
degenerate optima (weakly active and duplicated active rows), a mix of all of these, and
infeasible and unbounded problems. ``expected`` is the status Clarabel must agree with.
``benchmarks/qp_hard.py`` runs the same generator as a benchmark stage.
"""

import clarabel
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp
from _refs import ipm_ran

from jaxmpc.solvers.qp import QP, QPStatus, solve_qp

# One worker runs this module: its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("test_qp_hard")

KEYS = ("H", "g", "C", "l", "u", "lb", "ub")
N, M = 20, 16
BIG = 1e20  # a bound at or beyond this magnitude means none
S, P_INF, D_INF = QPStatus.SOLVED, QPStatus.PRIMAL_INFEASIBLE, QPStatus.DUAL_INFEASIBLE


def _psd(rng, rank, n=N):
    G = rng.normal(size=(rank, n))
    return G.T @ G / max(rank, 1)


def _rows_around(rng, C, z0, width=1.0):
    cz = C @ z0
    return cz - rng.uniform(0.05, width, len(cz)), cz + rng.uniform(0.05, width, len(cz))


def _base(rng, rank=N, box=1.0):
    """A feasible QP: rows and box around a random interior point ``z0``."""
    z0 = rng.uniform(-0.5, 0.5, N)
    C = rng.normal(size=(M, N))
    l, u = _rows_around(rng, C, z0)
    return dict(
        H=_psd(rng, rank) if rank else np.zeros((N, N)),
        g=rng.normal(size=N),
        C=C,
        l=l,
        u=u,
        lb=np.full(N, -box) + np.minimum(z0, 0),
        ub=np.full(N, box) + np.maximum(z0, 0),
    ), z0


def _lp(rng):
    d, _ = _base(rng, rank=0)
    return d


def _singular(rng):
    d, _ = _base(rng, rank=4)
    d["lb"][:6], d["ub"][:6] = -np.inf, np.inf  # unboxed, bounded through H or rows
    d["g"][:6] = 0.0
    return d


def _dependent_eq(rng, d=None, z0=None):
    if d is None:
        d, z0 = _base(rng, rank=6)
    C = d["C"]
    C[1] = C[0]  # duplicated
    C[3] = 2.0 * C[0] - 0.5 * C[2]  # dependent
    C[5] = 3.0 * C[4]  # parallel, scaled
    cz = C @ z0
    for i in range(6):
        d["l"][i] = d["u"][i] = cz[i]
    return d


def _scale(rng, d):
    """Rows by ``r`` and variables ``z = c x``, each 10^U(-3, 3): the same problem in ``x``."""
    r = 10.0 ** rng.uniform(-3, 3, M)
    c = 10.0 ** rng.uniform(-3, 3, N)
    H = c[:, None] * d["H"] * c[None, :]
    C = r[:, None] * d["C"] * c[None, :]

    def keep_none(b, s):  # a bound meaning none stays one
        return np.where(np.abs(b) >= BIG, b, b * s)

    return dict(
        H=0.5 * (H + H.T), g=c * d["g"], C=C, l=keep_none(d["l"], r), u=keep_none(d["u"], r),
        lb=keep_none(d["lb"], 1 / c), ub=keep_none(d["ub"], 1 / c),
    )  # fmt: skip


def _scaled(rng):
    d, _ = _base(rng, rank=N)
    return _scale(rng, d)


def _free(rng):
    d, z0 = _base(rng, rank=N)
    d["H"] += 0.1 * np.eye(N)
    d["lb"][:], d["ub"][:] = -np.inf, np.inf
    d["l"][::2] = -np.inf
    return d


def _huge(rng):
    d, _ = _base(rng, rank=N)
    d["H"] += 0.01 * np.eye(N)
    d["lb"][::2], d["ub"][1::3] = -BIG, BIG
    d["l"][::3], d["u"][1::2] = -BIG, 1e21
    return d


def _degenerate(rng):
    """Optimum at a point where rows are active with zero multipliers, some rows twice."""
    z0 = rng.uniform(-0.5, 0.5, N)
    H = _psd(rng, 8)
    C = rng.normal(size=(M, N))
    C[1] = C[0]
    cz = C @ z0
    l, u = cz - rng.uniform(0.05, 1.0, M), cz.copy()  # every row active at z0 (upper side)
    y = np.where(rng.random(M) < 0.5, 0.0, rng.uniform(0.1, 1.0, M))  # half weakly active
    g = -H @ z0 - C.T @ y
    return dict(H=H, g=g, C=C, l=l, u=u, lb=np.full(N, -2.0), ub=np.full(N, 2.0))


def _lp_degenerate(rng):
    """An LP at a degenerate vertex with redundant rows (the hard LP-like class of public QP
    sets): half the rows are nonnegative combinations of the others, every row is active at
    the optimum (a vertex, the other variables at their box bounds), only the first half of
    the rows carries multipliers."""
    h = M // 2
    z0 = rng.uniform(-0.5, 0.5, N)
    side = np.where(rng.random(N - h) < 0.5, -1.0, 1.0)
    z0[h:] = 2.0 * side  # the other variables at their box bounds, with multipliers
    C = np.zeros((M, N))
    C[:h] = rng.normal(size=(h, N))
    C[h:] = rng.uniform(0.0, 1.0, size=(M - h, h)) @ C[:h]
    cz = C @ z0
    y = np.concatenate([rng.uniform(0.1, 1.0, h), np.zeros(M - h)])
    y_box = np.concatenate([np.zeros(h), side * rng.uniform(0.1, 1.0, N - h)])
    g = -C.T @ y - y_box
    return dict(H=np.zeros((N, N)), g=g, C=C, l=np.full(M, -np.inf), u=cz,
                lb=np.full(N, -2.0), ub=np.full(N, 2.0))  # fmt: skip


def _mixed(rng):
    """An LP with dependent equality rows, one-sided rows written with 1e20, then scaled."""
    d, z0 = _base(rng, rank=0)
    d = _dependent_eq(rng, d, z0)
    d["l"][6::3], d["u"][7::3] = -BIG, BIG
    return _scale(rng, d)


def _infeasible(rng, k):
    d, _ = _base(rng, rank=5)
    if k % 3 == 0:  # inconsistent duplicated equality rows
        d["C"][1] = d["C"][0]
        d["l"][0] = d["u"][0] = 1.0
        d["l"][1] = d["u"][1] = 1.5
    elif k % 3 == 1:  # a row beyond the reach of the box
        d["l"][2] = np.abs(d["C"][2]) @ np.maximum(-d["lb"], d["ub"]) + 1.0
        d["u"][2] = np.inf
    else:  # c'z >= 1 and c'z <= -1 with free variables
        d["C"][1] = d["C"][0]
        d["l"][0], d["u"][0], d["l"][1], d["u"][1] = 1.0, np.inf, -np.inf, -1.0
        d["lb"][:], d["ub"][:] = -np.inf, np.inf
    return d


def _unbounded(rng, k):
    d, _ = _base(rng, rank=0 if k % 2 == 0 else 5)
    j = rng.integers(N)
    d["C"][:, j] = 0.0  # variable j appears in no row ...
    d["lb"][j], d["ub"][j] = (-np.inf, np.inf) if k % 3 else (-1.0, BIG)
    d["H"][j, :] = d["H"][:, j] = 0.0  # ... nor in H ...
    d["g"][j] = -1.0  # ... and lowers the cost without end
    return d


FEASIBLE = {
    "lp": _lp,
    "singular_H": _singular,
    "dependent_eq": lambda rng: _dependent_eq(rng),
    "scaled_1e-6_1e6": _scaled,
    "free_vars": _free,
    "huge_bounds": _huge,
    "degenerate": _degenerate,
    "lp_degenerate": _lp_degenerate,
    "mixed": _mixed,
}


def hard_qps(seed=0, per_kind=4):
    """``[(kind, expected_status, dict of numpy arrays)]``; shapes (N, N), (N,), (M, N), ..."""
    rng = np.random.default_rng(seed)
    out = []
    for kind, fn in FEASIBLE.items():
        out += [(kind, S, fn(rng)) for _ in range(per_kind)]
    out += [("infeasible", P_INF, _infeasible(rng, k)) for k in range(per_kind + 2)]
    out += [("unbounded", D_INF, _unbounded(rng, k)) for k in range(per_kind + 2)]
    return out


def clarabel_reference(H, g, C, l, u, lb, ub, tol=1e-9):
    """Clarabel on the same problem (bounds beyond ``BIG`` dropped): ``(status, z, objective,
    iterations)``."""
    n = g.shape[0]
    A = np.vstack([C, np.eye(n)])
    lo, hi = np.concatenate([l, lb]), np.concatenate([u, ub])
    lo, hi = np.where(lo <= -BIG, -np.inf, lo), np.where(hi >= BIG, np.inf, hi)
    eq = lo == hi
    re, rh, rl = (np.where(eq)[0], np.where(~eq & np.isfinite(hi))[0],
                  np.where(~eq & np.isfinite(lo))[0])  # fmt: skip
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
    z = np.array(r.x)
    # "Almost": met Clarabel's reduced tolerances (1e-5..1e-4) only.
    status = {"Solved": S, "PrimalInfeasible": P_INF, "DualInfeasible": D_INF,
              "AlmostPrimalInfeasible": P_INF}.get(str(r.status))  # fmt: skip
    return status, z, 0.5 * z @ H @ z + g @ z, int(r.iterations)


def objective(d, z):
    return 0.5 * z @ d["H"] @ z + d["g"] @ z


def rel_gap(f, f_ref):
    return abs(f - f_ref) / max(1.0, abs(f_ref))


def stack(cases, dtype=jnp.float64):
    return QP(*(jnp.asarray(np.stack([c[k] for _, _, c in cases]), dtype) for k in KEYS))


batched = jax.jit(jax.vmap(solve_qp))


@pytest.fixture(scope="module")
def cases():
    return hard_qps(seed=0)


@pytest.fixture(scope="module")
def solution64(cases):
    return batched(stack(cases))


def test_reference_agrees_with_labels(cases):
    for kind, expected, c in cases:
        assert clarabel_reference(*(c[k] for k in KEYS))[0] == expected, kind


def test_hard_float64(cases, solution64):
    status = np.asarray(solution64.status)
    bad = []
    for i, (kind, expected, c) in enumerate(cases):
        if status[i] != expected:
            bad.append((i, kind, int(status[i]), int(expected)))
            continue
        if expected == S:
            f_ref = clarabel_reference(*(c[k] for k in KEYS))[2]
            gap = rel_gap(objective(c, np.asarray(solution64.z[i])), f_ref)
            if gap > 1e-6:
                bad.append((i, kind, "objective", gap))
    assert not bad, bad
    assert not np.any(status == QPStatus.NUMERICAL_ERROR)


LP_LIKE = ("lp", "lp_degenerate", "singular_H", "degenerate", "dependent_eq", "mixed")


def test_lp_like_iterations_within_twice_clarabel(cases, solution64):
    """LP-like and degenerate instances (zero or singular H, a degenerate vertex, redundant or
    dependent rows): SOLVED by the interior point method (batched) in at most twice Clarabel's
    iterations on the same problem."""
    status, iters = np.asarray(solution64.status), np.asarray(solution64.iterations)
    over = []
    for i, (kind, _, c) in enumerate(cases):
        if kind in LP_LIKE:
            ref_iters = clarabel_reference(*(c[k] for k in KEYS))[3]
            assert status[i] == S, (kind, int(status[i]))
            if iters[i] > 2 * ref_iters:
                over.append((kind, int(iters[i]), ref_iters))
    assert not over, over


single = jax.jit(solve_qp)


def test_hard_float64_unbatched(cases):
    """One problem at a time: on a CPU the native dual active-set kernel goes first (where
    ``H`` is definite) and the interior point method only where the kernel's answer fails its
    check; the same statuses and objectives as batched (where the kernel never runs)."""
    bad, by_kernel = [], 0
    for i, (kind, expected, c) in enumerate(cases):
        sol, ran = ipm_ran(lambda c=c: single(QP(*(jnp.asarray(c[k]) for k in KEYS))))
        status = int(sol.status)
        by_kernel += status == S and not ran
        if status != expected:
            bad.append((i, kind, status, int(expected)))
        elif expected == S:
            f_ref = clarabel_reference(*(c[k] for k in KEYS))[2]
            gap = rel_gap(objective(c, np.asarray(sol.z)), f_ref)
            if gap > 1e-6:
                bad.append((i, kind, "objective", gap))
    assert not bad, bad
    print(f"solved without interior point iterations: {by_kernel} of {len(cases)}")


def test_hard_float32(cases):
    """What holds in float32 (tol floored at 100 eps ~ 1.2e-5): never NUMERICAL_ERROR on this
    finite data, never a wrong definite answer (a status other than the expected one is
    MAX_ITER), and a SOLVED one is within 1e-3 relative of Clarabel's objective. Many of the
    ill-conditioned kinds end at MAX_ITER (see benchmarks/results/qp_hard.md for counts)."""
    sol = batched(stack(cases, jnp.float32))
    status = np.asarray(sol.status)
    assert sol.z.dtype == jnp.float32
    bad = []
    for i, (kind, expected, c) in enumerate(cases):
        if status[i] not in (expected, QPStatus.MAX_ITER):
            bad.append((i, kind, int(status[i])))
        elif status[i] == S == expected:
            f_ref = clarabel_reference(*(c[k] for k in KEYS))[2]
            gap = rel_gap(objective(c, np.asarray(sol.z[i], np.float64)), f_ref)
            if gap > 1e-3:
                bad.append((i, kind, "objective", gap))
    assert not bad, bad
    assert np.mean(status == np.asarray([e for _, e, _ in cases])) >= 0.5
