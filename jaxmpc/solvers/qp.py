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

from . import _ipm, _scaling
from .status import QPStatus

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
    method: str = "ipm",
) -> QPSolution:
    """Solve one convex QP with a primal-dual interior point method.

    Args:
      qp: the problem; see :class:`QP` for shapes.  Arrays of one floating dtype (mixed
        dtypes are promoted); float32 and float64 both work. In float32 a well-conditioned
        problem (the OCP's) solves to ~1e-5; an ill-conditioned one (the hard instances:
        scaled, degenerate, LPs) often ends at MAX_ITER, but a definite status (SOLVED,
        infeasible) was never wrong there (``tests/test_qp_hard.py``).
      warm_start: a previous :class:`QPSolution` of a problem with the same shapes; its
        ``z, y, y_box`` seed the iterate (slacks and multipliers pushed 1e-2 into the interior).
      max_iter: static iteration limit.
      tol: static relative tolerance on primal/dual residuals and the duality gap; floored at
        ``100 * eps`` of the dtype (about 1.2e-5 in float32).

      method: static; ``"ipm"`` (default, this interior point method) or ``"admm"``
        (:mod:`jaxmpc.solvers.admm`: matrix-vector iterations, for large ``vmap`` batches on a
        GPU; ``max_iter`` then counts ADMM iterations, a few hundred to thousands).

    Returns:
      A :class:`QPSolution`; ``z, y, y_box`` are differentiable (implicit differentiation) with
      respect to every array of ``qp``.
    """
    if method not in ("ipm", "admm"):
        raise ValueError(f"method: expected 'ipm' or 'admm', got {method!r}")
    qp = _validate(qp, warm_start, max_iter, tol)
    if method == "admm":
        from . import admm

        return admm.solve_qp_admm(qp, warm_start, max_iter, tol)
    qp = _scaling.drop_huge_bounds(qp)
    m = qp.C.shape[0]
    dtype = qp.g.dtype
    data, sc = _scaling.equilibrate(jax.tree.map(lax.stop_gradient, qp))
    warm = None
    if warm_start is not None:
        w = [jnp.asarray(v, dtype) for v in (warm_start.z, warm_start.y, warm_start.y_box)]
        w = [lax.stop_gradient(jnp.where(jnp.isfinite(v), v, 0.0)) for v in w]
        z0, y0, yb0 = _scaling.scale_warm(sc, *w)
        warm = (z0, jnp.concatenate([y0, yb0]))
    st = _ipm.solve(_ipm.setup(data), warm, max_iter, tol)
    status = jnp.where(st.status == _ipm.RUNNING, QPStatus.MAX_ITER, st.status)
    z, y_row, y_box = _scaling.unscale(sc, st.z, st.y[:m], st.y[m:])
    y = jnp.concatenate([y_row, y_box])
    p_res, d_res = _residuals(qp, z, y_row, y_box)
    z, y = _attach_derivatives(qp, z, lax.stop_gradient(y), st.act[0], st.act[1])
    return QPSolution(
        z=z,
        y=y[:m],
        y_box=y[m:],
        status=status.astype(jnp.int32),
        iterations=st.iterations,
        primal_residual=p_res,
        dual_residual=d_res,
    )


def _residuals(qp: QP, z, y, y_box):
    """Inf-norm primal violation and dual residual of ``(z, y, y_box)`` in the given units."""
    qp, z, y, y_box = jax.tree.map(lax.stop_gradient, (qp, z, y, y_box))
    Cz = qp.C @ z
    viol = jnp.concatenate([qp.l - Cz, Cz - qp.u, qp.lb - z, z - qp.ub])
    r_d = 0.5 * (qp.H + qp.H.T) @ z + qp.g + qp.C.T @ y + y_box
    return jnp.max(viol, initial=0.0), jnp.max(jnp.abs(r_d))
