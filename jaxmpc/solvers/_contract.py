"""The QP contract every method of `solve_qp` shares: the problem `QP`, the one result every
method returns (`MethodResult`), the public `QPSolution`, built once at the face
(`to_solution`) with the implicit derivative attached (`attach_derivatives`).

Kept apart from `qp.py` so that each method module (interior point, active set, kernel, ADMM)
builds the same result without importing the public face.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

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
    """Result of [`solve_qp`][jaxmpc.solve_qp].

    Attributes:
      z: (n,) primal solution.
      y: (m,) multipliers of the rows ``C``: positive where ``C z = u`` is active, negative where
        ``C z = l`` is active; ``H z + g + C'y + y_box = 0``.
      y_box: (n,) multipliers of the box, same sign convention.
      status: int32 scalar, a [`QPStatus`][jaxmpc.QPStatus] value. SOLVED only where
        ``(z, y, y_box)`` passed the acceptance test (`jaxmpc.solvers.accept`); where
        PRIMAL_INFEASIBLE, ``y, y_box`` are a checked Farkas certificate; where
        DUAL_INFEASIBLE, ``z`` is a checked unbounded ray.
      iterations: int32 scalar, the method's iterations: interior point or ADMM iterations,
        the sides the native kernel added (plus its C++ interior point iterations where that
        ran, ``"auto"`` on a CPU), 0 for an answer of the JAX active-set rounds of ``"auto"``
        (``"active_set"``: the rounds run).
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


class MethodResult(NamedTuple):
    """What every method of `solve_qp` returns (no derivatives yet), in the units of the
    problem it was given; ``status`` is already through the acceptance test
    (:mod:`._acceptance`).

    Attributes:
      z: (n,) primal answer; the unbounded ray where DUAL_INFEASIBLE.
      y: (p,) multipliers of ``[C; I]`` (``p = m + n``); the Farkas ray where
        PRIMAL_INFEASIBLE.
      status: int32, a `QPStatus` code.
      iterations: int32, the method's iterations (`QPSolution.iterations`).
      primal_residual, dual_residual: scalars as in `QPSolution`.
      act_lo, act_hi: (p,) 1.0 on the active lower / upper sides (equality rows: both).
    """

    z: Array
    y: Array
    status: Array
    iterations: Array
    primal_residual: Array
    dual_residual: Array
    act_lo: Array
    act_hi: Array


def to_solution(qp: QP, out: MethodResult) -> QPSolution:
    """The public `QPSolution` of a method's answer, differentiable through ``qp``."""
    m = qp.C.shape[0]
    z, y = attach_derivatives(qp, out.z, out.y, out.act_lo, out.act_hi)
    return QPSolution(
        z=z,
        y=y[:m],
        y_box=y[m:],
        status=jnp.asarray(out.status, jnp.int32),
        iterations=jnp.asarray(out.iterations, jnp.int32),
        primal_residual=out.primal_residual,
        dual_residual=out.dual_residual,
    )


@jax.custom_jvp
def attach_derivatives(qp: QP, z, y, act_lo, act_hi):
    """Identity on ``(z, y)``; its JVP is the implicit derivative of the active-set KKT."""
    del qp, act_lo, act_hi
    return z, y


@attach_derivatives.defjvp
def attach_derivatives_jvp(primals, tangents):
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
