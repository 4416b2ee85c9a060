"""Peers of `benchmarks/gpu_qp.py` on the same machine: DAQP over all its CPU cores and qpax.

* `daqp_pool(qps, workers)`: the batch of condensed QPs (numpy, float64) in shared memory, a
  process pool of `workers` processes (default: every core this process may run on), one
  `daqp.Model` workspace per worker, a cold start per QP (the QPs are independent). Timed:
  the solves and the pool's dispatch, not the pool's start or the copy into shared memory.
* `qpax_solve(qp, tol, max_iter)`: one `jaxmpc.solvers.QP` solved by qpax (a primal-dual
  interior point method in JAX, `qpax.solve_qp`), for `jax.vmap` on the benchmark's device;
  its rows `G z <= h` are `[C; -C; I; -I]` with infinite sides dropped by qpax itself.

Both return multipliers in jaxmpc's convention (`y = [y_C; y_box]`, positive at an upper
bound), so the benchmark judges every answer by the one acceptance test
(`jaxmpc.solvers.accept`), beside each solver's own flag.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context, shared_memory

import numpy as np

QP_KEYS = ("H", "g", "C", "l", "u", "lb", "ub")

# ---------------------------------------------------------------- DAQP in a process pool

_WORKER = {}


def _attach(spec):
    """Worker initializer: map the shared arrays, make the one workspace."""
    import daqp

    shms, arrays = [], {}
    for key, (name, shape) in spec.items():
        shm = shared_memory.SharedMemory(name=name)
        shms.append(shm)
        arrays[key] = np.ndarray(shape, np.float64, buffer=shm.buf)
    _WORKER.update(arrays=arrays, shms=shms, model=daqp.Model(), ready=False)


def _solve_range(lo_hi):
    """Solve QPs `lo..hi` with this worker's workspace: `(lo, z, lam, flag, seconds)`."""
    lo, hi = lo_hi
    a, model = _WORKER["arrays"], _WORKER["model"]
    n = a["g"].shape[1]
    p = n + a["C"].shape[1]
    zs, lams, flags = np.empty((hi - lo, n)), np.empty((hi - lo, p)), np.empty(hi - lo, np.int32)
    start = time.perf_counter()
    for k in range(lo, hi):
        H, g, C = (np.array(a[key][k], order="C") for key in ("H", "g", "C"))
        bu = np.concatenate([a["ub"][k], a["u"][k]])
        bl = np.concatenate([a["lb"][k], a["l"][k]])
        sense = np.zeros(bu.shape[0], np.int32)  # cold: no working set from the last QP
        if not _WORKER["ready"]:
            model.setup(H, g, C, bu, bl, sense)
            _WORKER["ready"] = True
        else:
            model.update(H=H, f=g, A=C, bupper=bu, blower=bl, sense=sense)
        x, _, flag, info = model.solve()
        zs[k - lo], lams[k - lo], flags[k - lo] = x, info["lam"], flag
    return lo, zs, lams, flags, time.perf_counter() - start


def daqp_pool(qps: dict, workers: int | None = None, chunk: int | None = None) -> dict:
    """Solve the batch `qps` (`QP_KEYS` -> `(B, ...)` float64 arrays) with DAQP on `workers`
    processes. Returns `z: (B, n)`, `y: (B, m + n)` (jaxmpc's order and sign), `flag: (B,)`
    (DAQP's exit flag, 1 optimal), `wall_s` (the timed solve of the whole batch),
    `cpu_s` (the workers' solve times summed) and `workers`."""
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    if workers < 1:
        raise ValueError(f"workers: expected >= 1, got {workers}")
    B, n = qps["g"].shape
    m = qps["C"].shape[1]
    chunk = chunk or max(1, min(256, B // (4 * workers) or 1))
    shms, spec = [], {}
    try:
        for key in QP_KEYS:
            arr = np.ascontiguousarray(qps[key], np.float64)
            shm = shared_memory.SharedMemory(create=True, size=max(arr.nbytes, 1))
            shms.append(shm)
            np.ndarray(arr.shape, np.float64, buffer=shm.buf)[...] = arr
            spec[key] = (shm.name, arr.shape)
        ctx = get_context("spawn")  # no fork of a process that holds a GPU context
        with ProcessPoolExecutor(
            workers, mp_context=ctx, initializer=_attach, initargs=(spec,)
        ) as ex:
            # Warm-up: every worker imports daqp and sets its workspace up (untimed).
            list(ex.map(_solve_range, [(0, 1)] * (2 * workers)))
            ranges = [(i, min(i + chunk, B)) for i in range(0, B, chunk)]
            start = time.perf_counter()
            parts = list(ex.map(_solve_range, ranges))
            wall = time.perf_counter() - start
    finally:
        for shm in shms:
            shm.close()
            shm.unlink()
    z, y, flag = np.empty((B, n)), np.empty((B, m + n)), np.empty(B, np.int32)
    cpu = 0.0
    for lo, zs, lams, flags, secs in parts:
        hi = lo + zs.shape[0]
        z[lo:hi], flag[lo:hi] = zs, flags
        y[lo:hi] = np.concatenate([lams[:, n:], lams[:, :n]], axis=1)  # DAQP: bounds first
        cpu += secs
    return {"z": z, "y": y, "flag": flag, "wall_s": wall, "cpu_s": cpu, "workers": workers}


# ---------------------------------------------------------------- qpax, vmapped on the device


def qpax_solve(qp, tol: float, max_iter: int):
    """`(z: (n,), y: (m + n,), converged, iterations)` of one QP by `qpax.solve_qp`."""
    import jax.numpy as jnp
    import qpax

    H, g, C, l, u, lb, ub = qp
    n = g.shape[0]
    eye = jnp.eye(n, dtype=g.dtype)
    G = jnp.concatenate([C, -C, eye, -eye])
    h = jnp.concatenate([u, -l, ub, -lb])
    A = jnp.zeros((0, n), g.dtype)
    b = jnp.zeros((0,), g.dtype)
    x, _, lam, _, converged, iters = qpax.solve_qp(
        H, g, A, b, G, h, solver_tol=tol, max_iter=max_iter
    )
    m = C.shape[0]
    y_c = lam[:m] - lam[m : 2 * m]
    y_b = lam[2 * m : 2 * m + n] - lam[2 * m + n :]
    return x, jnp.concatenate([y_c, y_b]), converged, iters
