"""Trace an inner function once per process, not once per place that calls it.

The closed loops trace the same model derivatives many times: the SQP's Lagrangian curvature
and the stage Jacobians at every iteration it traces, in `init` and in `step`, and in each
controller built on one `MPCSpec`. Tracing `jax.hessian` of an RK4 model is about a second of
Python each time. Wrapped in `jax.jit` (the model function static), the jaxpr of the first call
is reused by every later call with the same abstract arguments, inside any `jit`, `vmap`,
`jvp` or `grad`; XLA inlines the nested call, so the compiled program and its numbers are the
same as without the wrapper. Apart from entry points (`largest_disturbance`, `tune`), these are
the library's only jits (its style is jit at the edges), and they change tracing time only.

Only calls whose other arguments are all JAX arrays (tracers included: every call inside a
jitted closed loop) take the cache; with a NumPy array, a Python number or any other leaf (an
object in a user's model parameters) the function runs as written, so a model that reads such
values in Python keeps working outside `jit`. An unhashable static argument (a model that is
an object with `__eq__` but no `__hash__`) cannot key the cache either: run as written.
"""

from __future__ import annotations

import functools

import jax


def _hashable(value) -> bool:
    try:
        hash(value)
    except TypeError:
        return False
    return True


def traced_once(function, static_argnums: tuple[int, ...] = (0,)):
    """``function`` traced once per static arguments (hashable: a model function) and abstract
    shapes of the others; the same results as ``function``."""
    jitted = jax.jit(function, static_argnums=static_argnums)

    @functools.wraps(function)
    def call(*args):
        dynamic = [a for i, a in enumerate(args) if i not in static_argnums]
        leaves = jax.tree.leaves(dynamic)
        static = tuple(args[i] for i in static_argnums)
        if _hashable(static) and all(isinstance(leaf, jax.Array) for leaf in leaves):
            return jitted(*args)
        return function(*args)

    return call
