r"""Stages of the batched ADMM QP method (:mod:`jaxmpc.solvers.admm`), one problem each.

Notation (see :mod:`jaxmpc.solvers.qp`): rows ``A = [C; I]`` (``p = m + n``), bounds
``lo, hi: (p,)``. The scaling is the library's one Ruiz equilibration
(:func:`._scaling.equilibrate`), under which the box stays the identity rows, so ``A`` is
never formed: ``A x = [C x; x]`` and ``A' w = C' w_C + w_B``.

Scaling: ``H_s = c D H D``, ``g_s = c D g``, ``C_s = E_C C D``, ``lo_s = E lo``,
``hi_s = E hi`` with ``E = [E_C; 1 / D]`` (the box in the variables ``x = z / D``); a solution
maps back as ``z = D x``, ``y = E y_s / c`` (:func:`._scaling.unscale`).

Every matrix product asks for ``Precision.HIGHEST``: on recent GPUs JAX's default float32 dot
may run in TF32 (10-bit mantissa), far too coarse for a solver's residuals.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

import jaxmpc.solvers._acceptance as _acceptance
import jaxmpc.solvers._scaling as _scaling

from .settings import dtype_settings

Array = jax.Array
HIGHEST = lax.Precision.HIGHEST


def mv(M, v):
    """``M @ v`` in full precision (``M: (r, c)``, ``v: (c,)``)."""
    return jnp.matmul(M, v, precision=HIGHEST)


def mtv(M, v):
    """``M' @ v`` in full precision (``M: (r, c)``, ``v: (r,)``)."""
    return jnp.matmul(v, M, precision=HIGHEST)


class Scaled(NamedTuple):
    """The scaled problem: ``H (n, n)``, ``g (n,)``, ``C (m, n)``, ``lo, hi (p,)``, scalings
    ``D (n,)``, ``E (p,)`` (``E[m:] = 1 / D``), cost scale ``c`` (scalar)."""

    H: Array
    g: Array
    C: Array
    lo: Array
    hi: Array
    D: Array
    E: Array
    c: Array


def sanitize(qp):
    """``(H_sym, g, C, lo, hi, bad, trivial)`` of a ``QP`` whose huge bounds are already
    infinite (`_scaling.drop_huge_bounds`): non-finite matrix data replaced by 0 and NaN
    bounds by infinite ones (``bad`` flags either), ``trivial``: some ``lo > hi``."""
    H, g, C, l, u, lb, ub = qp
    bad = ~(jnp.all(jnp.isfinite(H)) & jnp.all(jnp.isfinite(g)) & jnp.all(jnp.isfinite(C)))
    lo = jnp.concatenate([l, lb])
    hi = jnp.concatenate([u, ub])
    bad = bad | jnp.any(jnp.isnan(lo)) | jnp.any(jnp.isnan(hi))
    trivial = jnp.any(lo > hi) | jnp.any(lo == jnp.inf) | jnp.any(hi == -jnp.inf)
    lo = jnp.where(jnp.isnan(lo), -jnp.inf, lo)
    hi = jnp.where(jnp.isnan(hi), jnp.inf, hi)
    fin = lambda x: jnp.where(jnp.isfinite(x), x, 0.0)  # noqa: E731
    H = fin(H)
    return 0.5 * (H + H.T), fin(g), fin(C), lo, hi, bad, trivial


def _as_qp(qp, H, g, C, lo, hi):
    m = C.shape[0]
    return qp._replace(H=H, g=g, C=C, l=lo[:m], u=hi[:m], lb=lo[m:], ub=hi[m:])


def ruiz(qp, H, g, C, lo, hi, iters: int) -> Scaled:
    """The scaled problem of the sanitized data ``(H, g, C, lo, hi)`` (:func:`sanitize` of
    ``qp``, whose type carries them): :func:`._scaling.equilibrate` with ``iters`` Ruiz steps."""
    return _scaled(*_scaling.equilibrate(_as_qp(qp, H, g, C, lo, hi), iters))


def rescale(qp, H, g, C, lo, hi, like: Scaled) -> Scaled:
    """The sanitized data scaled, in its own dtype, by the scaling of ``like`` (found in
    another precision: the mixed mode of :func:`jaxmpc.solvers.admm.solve`)."""
    m = C.shape[0]
    sc = _scaling.Scaling(like.D, like.E[:m], like.c)
    sc = _scaling.Scaling(*(a.astype(g.dtype) for a in sc))
    return _scaled(_scaling.apply(_as_qp(qp, H, g, C, lo, hi), sc), sc)


def _scaled(sqp, sc: _scaling.Scaling) -> Scaled:
    """:class:`Scaled` of a scaled ``QP`` ``sqp`` and its :class:`._scaling.Scaling` ``sc``."""
    lo = jnp.concatenate([sqp.l, sqp.lb])
    hi = jnp.concatenate([sqp.u, sqp.ub])
    E = jnp.concatenate([sc.row, 1.0 / sc.col])
    return Scaled(sqp.H, sqp.g, sqp.C, lo, hi, sc.col, E, sc.cost)


def spd_inverse(K, method: str = "cholesky"):
    """Inverse of a symmetric positive definite ``K: (n, n)``.

    ``"cholesky"``: ``L = chol(K)``, ``L^{-1}`` by a triangular solve, ``K^{-1} = L^{-T} L^{-1}``.
    ``"block"``: recursive 2x2 block inversion through Schur complements (matrix products
    only, blocks of <= 16 by Cholesky), which batches well on GPUs.
    """
    n = K.shape[-1]
    if method == "cholesky" or n <= 16:
        L = jnp.linalg.cholesky(K)
        Li = lax.linalg.triangular_solve(L, jnp.eye(n, dtype=K.dtype), left_side=True, lower=True)
        return jnp.matmul(Li.T, Li, precision=HIGHEST)
    if method != "block":
        raise ValueError(f"inverse: expected 'cholesky' or 'block', got {method!r}")
    k = n // 2
    A, B, D = K[:k, :k], K[:k, k:], K[k:, k:]
    Ai = spd_inverse(A, method)
    AiB = jnp.matmul(Ai, B, precision=HIGHEST)
    S = D - jnp.matmul(B.T, AiB, precision=HIGHEST)
    Si = spd_inverse(0.5 * (S + S.T), method)
    X = jnp.matmul(AiB, Si, precision=HIGHEST)
    top = jnp.concatenate([Ai + jnp.matmul(X, AiB.T, precision=HIGHEST), -X], axis=1)
    bottom = jnp.concatenate([-X.T, Si], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def admm_matrix(sp: Scaled, rho, sigma, method: str):
    """``(H + sigma I + C' diag(rho_C) C + diag(rho_B a^2))^{-1}``, ``rho: (p,)``."""
    m = sp.C.shape[0]
    K = sp.H + jnp.diag(sigma + rho[m:])
    if m:
        K = K + jnp.matmul(sp.C.T * rho[:m], sp.C, precision=HIGHEST)
    return spd_inverse(0.5 * (K + K.T), method)


def row_rho(lo, hi, rho):
    """Per-row penalties (OSQP): ``rho`` on inequalities, ``1e3 rho`` on equalities,
    ``1e-6`` on free rows."""
    eq = lo == hi
    free = jnp.isinf(lo) & jnp.isinf(hi)
    return jnp.where(eq, 1e3 * rho, jnp.where(free, 1e-6, rho))


def A_mv(sp: Scaled, x):
    return jnp.concatenate([mv(sp.C, x), x])


def At_mv(sp: Scaled, w):
    m = sp.C.shape[0]
    return mtv(sp.C, w[:m]) + w[m:]


def unscale(sp: Scaled, x, y):
    """``(z, y)`` of the original problem from the scaled ``(x, y_s)``."""
    return sp.D * x, sp.E * y / sp.c


class Check(NamedTuple):
    """KKT check of ``(z, y)`` on the original data: primal/dual residuals (inf-norms),
    whether they meet ``tol``, and the active sides ``act_lo, act_hi: (p,)`` (0/1)."""

    primal: Array
    dual: Array
    ok: Array
    act_lo: Array
    act_hi: Array


def kkt_check(H, g, C, lo, hi, z, y, tol, convex) -> Check:
    """The acceptance test of every method (:func:`._acceptance.accept_rows`) on the original
    data, and the active sides: a multiplier above ``tol (1 + |y|_inf)`` on a side within its
    limit."""
    v = _acceptance.accept_rows(H, g, C, lo, hi, z, y, tol, convex)
    big_y = jnp.abs(y) > tol * (1.0 + jnp.max(jnp.abs(y), initial=0.0))
    dtype = z.dtype
    at_bound = v.excess + 2.0 * v.limit >= 0.0  # (2, p): slack within the limit
    act_hi = (big_y & (y > 0) & at_bound[1]).astype(dtype)
    act_lo = (big_y & (y < 0) & at_bound[0]).astype(dtype)
    return Check(v.primal_residual, v.dual_residual, v.ok, act_lo, act_hi)


def guess_active(sp: Scaled, z, y):
    """OSQP's active sides ``(act_lo, act_hi)`` (bool ``(p,)``) of a scaled iterate: lower
    where ``z - lo < -y``, upper where ``hi - z < y``."""
    act_lo = (z - sp.lo < -y) & jnp.isfinite(sp.lo)
    act_hi = (sp.hi - z < y) & jnp.isfinite(sp.hi) & ~(act_lo & (y < 0))
    return act_lo & ~act_hi, act_hi


def correct_active(sp: Scaled, act_lo, act_hi, x, y):
    """The interior point's retry rule: add the sides that ``x`` violates, drop the active
    sides whose multiplier ``y`` has the wrong sign (equality rows stay)."""
    Ax = A_mv(sp, x)
    tol = dtype_settings(x.dtype).roundoff * (1.0 + jnp.max(jnp.abs(Ax)))
    eq = sp.lo == sp.hi
    over, under = Ax - sp.hi > tol, sp.lo - Ax > tol
    act_hi = (act_hi & ((y >= 0) | eq)) | over
    act_lo = (act_lo & ((y <= 0) | eq) & ~over) | under
    return act_lo & ~act_hi | (eq & act_lo), act_hi & ~(eq & act_lo)


class KKTOperator(NamedTuple):
    """Range-space solver of the active-set KKT system (see :func:`polish`)."""

    act: Array  # (p,) 0/1 active rows
    upper: Array  # (p,) 0/1 active at the upper side
    b: Array  # (p,) their bounds (0 elsewhere)
    Hi: Array  # (n, n) inverse of the free-variable Hessian
    Si: Array  # (m, m) inverse of the row Schur complement
    CHi: Array  # (m, n) Ca Hi
    Ca: Array  # (m, n) active rows of C on the free variables


def kkt_operator(sp: Scaled, act_lo, act_hi, method: str) -> KKTOperator:
    """The operator of :func:`kkt_solve` for the active sides ``act_lo, act_hi`` (bool)."""
    m = sp.C.shape[0]
    dtype = sp.g.dtype
    act = (act_lo | act_hi).astype(dtype)
    b = jnp.where(act_hi, sp.hi, jnp.where(act_lo, sp.lo, 0.0))
    aC, aB = act[:m], act[m:]
    free = 1.0 - aB
    Hf = free[:, None] * sp.H * free[None, :] + jnp.diag(aB)
    Hi = spd_inverse(0.5 * (Hf + Hf.T), method)
    Ca = aC[:, None] * sp.C * free[None, :]
    CHi = jnp.matmul(Ca, Hi, precision=HIGHEST)
    S = jnp.matmul(CHi, Ca.T, precision=HIGHEST)
    reg = (1e-10 if dtype == jnp.float64 else 1e-6) * (1.0 + jnp.max(jnp.diag(S), initial=0.0))
    S = S + jnp.diag(1.0 - aC + reg * aC)
    Si = spd_inverse(0.5 * (S + S.T), method) if m else S
    return KKTOperator(act, act_hi.astype(dtype), b, Hi, Si, CHi, Ca)


def kkt_solve(sp: Scaled, op: KKTOperator, r1, r2):
    """``(dx, dy)`` with ``[[H, A_a'], [A_a, 0]] (dx, dy_a) = (r1, r2_a)``, ``dy`` zero off
    the active set (``r1: (n,)``, ``r2: (p,)``)."""
    m = sp.C.shape[0]
    aC, aB = op.act[:m], op.act[m:]
    free = 1.0 - aB
    dx_fix = aB * r2[m:]
    rf = free * (r1 - mv(sp.H, dx_fix))
    dyC = mv(op.Si, mv(op.CHi, rf) - aC * (r2[:m] - mv(sp.C, dx_fix))) if m else r2[:0]
    dx = free * mv(op.Hi, rf - mtv(op.Ca, dyC)) + dx_fix
    dyB = aB * (r1 - mv(sp.H, dx) - mtv(sp.C, aC * dyC))
    return dx, jnp.concatenate([aC * dyC, dyB])


def kkt_refine(sp: Scaled, op: KKTOperator, x, y, steps: int, solve_sp: Scaled | None = None):
    """``steps`` of iterative refinement of ``(x, y)`` on the KKT residual of ``sp``; the
    corrections come from ``op`` (built on ``solve_sp``, default ``sp``, possibly in a lower
    precision: residuals in ``sp``'s dtype, solves in ``op``'s)."""
    solve_sp = sp if solve_sp is None else solve_sp
    low = op.Hi.dtype
    act = op.act.astype(sp.g.dtype)
    b = jnp.where(
        act > 0, jnp.where(jnp.isfinite(sp.hi) & (op.b == solve_sp.hi), sp.hi, sp.lo), 0.0
    )

    def step(_, xy):
        x, yp = xy
        e1 = -sp.g - mv(sp.H, x) - At_mv(sp, yp)
        e2 = act * (b - A_mv(sp, x))
        dx, dy = kkt_solve(solve_sp, op, e1.astype(low), e2.astype(low))
        return x + dx.astype(x.dtype), yp + dy.astype(x.dtype)

    return lax.fori_loop(0, steps, step, (x, y))


def polish(sp: Scaled, act_lo, act_hi, refine: int, method: str):
    """Exact solve of the equality QP on the active set guessed from an ADMM iterate.

    ``act_lo, act_hi``: bool ``(p,)`` active sides (:func:`guess_active`). The KKT system
    ``[[H, A_a'], [A_a, 0]]`` is solved by the range-space method: active box rows fix their
    variables; with ``Hf`` the Hessian of the free ones (identity elsewhere) and ``Ca`` the
    active rows of ``C`` on them, ``S = Ca Hf^{-1} Ca'`` gives the row multipliers. Two SPD
    inverses (``n x n``, ``m x m``), no penalty, so the conditioning is the problem's own; then
    ``refine`` steps of iterative refinement on the full KKT residual. Returns scaled
    ``(x, y)``, ``y`` zero off the active set.
    """
    op = kkt_operator(sp, act_lo, act_hi, method)
    x, y = kkt_solve(sp, op, -sp.g, op.b)
    return kkt_refine(sp, op, x, y, refine)


def certificates(sp: Scaled, dx, dy, eps):
    """OSQP's infeasibility tests on the last ADMM step ``dx: (n,)``, ``dy: (p,)`` (scaled),
    evaluated in the original scaling: ``(primal_infeasible, dual_infeasible)``."""
    Edy = sp.E * dy
    ndy = jnp.max(jnp.abs(Edy))
    Atdy = At_mv(sp, dy) / sp.D
    support = jnp.where(dy > 0, sp.hi * dy, jnp.where(dy < 0, sp.lo * dy, 0.0))
    support = jnp.where(dy == 0, 0.0, support)
    pinf = (ndy > 1e3 * jnp.finfo(dy.dtype).tiny) & (jnp.max(jnp.abs(Atdy)) <= eps * ndy)
    pinf = pinf & (jnp.sum(support) < -eps * ndy)
    ndx = jnp.max(jnp.abs(sp.D * dx))
    Hdx = mv(sp.H, dx) / (sp.D * sp.c)
    Adx = A_mv(sp, dx) / sp.E
    lim = eps * ndx
    rows_ok = jnp.where(jnp.isfinite(sp.hi), Adx <= lim, True)
    rows_ok = rows_ok & jnp.where(jnp.isfinite(sp.lo), Adx >= -lim, True)
    dinf = (ndx > 1e3 * jnp.finfo(dx.dtype).tiny) & (jnp.max(jnp.abs(Hdx)) <= lim)
    dinf = dinf & (jnp.dot(sp.g, dx) / sp.c < -lim) & jnp.all(rows_ok)
    return pinf, dinf
