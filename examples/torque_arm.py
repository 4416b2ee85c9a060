"""A torque-driven planar 2-link arm in a gravity field, through the three controllers.

    python examples/torque_arm.py                 # horizon 20, 80 samples of 0.05 s
    python examples/torque_arm.py --plot figures  # also jaxmpc.plot_run's figure per level
    python examples/torque_arm.py --quick         # horizon 8, 30 samples (the tests' size)

State `x = (q1, q2, dq1, dq2)` (relative joint angles, rad, and their rates, rad/s), input
`u = (tau1, tau2)` (N m), `|tau| <= 1`, `|dq| <= 1`, `|q| <= 2`. Uniform rods of mass 1 kg and
length 0.5 m, joint damping 0.1 N m s, gravity 0.5 m/s^2 in the plane (an inclined table):

    M(q) ddq + c(q, dq) + g(q) + b dq = tau.

The nominal model is one RK4 step of 0.05 s; the plant is the same step plus an additive
disturbance on the whole state (`||w|| <= eta_1`): no model mismatch (four RK4 steps of
0.0125 s differ from one by up to 1.3e-3 over the box, twenty times what the tube can
cover). The input reference and the safe input are gravity compensation (`g(q_goal)`,
`g(q0)`), not zero: a zero torque lets the arm fall. Prints one JSON line per controller
(metrics against the reference) and the largest disturbance the tube covers, at a
disturbance below it and at one above it.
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

MASS, LENGTH, DAMPING, GRAVITY = 1.0, 0.5, 0.1, 0.5
DELAY = 2
DELTA = 0.05
X0 = np.array([-1.0, 0.5, 0.0, 0.0])
GOAL = np.array([0.5, 0.8, 0.0, 0.0])


def gravity(q):
    """`g(q): (2,)`, the torques that hold the arm still at `q: (2,)`."""
    lc = 0.5 * LENGTH
    c1, c12 = jnp.cos(q[0]), jnp.cos(q[0] + q[1])
    return GRAVITY * MASS * jnp.stack([(lc + LENGTH) * c1 + lc * c12, lc * c12])


def vector_field(x, u, p):
    """`dx/dt: (4,)` of the arm at `x: (4,)`, `u: (2,)`."""
    del p
    q, dq = x[:2], x[2:]
    m, l, lc, inertia = MASS, LENGTH, 0.5 * LENGTH, MASS * LENGTH**2 / 12
    c2, s2 = jnp.cos(q[1]), jnp.sin(q[1])
    m11 = 2 * inertia + m * lc**2 + m * (l**2 + lc**2 + 2 * l * lc * c2)
    m12 = inertia + m * (lc**2 + l * lc * c2)
    m22 = inertia + m * lc**2
    h = m * l * lc * s2
    coriolis = jnp.stack([-h * (2 * dq[0] * dq[1] + dq[1] ** 2), h * dq[0] ** 2])
    rhs = u - coriolis - gravity(q) - DAMPING * dq
    det = m11 * m22 - m12**2
    ddq = jnp.stack([m22 * rhs[0] - m12 * rhs[1], m11 * rhs[1] - m12 * rhs[0]]) / det
    return jnp.concatenate([dq, ddq])


def make_problem(horizon: int, bound_samples: int = 20_000, eta_1: float = 0.0, **options):
    """The `Problem` of the arm (`options`: more `jaxmpc.setup` arguments)."""
    bound = np.array([2.0, 2.0, 1.0, 1.0])
    return setup(
        rk4(vector_field, DELTA),
        x_ref=GOAL,
        u_ref=np.asarray(gravity(GOAL[:2])),
        u_safe=np.asarray(gravity(X0[:2])),
        x_lower=-bound,
        x_upper=bound,
        u_lower=-np.ones(2),
        u_upper=np.ones(2),
        Q=np.diag([1.0, 1.0, 0.1, 0.1]),
        R=0.1 * np.eye(2),
        horizon=horizon,
        delta=DELTA,
        eta_1=eta_1,
        bound_samples=bound_samples,
        **options,
    )


def plant() -> Plant:
    """The nominal RK4 step plus the additive disturbance `w: (4,)`."""
    return additive_plant(rk4(vector_field, DELTA), nx=4, nu=2)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--plot", metavar="DIR", help="write jaxmpc.plot_run's figures there")
    args = parser.parse_args(argv)
    horizon, steps, samples = (8, 30, 2_000) if args.quick else (20, 80, 20_000)
    problem = make_problem(horizon, samples)
    print(f"terminal: {problem.terminal}; bounds {problem.label}")
    compiled = run_levels(
        "torque_arm",
        problem,
        plant(),
        X0,
        steps,
        DELAY,
        args.plot,
        state_names=["q1", "q2", "dq1", "dq2"],
        input_names=["tau1", "tau2"],
    )
    return problem, compiled


if __name__ == "__main__":
    main()
