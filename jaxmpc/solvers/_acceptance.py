r"""The one acceptance test of :func:`jaxmpc.solve_qp`: every method's answer passes it before
it is called SOLVED, and every infeasibility status shows a certificate that passes it.

Notation (:mod:`jaxmpc.solvers.qp`): ``H: (n, n)``, ``g: (n,)``, ``C: (m, n)``; the rows of
``A = [C; I]`` (``p = m + n``) have bounds ``lo = [l; lb]``, ``hi = [u; ub]`` (huge bounds
already infinite, :data:`.settings.NO_BOUND`); ``y: (p,)`` the row multipliers
``[y; y_box]``, positive on an upper side. ``tol`` is floored (:func:`.settings.floor_tol`);
``rho = ROUNDOFF_EPS eps``. With ``a = A z``, ``mag = |A| |z|`` (the magnitude of the products
summed in each row) and ``r_i = max_j |A_ij|`` (1 on the box rows), a row passes where

.. math::

    lo_i - a_i \le tol\,(\min(1, r_i) + |lo_i|) + \rho\, mag_i,\qquad
    a_i - hi_i \le tol\,(\min(1, r_i) + |hi_i|) + \rho\, mag_i,

each row against its own bound (one loose bound loosens no other row; a row scaled down is
held to its own scale), a column ``j`` passes stationarity where

.. math::

    |H z + g + A^\top y|_j \le tol\,(1 + \max(|g_j|, (|H| |z|)_j, (|A|^\top |y|)_j)),

and a side passes complementarity where its relative multiplier times its relative slack is
at most ``tol`` (``y^+_i / (1 + |y|_\infty)`` times ``(hi_i - a_i)^+ / (\min(1, r_i) + |hi_i| +
mag_i)``, likewise below; an infinite side counts as slack 1, so it must carry no multiplier).
Everything must be finite (a NaN anywhere, data or answer, fails), and ``H`` must be convex:
the caller passes whether a factorization showed it (`convex`, e.g. :func:`is_convex`).

These tests are componentwise, so they read the same on the equilibrated problem (rows and
columns rescaled) up to the constant terms; the C++ kernel (``native/src/qp_check.h``)
computes the same formulas and ``tests/test_native.py`` compares the two.

Certificates (``e = Settings.eps_inf``). Primal infeasibility: a ray ``y`` with mass only on
finite sides whose support ``sum hi_i y_i^+ - lo_i y_i^-`` stays below ``-e sum |b_i| |y_i|``
after adding what its residual ``A'y`` can reach over the box (``sum_j |A'y|_j max|box_j|``),
with ``|A'y|_j <= e (|A|' |y|)_j`` on unboxed variables (Farkas: no ``z`` has ``lo <= A z <=
hi``; rigorous where every variable is boxed).
Dual infeasibility: a ray ``d`` with ``|H d|_inf <= e max(1, max|H|) |d|_inf``,
``g'd < -e |g|'|d|`` and ``A d`` in the recession cone of the bounds to ``e max|A_i| |d|_inf``
per row (OSQP's tests, row by row; the objective falls without limit).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

import jaxmpc.solvers._lapack as _lapack

from .settings import dtype_settings

Array = jax.Array


class Verdict(NamedTuple):
    """The test's outcome for one candidate.

    Attributes:
      ok: bool, accepted.
      primal_residual: scalar, the largest bound violation ``max(lo - A z, A z - hi, 0)``.
      dual_residual: scalar, ``|H z + g + A' y|_inf``.
      excess: (2, p) each side's violation minus its limit (lower side in row 0; positive:
        violated beyond the test; ``-inf`` on an infinite side).
      limit: (2, p) each side's limit (a side is at its bound where its slack is below it).
    """

    ok: Array
    primal_residual: Array
    dual_residual: Array
    excess: Array
    limit: Array


def rows(qp):
    """``(H, g, C, lo, hi)`` of a ``QP``: the bounds of ``[C; I]`` stacked, ``(p,)`` each."""
    H, g, C, l, u, lb, ub = qp
    return H, g, C, jnp.concatenate([l, lb]), jnp.concatenate([u, ub])


def accept(qp, z, y, tol: float, convex) -> Verdict:
    """The test of ``(z: (n,), y: (p,))`` for ``qp`` (huge bounds dropped) at the floored
    ``tol`` (static); ``convex``: bool, whether ``H`` was shown positive semidefinite."""
    return accept_rows(*rows(qp), z, y, tol, convex)


def accept_rows(H, g, C, lo, hi, z, y, tol: float, convex, symmetric: bool = False) -> Verdict:
    """`accept` on the stacked rows: ``lo, hi: (p,)`` the bounds of ``[C; I]``; ``symmetric``
    (static): ``H`` is symmetric already (its symmetric part is not formed again)."""
    dtype = z.dtype
    rho = dtype_settings(dtype).roundoff
    m = C.shape[0]
    absC, absz, absy = jnp.abs(C), jnp.abs(z), jnp.abs(y)
    Hs = H if symmetric else 0.5 * (H + H.T)
    Hz = Hs @ z
    a = jnp.concatenate([C @ z, z])
    mag = jnp.concatenate([absC @ absz, absz])
    scale = jnp.minimum(
        1.0, jnp.concatenate([jnp.max(absC, axis=1, initial=0.0), jnp.ones_like(z)])
    )
    fin = jnp.stack([jnp.isfinite(lo), jnp.isfinite(hi)])
    b = jnp.where(fin, jnp.stack([lo, hi]), 0.0)
    viol = jnp.where(fin, jnp.stack([b[0] - a, a - b[1]]), -jnp.inf)
    limit = tol * (scale + jnp.abs(b)) + rho * mag
    excess = viol - limit
    denom = scale + jnp.abs(b) + mag  # 0 only for an empty row at a zero bound (slack 0)
    slack = jnp.maximum(-viol, 0.0) / jnp.where(denom > 0, denom, 1.0)
    rel_slack = jnp.where(fin, slack, 1.0)
    y_rel = jnp.stack([jnp.maximum(-y, 0.0), jnp.maximum(y, 0.0)]) / (
        1.0 + jnp.max(absy, initial=0.0)
    )
    comp = y_rel * rel_slack
    Aty = C.T @ y[:m] + y[m:]
    r_d = Hz + g + Aty
    absH_z = jnp.abs(Hs) @ absz
    d_scale = jnp.maximum(jnp.maximum(jnp.abs(g), absH_z), absC.T @ absy[:m] + absy[m:])
    # NaN in data or answer: every comparison below is False. A non-finite entry of H or C
    # makes its row's |H| |z| or |C| |z| non-finite (inf * 0 is NaN), so these sums catch the
    # data as well as the answer.
    finite = jnp.isfinite(jnp.sum(mag) + jnp.sum(absH_z) + jnp.sum(g) + jnp.sum(y)) & ~jnp.any(
        jnp.isnan(lo) | jnp.isnan(hi)
    )
    ok = (
        jnp.all(excess <= 0.0)
        & jnp.all(jnp.abs(r_d) <= tol * (1.0 + d_scale))
        & jnp.all(comp <= tol)
        & finite
        & convex
    )
    p_res = jnp.maximum(jnp.max(viol, initial=0.0), 0.0)
    p_res = jnp.where(jnp.any(jnp.isnan(viol)), jnp.nan, p_res)
    return Verdict(ok, p_res, jnp.max(jnp.abs(r_d), initial=0.0), excess, limit)


def is_convex(H) -> Array:
    """bool: ``H: (n, n)`` is positive semidefinite to ``Settings.convex_shift`` (its shifted
    Cholesky factorization is finite). Empty ``H`` is convex.

    Under ``vmap`` on a CPU the factorizations run one after another (:mod:`._lapack`)."""
    if H.shape[0] == 0:
        return jnp.asarray(True)
    shift = dtype_settings(H.dtype).convex_shift * (1.0 + jnp.max(jnp.abs(H)))
    Hs = 0.5 * (H + H.T) + shift * jnp.eye(H.shape[0], dtype=H.dtype)
    L = _lapack.cholesky(Hs)
    return jnp.all(jnp.isfinite(jnp.diagonal(L)))


def primal_certificate(C, lo, hi, y) -> Array:
    """bool: ``y: (p,)`` proves the rows ``lo <= [C; I] z <= hi`` infeasible (module
    docstring). Any feasible ``z`` has ``y'A z <= support``, and ``y'A z >= -sum_j |A'y|_j
    |z_j|``: with ``Z_j`` the box's largest magnitude, the test asks ``support + sum_j |A'y|_j
    Z_j < -e weight`` over boxed variables, and ``|A'y|_j`` within ``e (|A|'|y|)_j`` on the
    others."""
    e = dtype_settings(y.dtype).eps_inf
    m = C.shape[0]
    y_hi, y_lo = jnp.maximum(y, 0.0), jnp.maximum(-y, 0.0)
    fin_lo, fin_hi = jnp.isfinite(lo), jnp.isfinite(hi)
    stray = jnp.sum(jnp.where(fin_hi, 0.0, y_hi) + jnp.where(fin_lo, 0.0, y_lo))
    y_hi, y_lo = jnp.where(fin_hi, y_hi, 0.0), jnp.where(fin_lo, y_lo, 0.0)
    w = y_hi - y_lo
    Aty = C.T @ w[:m] + w[m:]
    absA_y = jnp.abs(C).T @ jnp.abs(w[:m]) + jnp.abs(w[m:])
    box = jnp.maximum(jnp.abs(lo[m:]), jnp.abs(hi[m:]))  # inf where a side is open
    boxed = jnp.isfinite(box)
    reach = jnp.sum(jnp.where(boxed, jnp.abs(Aty) * jnp.where(boxed, box, 0.0), 0.0))
    support = jnp.sum(jnp.where(fin_hi, hi, 0.0) * y_hi - jnp.where(fin_lo, lo, 0.0) * y_lo)
    weight = jnp.sum(jnp.where(fin_hi, jnp.abs(hi), 0.0) * y_hi) + jnp.sum(
        jnp.where(fin_lo, jnp.abs(lo), 0.0) * y_lo
    )
    total = jnp.sum(jnp.abs(w))
    return (
        (total > 0)
        & (stray <= e * total)
        & jnp.all(boxed | (jnp.abs(Aty) <= e * absA_y))
        & (support + reach < -e * weight)
        & jnp.isfinite(support + jnp.sum(Aty))
    )


def dual_certificate(H, g, C, lo, hi, d) -> Array:
    """bool: ``d: (n,)`` proves the QP of these rows unbounded below (module docstring)."""
    e = dtype_settings(d.dtype).eps_inf
    absd = jnp.abs(d)
    d_max = jnp.max(absd, initial=0.0)
    Hs = 0.5 * (H + H.T)
    Ad = jnp.concatenate([C @ d, d])
    row_norm = jnp.concatenate([jnp.max(jnp.abs(C), axis=1, initial=0.0), jnp.ones_like(d)])
    lim = e * row_norm * d_max
    cone = jnp.where(jnp.isfinite(hi), Ad - lim, -jnp.inf)
    cone = jnp.maximum(cone, jnp.where(jnp.isfinite(lo), -Ad - lim, -jnp.inf))
    slope = g @ d
    h_max = jnp.maximum(jnp.max(jnp.abs(Hs), initial=0.0), 1.0)
    return (
        (d_max > 0)
        & (jnp.max(jnp.abs(Hs @ d), initial=0.0) <= e * h_max * d_max)
        & (slope < -e * (jnp.abs(g) @ absd))
        & jnp.all(cone <= 0.0)
        & jnp.isfinite(slope + jnp.sum(Ad))
    )
