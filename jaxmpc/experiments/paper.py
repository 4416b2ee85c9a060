"""The paper's Section V as functions: run a task with the three controllers, time them.

`run_task` builds the problem, jits one closed loop per controller (the reference is a traced
parameter, so both tasks share the compiled loop), runs it under a seeded disturbance, and
returns trajectories, metrics and timings. The CLI and the demo are thin over this.
"""

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import codegen
from ..arm import model as arm
from ..arm.tasks import arm_setup, make_task
from ..control import Controller, ideal_mpc, smooth_mpc, time_triggered_mpc
from ..plants.analytic import analytic_arm_plant
from ..report import time_call
from ..simulate import Trajectory, sample_disturbance, simulate
from ..spec import MPCSpec
from .metrics import episode_metrics

PAPER_CONTROLLERS = ("ideal", "time-triggered", "smooth")
"""The three controllers of the paper's Section V (the default of `run_task`, the real-time
study and the MJX runs)."""
CONTROLLERS = ("ideal", "time-triggered", "time-triggered (soft)", "smooth")
"""The demo's rows: the paper's three and the soft-constrained time-triggered baseline, by the
names `make_controller` takes."""
NAMES = ("ideal", "ideal (soft)", "time-triggered", "time-triggered (soft)", "smooth")
"""Every name `make_controller` takes: a baseline's soft-constrained variant is its name with
" (soft)" (`SOFT_STATE_WEIGHT`). The soft ideal MPC is not in the demo: its QPs, with a slack
per state row, cost about 20 times the hard ones at every sample."""
SOFT_STATE_WEIGHT = 1e4
"""The soft baselines' L1 weight on a state-row violation (`MPCSpec.soft_state_weight`, rad
of joint angle): cost per radian outside the joint box and sample, far above the hard OCP's
state-row multipliers on the arm's tasks, so the penalty is exact where the hard OCP is
feasible (at the states where the hard time-triggered MPC of seed 0 solves, both tasks, its
feasible OCPs' multipliers are at most 0.036 and the soft plans equal the hard ones to 1.3e-13),
and above the stage costs they compete with (about 0.1 per sample)."""
# The paper's solve times at delta = 0.1 s: 2.8 s for the nonlinear OCP, 0.3 s for the linear.
PAPER_DELAYS = {
    "ideal": 0,
    "ideal (soft)": 0,
    "time-triggered": 28,
    "time-triggered (soft)": 28,
    "smooth": 3,
}
"""The delay `m` (samples of 0.1 s) of each controller at the paper's solve times."""
PAPER_TABLE_I = {
    "time-triggered": {"single_s": 2.8, "whole_s": 840.0},
    "ideal": {"single_s": 2.5, "whole_s": 750.0},
    "smooth": {"single_s": 0.3, "whole_s": 90.0},
}


class Run(NamedTuple):
    controller: str
    delay: int
    trajectory: Trajectory
    metrics: dict
    timing: dict


def make_controller(name: str, spec: MPCSpec, delay: int | None = None, tube="robust"):
    """A controller by name (`NAMES`); `delay` defaults to the paper's (`PAPER_DELAYS`)."""
    if name not in NAMES:
        raise ValueError(f"controller must be one of {NAMES}, got {name!r}")
    delay = PAPER_DELAYS[name] if delay is None else delay
    if name.endswith(" (soft)"):
        name, spec = name[: -len(" (soft)")], spec._replace(soft_state_weight=SOFT_STATE_WEIGHT)
    if name == "ideal":
        if delay != 0:
            raise ValueError(f"the ideal MPC has no delay; got delay={delay!r}")
        return ideal_mpc(spec)
    if name == "time-triggered":
        return time_triggered_mpc(spec, delay)
    return smooth_mpc(spec, delay, tube)


def closed_loop(controller: Controller, plant):
    """The jitted closed loop `(x0, disturbances, params) -> Trajectory`."""
    return codegen.jit(lambda x0, w, params: simulate(controller, plant, x0, w, params))


def run_task(
    task_name: str,
    controllers=PAPER_CONTROLLERS,
    delays: dict | None = None,
    tube: str = "robust",
    steps: int = 300,
    seed: int = 0,
    eta_1: float = 0.001,
    disturbance: str = "uniform_ball",
    horizon: int = arm.PAPER_HORIZON,
    repeats: int = 3,
    loops: dict | None = None,
    progress=None,
    delta: float = arm.PAPER_DELTA,
) -> tuple[list[Run], object, object]:
    """Run `task_name` with each controller; returns `(runs, task, setup)`.

    `loops` caches compiled closed loops across calls (keyed by controller name and delay).
    `progress(message)` is called before each controller.
    """
    delays = {**PAPER_DELAYS, **(delays or {})}
    task = make_task(task_name, steps, horizon, delta=delta)
    setup = arm_setup(task.reference, eta_1=eta_1, horizon=horizon, delta=delta)
    plant = analytic_arm_plant(setup.spec.delta)
    loops = {} if loops is None else loops
    w = sample_disturbance(jax.random.key(seed), disturbance, eta_1, steps, arm.NX, jnp.float64)
    x0 = jnp.asarray(task.x0)
    runs = []
    for name in controllers:
        controller = make_controller(name, setup.spec, delays[name], tube)
        if progress is not None:
            progress(f"{task_name}: {controller.name}")
        key = (controller.name, steps, horizon, delta)
        if key not in loops:
            loops[key] = closed_loop(controller, plant)
        timing = time_call(loops[key], x0, w, setup.params, repeats=repeats)
        traj = loops[key](x0, w, setup.params)
        metrics = episode_metrics(traj, task.reference, setup.params, setup.spec.delta)
        solves = max(metrics["solves"], 1)
        timing = {
            **timing,
            "whole_run_s": timing["median_s"],
            "per_solve_s": timing["median_s"] / solves,
        }
        runs.append(Run(name, controller.delay, traj, metrics, timing))
    return runs, task, setup


def table_one(runs: list[Run], single_s: dict | None = None) -> list[dict]:
    """The paper's Table I next to ours, like for like.

    The paper's "single solution" is one OCP solve and its "whole solution" is 300 of them
    (840 = 300 x 2.8 s). Ours: `single_s[name]`, the median wall time of one online solve
    timed alone (`realtime.solve_seconds`), and 300 times it, beside the measured closed loop
    (all of its solves and the simulation, with its solve count) and the loop's ahead-of-time
    compile time."""
    rows = []
    for run in runs:
        if run.controller not in PAPER_TABLE_I:  # the soft baselines: not in the paper
            continue
        paper = PAPER_TABLE_I[run.controller]
        single = None if single_s is None else single_s.get(run.controller)
        rows.append(
            {
                "controller": run.controller,
                "paper_single_s": paper["single_s"],
                "paper_300x_single_s": paper["whole_s"],
                "ours_single_s": single,
                "ours_300x_single_s": None if single is None else 300.0 * single,
                "ours_loop_s": run.timing["whole_run_s"],
                "ours_loop_solves": run.metrics["solves"],
                "ours_loop_per_solve_s": run.timing["per_solve_s"],
                "ours_loop_compile_s": run.timing["compile_s"],
            }
        )
    return rows


def wall_clock() -> float:
    return time.perf_counter()
