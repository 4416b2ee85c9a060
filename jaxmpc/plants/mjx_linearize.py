"""Linearization of a plant's sampled map in the controller coordinates.

For a plant started at rest in x (the kinematic state carries no velocities), one sample is

    F(x, u) = measure(step(init(x, p), u, 0, p), p)          F: R^nx x R^nu -> R^nx

and its affine model at (xbar, ubar) is

    F(x, u) ~ A x + B u + c,   A = dF/dx,  B = dF/du,  c = F(xbar, ubar) - A xbar - B ubar,

with A, B from `jax.jacfwd` through every physics substep (forward mode, so MJX's iterative
constraint solver is differentiated too). For the MJX plant the px, py columns of A are zero:
`init` sets the joints from the angles alone.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ..plant import Plant


class Linearization(NamedTuple):
    """A: (nx, nx);  B: (nx, nu);  c: (nx,) affine term, so x+ ~ A x + B u + c."""

    A: jax.Array
    B: jax.Array
    c: jax.Array


def sampled_map(plant: Plant, params: Any):
    """F(x, u) of one sample from rest, with zero disturbance and no sensor noise."""
    if hasattr(params, "sensor_noise"):  # MjxParams: linearize the noise-free measurement
        params = params._replace(sensor_noise=jnp.zeros_like(params.sensor_noise))

    def F(x, u):
        state = plant.init(x, params)
        w = jnp.zeros(plant.nx, dtype=jnp.result_type(x))
        return plant.measure(plant.step(state, u, w, params), params)

    return F


def linearize_plant(plant: Plant, x: jax.Array, u: jax.Array, params: Any) -> Linearization:
    """A, B, c of the sampled map at x: (nx,), u: (nu,) (see the module docstring)."""
    x, u = jnp.asarray(x), jnp.asarray(u)
    if x.shape != (plant.nx,) or u.shape != (plant.nu,):
        raise ValueError(
            f"x must have shape ({plant.nx},) and u ({plant.nu},), got {x.shape}, {u.shape}"
        )
    F = sampled_map(plant, params)
    A, B = jax.jacfwd(F, argnums=(0, 1))(x, u)
    return Linearization(A, B, F(x, u) - A @ x - B @ u)
