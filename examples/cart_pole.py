"""A cart-pole balanced upright from a 0.2 rad tilt, through the three controllers.

    python examples/cart_pole.py                  # horizon 15, 80 samples of 0.05 s
    python examples/cart_pole.py --plot figures   # also jaxmpc.plot_run's figure per level
    python examples/cart_pole.py --quick          # horizon 15, 40 samples (the tests' size)
    python examples/cart_pole.py --horizons 5 10 15 20   # only the bound at each horizon

State `x = (p, theta, dp, dtheta)` (cart position m, pole angle from upright rad, and their
rates), input `u = (F,)` the force on the cart (N), `|F| <= 5`; the track `|p| <= 0.5`,
`|theta| <= 0.6`, `|dp| <= 2`, `|dtheta| <= 4`. A point mass `m = 0.1` kg on a massless pole
of length `l = 0.5` m, a cart of `M = 1` kg:

    (M + m) ddp + m l cos(theta) ddtheta - m l sin(theta) dtheta^2 = F
    cos(theta) ddp + l ddtheta - g sin(theta) = 0.

Upright is unstable: a zero force lets the pole fall, so a tube built along a zero-input
guess is far from the closed loop's (`jaxmpc.smooth_mpc` builds its first tube along the
solved plan). The nominal model is one RK4 step of 0.05 s; the plant the same step plus an
additive disturbance on the whole state. The bound falls steeply with the horizon (the
tube's growth over the horizon; `--horizons`, and docs/own_model.md, "When the tube does not
settle").
"""

import argparse
import json
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _common import run_levels  # noqa: E402

from jaxmpc.disturbance import largest_disturbance  # noqa: E402
from jaxmpc.dynamics import rk4  # noqa: E402
from jaxmpc.plant import Plant, additive_plant  # noqa: E402
from jaxmpc.problem import setup  # noqa: E402

CART, POLE, LENGTH, GRAVITY = 1.0, 0.1, 0.5, 9.81
DELAY = 2
QUICK = (15, 40, 2_000)
"""The tests' size: horizon, samples simulated, samples for the bounds."""
DELTA = 0.05
X0 = np.array([0.0, 0.2, 0.0, 0.0])
GOAL = np.zeros(4)
BOUND = np.array([0.5, 0.6, 2.0, 4.0])
FORCE = 5.0


def vector_field(x, u, p):
    """`dx/dt: (4,)` of the cart-pole at `x: (4,)`, `u: (1,)`."""
    del p
    theta, dtheta = x[1], x[3]
    s, c = jnp.sin(theta), jnp.cos(theta)
    ddp = (u[0] + POLE * LENGTH * s * dtheta**2 - POLE * GRAVITY * s * c) / (CART + POLE * s**2)
    ddtheta = (GRAVITY * s - c * ddp) / LENGTH
    return jnp.stack([x[2], dtheta, ddp, ddtheta])


def make_problem(horizon: int, bound_samples: int = 20_000, eta_1: float = 0.0, **options):
    """The `Problem` of the cart-pole (`options`: more `jaxmpc.setup` arguments)."""
    return setup(
        rk4(vector_field, DELTA),
        x_ref=GOAL,
        x_lower=-BOUND,
        x_upper=BOUND,
        u_lower=-np.array([FORCE]),
        u_upper=np.array([FORCE]),
        Q=np.diag([1.0, 10.0, 0.1, 0.1]),
        R=0.01 * np.eye(1),
        horizon=horizon,
        delta=DELTA,
        eta_1=eta_1,
        bound_samples=bound_samples,
        **options,
    )


def plant() -> Plant:
    """The nominal RK4 step plus the additive disturbance `w: (4,)`."""
    return additive_plant(rk4(vector_field, DELTA), nx=4, nu=1)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--plot", metavar="DIR", help="write jaxmpc.plot_run's figures there")
    parser.add_argument("--horizons", type=int, nargs="+", help="print the bound at each")
    args = parser.parse_args(argv)
    if args.horizons:
        for horizon in args.horizons:  # from the start, and at the reference's rows only
            problem = make_problem(horizon)
            from_x0 = largest_disturbance(problem, DELAY, x0=X0).eta_1_max
            at_goal = largest_disturbance(problem, DELAY).eta_1_max
            print(json.dumps({"horizon": horizon, "eta_1_max": from_x0, "at_goal": at_goal}))
        return None, None
    horizon, steps, samples = QUICK if args.quick else (15, 80, 20_000)
    problem = make_problem(horizon, samples)
    print(f"terminal: {problem.terminal}; bounds {problem.label}")
    compiled = run_levels(
        "cart_pole",
        problem,
        plant(),
        X0,
        steps,
        DELAY,
        args.plot,
        levels=(0.5, 0.9, 2.0),
        seeds=20,
        state_names=["p", "theta", "dp", "dtheta"],
        input_names=["F"],
    )
    return problem, compiled


if __name__ == "__main__":
    main()
