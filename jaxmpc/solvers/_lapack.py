"""The factorizations and triangular solves of the QP methods, never run as one batched
LAPACK call on a CPU.

jaxlib 0.10's CPU LAPACK kernels (``potrf``, ``trsm``, ...) split a batch into chunks on XLA's
CPU thread pool and block a pool thread until the chunks are done (``ParallelBatchMap``). Two
such calls at once (two independent solves of one iteration, or both branches of a vmapped
``cond``) block every thread of a two-thread pool, and the program hangs (seen with gdb: both
``tf_XLAEigen`` threads in ``BlockingCounter::Wait`` under ``lapack_dpotrf_ffi`` /
``lapack_dtrsm_ffi``). Under ``vmap`` these functions therefore run the members one after the
other where the default backend is the CPU (``lax.map``: each one LAPACK call on one matrix,
which never waits on the pool); elsewhere they are vmapped as usual. No derivatives: the
methods run on data under ``stop_gradient`` (the solution's derivative is built at the face).
"""

from __future__ import annotations

import jax
from jax import lax


def _sequential_on_cpu(fn):
    """``fn`` (arrays in, one array out) whose batching rule is ``lax.map`` on a CPU."""
    wrapped = jax.custom_batching.custom_vmap(fn)

    @wrapped.def_vmap
    def _rule(axis_size, in_batched, *args):
        if not any(in_batched):
            return wrapped(*args), False
        in_axes = tuple(0 if b else None for b in in_batched)

        def one_by_one(*args):
            batched = tuple(a for a, b in zip(args, in_batched, strict=True) if b)

            def member(xs):
                it = iter(xs)
                pairs = zip(args, in_batched, strict=True)
                return wrapped(*(next(it) if b else a for a, b in pairs))

            return lax.map(member, batched)

        # Chosen at trace time (a `platform_dependent` would trace both forms).
        if jax.default_backend() == "cpu":
            return one_by_one(*args), True
        return jax.vmap(fn, in_axes)(*args), True

    return wrapped


cholesky = _sequential_on_cpu(lambda M: lax.linalg.cholesky(M, symmetrize_input=False))
"""Lower Cholesky factor of a symmetric ``M: (n, n)`` (not symmetrized again; NaN where it
fails)."""

cho_solve = _sequential_on_cpu(lambda L, b: jax.scipy.linalg.cho_solve((L, True), b))
"""``(L L')^{-1} b`` for a lower ``L: (n, n)`` and ``b: (n,)`` or ``(n, k)``."""
