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


class Plant(NamedTuple):
    """A plant as `init`/`step`/`measure` functions; `params` is its default parameter pytree."""

    init: Callable[..., Any]
    step: Callable[..., Any]
    measure: Callable[..., Any]
    params: Any
    nx: int
    nu: int
