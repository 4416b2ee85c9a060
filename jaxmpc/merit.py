"""The SQP's exact-penalty merit (`jaxmpc.sqp`, step 3): the violations of the state rows
by a rollout and by the linearized rows, and the Armijo backtracking line search on it."""

import jax
import jax.numpy as jnp
import numpy as np

from .spec import MPCSpec

ARMIJO = 1e-4
"""The fraction of the predicted merit decrease a step must achieve."""


def violation(spec: MPCSpec, ocp, xs) -> jax.Array:
    """Sum of the violations of `ocp`'s (tightened) state bounds on `spec.state_rows` by
    `xs: (N + 1, nx)` at stages `1..N`."""
    rows = np.asarray(spec.state_rows, np.int64)
    x = xs[1:, rows]
    return jnp.sum(
        jnp.maximum(ocp.x_lower[:, rows] - x, 0.0) + jnp.maximum(x - ocp.x_upper[:, rows], 0.0)
    )


def linearized_violation(qp, z) -> jax.Array:
    """Sum of the violations of the condensed rows `l <= C z <= u` by `z`."""
    Cz = qp.C @ z
    return jnp.sum(jnp.maximum(qp.l - Cz, 0.0) + jnp.maximum(Cz - qp.u, 0.0))


def line_search(merit, merit0, slope, us, d, halvings: int):
    """The first `alpha = 1, 1/2, ..., 2^-halvings` with `merit(us + alpha d) <= merit0 +
    ARMIJO alpha slope` (plus rounding; else the last): `(alpha, plan, merit)`. `merit(us)`
    returns `(value, plan)`."""
    dtype = us.dtype
    slack = 10 * jnp.finfo(dtype).eps * (1 + jnp.abs(merit0))

    def trial(alpha):
        value, plan = merit(us + alpha * d)
        return value, plan, value <= merit0 + ARMIJO * alpha * slope + slack

    def cond(carry):
        i, _, _, _, accepted = carry
        return (i < halvings) & ~accepted

    def body(carry):
        i, alpha, _, _, _ = carry
        alpha = alpha / 2
        return (i + 1, alpha, *trial(alpha))

    one = jnp.asarray(1.0, dtype)
    _, alpha, value, plan, _ = jax.lax.while_loop(cond, body, (jnp.int32(0), one, *trial(one)))
    return alpha, plan, value
