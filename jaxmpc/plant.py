"""The plant interface shared by the analytic arm and the MuJoCo/MJX models.

A plant is three pure functions over a pytree state, so a closed loop is one `lax.scan` and a
batch of worlds is one `vmap`:

    state = plant.init(x0, params)            x0: (nx,) controller state
    state = plant.step(state, u, w, params)   u: (nu,) input, w: (nx,) disturbance sample
    x     = plant.measure(state, params)      x: (nx,) controller state

`params` is a pytree of per-world parameters (link lengths, payload, damping, ...); `w` is the
per-sample disturbance. Each plant's docstring says how it applies `w`.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from . import _checks as checks


class Plant(NamedTuple):
    """A plant as `init`/`step`/`measure` functions; `params` is its default parameter pytree."""

    init: Callable[..., Any]
    step: Callable[..., Any]
    measure: Callable[..., Any]
    params: Any
    nx: int
    nu: int


def additive_plant(step: Callable[..., Any], nx: int, nu: int, params: Any = ()) -> Plant:
    """The plant `x+ = step(x, u, p) + w` with the state measured exactly: the paper's
    `x(t+1) = f(x(t), u(t)) + w(t)` for a discrete model `step(x: (nx,), u: (nu,), p) -> (nx,)`
    of your own (e.g. `jaxmpc.rk4` of a vector field, finer than the controller's model).
    `params` is the default parameter pytree passed as `p`; `w: (nx,)` is added to the whole
    state, in the state's dtype.

    Examples:
        >>> plant = jaxmpc.additive_plant(lambda x, u, p: x + 0.1 * u, nx=2, nu=2)
        >>> x = plant.init(jnp.zeros(2), plant.params)
        >>> plant.step(x, jnp.ones(2), jnp.array([0.0, 1.0]), plant.params).tolist()
        [0.1, 1.1]
    """
    checks.callable_("step", step)
    checks.integer("nx", nx, 1)
    checks.integer("nu", nu, 1)
    _check_step_shape(step, nx, nu, params)

    def init(x0, p):
        return x0

    def disturbed(x, u, w, p):
        return (step(x, u, p) + w).astype(x.dtype)

    def measure(x, p):
        return x

    return Plant(init, disturbed, measure, params, nx, nu)


def _check_step_shape(step, nx: int, nu: int, params) -> None:
    """`step(x: (nx,), u: (nu,), params)` evaluates (abstractly, `jax.eval_shape`) to `(nx,)`:
    a `nx` or `nu` that is not the model's is named here, not as a shape error of `x0` or
    of the disturbance later."""
    dtype = jax.dtypes.canonicalize_dtype(jnp.float64)
    x, u = jax.ShapeDtypeStruct((nx,), dtype), jax.ShapeDtypeStruct((nu,), dtype)
    try:
        out = jax.eval_shape(step, x, u, params)
    except Exception as err:  # the model failed on inputs of the declared sizes
        raise ValueError(
            f"step(x, u, p) failed for x: ({nx},), u: ({nu},) (nx={nx}, nu={nu} as passed to "
            f"additive_plant): {type(err).__name__}: {err}; expected nx, nu to be the model's "
            "state and input sizes"
        ) from err
    shape = getattr(out, "shape", None)
    if shape != (nx,):
        hint = f" (pass nx={shape[0]}?)" if isinstance(shape, tuple) and len(shape) == 1 else ""
        raise ValueError(
            f"step(x, u, p) returned shape {shape} for x: ({nx},), u: ({nu},); expected "
            f"({nx},): nx={nx} passed to additive_plant must be the size of the model's "
            f"output (the next state){hint}"
        )
