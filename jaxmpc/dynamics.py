"""Continuous-time models and their discretizations.

Notation: a continuous model is `f(x, u, params) -> dx/dt` with `x: (nx,)`, `u: (nu,)`; a
discrete model is `F(x, u, params) -> x+`, the state one sample `delta` later with `u` held
constant (zero-order hold). `euler` and `rk4` turn the first into the second.
"""

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from . import _checks as checks
from ._memo import shared

VectorField = Callable[[jax.Array, jax.Array, Any], jax.Array]
DiscreteModel = Callable[[jax.Array, jax.Array, Any], jax.Array]


def euler(f: VectorField, delta: float) -> DiscreteModel:
    """Explicit Euler: `F(x, u, p) = x + delta f(x, u, p)` (first order)."""
    checks.callable_("f", f)
    _check_delta(delta)
    return shared(_euler, f, delta)


def _euler(f, delta):
    def step(x, u, params):
        return x + delta * f(x, u, params)

    return step


_RK4_A = (0.0, 0.5, 0.5, 1.0)  # stage i evaluates f at x + A[i] h k_{i-1}
_RK4_B = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)  # and adds B[i] h k_i


LOOP_STAGES_ABOVE = 20
"""`rk4(..., loop_stages=None)` runs its four stages as one `lax.scan` body when the vector
field traces to more than this many operations (its jaxpr's equations), and unrolls them at or
below it. Looped, every derivative of the model in a compiled program (the Jacobians, the
SQP's Lagrangian Hessians) holds one copy of the vector field instead of four, so the program
is smaller and compiles faster; unrolled, a small field runs faster (four short loop
iterations cost more than they save). `python benchmarks/rk4_stages.py` measures both forms on
the examples' models (`benchmarks/results/rk4_stages.md`, one core): looped, the smooth closed
loop of the torque arm (73 operations) compiled in 19 s instead of 31 s, of the cart-pole and
the quadrotor (25 each) in 16 and 18 s instead of 21 s, each running no slower; the paper
arm's kinematics (11) compiled in 17 s instead of 19 s but ran 2.8x longer."""


def _operations(f, x, u, params) -> int:
    """The equations of `f`'s jaxpr at these shapes; 0 where it cannot be traced on its own
    (then `rk4` unrolls, as it always did)."""
    try:
        return len(jax.make_jaxpr(lambda x, u: f(x, u, params))(x, u).jaxpr.eqns)
    except Exception:  # noqa: BLE001 - a model that only runs on concrete values: unrolled
        return 0


def rk4(
    f: VectorField, delta: float, substeps: int = 1, loop_stages: bool | None = None
) -> DiscreteModel:
    """Classical Runge-Kutta of order 4 over `substeps` equal sub-intervals of `delta` (a
    `lax.fori_loop` over them). `loop_stages`: the four stages as one `lax.scan` body (True)
    or unrolled (False); `None` picks by the size of `f` (`LOOP_STAGES_ABOVE`). The same
    arithmetic either way, up to rounding."""
    checks.callable_("f", f)
    _check_delta(delta)
    if not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"substeps must be a positive int, got {substeps!r}")
    if loop_stages is not None and not isinstance(loop_stages, bool):
        raise ValueError(f"loop_stages must be True, False or None, got {loop_stages!r}")
    return shared(_rk4, f, delta, substeps, loop_stages)


def _rk4(f, delta, substeps, loop_stages):
    h = delta / substeps
    sizes = {}  # (x, u) avals -> operations of f

    def one(x, u, params):
        looped = loop_stages
        if looped is None:
            key = (jnp.shape(x), jnp.result_type(x), jnp.shape(u), jnp.result_type(u))
            if key not in sizes:
                sizes[key] = _operations(f, x, u, params)
            looped = sizes[key] > LOOP_STAGES_ABOVE
        if not looped:
            k1 = f(x, u, params)
            k2 = f(x + 0.5 * h * k1, u, params)
            k3 = f(x + 0.5 * h * k2, u, params)
            k4 = f(x + h * k3, u, params)
            return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        dtype = jnp.result_type(x)
        a, b = jnp.asarray(_RK4_A, dtype), jnp.asarray(_RK4_B, dtype)

        def stage(carry, ab):
            k, total = carry
            k = f(x + (ab[0] * h) * k, u, params)
            return (k, total + ab[1] * k), None

        zero = jnp.zeros_like(x)
        (_, total), _ = jax.lax.scan(stage, (zero, zero), jnp.stack([a, b], axis=1))
        return x + h * total

    def step(x, u, params):
        if substeps == 1:
            return one(x, u, params)
        return jax.lax.fori_loop(0, substeps, lambda _, x: one(x, u, params), x)

    return step


def _check_delta(delta):
    if not isinstance(delta, int | float) or not delta > 0:
        raise ValueError(f"delta must be a positive sampling interval in seconds, got {delta!r}")
