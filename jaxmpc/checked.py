"""Value checks that act under `jit`, through `jax.experimental.checkify`.

The argument checks (`_checks`) inspect values only where they are concrete: under `jit`
they see tracers and pass, so a negative disturbance bound or crossed bounds would go
unnoticed. `value_checks(spec, params, x0)` states the same conditions as `checkify.check`s,
and `checked(fn)` runs a function under `checkify.checkify` and raises the first failed
check as a `ValueError` naming the argument:

    run = checked(jax.jit(lambda params, ws: (value_checks(spec, params, x0),
                                              simulate(controller, plant, x0, ws, params))[1]))
    traj = run(params, ws)          # ValueError: params.eta_w: expected >= 0, got -0.001

Without `checkify`, a `checkify.check` cannot be staged: call `value_checks` only inside
`checked` (or your own `checkify.checkify`). Dtypes and shapes are static: they are checked
eagerly, also under `jit`, by the entry points themselves.
"""

import functools

import jax.numpy as jnp
from jax.experimental import checkify

from .spec import MPCParams, MPCSpec


def value_checks(spec: MPCSpec, params: MPCParams, x0=None) -> None:
    """`checkify.check`s: `eta_w, eta_H >= 0`, `curvature >= 0`, ordered bounds, finite
    reference and weights, and `x0: (nx,)` finite and inside the bounds on `spec.state_rows`."""
    rows = jnp.asarray(spec.state_rows, int)

    def check(ok, message, **values):
        checkify.check(jnp.all(ok), message, **values)

    check(params.eta_w >= 0, "params.eta_w: expected >= 0, got {v}", v=params.eta_w)
    check(params.eta_H >= 0, "params.eta_H: expected >= 0, got {v}", v=params.eta_H)
    check(params.curvature >= 0, "params.curvature: expected >= 0, got {v}", v=params.curvature)
    check(
        params.x_lower <= params.x_upper,
        "params.x_lower <= params.x_upper expected elementwise, got {lo} and {hi}",
        lo=params.x_lower,
        hi=params.x_upper,
    )
    check(
        params.u_lower <= params.u_upper,
        "params.u_lower <= params.u_upper expected elementwise, got {lo} and {hi}",
        lo=params.u_lower,
        hi=params.u_upper,
    )
    for name in ("reference", "Q", "R"):
        value = getattr(params, name)
        check(jnp.isfinite(value), f"params.{name}: expected finite values")
    if x0 is not None:
        check(jnp.isfinite(x0), "x0: expected finite values, got {x}", x=x0)
        inside = (x0[rows] >= params.x_lower[rows]) & (x0[rows] <= params.x_upper[rows])
        check(inside, "x0: expected inside the state bounds on spec.state_rows, got {x}", x=x0)


def checked(fn):
    """`fn` under `checkify.checkify(errors=user_checks)`; a failed check raises
    `ValueError` with its message (the result is returned otherwise)."""

    checkified = checkify.checkify(fn, errors=checkify.user_checks)

    @functools.wraps(fn)
    def run(*args, **kwargs):
        error, out = checkified(*args, **kwargs)
        message = error.get()
        if message is not None:
            raise ValueError(message)
        return out

    return run
