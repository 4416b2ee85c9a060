r"""The active-set step of :func:`jaxmpc.solve_qp`: one factorization on a guessed active set,
and an exact optimality check.

Notation (see :mod:`jaxmpc.solvers.qp`): ``H: (n, n)``, ``g: (n,)``, ``C: (m, n)``, row bounds
``l, u: (m,)``, box ``lb, ub: (n,)``; the rows of ``[C; I]`` (``p = m + n``) have bounds
``lo = [l; lb]``, ``hi = [u; ub]``; multipliers ``y: (m,)``, ``y_box: (n,)``, positive on an
active upper side, negative on an active lower side.

The guess (``guess``). From a warm start's multipliers: a row (or box side) is active on its
upper side where ``y > t`` and ``u`` is finite, on its lower side where ``y < -t`` and ``l`` is
finite (``t = tol max(1, |y|_inf)``: an interior point iterate's tiny multipliers are dropped);
equality rows (``l == u``) are always active.

The solve (``solve_on``). Box-active variables are fixed at their bound (``P = diag(free)``,
``z = z_b + w``, ``P w = w``) and the remaining equality-constrained QP
``min 1/2 w'H_P w + q'w  s.t.  C_a w = r`` is solved by a few augmented Lagrangian (method of
multipliers) steps on one Cholesky factorization:

.. math::

    (H_P + \rho\, C_a^\top C_a)\, w_{k+1} = -q - C_a^\top (y_k - \rho r),\qquad
    y_{k+1} = y_k + \rho\,(C_a w_{k+1} - r),

with ``H_P = P H P + (I - P)``, ``C_a = diag(a) C P`` (``a``: the active rows), ``q = P (H z_b +
g)``, ``r = a (b - C z_b)`` (``b``: the active sides' bounds) and ``y_0`` the given multipliers.
Where no row is active (a cold start without equality rows, a warm one with box sides alone) a
``lax.cond`` takes one Cholesky of ``H_P`` and no steps. Each step solves the stationarity
exactly and contracts the constraint error by about ``1 / (1 + rho sigma)`` (``sigma``: the
smallest nonzero eigenvalue of ``C_a H_P^{-1} C_a'``); dependent active rows (a degenerate
vertex) need no special case, and of their many multiplier splits the steps keep the one nearest
the start. Only vector triangular solves follow the factorization: on this CPU a matrix
right-hand side (LAPACK trsm on threaded BLAS) took 8-16 ms under load against ~0.2 ms for the
whole step. The box multipliers are ``y_box = -(H z + g + C'y)`` on fixed variables.

The check (``check``; optimality to ``tol`` in the given units, the IPM's relative form):
every row and box bound satisfied to ``tol (1 + max(|Cz|, |z|, |bounds|))``, the dual residual
below ``tol (1 + max(|Hz|, |C'y + y_box|, |g|))``, multipliers of the right sign and
complementarity (``y = 0`` off the active set, ``|(Az - b)_i|`` within the primal limit on
it), and everything finite. Inactive rows carry ``y = 0`` exactly. A wrong active set, a
singular reduced Hessian or too few steps for a badly conditioned set fail the check
(non-finite, infeasible or wrong sign); :mod:`._active_set_iter` then corrects the set.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.scipy.linalg import cho_solve

Array = jax.Array
# Augmented Lagrangian weight (relative to max diag H / max diag C_a'C_a) and steps, by dtype
# (index: is float64): only vector triangular solves after one Cholesky. A matrix right-hand
# side triangular solve (LAPACK trsm, threaded BLAS) took 8-16 ms on the loaded 2-core CPU.
# A larger weight contracts faster but its roundoff (eps rho |C_a|^2 |z|) enters the dual
# residual: at 1e7 accepted optima were up to 7e-8 off in z on the OCP-shaped tests, at 1e5
# (5 steps) 7e-9, accepting as many.
_RHO = (1e2, 1e5)
_ALM_STEPS = (8, 5)


class Data(NamedTuple):
    """The problem as the steps read it: ``H: (n, n)`` symmetric, ``g: (n,)``, ``C: (m, n)``,
    ``lo, hi: (p,)`` the bounds of ``[C; I]``; ``eq: (p,)`` bool
    equality rows; ``b_norm``: the largest finite bound magnitude; ``g_norm = |g|_inf``;
    ``tol``: static, floored at ``100 eps``."""

    H: Array
    g: Array
    C: Array
    lo: Array
    hi: Array
    eq: Array
    b_norm: Array
    g_norm: Array
    tol: float


class Sides(NamedTuple):
    """``dn, up: (p,)`` bool: the active lower / upper sides of the rows of ``[C; I]``
    (equality rows are both)."""

    dn: Array
    up: Array


class Check(NamedTuple):
    """``ok``: bool, optimal to ``tol``; ``primal_residual, dual_residual``: as in
    ``QPSolution``; ``viol: (2, p)`` violation of each lower / upper side (``lo - Az``,
    ``Az - hi``); ``wrong: (p,)`` the wrong-sign part of each active side's multiplier;
    ``lim_p, y_slack``: the limits they are held to."""

    ok: Array
    primal_residual: Array
    dual_residual: Array
    viol: Array
    wrong: Array
    lim_p: Array
    y_slack: Array


class WarmStep(NamedTuple):
    """``z: (n,)``, ``y: (m,)``, ``y_box: (n,)``; ``act_lo, act_hi: (m + n,)`` the active sides
    (rows of ``[C; I]``; equality rows are both); ``ok``: bool, passed the check;
    ``primal_residual, dual_residual``: scalars as in ``QPSolution``."""

    z: Array
    y: Array
    y_box: Array
    act_lo: Array
    act_hi: Array
    ok: Array
    primal_residual: Array
    dual_residual: Array


def prepare(qp, tol: float) -> Data:
    """``Data`` of a validated ``QP`` with huge bounds dropped."""
    H, g, C, l, u, lb, ub = qp
    lo, hi = jnp.concatenate([l, lb]), jnp.concatenate([u, ub])
    bounds = jnp.concatenate([lo, hi])
    b_norm = jnp.max(jnp.where(jnp.isfinite(bounds), jnp.abs(bounds), 0.0), initial=0.0)
    tol = max(float(tol), 100.0 * float(jnp.finfo(g.dtype).eps))
    Hs = 0.5 * (H + H.T)
    return Data(Hs, g, C, lo, hi, lo == hi, b_norm, jnp.max(jnp.abs(g)), tol)


def guess(d: Data, y0, yb0) -> Sides:
    """The active sides read from warm multipliers ``y0: (m,)``, ``yb0: (n,)``."""
    y = jnp.concatenate([y0, yb0])
    # An unpolished warm start (an interior point iterate: every multiplier nonzero) keeps
    # only the multipliers above tol relative.
    thr = d.tol * jnp.maximum(1.0, jnp.max(jnp.abs(y)))
    up = ((y > thr) & jnp.isfinite(d.hi)) | d.eq
    dn = ((y < -thr) & jnp.isfinite(d.lo)) | d.eq
    return Sides(dn, up)


def solve_on(d: Data, s: Sides, y_start):
    """``(z: (n,), y: (m,), y_box: (n,))`` of the QP with the sides ``s`` held as equalities;
    ``y_start: (m,)`` starts the multiplier steps (entries off the active rows are unused)."""
    H, g, C = d.H, d.g, d.C
    m = C.shape[0]
    dtype = g.dtype
    act = s.dn | s.up
    b = jnp.where(s.up, d.hi, jnp.where(s.dn, d.lo, 0.0))
    fixed = act[m:]
    P = jnp.where(fixed, 0.0, 1.0).astype(dtype)
    zb = jnp.where(fixed, b[m:], 0.0)
    HP = P[:, None] * H * P[None, :] + jnp.diag(1.0 - P)
    q = P * (H @ zb + g)

    def box_only():  # no active row: one Cholesky of H_P, no multiplier steps
        return cho_solve((_cholesky(HP), True), q), jnp.zeros((m,), dtype)

    if not m:
        w, y = box_only()
    else:
        rows = lambda: _with_rows(d, s, b, HP, P, zb, q, y_start)  # noqa: E731
        w, y = lax.cond(jnp.any(act[:m]), rows, box_only)
    z = zb - P * w
    y_box = jnp.where(fixed, -(H @ z + g + C.T @ y), 0.0)
    return z, y, y_box


def _with_rows(d: Data, s: Sides, b, HP, P, zb, q, y_start):
    """``(w: (n,), y: (m,))`` of ``solve_on`` where rows are active: augmented Lagrangian
    steps on one Cholesky factorization of ``H_P + rho C_a'C_a``."""
    C, m, dtype = d.C, d.C.shape[0], d.g.dtype
    a = (s.dn | s.up)[:m].astype(dtype)
    Ca = a[:, None] * C * P[None, :]
    rb = a * (b[:m] - C @ zb)
    CtC = Ca.T @ Ca
    f64 = dtype == jnp.float64
    rho = _RHO[f64] * jnp.max(jnp.diag(HP)) / (1e-30 + jnp.max(jnp.diag(CtC)))
    L = _cholesky(HP + rho * CtC)
    y = a * y_start  # of a dependent set, the split nearest the start
    for _ in range(_ALM_STEPS[f64]):
        w = cho_solve((L, True), q + Ca.T @ (y - rho * rb))
        y = y - rho * (Ca @ w + rb)
    return w, a * y


def _cholesky(M):
    """Lower Cholesky factor of ``M``, symmetric by construction (``Data.H`` is symmetrized
    once, in ``prepare``): no second symmetrization (a transpose-add of ``n x n`` per round)."""
    return lax.linalg.cholesky(M, symmetrize_input=False)


def check(d: Data, s: Sides, z, y, y_box) -> Check:
    """The optimality check of ``(z, y, y_box)`` on the active sides ``s``."""
    tol = d.tol
    Hz = d.H @ z
    Cty_box = d.C.T @ y + y_box
    r_d = Hz + d.g + Cty_box
    Az = jnp.concatenate([d.C @ z, z])
    viol = jnp.stack([d.lo - Az, Az - d.hi])
    yy = jnp.concatenate([y, y_box])
    # Wrong sign: y < 0 on an upper side, y > 0 on a lower side (equality rows: free sign).
    wrong = jnp.where(d.eq, 0.0, jnp.where(s.up, -yy, jnp.where(s.dn, yy, 0.0)))
    # Complementarity: inactive sides carry y = 0 exactly; active sides must hold to lim_p.
    gap = jnp.where(s.up | s.dn, jnp.abs(Az - jnp.where(s.up, d.hi, d.lo)), 0.0)
    # Every norm in two reductions (each one is a kernel on a CPU); NaN propagates.
    n_max = jnp.max(jnp.abs(jnp.stack([r_d, Hz, Cty_box])), axis=1)
    p_max = jnp.max(jnp.stack([*viol, wrong, gap, jnp.abs(Az), jnp.abs(yy)]), axis=1)
    p_res = jnp.maximum(jnp.max(p_max[:2]), 0.0)
    lim_p = tol * (1.0 + jnp.maximum(p_max[4], d.b_norm))
    lim_d = tol * (1.0 + jnp.maximum(jnp.maximum(n_max[1], n_max[2]), d.g_norm))
    y_slack = tol * (1.0 + p_max[5])
    ok = (
        (p_res <= lim_p)
        & (n_max[0] <= lim_d)
        & (p_max[2] <= y_slack)
        & (p_max[3] <= lim_p)
        & jnp.isfinite(jnp.sum(n_max) + jnp.sum(p_max))
    )
    return Check(ok, p_res, n_max[0], viol, wrong, lim_p, y_slack)


def result(s: Sides, z, y, y_box, chk: Check) -> WarmStep:
    """The ``WarmStep`` of a checked candidate."""
    dtype = z.dtype
    return WarmStep(
        z, y, y_box, s.dn.astype(dtype), s.up.astype(dtype), chk.ok,
        chk.primal_residual, chk.dual_residual,
    )  # fmt: skip
