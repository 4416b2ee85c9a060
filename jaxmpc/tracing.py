"""Trace an inner function once per process, not once per place that calls it.

The closed loops trace the same model derivatives many times: the SQP's Lagrangian curvature
and the stage Jacobians at every iteration it traces, in `init` and in `step`, and in each
controller built on one `MPCSpec`. Tracing `jax.hessian` of an RK4 model is about a second of
Python each time. Wrapped in `jax.jit` (the model function static), the jaxpr of the first call
is reused by every later call with the same abstract arguments, inside any `jit`, `vmap`,
`jvp` or `grad`; XLA inlines the nested call, so the compiled program and its numbers are the
same as without the wrapper. These are the only jits inside the library (its style is jit at
the edges): they change tracing time only. A user's own model helpers can use it the same way.

Arguments that are not arrays (a pytree leaf `jax.jit` cannot take: an object captured in a
user's model parameters) skip the cache: the function then runs as written.
"""

from __future__ import annotations

import functools

import jax
import numpy as np

_ARRAY_LIKE = (jax.Array, np.ndarray, np.generic, float, int, bool, complex)


def traced_once(function, static_argnums: tuple[int, ...] = (0,)):
    """``function`` traced once per static arguments (hashable: a model function) and abstract
    shapes of the others; the same results as ``function``."""
    jitted = jax.jit(function, static_argnums=static_argnums)

    @functools.wraps(function)
    def call(*args):
        dynamic = [a for i, a in enumerate(args) if i not in static_argnums]
        leaves = jax.tree.leaves(dynamic)
        if all(isinstance(leaf, _ARRAY_LIKE) for leaf in leaves):
            return jitted(*args)
        return function(*args)

    return call
