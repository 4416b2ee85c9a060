"""The native dual active-set kernel (`jaxmpc.native`, ``src/dual_active_set.cc``) as a
candidate for :func:`jaxmpc.solve_qp`. The kernel ends with the exact KKT check of an
active-set round (:func:`._active_set.check`: the same formulas, in C++; the two are compared
in ``tests/test_native.py``), so a wrong or unfinished kernel answer can only cost time (the
caller falls back to the interior point method), never a wrong SOLVED."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import native
from ._active_set import WarmStep


def usable(qp) -> bool:
    """Whether the kernel exists for this problem's dtype (static)."""
    return native.available(qp.g.dtype)


def solve(qp, tol: float, max_iter: int | None = None) -> WarmStep:
    """One kernel solve of a validated ``QP`` (huge bounds dropped, no gradients), checked to
    ``tol``: ``WarmStep.ok`` where the answer is optimal. ``max_iter`` (static): the kernel's
    limit on sides added, by default ``2 p + 10`` with ``p = m + n`` rows of ``[C; I]``."""
    n, m = qp.g.shape[0], qp.C.shape[0]
    max_iter = 2 * (m + n) + 10 if max_iter is None else max_iter
    dtype = qp.g.dtype
    lo = jnp.concatenate([qp.l, qp.lb])
    hi = jnp.concatenate([qp.u, qp.ub])
    vec = lambda size: jax.ShapeDtypeStruct((size,), dtype)  # noqa: E731
    scalar = jax.ShapeDtypeStruct((), jnp.int32)
    call = jax.ffi.ffi_call(
        native.target("dual_active_set", dtype),
        (vec(n), vec(m + n), vec(m + n), vec(m + n), vec(3), scalar, scalar),
        vmap_method="broadcast_all",
    )
    z, y, act_lo, act_hi, checked, _, _ = call(
        qp.H, qp.g, qp.C, lo, hi, tol=np.float64(tol), max_iter=np.int64(max_iter)
    )
    return WarmStep(z, y[:m], y[m:], act_lo, act_hi, checked[0] > 0, checked[1], checked[2])
