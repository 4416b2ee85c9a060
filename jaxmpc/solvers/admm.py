r"""Batched QP method: OSQP-style ADMM whose iterations are matrix-vector products.

Same problem, :class:`~jaxmpc.solvers.qp.QPSolution`, statuses and implicit derivatives as the
interior point method (:mod:`jaxmpc.solvers.qp`); chosen by ``solve_qp(qp, method="admm")``.
Written for one problem: ``jax.vmap`` batches it, and a batch then costs matrix-vector products
per iteration, not factorizations, which is what a GPU does fast.

Algorithm (Stellato et al., OSQP, 2020), on the problem scaled by the library's one Ruiz
equilibration (:func:`._scaling.equilibrate`, with ``scaling_iters`` steps; :mod:`._admm_ops`):

* setup: ``M = (H + sigma I + A' diag(rho) A)^{-1}`` explicitly, one SPD inverse (per rho);
* iteration (relaxation ``alpha``):
  ``x~ = M (sigma x - g + A'(rho z - y))``, ``z~ = A x~``, ``x <- alpha x~ + (1 - alpha) x``,
  ``z <- clip(alpha z~ + (1 - alpha) z + y / rho, lo, hi)``, ``y <- y + rho (... - z)``:
  three matrix-vector products (``M``, ``C``, ``C'``), the box rows being the identity;
* every ``check_every`` iterations (one ``lax.while_loop`` step): the KKT check of the iterate;
  a polish (gated by OSQP's relative residual test at ``eps_admm`` if set) (the exact solve of
  the equality QP on the identified active set, :func:`._admm_ops.polish`); OSQP's primal and
  dual infeasibility certificates on the last step; and an update of ``rho`` (a new ``M``) when
  the primal/dual residual ratio is off by more than 5.

Status: SOLVED only when the returned ``(z, y)`` passes the acceptance test of every method
at ``tol`` on the original data (:func:`._acceptance.accept`); MAX_ITER when ``max_iter``
iterations pass without that; PRIMAL_INFEASIBLE / DUAL_INFEASIBLE only where OSQP's tests on
the last step hold and the step, in the original units, passes the certificate tests of
:mod:`._acceptance` (then returned as the ray); NUMERICAL_ERROR for non-finite data or
iterate; NOT_CONVEX where ``H`` fails the convexity factorization.
Under ``vmap`` the batch runs until its slowest member stops (finished members are
frozen) and ``lax.cond`` becomes a select, so the polish and the ``rho`` update are
computed at every check for the whole batch.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

import jaxmpc.solvers._acceptance as _acceptance
import jaxmpc.solvers._admm_ops as ops

from ._contract import MethodResult
from .settings import dtype_settings, floor_tol
from .status import RUNNING, QPStatus

Array = jax.Array
spd_inverse = ops.spd_inverse  # the explicit inverse of ``ADMMOptions.inverse`` (public)
SOLVED, MAX_ITER, NUMERICAL_ERROR = QPStatus.SOLVED, QPStatus.MAX_ITER, QPStatus.NUMERICAL_ERROR
PRIMAL_INFEASIBLE, DUAL_INFEASIBLE = QPStatus.PRIMAL_INFEASIBLE, QPStatus.DUAL_INFEASIBLE


class ADMMOptions(NamedTuple):
    """Static settings. ``polish_retries``: active-set corrections after a rejected polish
    (:func:`._admm_ops.correct_active`), each one more polish; ``eps_admm``: OSQP's relative
    residual test that gates a polish
    (``None``: no gate, a polish at every check: on the arm's OCP the active set is right long
    before the residuals are small, and under ``vmap`` a gated polish costs the same);
    ``inverse``: ``"cholesky"`` or ``"block"``
    (:func:`._admm_ops.spd_inverse`); ``compute_dtype``: e.g. ``"float32"`` for a float64
    problem: the loop and the polish run in that precision, then the solution is refined in
    the problem's (:func:`_refine_mixed`) and checked there."""

    rho: float = 0.1
    sigma: float = 1e-6
    alpha: float = 1.6
    check_every: int = 10
    adaptive_rho: bool = True
    polish: bool = True
    polish_retries: int = 4
    eps_admm: float | None = None
    scaling_iters: int = 10
    inverse: str = "cholesky"
    compute_dtype: str | None = None


class _State(NamedTuple):
    x: Array  # (n,) scaled primal
    z: Array  # (p,) scaled row values
    y: Array  # (p,) scaled multipliers
    rho: Array  # scalar
    M: Array  # (n, n) the ADMM matrix's inverse
    sol: Array  # (n + p,) accepted (z, y), original scaling
    act: Array  # (2, p) active sides of the accepted solution
    res: Array  # (2,) primal, dual residual of the reported point
    it: Array  # int32 iterations
    status: Array  # int32


def _iterate(sp: ops.Scaled, M, rho_v, alpha, sigma, count: int, x, z, y):
    """``count`` ADMM iterations; also the last step ``(dx, dy)``."""

    def one(carry, _):
        x, z, y = carry
        xt = ops.mv(M, sigma * x - sp.g + ops.At_mv(sp, rho_v * z - y))
        zt = ops.A_mv(sp, xt)
        x_new = alpha * xt + (1.0 - alpha) * x
        zr = alpha * zt + (1.0 - alpha) * z
        z_new = jnp.clip(zr + y / rho_v, sp.lo, sp.hi)
        y_new = y + rho_v * (zr - z_new)
        return (x_new, z_new, y_new), None

    (x1, z1, y1), _ = lax.scan(one, (x, z, y), None, length=count - 1)
    (x2, z2, y2), _ = one((x1, z1, y1), None)
    return x2, z2, y2, x2 - x1, y2 - y1


def _residuals(sp: ops.Scaled, x, z, y):
    """OSQP's unscaled ``(primal, dual, primal_scale, dual_scale)`` residual norms."""
    Ax = ops.A_mv(sp, x)
    Hx = ops.mv(sp.H, x)
    Aty = ops.At_mv(sp, y)
    Ei, Di = 1.0 / sp.E, 1.0 / (sp.D * sp.c)
    finite = lambda v: jnp.max(jnp.abs(jnp.where(jnp.isfinite(v), v, 0.0)))  # noqa: E731
    prim = finite(Ei * (Ax - z))
    dual = finite(Di * (Hx + sp.g + Aty))
    p_scale = jnp.maximum(finite(Ei * Ax), finite(Ei * z))
    d_scale = jnp.maximum(jnp.maximum(finite(Di * Hx), finite(Di * Aty)), finite(Di * sp.g))
    return prim, dual, p_scale, d_scale


def _check(data, sp, st: _State, step, opts: ADMMOptions, limits):
    """End of a chunk: KKT check, polish, certificates, rho update, status."""
    H, g, C, lo, hi, convex = data
    x, z, y, dx, dy = step
    tol, eps_admm, eps_inf, max_iter = limits
    prim, dual, p_scale, d_scale = _residuals(sp, x, z, y)
    loose = (prim <= eps_admm * (1.0 + p_scale)) & (dual <= eps_admm * (1.0 + d_scale))
    zu, yu = ops.unscale(sp, x, y)
    chk = ops.kkt_check(H, g, C, lo, hi, zu, yu, tol, convex)
    refine = 2 if g.dtype == jnp.float64 else 3

    def try_polish(_):
        def attempt(carry):
            act_lo, act_hi = carry
            xp, yp = ops.polish(sp, act_lo, act_hi, refine, opts.inverse)
            zp, ypu = ops.unscale(sp, xp, yp)
            return xp, yp, zp, ypu, ops.kkt_check(H, g, C, lo, hi, zp, ypu, tol, convex)

        def retry(_, carry):
            act, out = carry
            new_act = ops.correct_active(sp, *act, out[0], out[1])
            new = attempt(new_act)
            keep = out[4].ok
            return jax.tree.map(lambda a, b: jnp.where(keep, a, b), (act, out), (new_act, new))

        act = ops.guess_active(sp, z, y)
        _, out = lax.fori_loop(0, opts.polish_retries, retry, (act, attempt(act)))
        return out[2:]

    def no_polish(_):
        return zu, yu, chk._replace(ok=jnp.asarray(False))

    if opts.polish:  # static: under vmap a cond computes both branches for the whole batch
        zp, ypu, pchk = lax.cond(loose & ~chk.ok, try_polish, no_polish, None)
    else:
        zp, ypu, pchk = no_polish(None)
    use_p = pchk.ok & ~chk.ok
    best = jax.tree.map(lambda a, b: jnp.where(use_p, a, b), (zp, ypu, pchk), (zu, yu, chk))
    solved = chk.ok | pchk.ok
    pinf, dinf = ops.certificates(sp, dx, dy, eps_inf)
    # The rays in the original units, checked by the one certificate test.
    ray_z, ray_y = ops.unscale(sp, dx, dy)
    pinf = pinf & _acceptance.primal_certificate(C, lo, hi, ray_y)
    dinf = dinf & _acceptance.dual_certificate(H, g, C, lo, hi, ray_z)
    it = st.it + opts.check_every
    finite = jnp.isfinite(jnp.sum(x) + jnp.sum(z) + jnp.sum(y))
    status = jnp.where(
        solved,
        SOLVED,
        jnp.where(
            ~finite,
            NUMERICAL_ERROR,
            jnp.where(pinf, PRIMAL_INFEASIBLE, jnp.where(dinf, DUAL_INFEASIBLE, RUNNING)),
        ),
    )
    status = jnp.where((status == RUNNING) & (it >= max_iter), MAX_ITER, status)
    rho, M = st.rho, st.M
    if opts.adaptive_rho:
        ratio = jnp.sqrt((prim / (p_scale + 1e-30)) / (dual / (d_scale + 1e-30) + 1e-30))
        rho_new = jnp.clip(rho * ratio, 1e-6, 1e6)
        update = (status == RUNNING) & ((rho_new > 5.0 * rho) | (rho_new < 0.2 * rho))
        update = update & jnp.isfinite(rho_new)
        rho = jnp.where(update, rho_new, rho)
        M = lax.cond(
            update,
            lambda r: ops.admm_matrix(sp, ops.row_rho(sp.lo, sp.hi, r), opts.sigma, opts.inverse),
            lambda r: st.M,
            rho,
        )
    sol = jnp.concatenate([best[0], best[1]])
    sol = jnp.where(status == PRIMAL_INFEASIBLE, jnp.concatenate([best[0], ray_y]), sol)
    sol = jnp.where(status == DUAL_INFEASIBLE, jnp.concatenate([ray_z, best[1]]), sol)
    act = jnp.stack([best[2].act_lo, best[2].act_hi])
    res = jnp.stack([best[2].primal, best[2].dual])
    return st._replace(
        x=x,
        z=z,
        y=y,
        rho=rho,
        M=M,
        sol=sol,
        act=act,
        res=res,
        it=it,
        status=status.astype(jnp.int32),
    )


def solve(qp, warm_start=None, max_iter: int = 4000, tol: float = 1e-9, options=None):
    """Solve one validated :class:`~jaxmpc.solvers.qp.QP` (see :func:`solve_qp`).

    Args:
      qp: the problem, arrays of one floating dtype (``solve_qp`` validates and promotes).
      warm_start: ``(z: (n,), y: (p,))`` of the original problem, or ``None``.
      max_iter: static ADMM iteration limit (rounded up to a multiple of ``check_every``).
      tol: static relative KKT tolerance, floored at ``100 eps`` of the dtype.
      options: :class:`ADMMOptions` (``None``: defaults).

    Returns:
      MethodResult: ``y = [y_C; y_box]``, ``act_lo, act_hi`` the active sides of the returned
      point.
    """
    opts = ADMMOptions() if options is None else options
    if not isinstance(opts, ADMMOptions):
        raise TypeError(f"options: expected an ADMMOptions, got {type(opts).__name__}")
    if opts.check_every < 2:
        raise ValueError(f"options.check_every: expected >= 2, got {opts.check_every}")
    dtype = qp.g.dtype
    low = dtype if opts.compute_dtype is None else jnp.dtype(opts.compute_dtype)
    if low == dtype:
        return _solve(qp, warm_start, max_iter, tol, opts)
    cast = lambda a: a.astype(low)  # noqa: E731
    warm = None if warm_start is None else tuple(map(cast, warm_start))
    out = _solve(jax.tree.map(cast, qp), warm, max_iter, tol, opts)
    return _refine_mixed(qp, out, tol, opts)


def _refine_mixed(qp, out, tol: float, opts: ADMMOptions):
    """Iterative refinement of a lower-precision solution ``out`` on ``qp``'s own precision:
    residuals of the active-set KKT system in ``qp``'s dtype, corrections from the operator
    built in the lower one (:func:`._admm_ops.kkt_refine`). SOLVED only if the result passes
    the KKT check at ``tol`` in ``qp``'s dtype; a lower-precision SOLVED that does not
    becomes MAX_ITER."""
    z, y, status, it = out.z, out.y, out.status, out.iterations
    dtype = qp.g.dtype
    H, g, C, lo, hi, _, _ = ops.sanitize(qp)
    convex = _acceptance.is_convex(H)
    cast = lambda a: a.astype(z.dtype)  # noqa: E731
    low = ops.ruiz(jax.tree.map(cast, qp), *map(cast, (H, g, C, lo, hi)), opts.scaling_iters)
    sp = ops.rescale(qp, H, g, C, lo, hi, low)
    D, E, c = sp.D, sp.E, sp.c
    # Rows at a bound (to the lower precision's tolerance) with a multiplier not of the wrong
    # sign: the polish's active set, weakly active rows included.
    Az = ops.A_mv(low, cast(z) / low.D)
    ys_low = low.c * y / low.E
    lim = dtype_settings(z.dtype).roundoff * (1.0 + jnp.max(jnp.abs(Az)))
    small = lim * (1.0 + jnp.max(jnp.abs(ys_low)))
    act_hi = (low.hi - Az <= lim) & (ys_low >= -small) & jnp.isfinite(low.hi)
    act_lo = (Az - low.lo <= lim) & (ys_low <= small) & jnp.isfinite(low.lo) & ~act_hi
    tol = floor_tol(tol, dtype)
    x0, y0 = z.astype(dtype) / D, c * y.astype(dtype) / E

    def attempt(act_lo, act_hi):
        op = ops.kkt_operator(low, act_lo, act_hi, opts.inverse)
        x, ys = ops.kkt_refine(sp, op, x0, y0, 6, solve_sp=low)
        zh, yh = ops.unscale(sp, x, ys)
        return x, ys, zh, yh, ops.kkt_check(H, g, C, lo, hi, zh, yh, tol, convex)

    # Active-set corrections (the lower precision may misjudge a nearly active row).
    def retry(_, carry):
        act, out = carry
        new_act = ops.correct_active(sp, *act, out[0], out[1])
        keep = out[4].ok
        new = attempt(*new_act)
        return jax.tree.map(lambda a, b: jnp.where(keep, a, b), (act, out), (new_act, new))

    first = ((act_lo, act_hi), attempt(act_lo, act_hi))
    _, (_, _, zh, yh, chk) = lax.fori_loop(0, opts.polish_retries, retry, first)
    new_status = jnp.where(chk.ok, SOLVED, jnp.where(status == SOLVED, MAX_ITER, status))
    keep = status == SOLVED
    zh = jnp.where(keep, zh, z.astype(dtype))
    yh = jnp.where(keep, yh, y.astype(dtype))
    return MethodResult(
        zh, yh, new_status.astype(jnp.int32), it, chk.primal, chk.dual, chk.act_lo, chk.act_hi
    )


def _solve(qp, warm_start, max_iter: int, tol: float, opts: ADMMOptions):
    """The ADMM loop in ``qp``'s own dtype; returns what :func:`solve` does."""
    H, g, C, lo, hi, bad, trivial = ops.sanitize(qp)
    dtype = g.dtype
    n, p = g.shape[0], lo.shape[0]
    tol = floor_tol(tol, dtype)
    eps_admm = jnp.inf if opts.eps_admm is None else max(float(opts.eps_admm), tol)
    eps_inf = max(dtype_settings(dtype).eps_inf, tol)
    convex = _acceptance.is_convex(H)
    sp = ops.ruiz(qp, H, g, C, lo, hi, opts.scaling_iters)
    rho = jnp.asarray(opts.rho, dtype)
    M = ops.admm_matrix(sp, ops.row_rho(sp.lo, sp.hi, rho), opts.sigma, opts.inverse)
    if warm_start is None:
        x = jnp.zeros((n,), dtype)
        y = jnp.zeros((p,), dtype)
    else:
        z0, y0 = warm_start
        x = z0 / sp.D
        y = sp.c * y0 / sp.E
    z = jnp.clip(ops.A_mv(sp, x), sp.lo, sp.hi)
    zeros = jnp.zeros((2, p), dtype)
    st = _State(
        x,
        z,
        y,
        rho,
        M,
        jnp.zeros((n + p,), dtype),
        zeros,
        jnp.full((2,), jnp.inf, dtype),
        jnp.int32(0),
        _initial_status(bad, trivial, convex),
    )
    data = (H, g, C, lo, hi, convex)
    limits = (tol, eps_admm, eps_inf, max_iter)

    def body(st: _State) -> _State:
        rho_v = ops.row_rho(sp.lo, sp.hi, st.rho)
        step = _iterate(sp, st.M, rho_v, opts.alpha, opts.sigma, opts.check_every, st.x, st.z, st.y)
        new = _check(data, sp, st, step, opts, limits)
        return jax.tree.map(lambda a, b: jnp.where(st.status == RUNNING, a, b), new, st)

    st = lax.while_loop(lambda s: s.status == RUNNING, body, st)
    act = st.act
    return MethodResult(st.sol[:n], st.sol[n:], st.status, st.it, st.res[0], st.res[1], *act)


def _initial_status(bad, trivial, convex):
    """NUMERICAL_ERROR for non-finite data, PRIMAL_INFEASIBLE for crossed bounds (their own
    certificate), NOT_CONVEX, else RUNNING."""
    status = jnp.where(convex, RUNNING, QPStatus.NOT_CONVEX)
    status = jnp.where(trivial, PRIMAL_INFEASIBLE, status)
    return jnp.where(bad, NUMERICAL_ERROR, status).astype(jnp.int32)
