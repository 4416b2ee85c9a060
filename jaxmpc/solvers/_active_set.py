r"""The warm active-set step of :func:`jaxmpc.solve_qp`: one factorization, a check.

Notation (see :mod:`jaxmpc.solvers.qp`): ``H: (n, n)``, ``g: (n,)``, ``C: (m, n)``, row bounds
``l, u: (m,)``, box ``lb, ub: (n,)``; multipliers ``y: (m,)``, ``y_box: (n,)``, positive on an
active upper side, negative on an active lower side.

The guess. From a warm start's multipliers: a row (or box side) is active on its upper side
where ``y > t`` and ``u`` is finite, on its lower side where ``y < -t`` and ``l`` is finite
(``t = tol max(1, |y|_inf)``: an interior point iterate's tiny multipliers are dropped);
equality rows (``l == u``) are always active. Box-active variables are fixed at their bound
(``P = diag(free)``, ``z = z_b + w``, ``P w = w``) and the remaining equality-constrained QP
``min 1/2 w'H_P w + q'w  s.t.  C_a w = r`` is solved by a few augmented Lagrangian (method of
multipliers) steps on one Cholesky factorization:

.. math::

    (H_P + \rho\, C_a^\top C_a)\, w_{k+1} = -q - C_a^\top (y_k - \rho r),\qquad
    y_{k+1} = y_k + \rho\,(C_a w_{k+1} - r),

with ``H_P = P H P + (I - P)``, ``C_a = diag(a) C P`` (``a``: the active rows), ``q = P (H z_b +
g)``, ``r = a (b - C z_b)`` (``b``: the active sides' bounds) and ``y_0`` the warm multipliers.
Each step solves the stationarity exactly and contracts the constraint error by about
``1 / (1 + rho sigma)`` (``sigma``: the smallest nonzero eigenvalue of ``C_a H_P^{-1} C_a'``);
dependent active rows (a degenerate vertex) need no special case, and of their many multiplier
splits the steps keep the one nearest the warm start. Only vector triangular solves follow the
factorization: on this CPU a matrix right-hand side (LAPACK trsm on threaded BLAS) took 8-16 ms
under load against ~0.2 ms for the whole step. The box multipliers are
``y_box = -(H z + g + C'y)`` on fixed variables.

The check (optimality to ``tol`` in the given units, the IPM's relative form): every row and
box bound satisfied to ``tol (1 + max(|Cz|, |z|, |bounds|))``, the dual residual below
``tol (1 + max(|Hz|, |C'y + y_box|, |g|))``, multipliers of the right sign and
complementarity (``y = 0`` off the active set, ``|(Az - b)_i|`` within the primal limit on
it), and everything finite. Inactive rows carry ``y = 0`` exactly. A wrong active set, a
singular reduced Hessian or too few steps for a badly conditioned set fail the check
(non-finite, infeasible or wrong sign), and the caller then runs the interior point method.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.linalg import solve_triangular

Array = jax.Array
# Augmented Lagrangian weight (relative to max diag H / max diag C_a'C_a) and steps, by dtype
# (index: is float64): only vector triangular solves after one Cholesky. A matrix right-hand
# side triangular solve (LAPACK trsm, threaded BLAS) took 8-16 ms on the loaded 2-core CPU.
_RHO = (1e2, 1e7)
_ALM_STEPS = (8, 4)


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


def _sides(y, lo, hi, thr):
    """Active lower / upper sides and the active bound from multipliers ``y``."""
    eq = lo == hi
    up = ((y > thr) & jnp.isfinite(hi)) | eq
    dn = ((y < -thr) & jnp.isfinite(lo)) | eq
    return dn, up, up | dn, jnp.where(up, hi, lo)


def warm_step(qp, z0, y0, yb0, tol: float) -> WarmStep:
    """Augmented Lagrangian steps on the warm start's active set and the optimality check.

    ``qp``: a validated ``QP`` with huge bounds dropped; ``z0`` is unused (the active set
    comes from the multipliers ``y0: (m,)``, ``yb0: (n,)``); ``tol`` static, floored at
    ``100 eps`` of the dtype.
    """
    del z0
    H, g, C, l, u, lb, ub = qp
    m = C.shape[0]
    dtype = g.dtype
    tol = max(float(tol), 100.0 * float(jnp.finfo(dtype).eps))
    Hs = 0.5 * (H + H.T)
    # An unpolished warm start (an interior point iterate: every multiplier nonzero) keeps
    # only the multipliers above tol relative.
    thr = tol * jnp.maximum(
        1.0, jnp.maximum(jnp.max(jnp.abs(y0), initial=0.0), jnp.max(jnp.abs(yb0)))
    )
    dn_c, up_c, act_c, b_c = _sides(y0, l, u, thr)
    dn_b, up_b, fixed, b_b = _sides(yb0, lb, ub, thr)
    a = act_c.astype(dtype)
    P = jnp.where(fixed, 0.0, 1.0).astype(dtype)
    zb = jnp.where(fixed, b_b, 0.0)
    HP = P[:, None] * Hs * P[None, :] + jnp.diag(1.0 - P)
    q = P * (Hs @ zb + g)
    if m:
        Ca = a[:, None] * C * P[None, :]
        rb = a * (jnp.where(act_c, b_c, 0.0) - C @ zb)
        CtC = Ca.T @ Ca
        rho = _RHO[dtype == jnp.float64] * jnp.max(jnp.diag(HP)) / (1e-30 + jnp.max(jnp.diag(CtC)))
        L = jnp.linalg.cholesky(HP + rho * CtC)
        y = a * y0  # start at the warm multipliers: of a dependent set, the split nearest them
        for _ in range(_ALM_STEPS[dtype == jnp.float64]):
            rhs = q + Ca.T @ (y - rho * rb)
            w = solve_triangular(L.T, solve_triangular(L, rhs, lower=True), lower=False)
            y = y - rho * (Ca @ w + rb)
        y = a * y
    else:
        y = jnp.zeros((0,), dtype)
        L = jnp.linalg.cholesky(HP)
        w = solve_triangular(L.T, solve_triangular(L, q, lower=True), lower=False)
    z = zb - P * w
    Hz = Hs @ z
    Cty = C.T @ y
    y_box = jnp.where(fixed, -(Hz + g + Cty), 0.0)
    r_d = Hz + g + Cty + y_box
    Cz = C @ z
    viol = jnp.concatenate([l - Cz, Cz - u, lb - z, z - ub])
    p_res = jnp.max(viol, initial=0.0)
    d_res = jnp.max(jnp.abs(r_d))
    bounds = jnp.concatenate([l, u, lb, ub])
    b_norm = jnp.max(jnp.where(jnp.isfinite(bounds), jnp.abs(bounds), 0.0), initial=0.0)
    yy = jnp.concatenate([y, y_box])
    Az = jnp.concatenate([Cz, z])
    up = jnp.concatenate([up_c, up_b])
    dn = jnp.concatenate([dn_c, dn_b])
    eq = up & dn
    # Wrong sign: y < 0 on an upper side, y > 0 on a lower side (equality rows: free sign).
    wrong = jnp.where(eq, 0.0, jnp.where(up, -yy, jnp.where(dn, yy, 0.0)))
    # Complementarity: inactive sides carry y = 0 exactly; active sides must hold to lim_p.
    gap = jnp.where(up | dn, jnp.abs(Az - jnp.concatenate([b_c, b_b])), 0.0)
    az_max = jnp.max(jnp.abs(Az))
    lim_p = tol * (1.0 + jnp.maximum(az_max, b_norm))
    d_scale = jnp.maximum(jnp.max(jnp.abs(Hz)), jnp.max(jnp.abs(Cty + y_box)))
    lim_d = tol * (1.0 + jnp.maximum(d_scale, jnp.max(jnp.abs(g))))
    y_slack = tol * (1.0 + jnp.max(jnp.abs(yy)))
    ok = (
        (p_res <= lim_p)
        & (d_res <= lim_d)
        & (jnp.max(wrong) <= y_slack)
        & (jnp.max(gap) <= lim_p)
        & jnp.isfinite(p_res + d_res + jnp.sum(yy))
    )
    act_lo = jnp.concatenate([dn_c, dn_b]).astype(dtype)
    act_hi = up.astype(dtype)
    return WarmStep(z, y, y_box, act_lo, act_hi, ok, p_res, d_res)
