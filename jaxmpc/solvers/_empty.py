"""The QP without variables (``n = 0``, e.g. an OCP with ``nu = 0``): no method to run, only
the acceptance test and the certificate of :mod:`._acceptance`."""

from __future__ import annotations

import jax.numpy as jnp

import jaxmpc.solvers._acceptance as _acceptance

from ._contract import QP, MethodResult
from .status import QPStatus


def solve(qp: QP, tol: float) -> MethodResult:
    """A QP without variables (``n = 0``): ``z = ()`` is the only point; SOLVED where every
    row's bounds hold ``0`` (the acceptance test), PRIMAL_INFEASIBLE with the ray of the
    violated sides (checked), NUMERICAL_ERROR for a NaN bound."""
    dtype = qp.g.dtype
    z = jnp.zeros((0,), dtype)
    zeros = jnp.zeros(qp.l.shape, dtype)
    H, g, C, lo, hi = _acceptance.rows(qp)
    verdict = _acceptance.accept(qp, z, zeros, tol, True)
    ray = jnp.where(hi < 0, 1.0, jnp.where(lo > 0, -1.0, 0.0)).astype(dtype)
    infeasible = _acceptance.primal_certificate(C, lo, hi, ray)
    status = jnp.where(
        verdict.ok,
        QPStatus.SOLVED,
        jnp.where(infeasible, QPStatus.PRIMAL_INFEASIBLE, QPStatus.NUMERICAL_ERROR),
    ).astype(jnp.int32)
    y = jnp.where(status == QPStatus.PRIMAL_INFEASIBLE, ray, zeros)
    return MethodResult(
        z, y, status, jnp.zeros((), jnp.int32), verdict.primal_residual,
        verdict.dual_residual, (y < 0).astype(dtype), (y > 0).astype(dtype),
    )  # fmt: skip
