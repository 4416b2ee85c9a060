"""The native solvers (`jaxmpc.native`) as methods of :func:`jaxmpc.solve_qp`: the dual
active-set kernel (``src/dual_active_set.h``, ``method="native"``) and, behind it in the same
FFI call (target ``qp_solve``, ``src/qp_solve_ffi.cc``), the C++ interior point method
(``src/interior_point.h``; the CPU's ``method="auto"``).

Both end with the acceptance test of every method, written again in C++ (``src/qp_check.h``,
the formulas of :func:`._acceptance.accept`; the two are compared in
``tests/test_native.py``); the kernel's Cholesky factorization of ``H`` is its convexity
proof, the interior point method applies the rule of :func:`._acceptance.is_convex`, and its
infeasibility statuses pass C++ copies of the certificate tests (``src/qp_certificate.h``,
compared with the JAX ones in ``tests/test_native_ipm.py``). So a wrong or unfinished answer
is never SOLVED, and an infeasibility status always has its checked ray.

Measured (``python benchmarks/qp_hard.py --method auto``, ``benchmarks/results/qp_hard-auto.md``
against ``qp_hard-auto-4a633b7.md``, the kernel then the JAX method): the C++ method answers
the hard-instance generator's float32 problems as well as its float64 ones (it computes in
double), where the JAX interior point method ends many float32 ones at MAX_ITER; so no JAX
fallback is kept for float32 on a CPU."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import native
from ._acceptance import Verdict
from ._contract import MethodResult


def usable(qp) -> bool:
    """Whether the kernel exists for this problem's dtype (static)."""
    return native.available(qp.g.dtype)


KERNEL, IPM, KERNEL_THEN_IPM = 1, 2, 3
"""The ``stages`` of one native solve (``src/qp_solve_ffi.cc``): the active-set kernel alone,
the interior point method alone, or the kernel and, where its answer is not accepted, the
interior point method in the same call."""


def solve(
    qp, tol: float, max_iter: int | None = None, stages: int = KERNEL, ipm_max_iter: int = 50
) -> MethodResult:
    """One native solve of a validated ``QP`` (huge bounds dropped, no gradients), tested at
    ``tol`` (static, as ``max_iter``, ``stages`` and ``ipm_max_iter``).

    ``stages=KERNEL``: the dual active-set kernel alone: SOLVED where accepted,
    NUMERICAL_ERROR for non-finite data or an ``H`` whose Cholesky factorization failed,
    MAX_ITER otherwise. ``IPM`` / ``KERNEL_THEN_IPM``: the C++ interior point method (alone,
    or behind the kernel in one call), which reports every status of the contract: SOLVED
    where accepted, PRIMAL_INFEASIBLE / DUAL_INFEASIBLE with a certificate that passed the
    C++ certificate tests (``src/qp_certificate.h``; the ray in ``y`` / ``z``), NOT_CONVEX
    where ``H`` fails the convexity rule of `_acceptance.is_convex`, NUMERICAL_ERROR for
    non-finite data, MAX_ITER otherwise. ``max_iter``: the kernel's limit on sides added, by
    default ``2 p + 10`` with ``p = m + n`` rows of ``[C; I]``; ``ipm_max_iter``: the interior
    point method's. ``iterations``: sides the kernel added plus interior point iterations."""
    n, m = qp.g.shape[0], qp.C.shape[0]
    max_iter = 2 * (m + n) + 10 if max_iter is None else max_iter
    dtype = qp.g.dtype
    lo = jnp.concatenate([qp.l, qp.lb])
    hi = jnp.concatenate([qp.u, qp.ub])
    vec = lambda size: jax.ShapeDtypeStruct((size,), dtype)  # noqa: E731
    scalar = jax.ShapeDtypeStruct((), jnp.int32)
    outs = (vec(n), vec(m + n), vec(m + n), vec(m + n), vec(3), scalar, scalar)
    call = jax.ffi.ffi_call(native.target("qp_solve", dtype), outs, vmap_method="broadcast_all")
    z, y, act_lo, act_hi, checked, status, its = call(
        qp.H, qp.g, qp.C, lo, hi, tol=np.float64(tol), max_iter=np.int64(max_iter),
        ipm_max_iter=np.int64(ipm_max_iter), stages=np.int64(stages),
    )  # fmt: skip
    return MethodResult(z, y, status, its, checked[..., 1], checked[..., 2], act_lo, act_hi)


def accept_rows(H, g, C, lo, hi, z, y, tol: float, convex) -> Verdict:
    """:func:`._acceptance.accept_rows` computed by the kernel library's C++ test (one call;
    ``src/qp_check.h``), for the CPU: the same formulas (``tests/test_native.py`` compares the
    two), where the JAX one is some forty small XLA operations. Needs `usable`."""
    dtype = g.dtype
    p = lo.shape[0]
    call = jax.ffi.ffi_call(
        native.target("qp_check", dtype),
        (
            jax.ShapeDtypeStruct((3,), dtype),
            jax.ShapeDtypeStruct((2, p), dtype),
            jax.ShapeDtypeStruct((2, p), dtype),
        ),
        vmap_method="broadcast_all",
    )
    verdict, excess, limit = call(
        H, g, C, lo, hi, z, y, jnp.asarray(convex, jnp.int32), tol=np.float64(tol)
    )
    return Verdict(verdict[..., 0] > 0, verdict[..., 1], verdict[..., 2], excess, limit)
