"""Per-call time of a jitted function, dispatched (`median_us`) or inside a compiled loop (no
dispatch cost, `in_loop_us`): jax and numpy only, so that `gpu_forms.py` runs where the
benchmarks' peers and MuJoCo are not installed."""

import time

import jax
import jax.numpy as jnp
import numpy as np


def in_loop_us(fn, *args, calls=200, repeats=7) -> float:
    """Median microseconds of one `fn(*args)` inside a compiled `fori_loop` of `calls` (median
    of `repeats` runs): each call's whole output is summed into the next call's first argument,
    so none is hoisted or dropped."""

    def loop(first, *rest):
        def body(_, carry):
            acc, x = carry
            total = sum(jnp.sum(leaf) for leaf in jax.tree.leaves(fn(x, *rest)))
            return acc + total, x + (1e-30 * total).astype(x.dtype)

        return jax.lax.fori_loop(0, calls, body, (jnp.zeros((), first.dtype), first))[0]

    return median_us(loop, *args, calls=repeats) / calls


def median_us(fn, *args, calls=500) -> float:
    """Median microseconds of `calls` calls of `jax.jit(fn)` (compiled ahead of time and run
    once first), each blocked on."""
    compiled = jax.jit(fn).lower(*args).compile()
    jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e6)
