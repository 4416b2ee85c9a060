"""Affine models of a discrete model `F` at a point and along a trajectory.

At `(xbar, ubar)`:  F(x, u) ~= A x + B u + c,  A = dF/dx, B = dF/du, c = F(xbar, ubar) - A xbar
- B ubar. The paper writes the affine part as its expansion error Omega; keeping `c` in the model
removes that term from the error budget (see `bounds.py`).
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import numpy as np

from . import _checks as checks
from .dynamics import DiscreteModel
from .tracing import traced_once


class AffineModel(NamedTuple):
    """`x+ = A x + B u + c`. Shapes `A: (..., nx, nx)`, `B: (..., nx, nu)`, `c: (..., nx)`."""

    A: jax.Array
    B: jax.Array
    c: jax.Array


def linearize(F: DiscreteModel, x: jax.Array, u: jax.Array, params: Any) -> AffineModel:
    """Jacobians of `F` at `x: (nx,)`, `u: (nu,)` by forward-mode AD, with the affine term."""
    check_model_call(F, x, u)
    A, B = jax.jacfwd(F, argnums=(0, 1))(x, u, params)
    c = F(x, u, params) - A @ x - B @ u
    return AffineModel(A, B, c)


def linearize_trajectory(
    F: DiscreteModel, xs: jax.Array, us: jax.Array, params: Any
) -> AffineModel:
    """Stage-wise affine models along `xs: (N, nx)`, `us: (N, nu)`; leaves have a leading `N`."""
    check_model_call(F, xs, us, "xs", "us", trajectory=True)
    return _stage_models(F, xs, us, params)


def _linearize_stages(F, xs, us, params) -> AffineModel:
    return jax.vmap(linearize, in_axes=(None, 0, 0, None))(F, xs, us, params)


_stage_models = traced_once(_linearize_stages)


def rollout(F: DiscreteModel, x0: jax.Array, us: jax.Array, params: Any) -> jax.Array:
    """States `(N + 1, nx)` of `F` from `x0` under inputs `us: (N, nu)` (row 0 is `x0`)."""
    check_rollout(F, x0, us)

    def body(x, u):
        x_next = F(x, u, params)
        return x_next, x_next

    _, xs = jax.lax.scan(body, x0, us)
    return jax.numpy.concatenate([x0[None], xs])


# Argument checks ----------------------------------------------------------------------


def check_model_call(F: Callable, x, u, xs_name="x", us_name="u", trajectory=False) -> None:
    """`F` callable; `x, u` 1-D (or `(N, nx)`, `(N, nu)` of equal `N` for a trajectory)."""
    checks.callable_("F", F)
    ndim = 2 if trajectory else 1
    x = checks.as_array(xs_name, x, ndim=ndim)
    u = checks.as_array(us_name, u, ndim=ndim)
    if trajectory and np.shape(x)[0] != np.shape(u)[0]:
        raise ValueError(
            f"{xs_name} and {us_name}: expected the same number of stages, got "
            f"{np.shape(x)} and {np.shape(u)}"
        )
    checks.finite(xs_name, x)
    checks.finite(us_name, u)


def check_rollout(F: Callable, x0, us) -> None:
    """`F` callable, `x0: (nx,)`, `us: (N, nu)`, finite where concrete."""
    checks.callable_("F", F)
    checks.as_array("x0", x0, ndim=1)
    checks.as_array("us", us, ndim=2)
    checks.finite("x0", x0)
    checks.finite("us", us)
