"""Derivatives of one MPC solve with respect to its parameters, and a finite-difference check.

The OCP solution `U*(theta)` of the condensed QP is differentiated implicitly: `qp.solve_qp`
attaches the derivative of the active-set KKT system at the solution,

    [[H, A_a'], [A_a, 0]] d(z, y_a) = -(dH z + dg + dC' y, dC_a z - db_a),

(one LU, reused by every tangent, and transposed for reverse mode), `ocp.condense` is plain
array code, the terminal `P, K` come from `lqr.solve_dare`'s implicit (Stein-equation)
derivative and the linearization `A, B, c` from nested forward-mode AD. Hence `jax.jvp`,
`jax.grad`, `jax.jacfwd`/`jacrev` and `vmap` of them all work on

* `ocp_solution(spec, params, x0, guess, t)`: the linear OCP 2 of a tick (`mpc.solve_linear_ocp`)
  as a function of `params: MPCParams` (weights, bounds, reference, model parameters,
  disturbance bounds) and `x0`;
* `solve_lqocp(ocp)`: an `ocp.LQOCP` given directly, for parameters the tick computes itself
  (the terminal weight `P`, the affine model).

At a strictly complementary solution this is the exact derivative. Where a bound is weakly
active (zero multiplier) the solution is only directionally differentiable; the QP counts such
rows as inactive. `sqp.solve_nonlinear_ocp` (OCP 1) carries the implicit derivative of its
converged plan (a `custom_jvp` at the KKT point: all modes, `jaxmpc.sqp`).
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .mpc import OCPSolution, solve_linear_ocp
from .ocp import LQOCP, Prediction, condense, expand
from .solvers.qp import QPSolution, solve_qp
from .spec import MPCParams, MPCSpec

__all__ = ["GradientCheck", "LQOCPSolution", "check_gradient", "ocp_solution", "solve_lqocp"]


class LQOCPSolution(NamedTuple):
    """`plan`: states `(N + 1, nx)` and inputs `(N, nu)` through the OCP's affine model;
    `qp`: the condensed QP's solution (`status` 0 when solved)."""

    plan: Prediction
    qp: QPSolution


class GradientCheck(NamedTuple):
    """Directional derivative of a scalar function along `direction`: `autodiff` (from
    `jax.grad` or `jax.jvp`), `finite_difference` (central), `rel_error` between them."""

    autodiff: jax.Array
    finite_difference: jax.Array
    rel_error: jax.Array
    direction: Any


def ocp_solution(
    spec: MPCSpec,
    params: MPCParams,
    x0: jax.Array,
    guess: Prediction,
    t=0,
    x_tight: jax.Array | None = None,
    u_tight: jax.Array | None = None,
) -> OCPSolution:
    """The linear OCP 2 at `x0: (nx,)`, linearized along `guess` (held fixed), as a
    differentiable function of `params` and `x0`; tightenings `(N, nx)`, `(N, nu)` default to 0.

    Same result as `mpc.solve_linear_ocp`; this is the entry point that the tests pin for
    differentiation (`jax.jacrev(lambda p: ocp_solution(spec, p, x0, guess).plan.us)(params)`).
    """
    N = spec.horizon
    dtype = jnp.result_type(x0, guess.xs)
    x_tight = jnp.zeros((N, spec.nx), dtype) if x_tight is None else x_tight
    u_tight = jnp.zeros((N, spec.nu), dtype) if u_tight is None else u_tight
    return solve_linear_ocp(spec, params, x0, guess, t, x_tight, u_tight)


def solve_lqocp(
    ocp: LQOCP, state_rows: tuple[int, ...] | None = None, max_iter: int = 50, tol: float = 1e-9
) -> LQOCPSolution:
    """Condense and solve an `LQOCP`; the plan is differentiable w.r.t. every field (model
    `A, B, c`, `Q, R, P`, `x0`, references, bounds)."""
    qp = solve_qp(condense(ocp, state_rows), max_iter=max_iter, tol=tol)
    return LQOCPSolution(expand(ocp, qp.z), qp)


def check_gradient(f, x, key, h: float = 1e-5, mode: str = "reverse", direction=None):
    """Compare the derivative of scalar `f` at the pytree `x` along a random unit direction
    (or `direction`) with the central difference `(f(x + h v) - f(x - h v)) / 2h`.

    `mode="reverse"` uses `jax.grad`, `"forward"` uses `jax.jvp`. Integer leaves of `x` are
    held fixed. Returns a `GradientCheck`.
    """
    if mode not in ("reverse", "forward"):
        raise ValueError(f"mode must be 'reverse' or 'forward', got {mode!r}")
    leaves, tree = jax.tree.flatten(x)
    if direction is None:
        keys = jax.random.split(key, len(leaves))
        direction = [
            jax.random.normal(k, jnp.shape(v), jnp.result_type(v))
            if jnp.issubdtype(jnp.result_type(v), jnp.floating)
            else jnp.zeros_like(v)
            for k, v in zip(keys, leaves, strict=True)
        ]
        norm = jnp.sqrt(sum(jnp.sum(d**2) for d in direction))
        direction = jax.tree.unflatten(tree, [d / norm for d in direction])

    def shifted(s):
        def move(a, d):
            return a + s * d if jnp.issubdtype(jnp.result_type(a), jnp.floating) else a

        return jax.tree.map(move, x, direction)

    if mode == "reverse":
        grad = jax.grad(f)(x)
        autodiff = sum(
            jnp.sum(g * d)
            for g, d in zip(jax.tree.leaves(grad), jax.tree.leaves(direction), strict=True)
        )
    else:
        autodiff = jax.jvp(f, (x,), (direction,))[1]
    fd = (f(shifted(h)) - f(shifted(-h))) / (2.0 * h)
    scale = jnp.maximum(jnp.abs(fd), jnp.abs(autodiff))
    rel = jnp.abs(autodiff - fd) / jnp.maximum(scale, 1e-300)
    return GradientCheck(autodiff, fd, rel, direction)
