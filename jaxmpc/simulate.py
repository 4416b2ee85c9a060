"""Closed-loop simulation: a controller, a plant and a disturbance sequence in one `lax.scan`.

`simulate` is written for one episode; `vmap` it over disturbance sequences (or plant
parameters) for Monte Carlo. Disturbance samplers draw `(steps, nx)` sequences with
`||w_t||_2 <= eta_1`:

* `uniform_ball`: uniform in the ball;
* `sphere`: uniform on the sphere (always the largest magnitude);
* `constant`: one random direction on the sphere, held for the whole episode (a bias);
* `bang_bang`: each coordinate `+-eta_1/sqrt(nx)`, signs random per sample (a vertex of the
  inscribed cube: worst-case-like for box constraints).
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .controllers import Controller, StepInfo
from .plants.base import Plant

DISTURBANCES = ("uniform_ball", "sphere", "constant", "bang_bang", "zero")


class Trajectory(NamedTuple):
    """`xs: (T + 1, nx)` measured states (row 0 the initial one), `us: (T, nu)` applied
    inputs, `ws: (T, nx)` disturbances, `info`: `StepInfo` with a leading `T`."""

    xs: jax.Array
    us: jax.Array
    ws: jax.Array
    info: StepInfo


def sample_disturbance(key, kind: str, eta_1, steps: int, nx: int, dtype=None) -> jax.Array:
    """A `(steps, nx)` disturbance sequence of the given `kind` with `||w_t|| <= eta_1`."""
    if kind not in DISTURBANCES:
        raise ValueError(f"disturbance kind must be one of {DISTURBANCES}, got {kind!r}")
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be a positive int, got {steps!r}")
    dtype = dtype or jnp.zeros(()).dtype
    k1, k2 = jax.random.split(key)
    if kind == "zero":
        return jnp.zeros((steps, nx), dtype)
    if kind == "bang_bang":
        signs = jax.random.rademacher(k1, (steps, nx), dtype=dtype)
        return signs * (eta_1 / jnp.sqrt(nx))
    directions = jax.random.normal(k1, (steps, nx), dtype)
    directions /= jnp.linalg.norm(directions, axis=1, keepdims=True)
    if kind == "sphere":
        return eta_1 * directions
    if kind == "constant":
        return jnp.broadcast_to(eta_1 * directions[0], (steps, nx))
    radius = eta_1 * jax.random.uniform(k2, (steps, 1), dtype) ** (1.0 / nx)
    return radius * directions


def simulate(
    controller: Controller, plant: Plant, x0, disturbances, params, plant_params: Any = None
) -> Trajectory:
    """Run `disturbances.shape[0]` samples of the closed loop from `x0`."""
    plant_params = plant.params if plant_params is None else plant_params
    x0 = jnp.asarray(x0)
    if x0.shape != (plant.nx,):
        raise ValueError(f"x0 must have shape ({plant.nx},), got {x0.shape}")
    if disturbances.ndim != 2 or disturbances.shape[1] != plant.nx:
        raise ValueError(f"disturbances must have shape (T, {plant.nx}), got {disturbances.shape}")

    def body(carry, w):
        plant_state, ctrl_state = carry
        x = plant.measure(plant_state, plant_params)
        u, ctrl_state, info = controller.step(ctrl_state, x, params)
        plant_state = plant.step(plant_state, u, w, plant_params)
        return (plant_state, ctrl_state), (plant.measure(plant_state, plant_params), u, info)

    init = (plant.init(x0, plant_params), controller.init(x0, params))
    _, (xs, us, info) = jax.lax.scan(body, init, disturbances)
    return Trajectory(jnp.concatenate([x0[None], xs]), us, disturbances, info)
