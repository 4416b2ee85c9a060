r"""Dense convex QP solver: jit-, vmap- and grad-safe, with a status code.

Notation. One problem is

.. math::

    \min_z \tfrac12 z^\top H z + g^\top z
    \quad\text{s.t.}\quad l \le C z \le u,\qquad lb \le z \le ub,

with ``H: (n, n)`` symmetric PSD (only its symmetric part ``(H + H')/2`` is used), ``g: (n,)``,
``C: (m, n)``, bounds that may be infinite, and ``l == u`` meaning an equality row.  Stack the
rows as ``A = [C; I]`` (``p = m + n`` rows) with bounds ``lo = [l; lb]`` and ``hi = [u; ub]``.

Multipliers. ``y = lam_hi - lam_lo`` per row (positive: upper bound active, negative: lower
bound active), so the KKT conditions read

.. math::

    H z + g + C^\top y + y_{box} = 0,\quad
    y_i \ge 0 \text{ if } (Az)_i = hi_i,\quad y_i \le 0 \text{ if } (Az)_i = lo_i,\quad
    y_i = 0 \text{ otherwise}.

Algorithm. An infeasible-start primal-dual interior point method with Mehrotra's
predictor-corrector.  Each finite side of each row gets a slack ``s >= 0`` and a multiplier
``lam >= 0`` (infinite sides are masked out).  Eliminating slacks and multipliers from the Newton
system leaves the reduced normal equations

.. math::

    (H + C^\top D_C C + D_{box} + \rho I)\,\Delta z = r,\qquad
    D = \mathrm{lam_{lo}}/s_{lo} + \mathrm{lam_{hi}}/s_{hi},

one ``n x n`` Cholesky per iteration, reused by the predictor and the corrector solve.  The
loop is a ``lax.while_loop`` with a static ``max_iter``, so a vmapped batch runs until its
slowest member stops; finished members are frozen.

Termination (relative, ``tol`` floored at ``100 eps`` of the dtype):

* SOLVED: primal residual, dual residual and complementarity gap below ``tol``;
* PRIMAL_INFEASIBLE: the multipliers form a Farkas certificate,
  ``||A'y|| <= eps ||y||`` and ``hi'y+ + lo'y- < -eps ||y||`` (OSQP's test, applied to the
  diverging IPM multipliers);
* DUAL_INFEASIBLE: the step ``dz`` is an unbounded ray (``H dz ~ 0``, ``g'dz < 0``, ``A dz`` in
  the recession cone of the bounds);
* NUMERICAL_ERROR: NaN/inf in ``H, g, C``, NaN in a bound, or a non-finite iterate;
* MAX_ITER otherwise.  ``z`` is the last iterate and is meaningful only when SOLVED.

Differentiation. ``z``, ``y`` and ``y_box`` carry a ``jax.custom_jvp`` (hence also reverse mode
by transposition) from implicit differentiation of the KKT conditions of the active set at the
solution: with ``a`` the active rows, ``K = [[H, A_a'], [A_a, 0]]`` and
``d(z, y_a) = -K^{-1} (dH z + dg + dC'y, dC_a z - d b_a)``.  One LU of ``K`` serves every
tangent/cotangent (``jnp.linalg.solve`` reuses it in the transpose).  At weakly active rows
(zero multiplier on the bound) the solution is not differentiable; such rows count as inactive.
"""

from __future__ import annotations

import enum
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

__all__ = ["QP", "QPSolution", "QPStatus", "solve_qp"]

Array = jax.Array


class QP(NamedTuple):
    """One convex QP (a pytree; batch with ``jax.vmap``).

    Attributes:
      H: (n, n) symmetric positive semidefinite Hessian.
      g: (n,) linear cost.
      C: (m, n) general constraint rows (``m`` may be 0).
      l: (m,) lower bounds of ``C z``; may contain ``-inf``.
      u: (m,) upper bounds of ``C z``; may contain ``+inf``; ``l == u`` is an equality.
      lb: (n,) lower bounds of ``z``; may contain ``-inf``.
      ub: (n,) upper bounds of ``z``; may contain ``+inf``.
    """

    H: Array
    g: Array
    C: Array
    l: Array
    u: Array
    lb: Array
    ub: Array


class QPStatus(enum.IntEnum):
    """Outcome of :func:`solve_qp` (stored as an int32 scalar in :class:`QPSolution`)."""

    SOLVED = 0
    MAX_ITER = 1
    PRIMAL_INFEASIBLE = 2
    DUAL_INFEASIBLE = 3
    NUMERICAL_ERROR = 4


class QPSolution(NamedTuple):
    """Result of :func:`solve_qp`.

    Attributes:
      z: (n,) primal solution.
      y: (m,) multipliers of the rows ``C``: positive where ``C z = u`` is active, negative where
        ``C z = l`` is active; ``H z + g + C'y + y_box = 0``.
      y_box: (n,) multipliers of the box, same sign convention.
      status: int32 scalar, a :class:`QPStatus` value.
      iterations: int32 scalar, interior point iterations taken.
      primal_residual: scalar, ``max`` constraint violation of ``z`` (inf-norm).
      dual_residual: scalar, ``||H z + g + C'y + y_box||_inf``.
    """

    z: Array
    y: Array
    y_box: Array
    status: Array
    iterations: Array
    primal_residual: Array
    dual_residual: Array


_RUNNING = -1
_FIELDS = ("H", "g", "C", "l", "u", "lb", "ub")


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _validate(qp: QP, warm_start: QPSolution | None, max_iter, tol) -> QP:
    if not isinstance(qp, QP):
        raise TypeError(f"qp: expected a jaxmpc.qp.QP, got {type(qp).__name__}")
    if not isinstance(max_iter, int | np.integer) or isinstance(max_iter, bool) or max_iter < 1:
        raise ValueError(f"max_iter: expected a static Python int >= 1, got {max_iter!r}")
    if not isinstance(tol, float | int | np.floating) or not tol > 0:
        raise ValueError(f"tol: expected a static Python float > 0, got {tol!r}")
    arrs = {}
    for name in _FIELDS:
        x = getattr(qp, name)
        if not hasattr(x, "dtype"):
            x = np.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.floating):
            raise TypeError(f"qp.{name}: expected a floating dtype, got {x.dtype}")
        arrs[name] = x
    H, g, C = arrs["H"], arrs["g"], arrs["C"]
    if g.ndim != 1:
        raise ValueError(f"qp.g: expected shape (n,), got {g.shape}")
    n = g.shape[0]
    if H.shape != (n, n):
        raise ValueError(f"qp.H: expected shape (n, n) = {(n, n)} (n from g), got {H.shape}")
    if C.ndim != 2 or C.shape[1] != n:
        raise ValueError(f"qp.C: expected shape (m, n) with n = {n}, got {C.shape}")
    m = C.shape[0]
    for name, size in (("l", m), ("u", m), ("lb", n), ("ub", n)):
        if arrs[name].shape != (size,):
            raise ValueError(f"qp.{name}: expected shape ({size},), got {arrs[name].shape}")
    for lo, hi in (("l", "u"), ("lb", "ub")):
        a, b = arrs[lo], arrs[hi]
        if _is_concrete(a) and _is_concrete(b) and np.any(np.asarray(a) > np.asarray(b)):
            i = int(np.argmax(np.asarray(a) > np.asarray(b)))
            raise ValueError(f"qp.{lo} <= qp.{hi} expected elementwise; violated at index {i}")
    dtype = jnp.result_type(*arrs.values())
    if warm_start is not None:
        if not isinstance(warm_start, QPSolution):
            raise TypeError(f"warm_start: expected a QPSolution or None, got {type(warm_start)}")
        for name, size in (("z", n), ("y", m), ("y_box", n)):
            shape = jnp.shape(getattr(warm_start, name))
            if shape != (size,):
                raise ValueError(f"warm_start.{name}: expected shape ({size},), got {shape}")
    return QP(*(jnp.asarray(arrs[k], dtype) for k in _FIELDS))


def _inf(x):
    return jnp.max(jnp.abs(x), initial=0.0)


def _ipm(qp: QP, z0, y0, warm: bool, max_iter: int, tol: float):
    """Mehrotra predictor-corrector on the reduced normal equations; returns the raw state.

    Internally every finite side is a row of ``Ab = [A; -A]`` with ``Ab z - s = bb``,
    ``bb = [lo; -hi]``, ``s, lam >= 0`` (length ``2p``); equality rows carry a free ``ye``.
    """
    H, g, C, l, u, lb, ub = qp
    dtype = g.dtype
    n, m = g.shape[0], C.shape[0]
    p = m + n
    f64 = dtype == jnp.float64
    eps = float(jnp.finfo(dtype).eps)
    tol = max(float(tol), 100.0 * eps)
    eps_inf = max(tol, 1e-7) if f64 else 1e-4
    tiny = float(jnp.finfo(dtype).tiny) * 1e10
    d_max = 1.0 / eps**1.5 if f64 else 1.0 / eps

    bad = ~(jnp.all(jnp.isfinite(H)) & jnp.all(jnp.isfinite(g)) & jnp.all(jnp.isfinite(C)))
    lo = jnp.concatenate([l, lb])
    hi = jnp.concatenate([u, ub])
    bad = bad | jnp.any(jnp.isnan(lo)) | jnp.any(jnp.isnan(hi))
    trivially_infeasible = jnp.any(lo == jnp.inf) | jnp.any(hi == -jnp.inf) | jnp.any(lo > hi)
    # Sanitize so a bad sample iterates on harmless numbers (its status is fixed by `check`).
    H = jnp.where(bad, 0.0, 0.5 * (H + H.T))
    g = jnp.where(bad, 0.0, g)
    C = jnp.where(bad, 0.0, C)
    HC = jnp.concatenate([H, C])
    is_eq = (lo == hi) & jnp.isfinite(lo) & ~bad
    has = jnp.concatenate([jnp.isfinite(lo), jnp.isfinite(hi)]) & ~bad & ~jnp.tile(is_eq, 2)
    lo_f = jnp.where(jnp.isfinite(lo) & ~bad, lo, 0.0)
    hi_f = jnp.where(jnp.isfinite(hi) & ~bad, hi, 0.0)
    bb = jnp.where(has, jnp.concatenate([lo_f, -hi_f]), 0.0)
    fs = has.astype(dtype)
    feq = is_eq.astype(dtype)
    n_sides = jnp.maximum(jnp.sum(fs), 1.0)

    scale_H = jnp.maximum(_inf(H), 1.0)
    reg = (1e-10 if f64 else 1e-6) * scale_H
    d_eq = feq * (1e8 if f64 else 1e4) * scale_H  # 1 / (regularization of equality rows)
    bnorm = _inf(bb)

    def Ab(v):  # (2p,) = [A v; -A v]
        Av = jnp.concatenate([C @ v, v])
        return jnp.concatenate([Av, -Av])

    def At(w):  # A' w for w of length p
        return C.T @ w[:m] + w[m:]

    def Abt(w):  # Ab' w for w of length 2p
        return At(w[:p] - w[p:])

    def factor(D):  # D of length p: the diagonal of the row weights
        M = H + (C.T * D[:m]) @ C + jnp.diag(D[m:] + reg)
        return lax.linalg.cholesky(M, symmetrize_input=False)

    def chol_solve(L, b):
        return jax.scipy.linalg.cho_solve((L, True), b)

    # ---- initial point -------------------------------------------------------------------
    if warm:
        z = jnp.where(bad, 0.0, z0)
        lam = jnp.concatenate([jnp.maximum(-y0, 0.0), jnp.maximum(y0, 0.0)])
        ye = feq * y0
        delta = jnp.asarray(1e-2, dtype)
    else:
        L0 = factor(fs[:p] + fs[p:] + d_eq)
        rhs = -g + At(fs[:p] * lo_f + fs[p:] * hi_f + d_eq * lo_f)
        z = chol_solve(L0, rhs)
        lam = jnp.ones((2 * p,), dtype)
        ye = jnp.zeros((p,), dtype)
        delta = jnp.asarray(1.0, dtype)
    s = jnp.where(has, jnp.maximum(Ab(z) - bb, delta), 1.0)
    lam = jnp.where(has, jnp.maximum(lam, delta), 0.0)

    def max_step(v, dv):
        ratio = jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
        return jnp.minimum(1.0, jnp.min(ratio))

    def check(it, z, s, lam, ye, dz, HCdz):
        HCz = HC @ z
        Hz, Az = HCz[:n], jnp.concatenate([HCz[n:], z])
        y = lam[p:] - lam[:p] + ye
        Aty = At(y)
        r_d = Hz + g + Aty
        r = fs * (jnp.concatenate([Az, -Az]) - s - bb)
        r_e = feq * (Az - lo_f)
        gap = jnp.dot(s, lam)
        pobj = 0.5 * jnp.dot(z, Hz) + jnp.dot(g, z)
        dn = jnp.max(jnp.abs(jnp.stack([r_d, Hz, g, Aty, HCdz[:n], dz])), axis=1)
        pn = jnp.max(jnp.abs(jnp.stack([r[:p], r[p:], r_e, Az, y])), axis=1)
        pres = jnp.max(pn[:3]) / (1.0 + jnp.maximum(pn[3], bnorm))
        dres = dn[0] / (1.0 + jnp.max(dn[1:4]))
        converged = (pres <= tol) & (dres <= tol) & (gap <= tol * jnp.maximum(1.0, jnp.abs(pobj)))
        # Farkas certificate of primal infeasibility from the (diverging) multipliers.
        ynorm = pn[4]
        support = jnp.dot(hi_f, jnp.maximum(y, 0.0)) + jnp.dot(lo_f, jnp.minimum(y, 0.0))
        pinf = (ynorm > 0) & (dn[3] <= eps_inf * ynorm) & (support < -eps_inf * ynorm)
        # Unbounded ray from the last step.
        dnorm = dn[5]
        Adz = jnp.concatenate([HCdz[n:], dz])
        Abdz = jnp.concatenate([Adz, -Adz])
        ray = (
            (dnorm > 0)
            & (dn[4] <= eps_inf * scale_H * dnorm)
            & (jnp.dot(g, dz) < -eps_inf * dnorm)
            & jnp.all(jnp.where(has, Abdz >= -eps_inf * dnorm, True))
            & jnp.all(jnp.where(is_eq, jnp.abs(Adz) <= eps_inf * dnorm, True))
        )
        finite = jnp.isfinite(jnp.sum(dn) + jnp.sum(pn) + gap)
        status = jnp.where(converged, QPStatus.SOLVED, _RUNNING)
        status = jnp.where(~converged & pinf, QPStatus.PRIMAL_INFEASIBLE, status)
        status = jnp.where(~converged & ~pinf & ray, QPStatus.DUAL_INFEASIBLE, status)
        status = jnp.where(finite, status, QPStatus.NUMERICAL_ERROR)
        status = jnp.where(bad, QPStatus.NUMERICAL_ERROR, status)
        status = jnp.where(~bad & trivially_infeasible, QPStatus.PRIMAL_INFEASIBLE, status)
        return (it, z, s, lam, ye, status.astype(jnp.int32), (r_d, r, r_e))

    def newton(L, res, rc, s, lam, want_H):
        r_d, r, r_e = res
        w = fs * (rc + lam * r) / s
        dz = chol_solve(L, -r_d - Abt(w) - At(d_eq * r_e))
        if want_H:
            HCdz = HC @ dz
            Adz = jnp.concatenate([HCdz[n:], dz])
        else:
            HCdz = None
            Adz = jnp.concatenate([C @ dz, dz])
        ds = fs * (jnp.concatenate([Adz, -Adz]) + r)
        dlam = -fs * (rc + lam * ds) / s
        dye = d_eq * (Adz + r_e)
        return dz, ds, dlam, dye, HCdz

    def body(state):
        it, z, s, lam, ye, _, res = state
        mu = jnp.dot(s, lam) / n_sides
        Ds = jnp.minimum(fs * lam / s, d_max)
        L = factor(Ds[:p] + Ds[p:] + d_eq)
        # Predictor (affine scaling).
        _, ds, dlam, _, _ = newton(L, res, s * lam, s, lam, False)
        a_p = max_step(s, ds)
        a_d = max_step(lam, dlam)
        mu_aff = jnp.dot(s + a_p * ds, lam + a_d * dlam) / n_sides
        sigma = jnp.clip((mu_aff / jnp.maximum(mu, tiny)) ** 3, 0.0, 1.0)
        # Corrector (centering + second order), same factorization.
        rc = fs * (s * lam + ds * dlam - sigma * mu)
        dz, ds, dlam, dye, HCdz = newton(L, res, rc, s, lam, True)
        a_p = 0.99 * max_step(s, ds)
        a_d = 0.99 * max_step(lam, dlam)
        new = check(
            it + 1,
            z + a_p * dz,
            jnp.where(has, jnp.maximum(s + a_p * ds, tiny), 1.0),
            jnp.where(has, jnp.maximum(lam + a_d * dlam, tiny), 0.0),
            ye + a_d * dye,
            dz,
            HCdz,
        )
        # A non-finite step keeps the previous iterate and stops.
        failed = new[5] == QPStatus.NUMERICAL_ERROR
        keep = jax.tree.map(lambda a, b: jnp.where(failed, a, b), state[1:5], new[1:5])
        return (new[0], *keep, new[5], new[6])

    def cond(state):
        return (state[5] == _RUNNING) & (state[0] < max_iter)

    zero = jnp.zeros_like(z)
    state = check(jnp.zeros((), jnp.int32), z, s, lam, ye, zero, HC @ zero)
    it, z, s, lam, ye, status, _ = lax.while_loop(cond, body, state)
    status = jnp.where(status == _RUNNING, QPStatus.MAX_ITER, status).astype(jnp.int32)
    s_lo, s_hi, lam_lo, lam_hi = s[:p], s[p:], lam[:p], lam[p:]
    has_lo, has_hi = has[:p], has[p:]
    return z, s_lo, s_hi, lam_lo, lam_hi, ye, it, status, (H, g, C, lo, hi, has_lo, has_hi, is_eq)


def _polish(H, g, C, lo, hi, has_lo, has_hi, act_lo, act_hi, z, y, status, tol):
    """Refine an IPM solution on its active set (prox. method of multipliers, 3 steps).

    Solves ``min f(z) s.t. A_a z = b_a`` with one Cholesky of ``H + rho A_a'A_a + eps I`` and
    keeps the result only if it is primal feasible, has multipliers of the right sign and a
    dual residual no worse than the interior point iterate; otherwise returns ``(z, y)``.
    """
    dtype = z.dtype
    m = C.shape[0]
    f64 = dtype == jnp.float64
    tol = max(float(tol), 100.0 * float(jnp.finfo(dtype).eps))
    scale_H = jnp.maximum(_inf(H), 1.0)
    rho = (1e6 if f64 else 1e3) * scale_H
    prox = (1e-9 if f64 else 1e-5) * scale_H

    def A(v):
        return jnp.concatenate([C @ v, v])

    def At(w):
        return C.T @ w[:m] + w[m:]

    def dres(zz, yy):
        return _inf(H @ zz + g + At(yy))

    def refine(act_lo, act_hi):
        a = (act_lo | act_hi).astype(dtype)
        b = jnp.where(act_hi, jnp.where(has_hi, hi, 0.0), jnp.where(act_lo & has_lo, lo, 0.0))
        M = H + (C.T * (rho * a[:m])) @ C + jnp.diag(rho * a[m:] + prox)
        L = lax.linalg.cholesky(M, symmetrize_input=False)

        def step(_, zy):
            zk, yk = zy
            rhs = -g - At(a * yk) + At(rho * a * b) + prox * zk
            zn = jax.scipy.linalg.cho_solve((L, True), rhs)
            return zn, a * (yk + rho * (A(zn) - b))

        return lax.fori_loop(0, 3, step, (z, a * y))

    # Round 1 on the IPM's active set; round 2 adds the rows that round 1 violates.
    for _ in range(2):
        zp, yp = refine(act_lo, act_hi)
        Az = A(zp)
        v_lo = jnp.where(has_lo, lo - Az, 0.0)
        v_hi = jnp.where(has_hi, Az - hi, 0.0)
        lim = tol * (1.0 + _inf(Az))
        act_lo = act_lo | (v_lo > lim)
        act_hi = act_hi | (v_hi > lim)
    ok_p = jnp.max(jnp.maximum(v_lo, v_hi), initial=0.0) <= lim
    eq = has_lo & has_hi & (lo == hi)
    slack = jnp.sqrt(tol) * scale_H
    ok_sign = jnp.all(jnp.where(act_hi & ~eq, yp >= -slack, True)) & jnp.all(
        jnp.where(act_lo & ~eq, yp <= slack, True)
    )
    ok_d = dres(zp, yp) <= jnp.maximum(dres(z, y), tol * scale_H)
    ok = (status == QPStatus.SOLVED) & ok_p & ok_sign & ok_d & jnp.all(jnp.isfinite(zp))
    return jnp.where(ok, zp, z), jnp.where(ok, yp, y)


@jax.custom_jvp
def _attach_derivatives(qp: QP, z, y, act_lo, act_hi):
    """Identity on ``(z, y)``; its JVP is the implicit derivative of the active-set KKT."""
    del qp, act_lo, act_hi
    return z, y


@_attach_derivatives.defjvp
def _attach_derivatives_jvp(primals, tangents):
    qp, z, y, act_lo, act_hi = primals
    dqp = tangents[0]
    H, _, C, _, _, _, _ = qp
    n, m = z.shape[0], C.shape[0]
    dtype = z.dtype
    Hs = 0.5 * (H + H.T)
    act = (act_lo > 0) | (act_hi > 0)
    a = act.astype(dtype)
    A = jnp.concatenate([C, jnp.eye(n, dtype=dtype)])
    delta = float(jnp.finfo(dtype).eps) ** 0.75
    K = jnp.block([[Hs, A.T * a], [a[:, None] * A, -jnp.diag((1.0 - a) + delta * a)]])
    ya = a * y
    dH, dg, dC = dqp.H, dqp.g, dqp.C
    d_lo = jnp.concatenate([dqp.l, dqp.lb])
    d_hi = jnp.concatenate([dqp.u, dqp.ub])
    db = jnp.where(act_hi > 0, d_hi, d_lo)
    dF_z = 0.5 * (dH + dH.T) @ z + dg + dC.T @ ya[:m]
    dF_y = a * (jnp.concatenate([dC @ z, jnp.zeros((n,), dtype)]) - db)
    sol = jnp.linalg.solve(K, -jnp.concatenate([dF_z, dF_y]))
    dz, dy = sol[:n], a * sol[n:]
    return (z, y), (dz, dy)


def solve_qp(
    qp: QP,
    *,
    warm_start: QPSolution | None = None,
    max_iter: int = 50,
    tol: float = 1e-9,
) -> QPSolution:
    """Solve one convex QP with a primal-dual interior point method.

    Args:
      qp: the problem; see :class:`QP` for shapes.  Arrays of one floating dtype (mixed
        dtypes are promoted); float32 and float64 both work.
      warm_start: a previous :class:`QPSolution` of a problem with the same shapes; its
        ``z, y, y_box`` seed the iterate (slacks and multipliers pushed 1e-2 into the interior).
      max_iter: static iteration limit.
      tol: static relative tolerance on primal/dual residuals and the duality gap; floored at
        ``100 * eps`` of the dtype (about 1.2e-5 in float32).

    Returns:
      A :class:`QPSolution`; ``z, y, y_box`` are differentiable (implicit differentiation) with
      respect to every array of ``qp``.
    """
    qp = _validate(qp, warm_start, max_iter, tol)
    m = qp.C.shape[0]
    dtype = qp.g.dtype
    data = jax.tree.map(lax.stop_gradient, qp)
    if warm_start is not None:
        z0 = lax.stop_gradient(jnp.asarray(warm_start.z, dtype))
        y0 = lax.stop_gradient(
            jnp.concatenate(
                [jnp.asarray(warm_start.y, dtype), jnp.asarray(warm_start.y_box, dtype)]
            )
        )
        y0 = jnp.where(jnp.isfinite(y0), y0, 0.0)
        z0 = jnp.where(jnp.isfinite(z0), z0, 0.0)
    else:
        z0 = y0 = None
    z, s_lo, s_hi, lam_lo, lam_hi, ye, it, status, aux = _ipm(
        data, z0, y0, warm_start is not None, max_iter, tol
    )
    H, g, C, lo, hi, has_lo, has_hi, is_eq = aux
    y = lam_hi - lam_lo + ye
    act_lo = (has_lo & (lam_lo > s_lo) & (y <= 0)) | (is_eq & (y <= 0))
    act_hi = (has_hi & (lam_hi > s_hi) & (y > 0)) | (is_eq & (y > 0))
    z, y = _polish(
        H, g, C, lo, hi, has_lo | is_eq, has_hi | is_eq, act_lo, act_hi, z, y, status, tol
    )
    # Reported residuals: constraint violation of z and stationarity.
    Az = jnp.concatenate([C @ z, z])
    has_lo, has_hi = has_lo | is_eq, has_hi | is_eq
    viol = jnp.maximum(jnp.where(has_lo, lo - Az, 0.0), jnp.where(has_hi, Az - hi, 0.0))
    pres = jnp.max(jnp.maximum(viol, 0.0), initial=0.0)
    dres = _inf(H @ z + g + C.T @ y[:m] + y[m:])
    act_lo, act_hi = act_lo.astype(dtype), act_hi.astype(dtype)
    z, y = _attach_derivatives(qp, z, lax.stop_gradient(y), act_lo, act_hi)
    return QPSolution(
        z=z,
        y=y[:m],
        y_box=y[m:],
        status=status,
        iterations=it,
        primal_residual=pres,
        dual_residual=dres,
    )
