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
Where no row is active (a cold start without equality rows, a warm one with box sides alone) the
factorization is ``H_P``'s and a ``lax.cond`` skips the steps. Each step solves the stationarity
exactly and contracts the constraint error by about ``1 / (1 + rho sigma)`` (``sigma``: the
smallest nonzero eigenvalue of ``C_a H_P^{-1} C_a'``); dependent active rows (a degenerate
vertex) need no special case, and of their many multiplier splits the steps keep the one nearest
the start. Only vector triangular solves follow the factorization: a matrix right-hand side
(LAPACK trsm on threaded BLAS) was two orders of magnitude slower on a loaded 2-core CPU.
The box multipliers are ``y_box = -(H z + g + C'y)`` on fixed variables.

The check (``check``): the one acceptance test of every method (:func:`._acceptance.accept`:
per-row feasibility, per-column stationarity, complementarity, everything finite, ``H``
convex), in the given units; inactive sides carry ``y = 0`` exactly. The convexity
factorization runs only for a candidate that passes the rest or whose own factorization broke
(most rounds of a wrong set do neither: a Cholesky saved), so such a candidate of a nonconvex
problem reads NOT_CONVEX and any other rejected one MAX_ITER. A wrong active set, a
singular reduced Hessian or too few steps for a badly conditioned set fail it (non-finite,
infeasible or wrong sign); :mod:`._active_set_iter` then corrects the set.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

import jaxmpc.solvers._acceptance as _acceptance
import jaxmpc.solvers._lapack as _lapack
import jaxmpc.solvers._native_qp as _native_qp

from ._contract import MethodResult
from .settings import dtype_settings, floor_tol
from .status import QPStatus

Array = jax.Array


class Data(NamedTuple):
    """The problem as the steps read it: ``H: (n, n)`` symmetric, ``g: (n,)``, ``C: (m, n)``,
    ``lo, hi: (p,)`` the bounds of ``[C; I]``; ``eq: (p,)`` bool equality rows; ``bad``: bool,
    NaN or inf in ``H, g, C`` or NaN in a bound; ``tol``: static, floored."""

    H: Array
    g: Array
    C: Array
    lo: Array
    hi: Array
    eq: Array
    bad: Array
    tol: float


class Sides(NamedTuple):
    """``dn, up: (p,)`` bool: the active lower / upper sides of the rows of ``[C; I]``
    (equality rows are both)."""

    dn: Array
    up: Array


class Check(NamedTuple):
    """``ok``: bool, accepted; ``primal_residual, dual_residual``: as in ``QPSolution``;
    ``excess: (2, p)`` each lower / upper side's violation beyond its limit (positive:
    violated); ``wrong: (p,)`` the wrong-sign part of each active side's multiplier, held to
    ``y_slack``; ``failure``: the status where rejected (NUMERICAL_ERROR for bad data,
    NOT_CONVEX, else MAX_ITER)."""

    ok: Array
    primal_residual: Array
    dual_residual: Array
    excess: Array
    wrong: Array
    y_slack: Array
    failure: Array


def prepare(qp, tol: float) -> Data:
    """``Data`` of a validated ``QP`` with huge bounds dropped."""
    H, g, C, l, u, lb, ub = qp
    lo, hi = jnp.concatenate([l, lb]), jnp.concatenate([u, ub])
    tol = floor_tol(tol, g.dtype)
    Hs = 0.5 * (H + H.T)
    bad = ~jnp.isfinite(jnp.sum(Hs) + jnp.sum(g) + jnp.sum(C)) | jnp.any(
        jnp.isnan(lo) | jnp.isnan(hi)
    )
    return Data(Hs, g, C, lo, hi, lo == hi, bad, tol)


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

    a = act[:m].astype(dtype)
    Ca = a[:, None] * C * P[None, :]
    rb = a * (b[:m] - C @ zb)
    CtC = Ca.T @ Ca
    cfg = dtype_settings(dtype)
    ctc = jnp.max(jnp.diag(CtC), initial=0.0)
    rho = jnp.where(ctc > 0, cfg.as_rho * jnp.max(jnp.diag(HP)) / jnp.where(ctc > 0, ctc, 1.0), 0.0)
    # One factorization outside the cond (with no active row, CtC = 0 and it is H_P's): under
    # vmap both branches run, and two independent batched LAPACK factorizations at once can
    # deadlock jaxlib 0.10's CPU thread pool (each waits for work queued behind the other).
    L = _cholesky(HP + rho * CtC)

    def steps():  # augmented Lagrangian steps on the one factorization
        y = a * y_start  # of a dependent set, the split nearest the start
        for _ in range(cfg.as_steps):
            w = _lapack.cho_solve(L, q + Ca.T @ (y - rho * rb))
            y = y - rho * (Ca @ w + rb)
        return w, a * y

    def box_only():  # no active row: no multiplier steps
        return _lapack.cho_solve(L, q), jnp.zeros((m,), dtype)

    w, y = lax.cond(jnp.any(act[:m]), steps, box_only) if m else box_only()
    z = zb - P * w
    y_box = jnp.where(fixed, -(H @ z + g + C.T @ y), 0.0)
    return z, y, y_box


def _cholesky(M):
    """Lower Cholesky factor of ``M``, symmetric by construction (``Data.H`` is symmetrized
    once, in ``prepare``): no second symmetrization (a transpose-add of ``n x n`` per round)."""
    return _lapack.cholesky(M)


def check(d: Data, s: Sides, z, y, y_box) -> Check:
    """The acceptance test of ``(z, y, y_box)`` and the wrong-sign multipliers of the active
    sides ``s`` (for the correction of a rejected set)."""
    yy = jnp.concatenate([y, y_box])
    args = (d.H, d.g, d.C, d.lo, d.hi, z, yy)
    if _native_qp.usable(d):
        v = lax.platform_dependent(
            *args,
            cpu=lambda *a: _native_qp.accept_rows(*a, d.tol, True),
            default=lambda *a: _acceptance.accept_rows(*a, d.tol, True, symmetric=True),
        )
    else:
        v = _acceptance.accept_rows(*args, d.tol, True, symmetric=True)
    # Convexity last, only for a candidate that passed the rest or whose factorization broke
    # (a non-finite candidate of finite data).
    ask = (v.ok | ~jnp.all(jnp.isfinite(z))) & ~d.bad
    convex = lax.cond(ask, lambda: _acceptance.is_convex(d.H), lambda: jnp.asarray(True))
    v = v._replace(ok=v.ok & convex)
    # Wrong sign: y < 0 on an upper side, y > 0 on a lower side (equality rows: free sign).
    wrong = jnp.where(d.eq, 0.0, jnp.where(s.up, -yy, jnp.where(s.dn, yy, 0.0)))
    y_slack = d.tol * (1.0 + jnp.max(jnp.abs(yy), initial=0.0))
    failure = jnp.where(
        d.bad, QPStatus.NUMERICAL_ERROR, jnp.where(convex, QPStatus.MAX_ITER, QPStatus.NOT_CONVEX)
    )
    return Check(v.ok, v.primal_residual, v.dual_residual, v.excess, wrong, y_slack, failure)


def result(s: Sides, z, y, y_box, chk: Check) -> MethodResult:
    """The `MethodResult` of a checked candidate: SOLVED where accepted, else its failure."""
    dtype = z.dtype
    status = jnp.where(chk.ok, QPStatus.SOLVED, chk.failure).astype(jnp.int32)
    return MethodResult(
        z, jnp.concatenate([y, y_box]), status, jnp.zeros((), jnp.int32),
        chk.primal_residual, chk.dual_residual, s.dn.astype(dtype), s.up.astype(dtype),
    )  # fmt: skip
