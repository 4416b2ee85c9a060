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

Preprocessing. Bounds of magnitude ``>= 1e20`` mean none (they become infinite); the problem
is then equilibrated (Ruiz scaling of the rows of ``C`` and of the variables, and a cost scale:
:mod:`._scaling`); the loop runs on the scaled problem, and ``z, y, y_box`` and the reported
residuals are mapped back to the original units. ``tol`` applies to the scaled problem.

Algorithm. An infeasible-start primal-dual interior point method with Mehrotra's
predictor-corrector.  Each finite side of each row gets a slack ``s >= 0`` and a multiplier
``lam >= 0`` (infinite sides are masked out).  Eliminating slacks and multipliers from the Newton
system leaves the reduced normal equations

.. math::

    (H + C^\top D_C C + D_{box} + \rho I)\,\Delta z = r,\qquad
    D = \mathrm{lam_{lo}}/s_{lo} + \mathrm{lam_{hi}}/s_{hi},

one ``n x n`` Cholesky per iteration, reused by the predictor and the corrector solve.  A
static regularization ``rho`` keeps this matrix ``M`` positive definite in exact arithmetic;
where roundoff still breaks the factorization (``D`` spans too many orders of magnitude, as
at a degenerate optimum), that iteration is redone with ``D`` capped at ``1e8`` and ``M``
shifted by ``1e-12`` times a bound on ``max diag M`` (``1e4`` and ``1e-5`` in float32), so every
step comes from a defined factorization; only a second breakdown is a NUMERICAL_ERROR, never
seen on finite data (``tests/test_qp_hard.py``).  The loop is a ``lax.while_loop`` with a
static ``max_iter``, so a vmapped batch runs until its slowest member stops; finished members
are frozen.

Termination (relative, ``tol`` floored at ``100 eps`` of the dtype):

* SOLVED: primal residual, dual residual and complementarity gap below ``tol``;
* PRIMAL_INFEASIBLE: the multipliers form a Farkas certificate,
  ``||A'y|| <= eps ||y||`` and ``hi'y+ + lo'y- < -eps ||y||`` (OSQP's test, applied to the
  diverging IPM multipliers);
* DUAL_INFEASIBLE: the step ``dz`` is an unbounded ray (``H dz ~ 0``, ``g'dz < 0``, ``A dz`` in
  the recession cone of the bounds);
* NUMERICAL_ERROR: NaN/inf in ``H, g, C``, NaN in a bound, or a non-finite iterate (on the
  hard instances of ``tests/test_qp_hard.py``, finite data never gave it);
* MAX_ITER otherwise.  ``z`` is the last iterate and is meaningful only when SOLVED.

Active set first (the rule). Before the interior point method, active-set rounds
(:mod:`._active_set_iter`) are tried: each is one Cholesky factorization on a guessed active
set (:mod:`._active_set`) and an exact KKT check at ``tol``; a rejected guess adds its most
violated sides and drops its most wrong-sign multipliers, and the next round retries. With
``warm_start`` they start from its active set (the multipliers' signs), at most
``WARM_ROUNDS``; without one, for ``n <= COLD_MAX_N`` (static shapes), from the equality rows
alone (the unconstrained solution), at most ``COLD_ROUNDS``. An accepted candidate is optimal to
``tol`` and is returned as SOLVED with 0 iterations; only where every round is rejected does
the interior point method run (``lax.cond``), and it alone reports infeasibility. Under
``vmap`` a cond would run every branch, so the batched rule
(``jax.custom_batching.custom_vmap``) runs the interior point method alone, as before the
rounds existed (from a warm start, its first polish tries the same warm active set).

On a CPU (`jax.lax.platform_dependent`, resolved when lowering), unbatched, where the native
kernels are built (`jaxmpc.native`) and ``n <= COLD_MAX_N``, a dual active-set method in C++
(Goldfarb-Idnani: from the unconstrained minimum, add the most violated side, keep the active
multipliers nonnegative) takes the place of the rounds after the warm round (cold: at once).
It ends with the same exact KKT check in C++; only an answer that passes is SOLVED, and
otherwise the interior point method runs as before. It needs a positive definite ``H`` (the
condensed OCP's is: ``R > 0``); a semidefinite one fails its Cholesky at once. On the smooth
loop's 100 OCP-2 QPs (``benchmarks/xla_floor.py``) it was accepted on all 100, cold, within
5e-14 of the interior point solution. Its iterations are not counted in ``iterations`` (the
interior point method's), which stays 0 for every active-set answer.

Differentiation. ``z``, ``y`` and ``y_box`` carry a ``jax.custom_jvp`` (hence also reverse mode
by transposition) from implicit differentiation of the KKT conditions of the active set at the
solution: with ``a`` the active rows, ``K = [[H, A_a'], [A_a, 0]]`` and
``d(z, y_a) = -K^{-1} (dH z + dg + dC'y, dC_a z - d b_a)``.  One LU of ``K`` serves every
tangent/cotangent (``jnp.linalg.solve`` reuses it in the transpose).  At weakly active rows
(zero multiplier on the bound) the solution is not differentiable; such rows count as inactive.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

import jaxmpc.solvers._active_set_iter as _active_set_iter
import jaxmpc.solvers._ipm as _ipm
import jaxmpc.solvers._native_qp as _native_qp
import jaxmpc.solvers._scaling as _scaling

from ._contract import QP, QPSolution, attach_derivatives
from .admm import solve_qp_admm
from .status import QPStatus

__all__ = ["QP", "QPSolution", "QPStatus", "solve_qp"]

Array = jax.Array
# Active-set rounds before the interior point method: from a warm start, and cold (from the
# equality rows alone) where ``n <= COLD_MAX_N``. A round is one n x n Cholesky: on the bench's
# 300-step loop, cold rounds accepted 84/100 OCP 2 instances within 8 rounds (90 within 12),
# but a rejected cold start costs its rounds on top of the interior point method (at N = 50,
# n = 150, from a zero guess, the single solve took 2x as long).
WARM_ROUNDS = 6
COLD_ROUNDS = 8
COLD_MAX_N = 128


_FIELDS = ("H", "g", "C", "l", "u", "lb", "ub")


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _validate(qp: QP, warm_start: QPSolution | None, max_iter, tol) -> QP:
    if not isinstance(qp, QP):
        raise TypeError(f"qp: expected a jaxmpc.QP, got {type(qp).__name__}")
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


def solve_qp(
    qp: QP,
    *,
    warm_start: QPSolution | None = None,
    max_iter: int = 50,
    tol: float = 1e-9,
    method: str = "ipm",
) -> QPSolution:
    """Solve one convex QP: active-set rounds first, a primal-dual interior point method where
    they are rejected (the rule: module docstring, "Active set first").

    Args:
      qp: the problem; see [`QP`][jaxmpc.QP] for shapes.  Arrays of one floating dtype (mixed
        dtypes are promoted); float32 and float64 both work. In float32 a well-conditioned
        problem (the OCP's) solves to ~1e-5; an ill-conditioned one (the hard instances:
        scaled, degenerate, LPs) often ends at MAX_ITER, but a definite status (SOLVED,
        infeasible) was never wrong there (``tests/test_qp_hard.py``).
      warm_start: a previous [`QPSolution`][jaxmpc.QPSolution] of a problem with the same
        shapes. Unbatched, its active set (the multipliers' signs) is tried first and
        corrected for up to ``WARM_ROUNDS`` rounds (`solvers._active_set_iter`: one
        factorization and a KKT check to ``tol`` in the given units per round; accepted:
        SOLVED with 0 iterations); where every round is rejected, and always under ``vmap``,
        its ``z, y, y_box`` seed the interior point method (slacks and multipliers pushed
        1e-2 into the interior). Without it, problems with ``n <= COLD_MAX_N`` try up to
        ``COLD_ROUNDS`` rounds from the equality rows alone first (unbatched).
      max_iter: static iteration limit.
      tol: static relative tolerance on primal/dual residuals and the duality gap; floored at
        ``100 * eps`` of the dtype (about 1.2e-5 in float32).

      method: static; ``"ipm"`` (default, this interior point method) or ``"admm"``
        (`jaxmpc.solvers.admm`: matrix-vector iterations, for large ``vmap`` batches on a
        GPU; ``max_iter`` then counts ADMM iterations, a few hundred to thousands).

    Returns:
      QPSolution: ``z, y, y_box`` are differentiable (implicit differentiation) with
      respect to every array of ``qp``.

    Examples:
        `min 1/2 ||z||^2 - z_1 - z_2` subject to `z_1 + z_2 <= 1`, `0 <= z <= 1`: the
        solution is `(1/2, 1/2)`, with multiplier `1/2` on the active row.

        >>> import jax.numpy as jnp
        >>> from jaxmpc.solvers import QP, QPStatus, solve_qp
        >>> qp = QP(H=jnp.eye(2), g=-jnp.ones(2), C=jnp.ones((1, 2)), l=jnp.array([-jnp.inf]),
        ...         u=jnp.ones(1), lb=jnp.zeros(2), ub=jnp.ones(2))
        >>> sol = solve_qp(qp)
        >>> QPStatus(int(sol.status)).name
        'SOLVED'
        >>> [round(float(v), 5) for v in sol.z], round(float(sol.y[0]), 5)
        ([0.5, 0.5], 0.5)
    """
    if method not in ("ipm", "admm"):
        raise ValueError(f"method: expected 'ipm' or 'admm', got {method!r}")
    qp = _validate(qp, warm_start, max_iter, tol)
    if method == "admm":
        return solve_qp_admm(qp, warm_start, max_iter, tol)
    qp = _scaling.drop_huge_bounds(qp)
    m = qp.C.shape[0]
    data = jax.tree.map(lax.stop_gradient, qp)
    if warm_start is None and qp.g.shape[0] > COLD_MAX_N:
        out = _solve_ipm(data, None, max_iter, tol)
    elif warm_start is None:
        out = _solve_active_first(data, None, max_iter, tol)
    else:
        dtype = qp.g.dtype
        w = [jnp.asarray(v, dtype) for v in (warm_start.z, warm_start.y, warm_start.y_box)]
        warm = tuple(lax.stop_gradient(jnp.where(jnp.isfinite(v), v, 0.0)) for v in w)
        out = _solve_active_first(data, warm, max_iter, tol)
    z, y = attach_derivatives(
        qp, out.z, jnp.concatenate([out.y, out.y_box]), out.act_lo, out.act_hi
    )
    return QPSolution(
        z=z,
        y=y[:m],
        y_box=y[m:],
        status=out.status,
        iterations=out.iterations,
        primal_residual=out.primal_residual,
        dual_residual=out.dual_residual,
    )


class _Result(NamedTuple):
    """One branch's answer (no derivatives yet); ``act_lo, act_hi: (m + n,)``."""

    z: Array
    y: Array
    y_box: Array
    status: Array
    iterations: Array
    primal_residual: Array
    dual_residual: Array
    act_lo: Array
    act_hi: Array


def _solve_active_first(qp: QP, warm, max_iter: int, tol: float) -> _Result:
    """One problem: active-set rounds (:mod:`._active_set_iter`) from the warm start's active
    set (``warm = (z, y, y_box)``) or, cold (``warm = None``), from the equality rows alone;
    the interior point method only where they are rejected (``lax.cond``; the first round runs
    outside the later rounds' cond, most warm starts stop there). Batched (``vmap``), a cond
    would run every branch for every member, so the batched rule runs the interior point
    method alone (from a warm start its first polish tries the same warm active set):
    vmapped throughput stays as without the rounds."""
    cold = warm is None
    if cold:
        dtype = qp.g.dtype
        zeros = jnp.zeros(qp.g.shape, dtype)
        warm = (zeros, jnp.zeros((qp.C.shape[0],), dtype), zeros)
    rounds = COLD_ROUNDS if cold else WARM_ROUNDS
    fraction = _active_set_iter.COLD_FRACTION if cold else _active_set_iter.WARM_FRACTION

    def fast(ws):
        return _Result(
            ws.z, ws.y, ws.y_box, jnp.asarray(QPStatus.SOLVED, jnp.int32),
            jnp.zeros((), jnp.int32), ws.primal_residual, ws.dual_residual, ws.act_lo, ws.act_hi,
        )  # fmt: skip

    def ipm(qp, warm):
        return _solve_ipm(qp, None if cold else warm, max_iter, tol)

    def rounds_then_ipm(qp, warm, d, s, first, chk):
        ws, _ = _active_set_iter.more_rounds(d, s, first, chk, rounds, fraction)
        return lax.cond(ws.ok, lambda: fast(ws), lambda: ipm(qp, warm))

    def rounds_path(qp, warm):  # the rounds, then the interior point method
        d, s, first, chk = _active_set_iter.first_round(qp, warm[1], warm[2], tol)
        later = lambda: rounds_then_ipm(qp, warm, d, s, first, chk)  # noqa: E731
        return lax.cond(first.ok, lambda: fast(first), later)

    def kernel_then_ipm(qp, warm):  # the native kernel; the interior point method where rejected
        ws = _native_qp.solve(qp, tol)
        return lax.cond(ws.ok, lambda: fast(ws), lambda: ipm(qp, warm))

    @jax.custom_batching.custom_vmap
    def run(qp, warm):
        if not _native_qp.usable(qp) or qp.g.shape[0] > COLD_MAX_N:
            return rounds_path(qp, warm)
        if cold:
            return lax.platform_dependent(qp, warm, cpu=kernel_then_ipm, default=rounds_path)
        # Warm: the warm start's own round first (most stop there); then, on a CPU, the kernel.
        d, s, first, chk = _active_set_iter.first_round(qp, warm[1], warm[2], tol)
        tail = lambda qp, warm: rounds_then_ipm(qp, warm, d, s, first, chk)  # noqa: E731
        later = lambda: lax.platform_dependent(  # noqa: E731
            qp, warm, cpu=kernel_then_ipm, default=tail
        )
        return lax.cond(first.ok, lambda: fast(first), later)

    @run.def_vmap
    def _run_batched(axis_size, in_batched, qp, warm):
        in_axes = jax.tree.map(lambda b: 0 if b else None, tuple(in_batched))
        out = jax.vmap(ipm, in_axes=in_axes)(qp, warm)
        return out, jax.tree.map(lambda _: True, out)

    return run(qp, warm)


def _solve_ipm(qp: QP, warm, max_iter: int, tol: float) -> _Result:
    """The interior point method on the equilibrated ``qp`` (huge bounds dropped, no
    gradients); ``warm`` is ``None`` or ``(z, y, y_box)`` in the units of ``qp``."""
    m = qp.C.shape[0]
    data, sc = _scaling.equilibrate(qp)
    if warm is not None:
        z0, y0, yb0 = _scaling.scale_warm(sc, *warm)
        warm = (z0, jnp.concatenate([y0, yb0]))
    st = _ipm.solve(_ipm.setup(data), warm, max_iter, tol)
    status = jnp.where(st.status == _ipm.RUNNING, QPStatus.MAX_ITER, st.status)
    z, y_row, y_box = _scaling.unscale(sc, st.z, st.y[:m], st.y[m:])
    p_res, d_res = _residuals(qp, z, y_row, y_box)
    return _Result(
        z, y_row, y_box, status.astype(jnp.int32), st.iterations, p_res, d_res,
        st.act[0], st.act[1],
    )  # fmt: skip


def _residuals(qp: QP, z, y, y_box):
    """Inf-norm primal violation and dual residual of ``(z, y, y_box)`` in the given units."""
    qp, z, y, y_box = jax.tree.map(lax.stop_gradient, (qp, z, y, y_box))
    Cz = qp.C @ z
    viol = jnp.concatenate([qp.l - Cz, Cz - qp.u, qp.lb - z, z - qp.ub])
    r_d = 0.5 * (qp.H + qp.H.T) @ z + qp.g + qp.C.T @ y + y_box
    return jnp.max(viol, initial=0.0), jnp.max(jnp.abs(r_d))
