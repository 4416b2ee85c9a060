"""The keyword arguments of a small `jaxmpc.setup` problem, shared by the setup tests."""

import numpy as np

DELTA = 0.1


def setup_kwargs(nx, nu, horizon=5, **extra):
    """Unit box bounds, identity `Q`, `0.1 I` `R`, zero reference, `DELTA` sampling and 200
    bound samples for an `nx`-state, `nu`-input model; `extra` overrides any of them."""
    base = dict(
        x_ref=np.zeros(nx),
        x_lower=-np.ones(nx),
        x_upper=np.ones(nx),
        u_lower=-np.ones(nu),
        u_upper=np.ones(nu),
        Q=np.eye(nx),
        R=0.1 * np.eye(nu),
        horizon=horizon,
        delta=DELTA,
        bound_samples=200,
    )
    base.update(extra)
    return base
