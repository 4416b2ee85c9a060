"""Continuous-time models and their discretizations.

Notation: a continuous model is `f(x, u, params) -> dx/dt` with `x: (nx,)`, `u: (nu,)`; a
discrete model is `F(x, u, params) -> x+`, the state one sample `delta` later with `u` held
constant (zero-order hold). `euler` and `rk4` turn the first into the second.
"""

from collections.abc import Callable
from typing import Any

import jax

from . import _checks as checks

VectorField = Callable[[jax.Array, jax.Array, Any], jax.Array]
DiscreteModel = Callable[[jax.Array, jax.Array, Any], jax.Array]


def euler(f: VectorField, delta: float) -> DiscreteModel:
    """Explicit Euler: `F(x, u, p) = x + delta f(x, u, p)` (first order)."""
    checks.callable_("f", f)
    _check_delta(delta)

    def step(x, u, params):
        return x + delta * f(x, u, params)

    return step


def rk4(f: VectorField, delta: float, substeps: int = 1) -> DiscreteModel:
    """Classical Runge-Kutta of order 4 over `substeps` equal sub-intervals of `delta`."""
    checks.callable_("f", f)
    _check_delta(delta)
    if not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"substeps must be a positive int, got {substeps!r}")
    h = delta / substeps

    def one(x, u, params):
        k1 = f(x, u, params)
        k2 = f(x + 0.5 * h * k1, u, params)
        k3 = f(x + 0.5 * h * k2, u, params)
        k4 = f(x + h * k3, u, params)
        return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def step(x, u, params):
        for _ in range(substeps):
            x = one(x, u, params)
        return x

    return step


def _check_delta(delta):
    if not isinstance(delta, int | float) or not delta > 0:
        raise ValueError(f"delta must be a positive sampling interval in seconds, got {delta!r}")
