"""A planar quadrotor flown to a hover beside its start, through the three controllers.

    python examples/quadrotor.py                  # horizon 10, 60 samples of 0.05 s
    python examples/quadrotor.py --plot figures   # also jaxmpc.plot_run's figure per level
    python examples/quadrotor.py --quick          # horizon 8, 30 samples (the tests' size)

State `x = (y, z, phi, dy, dz, dphi)` (horizontal and vertical position m, roll rad, and their
rates), input `u = (T1, T2)` the two rotors' thrusts (N), `0.5 <= T <= 4.5`; `|y|, |z| <= 1`,
`|phi| <= 0.5`, `|dy|, |dz| <= 2`, `|dphi| <= 4`. Mass `m = 0.5` kg, arm `L = 0.15` m, inertia
`J = 0.005` kg m^2:

    m ddy = -(T1 + T2) sin(phi),  m ddz = (T1 + T2) cos(phi) - m g,  J ddphi = L (T2 - T1).

The input reference and the safe input are the hover thrusts `m g / 2` (a zero thrust is a
fall). The nominal model is one RK4 step of 0.05 s; the plant the same step plus an additive
disturbance on the whole state.
"""

import argparse
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _common import run_levels  # noqa: E402

from jaxmpc.dynamics import rk4  # noqa: E402
from jaxmpc.plant import Plant, additive_plant  # noqa: E402
from jaxmpc.problem import setup  # noqa: E402

MASS, ARM, INERTIA, GRAVITY = 0.5, 0.15, 0.005, 9.81
DELAY = 2
QUICK = (8, 30, 2_000)
"""The tests' size: horizon, samples simulated, samples for the bounds."""
DELTA = 0.05
X0 = np.array([-0.5, -0.3, 0.0, 0.0, 0.0, 0.0])
GOAL = np.zeros(6)
HOVER = np.full(2, MASS * GRAVITY / 2)
BOUND = np.array([1.0, 1.0, 0.5, 2.0, 2.0, 4.0])


def vector_field(x, u, p):
    """`dx/dt: (6,)` of the quadrotor at `x: (6,)`, `u: (2,)`."""
    del p
    phi = x[2]
    thrust = u[0] + u[1]
    ddy = -thrust * jnp.sin(phi) / MASS
    ddz = thrust * jnp.cos(phi) / MASS - GRAVITY
    ddphi = ARM * (u[1] - u[0]) / INERTIA
    return jnp.concatenate([x[3:], jnp.stack([ddy, ddz, ddphi])])


def make_problem(horizon: int, bound_samples: int = 20_000, eta_1: float = 0.0, **options):
    """The `Problem` of the quadrotor (`options`: more `jaxmpc.setup` arguments)."""
    return setup(
        rk4(vector_field, DELTA),
        x_ref=GOAL,
        u_ref=HOVER,
        u_safe=HOVER,
        x_lower=-BOUND,
        x_upper=BOUND,
        u_lower=np.full(2, 0.5),
        u_upper=np.full(2, 4.5),
        Q=np.diag([10.0, 10.0, 1.0, 1.0, 1.0, 0.1]),
        R=0.1 * np.eye(2),
        horizon=horizon,
        delta=DELTA,
        eta_1=eta_1,
        bound_samples=bound_samples,
        **options,
    )


def plant() -> Plant:
    """The nominal RK4 step plus the additive disturbance `w: (6,)`."""
    return additive_plant(rk4(vector_field, DELTA), nx=6, nu=2)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--plot", metavar="DIR", help="write jaxmpc.plot_run's figures there")
    args = parser.parse_args(argv)
    horizon, steps, samples = QUICK if args.quick else (10, 60, 20_000)
    problem = make_problem(horizon, samples)
    print(f"terminal: {problem.terminal}; bounds {problem.label}")
    compiled = run_levels(
        "quadrotor",
        problem,
        plant(),
        X0,
        steps,
        DELAY,
        args.plot,
        levels=(0.5, 0.9, 2.0),
        seeds=20,
        state_names=["y", "z", "phi", "dy", "dz", "dphi"],
        input_names=["T1", "T2"],
    )
    return problem, compiled


if __name__ == "__main__":
    main()
