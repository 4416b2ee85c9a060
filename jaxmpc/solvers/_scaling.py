r"""Ruiz equilibration of a QP and the maps back (behind :func:`jaxmpc.solve_qp`).

With the variables ``z = D x`` (``D = diag(col): (n,)``), the rows of ``C`` multiplied by
``E = diag(row): (m,)`` and the cost by ``c > 0``, the problem in ``x`` is

.. math::

    \min_x \tfrac{c}{2} x^\top D H D x + c\, g^\top D x \quad\text{s.t.}\quad
    E l \le E C D x \le E u,\qquad D^{-1} lb \le x \le D^{-1} ub,

the same problem: the box stays a box, so ``A = [C; I]`` keeps its form. Its KKT multipliers
map back as ``y = E y_x / c`` (rows) and ``y_box = y_box_x / (c D)``. ``D`` and ``E`` come
from ``_RUIZ_ITERS`` Ruiz steps on the matrix ``[[H, C'], [C, 0]]`` (each divides every column
and row by the square root of its inf-norm, OSQP's rule, norms clipped to ``[1e-4, 1e4]``), ``c``
from OSQP's cost rule. Bounds of magnitude ``>= 1e20`` mean none: they become infinite first.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from .settings import NO_BOUND

Array = jax.Array

_RUIZ_ITERS = 3
_CLIP = (1e-4, 1e4)


class Scaling(NamedTuple):
    """``col: (n,)`` variable scale ``D``, ``row: (m,)`` row scale ``E``, ``cost``: scalar."""

    col: Array
    row: Array
    cost: Array


def _norm_scale(v):
    """``1/sqrt(v)`` with ``v`` clipped; zero norms (empty columns or rows) scale by 1."""
    v = jnp.where(v > 0, jnp.clip(v, *_CLIP), 1.0)
    return lax.rsqrt(v)


def drop_huge_bounds(qp):
    """The one sanitizer of the bounds: magnitudes ``>= NO_BOUND`` become infinite (a
    finite bound below it is a constraint; NaN stays NaN, and every method reports it)."""

    def lower(b):
        return jnp.where(b <= -NO_BOUND, -jnp.inf, b)

    def upper(b):
        return jnp.where(b >= NO_BOUND, jnp.inf, b)

    return qp._replace(l=lower(qp.l), u=upper(qp.u), lb=lower(qp.lb), ub=upper(qp.ub))


def equilibrate(qp, iters: int = _RUIZ_ITERS):
    """``(scaled qp, Scaling)``; ``qp`` is a ``solvers.qp.QP`` with huge bounds dropped;
    ``iters``: static number of Ruiz steps (the interior point method takes the default)."""
    H, g, C = qp.H, qp.g, qp.C
    n, m = g.shape[0], C.shape[0]
    dtype = g.dtype
    # Non-finite data is reported by the IPM's checks; scale it by 1 so that it stays visible.
    absH, absC = jnp.abs(H), jnp.abs(C)
    ok = jnp.isfinite(jnp.sum(absH) + jnp.sum(absC))
    absH, absC = jnp.where(ok, absH, 0.0), jnp.where(ok, absC, 0.0)

    def step(_, c):
        D, E = c
        Hs = absH * D[:, None] * D[None, :]
        Cs = absC * E[:, None] * D[None, :]
        col = jnp.maximum(jnp.max(Hs, axis=0), jnp.max(Cs, axis=0, initial=0.0))
        row = jnp.max(Cs, axis=1, initial=0.0)
        return D * _norm_scale(col), E * _norm_scale(row)

    D, E = lax.fori_loop(0, iters, step, (jnp.ones((n,), dtype), jnp.ones((m,), dtype)))
    Hs = D[:, None] * H * D[None, :]
    h_col = jnp.mean(jnp.max(jnp.abs(jnp.where(ok, Hs, 0.0)), axis=0))
    g_max = jnp.max(jnp.abs(jnp.where(jnp.isfinite(g), D * g, 0.0)))
    cost = 1.0 / jnp.clip(jnp.maximum(h_col, g_max), *_CLIP)
    cost = jnp.where(jnp.maximum(h_col, g_max) > 0, cost, 1.0)
    sc = Scaling(D, E, cost)
    return apply(qp, sc), sc


def apply(qp, sc: Scaling):
    """``qp`` in the scaled variables of ``sc`` (what :func:`equilibrate` returns first); a
    scaling found in one precision applies to the data in another (cast ``sc`` first)."""
    D, E, cost = sc
    Hs = D[:, None] * qp.H * D[None, :]
    return qp._replace(
        H=cost * Hs,
        g=cost * D * qp.g,
        C=E[:, None] * qp.C * D[None, :],
        l=E * qp.l,
        u=E * qp.u,
        lb=qp.lb / D,
        ub=qp.ub / D,
    )


def scale_warm(sc: Scaling, z, y, y_box):
    """A warm start ``(z, y, y_box)`` of the original problem in scaled variables."""
    return z / sc.col, sc.cost * y / sc.row, sc.cost * sc.col * y_box


def unscale(sc: Scaling, x, y, y_box):
    """``(z, y, y_box)`` of the original problem from those of the scaled one."""
    return sc.col * x, sc.row * y / sc.cost, y_box / (sc.cost * sc.col)
