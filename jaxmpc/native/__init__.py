"""Native CPU kernels behind `jaxmpc.ocp.condense` and `jaxmpc.solve_qp` (XLA FFI custom calls).

On a CPU, XLA runs a small dense problem as a chain of kernels of a few microseconds each; the
condensing and a QP solve are hundreds of them. Two C++ kernels (``src/``, built at install
time by ``setup.py``) do the same work in one call each:

* ``condense``: the condensed QP of an LQ OCP, from the same recursions as the JAX version
  (`jaxmpc.ocp.condense` uses it on the CPU; tangents come from the JAX version);
* ``qp_solve``: a Goldfarb-Idnani dual active-set solve of a strictly convex QP
  (``src/dual_active_set.h``; its answer is accepted only where it passes the one acceptance
  test of every method) and, in the same call where it is not accepted, a dense primal-dual
  interior point method (``src/interior_point.h``) for what the kernel cannot do
  (semidefinite ``H``, LPs, infeasibility certificates): `jaxmpc.solve_qp`'s ``"auto"`` on
  the CPU, one problem or a vmapped batch (attribute ``stages``: the kernel alone, the
  interior point method alone, or both). `ipm_solves()` counts the interior point solves;
* ``qp_check``: the acceptance test alone, for an answer computed elsewhere.

Both are used only through `jax.lax.platform_dependent` (other platforms lower the JAX version)
and only where the library was built (`available()`); float32 and float64 each have their own
kernel. Set ``JAXMPC_NATIVE=0`` to turn them off (the pure-JAX path, e.g. to compare).
`status()` tells whether they are built, loaded and on, and otherwise why not (a library that
failed to build or to load is a warning, never an error).

Under `jax.vmap` a kernel gets the whole batch in one call and spreads it over a pool of
threads (``src/thread_pool.h``): `threads()` of them, the calling one included, by default
one per CPU of the process's affinity mask; ``JAXMPC_NATIVE_THREADS=n`` or `set_threads(n)`
changes that (``set_threads(None)``: back to the default). Each problem is solved on its own,
with its thread's workspace, so the results are the same, bit for bit, for any number of
threads.

The kernel's answer is judged by the acceptance test of `jaxmpc.solve_qp` in C++
(``src/qp_check.h``, the formulas of ``jaxmpc.solvers._acceptance.accept``); its ``status``
output is a `jaxmpc.QPStatus` code, SOLVED only where that test passed (``src/qp_status.h``).
"""

from .library import NativeStatus, available, ipm_solves, set_threads, status, target, threads

__all__ = ["NativeStatus", "available", "ipm_solves", "set_threads", "status", "target", "threads"]
