"""Timing helpers and the scaling stages of `bench.py`: OCP 2 against the horizon N and
batched (`jax.vmap`) throughput against batch size, on `jax.devices()[0]`.

`measure` compiles ahead of time (`lower().compile()`, reported apart), runs once, then times
each call after `block_until_ready`; `emit` prints one JSON row per case.
"""

from __future__ import annotations

import json
import time

import bench_instances as bi
import bench_peers as bp
import jax
import jax.numpy as jnp
import numpy as np


def emit(row: dict) -> dict:
    print(json.dumps(row, default=float), flush=True)
    return row


def stats(ts) -> dict:
    ts = np.asarray(ts, float)
    return {"median_s": float(np.median(ts)), "min_s": float(ts.min()), "max_s": float(ts.max())}


def compile_timed(fn, args):
    """`(fn.lower(*args).compile(), seconds)`: the ahead-of-time compile of a `jax.jit`."""
    start = time.perf_counter()
    compiled = fn.lower(*args).compile()
    return compiled, time.perf_counter() - start


def measure(fn, args_list, repeats: int) -> dict:
    """Compile `fn` (a `jax.jit`) ahead of time on `args_list[0]`, then `time_calls`."""
    compiled, compile_s = compile_timed(fn, args_list[0])
    return {"compile_s": compile_s, **time_calls(compiled, args_list, repeats)}


def time_calls(compiled, args_list, repeats: int) -> dict:
    """Run `compiled` once on `args_list[0]`, then time every argument tuple `repeats` times
    (each call blocked on): `first_run_s`, the `stats`, `out` (the first run's) and `fn`."""
    start = time.perf_counter()
    out = jax.block_until_ready(compiled(*args_list[0]))
    first = time.perf_counter() - start
    ts = []
    for _ in range(repeats):
        for args in args_list:
            start = time.perf_counter()
            jax.block_until_ready(compiled(*args))
            ts.append(time.perf_counter() - start)
    return {"first_run_s": first, **stats(ts), "out": out, "fn": compiled}


def stats_of(m: dict) -> dict:
    return {k: m[k] for k in ("median_s", "min_s", "max_s")}


def horizon_stage(problem, horizons, repeats: int, dtype, compiled_before=None):
    """OCP-2 single solve from `x0` (zero-input guess, no tightening) against N; DAQP on the
    same condensed QP where installed. `compiled_before: {N: compile_s}` reports the compile
    of a horizon whose function was already compiled (the correctness stage's N = 30)."""
    rows = []
    base = problem.setup
    params = bi.cast_params(base.params, dtype)
    for N in horizons:
        spec = base.spec._replace(horizon=N)
        x0 = jnp.asarray(problem.task.x0, dtype)
        g = bi.zero_guess(spec, params, x0)
        zx, zu = jnp.zeros((N, spec.nx), dtype), jnp.zeros((N, spec.nu), dtype)
        args = (params, x0, g.xs, g.us, jnp.int32(0), zx, zu)
        t = measure(bi.ocp2_function(spec), [args], repeats)
        if compiled_before and N in compiled_before and jnp.dtype(dtype) == jnp.float64:
            t["compile_s"] = compiled_before[N]  # compiled earlier (same function and shapes)
        row = {
            "stage": "scaling_N",
            "case": f"ocp2_N{N}_n{N * spec.nu}_{jnp.dtype(dtype).name}",
            "N": N,
            "solver": "jaxmpc",
            "compile_s": t["compile_s"],
            **stats_of(t),
            "status": int(t["out"][1]),
        }
        if bp.available("daqp"):
            as64 = [
                np.asarray(a, np.float64 if i != 3 else np.int32)[None]
                for i, a in enumerate(args[1:])
            ]
            qp = bi.export_qps(spec, base.params, bi.OCP2Instances(*as64, None, None))
            ts = []
            for _ in range(max(repeats, 3)):
                zs, tt = bp.daqp_sequence(qp, spec.nu, 1)
                ts += tt
            row |= {
                "daqp_median_s": float(np.median(ts)),
                "max_du_vs_daqp": float(np.max(np.abs(np.asarray(t["out"][0]) - zs[0]))),
            }
        rows.append(emit(row))
    return rows


def batch_sizes(batch_max: int, quick: bool):
    sizes, b = [], 1
    while b <= batch_max:
        sizes.append(b)
        b *= 32 if quick else 4
    if sizes[-1] != batch_max:
        sizes.append(batch_max)
    return sizes


def batch_stage(
    problem, batch_max: int, repeats: int, dtype, quick: bool, budget_s: float, qp_method="auto"
):
    """Throughput of the vmapped OCP 2 against batch size (random feasible states); with
    float32, accuracy against float64 on up to 256 of them. Sizes whose estimated run would
    exceed `budget_s` per call are skipped (reported). `qp_method`: `MPCSpec.qp_method`
    ("admm": 400 iterations; `benchmarks/gpu_qp.py` has the full comparison)."""
    spec, params64 = problem.setup.spec, problem.setup.params
    if qp_method != "auto":
        spec = spec._replace(qp_method=qp_method, qp_iterations=400)
    params = bi.cast_params(params64, dtype)
    f = bi.batch_function(spec)
    rows, notes, rate = [], [], None
    states = bi.random_states(jax.random.key(1), batch_max, jnp.float64)
    f64_ref = None
    for B in batch_sizes(batch_max, quick):
        if rate is not None and B / rate * (repeats + 2) > budget_s:
            notes.append(
                f"batch {B} skipped: estimated {B / rate:.1f} s per call exceeds the budget"
            )
            continue
        x0s = states[:B].astype(dtype)
        try:
            t = measure(f, [(params, x0s)], repeats)
        except Exception as e:  # out of memory, for instance
            notes.append(f"batch {B} failed: {type(e).__name__}: {str(e)[:200]}")
            break
        z, status = (np.asarray(a) for a in t["out"])
        rate = B / t["median_s"]
        row = {
            "stage": "batch",
            "case": f"ocp2_batch{B}_N{spec.horizon}_{jnp.dtype(dtype).name}"
            + ("" if qp_method == "auto" else f"_{qp_method}"),
            "batch": B,
            "solver": "jaxmpc" if qp_method == "auto" else f"jaxmpc-{qp_method}",
            "compile_s": t["compile_s"],
            **stats_of(t),
            "solves_per_s": rate,
            "solved_fraction": float(np.mean(status == 0)),
        }
        if jnp.dtype(dtype) != jnp.float64:
            k = min(B, 256)
            if f64_ref is None or f64_ref.shape[0] < k:
                f64_ref = np.asarray(f(params64, states[: min(batch_max, 256)])[0])
            row["max_du_vs_float64"] = float(np.max(np.abs(z[:k] - f64_ref[:k])))
        rows.append(emit(row))
    return rows, notes
