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

from . import _ipm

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
    warm = None
    if warm_start is not None:
        z0 = jnp.asarray(warm_start.z, dtype)
        y0 = jnp.concatenate(
            [jnp.asarray(warm_start.y, dtype), jnp.asarray(warm_start.y_box, dtype)]
        )
        warm = tuple(lax.stop_gradient(jnp.where(jnp.isfinite(v), v, 0.0)) for v in (z0, y0))
    st = _ipm.solve(_ipm.setup(data), warm, max_iter, tol)
    status = jnp.where(st.iv[2] == _ipm.RUNNING, QPStatus.MAX_ITER, st.iv[2])
    y = st.rv[3] - st.rv[2] + st.rv[4]
    z, y = _attach_derivatives(qp, st.zv[0], lax.stop_gradient(y), st.rv[6], st.rv[7])
    return QPSolution(
        z=z,
        y=y[:m],
        y_box=y[m:],
        status=status.astype(jnp.int32),
        iterations=st.iv[0],
        primal_residual=st.fv[0],
        dual_residual=st.fv[1],
    )
