r"""The loop behind :func:`jaxmpc.solve_qp`: interior point steps and active-set polishing.

Notation (see :mod:`jaxmpc.solvers.qp`). Rows ``A = [C; I]`` (``p = m + n``), bounds
``lo, hi: (p,)``.
Every finite side of an inequality row gets a slack and a multiplier, stored as ``(2, p)``
arrays (row 0: the lower side ``s0 = A z - lo``, row 1: the upper side ``s1 = hi - A z``);
infinite sides are masked out by ``fs``. Equality rows carry a free multiplier ``ye`` with a
proximal weight ``d_eq``. The multiplier of a row is ``y = lam1 - lam0 + ye``.

One matrix form serves every step,

.. math::

    M(D, \epsilon) = H + C^\top \mathrm{diag}(D_C)\, C + \mathrm{diag}(D_{box}) + \epsilon I,

factored once per ``lax.while_loop`` iteration and used for 1-3 solves:

* interior point (Mehrotra predictor-corrector): ``D = lam0/s0 + lam1/s1 + d_eq``, tiny
  ``epsilon``; a predictor and a corrector solve;
* weighted projection ``min f(z) + sum_i W_i/2 ((A z)_i - b_i)^2 + prox/2 |z - z_k|^2`` with
  multiplier updates ``y <- y + W (A z - b)`` (proximal method of multipliers): with
  ``W = rho a`` on an active set ``a`` this is the *polish*, three solves; with unit weights
  towards the bounds it is the cold *start* (one solve).

A polish is tried when the interior point iterate meets a loose tolerance, when it meets
``tol``, and first thing from a warm start's active set; a rejected candidate corrects its
active set (add violated sides, drop wrong-sign multipliers) and retries up to
``MAX_POLISH`` times in a row. A candidate is accepted only if it satisfies the KKT
conditions to ``tol`` (primal and dual residuals; multipliers of the right sign), which is
optimality to ``tol``, so the loop stops there.

The loop reads as its stages (modules ``_ipm_state``, ``_ipm_steps``): ``measure`` the
iterate, compute a ``direction``, ``check_candidate``, ``advance``. State and data are packed
into a few arrays read through named properties, and all norms of an iteration are stacked
into a few reductions: XLA's compile time grows with the number of kernels, and so does the
CPU time of an iteration (~7 us per kernel launch).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

import jaxmpc.solvers._acceptance as _acceptance
import jaxmpc.solvers._active_set_iter as _active_set_iter
import jaxmpc.solvers._scaling as _scaling

from ._contract import MethodResult
from ._ipm_state import (  # noqa: F401  (re-exported: the status codes and setup)
    DUAL_INFEASIBLE,
    MAX_ITER,
    NUMERICAL_ERROR,
    POLISH,
    PRIMAL_INFEASIBLE,
    SOLVED,
    START,
    Problem,
    Settings,
    State,
    context,
    scalars,
    setup,
)
from ._ipm_steps import advance, check_candidate, direction, measure
from .status import RUNNING, QPStatus


def initial_state(pb: Problem, sc, warm) -> State:
    """Cold: ``z = 0`` and a START projection first; warm ``(z0, y0: (p,))``: slacks and
    multipliers pushed 1e-2 into the interior and a POLISH of the warm active set first."""
    cx = context(pb, sc)
    n, p = pb.g.shape[0], pb.rows.shape[1]
    dtype = pb.g.dtype
    ones = jnp.where(cx.has, 1.0, 0.0)
    if warm is None:
        z = jnp.zeros((n,), dtype)
        s, lam, yc, act = jnp.ones((2, p), dtype), ones, jnp.zeros((p,), dtype), 0.0 * ones
        mode = START
    else:
        z, yc = warm
        z = jnp.where(cx.bad, 0.0, z)
        s = jnp.where(cx.has, jnp.maximum(cx.sgn * cx.A(z) - cx.bb, 1e-2), 1.0)
        lam = jnp.where(cx.has, jnp.maximum(jnp.stack([-yc, yc]), 1e-2), 0.0)
        act = (cx.bounded & jnp.stack([yc < 0, yc > 0])) | (cx.feq > 0)
        act = act.astype(dtype)
        mode = POLISH
    zero = jnp.zeros((), dtype)
    return State.pack(
        z, jnp.zeros((n,), dtype), z, s, lam, 0.0 * yc, yc, act,
        0, 0, RUNNING, mode, jnp.zeros((2,), dtype), zero, zero,
    )  # fmt: skip


def solve(pb: Problem, warm, max_iter: int, tol: float) -> State:
    """Run the loop; ``warm`` is ``None`` or ``(z0, y0)`` with ``y0: (p,)``."""
    cfg = Settings.make(pb.g.dtype, max_iter, tol)
    sc = scalars(pb)

    def body(st: State) -> State:
        # The barrier keeps XLA from hoisting each cheap view of the data into a kernel of
        # its own: they are rebuilt here and fused into their consumers.
        rows, sc_b, flags, st = lax.optimization_barrier((pb.rows, sc, pb.flags, st))
        cx = context(pb._replace(rows=rows, flags=flags), sc_b)
        ms = measure(cx, cfg, st)
        dr = direction(cx, cfg, st, ms)
        cd = check_candidate(cx, cfg, st, ms, dr)
        return advance(cx, cfg, st, ms, dr, cd)

    state = initial_state(pb, sc, warm)
    return lax.while_loop(lambda st: st.status == RUNNING, body, state)


def solve_method(qp, warm, max_iter: int, tol: float) -> MethodResult:
    """The interior point method as a `solve_qp` method: the loop on the equilibrated ``qp``
    (huge bounds dropped, no gradients; ``warm`` is ``None`` or ``(z, y, y_box)`` in its
    units), then the acceptance test in the given units: SOLVED only where the answer passes
    it, an infeasibility status only with a certificate that passes it (else MAX_ITER)."""
    m = qp.C.shape[0]
    convex = _acceptance.is_convex(qp.H)
    data, sc = _scaling.equilibrate(qp)
    if warm is not None:
        z0, y0, yb0 = _scaling.scale_warm(sc, *warm)
        warm = (z0, jnp.concatenate([y0, yb0]))
    pb = setup(data)
    st = solve(pb, warm, max_iter, tol)
    z, y_row, y_box = _scaling.unscale(sc, st.z, st.y[:m], st.y[m:])
    y = jnp.concatenate([y_row, y_box])
    ray = sc.col * st.dz
    verdict_tol = Settings.make(qp.g.dtype, max_iter, tol).tol
    verdict = _acceptance.accept(qp, z, y, verdict_tol, convex)
    trivial = pb.flags[1] & ~pb.flags[0]
    H, g, C, lo, hi = _acceptance.rows(qp)
    primal_ok = trivial | _acceptance.primal_certificate(C, lo, hi, y)
    status = st.status
    status = jnp.where(status == RUNNING, MAX_ITER, status)
    status = jnp.where((status == SOLVED) & ~verdict.ok, MAX_ITER, status)
    status = jnp.where((status == PRIMAL_INFEASIBLE) & ~primal_ok, MAX_ITER, status)
    dual_ok = _acceptance.dual_certificate(H, g, C, lo, hi, ray)
    status = jnp.where((status == DUAL_INFEASIBLE) & ~dual_ok, MAX_ITER, status)
    status = jnp.where(~convex & ~pb.flags[0], QPStatus.NOT_CONVEX, status)
    z = jnp.where(status == DUAL_INFEASIBLE, ray, z)
    out = MethodResult(
        z, y, status.astype(jnp.int32), st.iterations, verdict.primal_residual,
        verdict.dual_residual, st.act[0], st.act[1],
    )  # fmt: skip
    # Converged on the equilibrated problem but rejected in the given units (a badly scaled
    # column's stationarity, say): one active-set round in these units on its active set,
    # exact on that set, before calling it MAX_ITER. One round, no loop: a while loop inside
    # this cond, vmapped, hung XLA's CPU runtime (0.10.2) intermittently.
    rejected = (st.status == SOLVED) & ~verdict.ok & convex

    def refine():
        _, _, best, _ = _active_set_iter.first_round(qp, y_row, y_box, verdict_tol)
        best = best._replace(iterations=out.iterations)
        take = best.status == SOLVED
        return jax.tree.map(lambda a, b: jnp.where(take, a, b), best, out)

    return lax.cond(rejected, refine, lambda: out)
