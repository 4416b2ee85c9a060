"""Sampled linearization error and Hessian norms of the arm's nominal model against the bounds.

At a linearization point `zbar = (xbar, ubar)` (uniform in the arm's box) the affine model is
`F(x, u) ~= A x + B u + c` (`linearize`), and the remainder
`rho(x, u) = ||F(x, u) - (A x + B u + c)||` is sampled at pairs within one control interval of
the point: `||x - xbar|| <= dx` (uniform in the ball; `dx` the largest one-sample motion
`sup ||F(x, u) - x||`) and `||u - ubar|| <= du` (`du` the input box's diameter: any admissible
input). Against:

* the Taylor bound `bounds.taylor_remainder_bound(eta_H, dx, du) = 1/2 eta_H (dx^2 + du^2)`;
* the paper's eta_2 (`bounds.paper_linearization_bound`) `||Omega|| + eta_H (l1 dx + l2 du)`,
  with `Omega` the affine term the paper drops (`||c||`, sampled max over the box: large,
  since `c` carries `-N th` for the nilpotent part `N` of `A`) or with `Omega = 0` (the form
  left when the model keeps `c`).

The Hessian check samples `bounds.hessian_norm` at fresh points of the box against the
estimated `eta_H` (RK4), and the Euler model's Hessian against `arm.arm_hessian_bound`.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..arm import model as arm
from ..bounds import (
    hessian_norm,
    lipschitz_constants,
    paper_linearization_bound,
    sample_box,
    taylor_remainder_bound,
)
from ..dynamics import euler
from ..linearize import linearize
from .deviation import DeviationSetup, arm_bound_box, nominal_model


class LinearizationCheck(NamedTuple):
    """`errors: (P * S,)` sampled remainders; `dx, du` step radii; `taylor` the Taylor bound;
    `eta_2_paper` the paper's eta_2 with `Omega = max ||c||` and `eta_2_paper_no_omega` with
    `Omega = 0`; `omega_norm`, `l1`, `l2` the numbers inside them."""

    errors: np.ndarray
    dx: float
    du: float
    taylor: float
    eta_2_paper: float
    eta_2_paper_no_omega: float
    omega_norm: float
    l1: float
    l2: float


class HessianCheck(NamedTuple):
    """Sampled Hessian norms `rk4: (n,)`, `euler: (n,)` against `eta_H` (estimated, RK4) and
    `euler_proven` (`arm.arm_hessian_bound`)."""

    rk4: np.ndarray
    euler: np.ndarray
    eta_H: float
    euler_proven: float


def _ball(key, n, dim, radius, dtype):
    k1, k2 = jax.random.split(key)
    d = jax.random.normal(k1, (n, dim), dtype)
    d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    return radius * jax.random.uniform(k2, (n, 1), dtype) ** (1.0 / dim) * d


def _remainders(F, params, xbar, ubar, dxs, dus):
    model = linearize(F, xbar, ubar, params)

    def one(dx, du):
        x, u = xbar + dx, ubar + du
        return jnp.linalg.norm(F(x, u, params) - (model.A @ x + model.B @ u + model.c))

    return jax.vmap(one)(dxs, dus), jnp.linalg.norm(model.c)


def linearization_check(
    setup: DeviationSetup, key, points: int = 200, pairs: int = 50, bound_samples: int = 5000
) -> LinearizationCheck:
    """Remainders at `points` linearization points times `pairs` nearby pairs (vmapped)."""
    F, params = nominal_model(setup.delta), setup.params
    box = arm_bound_box(params)
    dtype = params.lengths.dtype
    kp, kx, ku, kl, ks = jax.random.split(key, 5)
    xbar, ubar = sample_box(kp, box, points)
    step = jax.jit(jax.vmap(lambda x, u: jnp.linalg.norm(F(x, u, params) - x)))
    xs, us = sample_box(ks, box, bound_samples)
    dx = float(jnp.max(step(xs, us)))
    du = float(jnp.linalg.norm(box.u_upper - box.u_lower))
    nx, nu = box.x_lower.size, box.u_lower.size
    dxs = _ball(kx, points * pairs, nx, dx, dtype).reshape(points, pairs, nx)
    dus = _ball(ku, points * pairs, nu, du, dtype).reshape(points, pairs, nu)
    run = jax.jit(jax.vmap(lambda a, b, c, d: _remainders(F, params, a, b, c, d)))
    errors, omegas = run(xbar, ubar, dxs, dus)
    affine = jax.jit(jax.vmap(lambda x, u: jnp.linalg.norm(linearize(F, x, u, params).c)))
    omega = float(jnp.maximum(jnp.max(omegas), jnp.max(affine(xs, us))))
    l1, l2 = lipschitz_constants(F, params, box, kl, bound_samples)
    eta_H = float(setup.eta_H)
    l1, l2 = float(l1.value), float(l2.value)
    return LinearizationCheck(
        np.asarray(errors).ravel(),
        dx,
        du,
        float(taylor_remainder_bound(eta_H, dx, du)),
        float(paper_linearization_bound(omega, eta_H, l1, l2, dx, du)),
        float(paper_linearization_bound(0.0, eta_H, l1, l2, dx, du)),
        omega,
        l1,
        l2,
    )


def hessian_check(setup: DeviationSetup, key, samples: int = 5000) -> HessianCheck:
    """Hessian norms of the RK4 and Euler models at `samples` fresh points of the box."""
    params, delta = setup.params, setup.delta
    box = arm_bound_box(params)
    xs, us = sample_box(key, box, samples)
    norms = {}
    for name, F in (("rk4", nominal_model(delta)), ("euler", euler(arm.vector_field, delta))):
        fn = jax.jit(jax.vmap(lambda x, u, F=F: hessian_norm(F, x, u, params)))
        norms[name] = np.asarray(fn(xs, us))
    proven = arm.arm_hessian_bound(params, math.pi / 16, delta)
    return HessianCheck(norms["rk4"], norms["euler"], float(setup.eta_H), proven)
