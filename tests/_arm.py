"""The paper arm's reaching problem and its compiled closed loops, built once per test process.

Compilation is most of the suite's time: tests that need the same closed loop (same
controller, delay, tube, batch size and shapes) take it from here, so it is traced and compiled
once per process (and, through the persistent cache, once per machine). Modules that use them
carry `pytest.mark.xdist_group(GROUP)` (with `--dist loadgroup` in the pytest options), so one
worker runs them all.
"""

import functools

import jax
import jax.numpy as jnp

from jaxmpc.arm import model as arm
from jaxmpc.arm import tasks
from jaxmpc.control import smooth_mpc
from jaxmpc.experiments.montecarlo import batched_closed_loop
from jaxmpc.experiments.paper import closed_loop, make_controller
from jaxmpc.mpc import cold_guess
from jaxmpc.plants.analytic import analytic_arm_plant
from jaxmpc.sqp import solve_nonlinear_ocp

HORIZON, STEPS, BATCH = 10, 24, 8
GROUP = "arm_loops"


@functools.cache
def reaching():
    """`(task, setup)`: the reaching task (`STEPS` samples) and its setup (`HORIZON`)."""
    task = tasks.reaching_task(STEPS, HORIZON)
    return task, tasks.arm_setup(task.reference, horizon=HORIZON, bound_samples=2000)


@functools.cache
def plant():
    """The exact sampled arm (`analytic_arm_plant`)."""
    return analytic_arm_plant(arm.PAPER_DELTA)


@functools.cache
def controller(name: str, delay: int | None = None, tube: str = "robust"):
    """`make_controller(name, spec, delay, tube)`; `"smooth-converged"`: the smooth MPC whose
    SQP runs to convergence (`smooth_mpc(..., converge=True)`)."""
    _, setup = reaching()
    if name == "smooth-converged":
        return smooth_mpc(setup.spec, delay, tube, converge=True)
    return make_controller(name, setup.spec, delay, tube)


@functools.cache
def loop(name: str, delay: int | None = None, tube: str = "robust"):
    """Jitted `(x0, ws: (STEPS, nx), params) -> Trajectory`."""
    return closed_loop(controller(name, delay, tube), plant())


@functools.cache
def batched(name: str, delay: int | None = None, tube: str = "robust"):
    """Jitted `(x0, ws: (BATCH, STEPS, nx), params) -> Trajectory` (leading batch axis)."""
    return batched_closed_loop(controller(name, delay, tube), plant())


@functools.cache
def init(name: str, delay: int | None = None, tube: str = "robust"):
    """Jitted `controller.init(x0, params)`."""
    return jax.jit(controller(name, delay, tube).init)


@functools.cache
def first_solve():
    """Jitted `(x0, params) -> OCPSolution`: OCP 1 at `x0` from the cold guess (what
    every controller's first solve starts from)."""
    spec = reaching()[1].spec
    return jax.jit(lambda x, p: solve_nonlinear_ocp(spec, p, x, cold_guess(spec, p, x), 0))


def x0():
    """The reaching task's initial state, `(nx,)`."""
    task, _ = reaching()
    return jnp.asarray(task.x0)
