"""A unicycle driven to a pose beside its start, through the three controllers.

    python examples/unicycle.py                   # horizon 20, 60 samples of 0.1 s
    python examples/unicycle.py --plot figures    # also jaxmpc.plot_run's figure per level
    python examples/unicycle.py --quick           # horizon 8, 30 samples (the tests' size)

State `x = (px, py, heading)` (m, m, rad), input `u = (v, omega)` (m/s, rad/s) with
`|v| <= 0.5`, `|omega| <= 1`; `px, py` in `[-1, 2]`, `|heading| <= pi`:

    d/dt (px, py, heading) = (v cos heading, v sin heading, omega).

At rest the linearization has `A = I` and `B` without a sideways column: the sideways mode is
uncontrollable with eigenvalue 1, so the Riccati equation has no stabilizing solution and the
DARE terminal would fail on every solve (`TERMINAL_FAILED`). `setup` detects it at the goal
and falls back to the LQR on the controllable subspace (`terminal="reduced"`, with a
warning). The nominal model is one RK4 step of 0.1 s, the plant ten RK4 steps of 0.01 s (the
mismatch is estimated) plus an additive disturbance.
"""

import argparse
import sys
import warnings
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

DELAY = 2
DELTA = 0.1
X0 = np.array([0.0, 0.0, 0.0])
GOAL = np.array([1.0, 0.5, 0.0])


def vector_field(x, u, p):
    """`dx/dt: (3,)` at `x: (3,)`, `u: (2,)`."""
    del p
    return jnp.stack([u[0] * jnp.cos(x[2]), u[0] * jnp.sin(x[2]), u[1]])


def make_problem(horizon: int, bound_samples: int = 20_000, eta_1: float = 0.0, **options):
    """The unicycle's `Problem` (a warning says the terminal fell back to `reduced`;
    `options`: more `jaxmpc.setup` arguments)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore" if __name__ != "__main__" else "default")
        return setup(
            rk4(vector_field, DELTA),
            x_ref=GOAL,
            x_lower=np.array([-1.0, -1.0, -np.pi]),
            x_upper=np.array([2.0, 2.0, np.pi]),
            u_lower=np.array([-0.5, -1.0]),
            u_upper=np.array([0.5, 1.0]),
            Q=np.diag([1.0, 1.0, 0.1]),
            R=0.1 * np.eye(2),
            horizon=horizon,
            delta=DELTA,
            eta_1=eta_1,
            plant_model=rk4(vector_field, DELTA, substeps=10),
            bound_samples=bound_samples,
            **options,
        )


def plant() -> Plant:
    """Ten RK4 steps of 0.01 s plus the additive disturbance `w: (3,)`."""
    return additive_plant(rk4(vector_field, DELTA, substeps=10), nx=3, nu=2)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--plot", metavar="DIR", help="write jaxmpc.plot_run's figures there")
    args = parser.parse_args(argv)
    horizon, steps, samples = (8, 30, 2_000) if args.quick else (20, 60, 20_000)
    problem = make_problem(horizon, samples)
    mismatch = float(np.asarray(problem.mismatch.value))
    print(f"terminal: {problem.terminal}; bounds {problem.label}; mismatch {mismatch:.3g}")
    compiled = run_levels(
        "unicycle",
        problem,
        plant(),
        X0,
        steps,
        DELAY,
        args.plot,
        state_names=["px", "py", "heading"],
        input_names=["v", "omega"],
    )
    return problem, compiled


if __name__ == "__main__":
    main()
