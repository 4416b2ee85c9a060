"""Real-time mode: the delay `m` comes from this machine's own solve time.

A solve that takes `t` seconds at sampling interval `delta` occupies `m = ceil(t / delta)`
samples (`metrics.delay_samples`). `solve_seconds` times the online solve of a controller
(jitted, after compilation, median over states along a closed loop): OCP 1 by SQP for the
ideal and time-triggered MPC, the prediction + tightening + OCP 2 of a smooth-MPC period for
the smooth MPC. `realtime_study` runs the reaching task at fast sampling rates (as on a real
UR5 controller, 1-10 ms) with the delays measured there, so the effect of our own solve time
on the closed loop shows.
"""

import jax
import jax.numpy as jnp
import numpy as np

from ..arm.tasks import arm_setup, make_task
from ..control import smooth_mpc
from ..mpc import shift_guess
from ..plants.analytic import analytic_arm_plant
from ..report import time_call
from ..sqp import solve_nonlinear_ocp
from .metrics import delay_samples
from .paper import closed_loop, run_task


def solve_seconds(controller_name: str, setup, task, probes: int = 8, repeats: int = 5) -> float:
    """Median wall time (s) of one online solve of `controller_name` ('smooth' or an OCP-1
    controller), at `probes` states along an ideal-free smooth-MPC closed loop."""
    spec, params = setup.spec, setup.params
    plant = analytic_arm_plant(spec.delta)
    steps = min(task.reference.shape[0] - spec.horizon - 1, 60)  # probes from the first 6 s
    w = jnp.zeros((steps, 5), params.Q.dtype)
    traj = closed_loop(smooth_mpc(spec, 1), plant)(jnp.asarray(task.x0), w, params)
    index = np.linspace(0, steps - 1, probes).astype(int)
    states = np.asarray(traj.xs)[index]
    plans = np.asarray(traj.us)
    times = []
    if controller_name == "smooth":
        controller = smooth_mpc(spec, 1)
        step = jax.jit(controller.step)
        for x in states:
            state = controller.init(jnp.asarray(x), params)
            times.append(time_call(step, state, jnp.asarray(x), params, repeats=repeats))
    else:
        solve = jax.jit(
            lambda x, us, t: solve_nonlinear_ocp(
                spec, params, x, shift_guess(spec, params, x, us, 1), t
            )
        )
        for i, x in zip(index, states, strict=True):
            us = jnp.asarray(np.resize(plans[i:], (spec.horizon, spec.nu)))
            times.append(time_call(solve, jnp.asarray(x), us, int(i), repeats=repeats))
    return float(np.median([t["median_s"] for t in times]))


def measured_delay(controller_name: str, task_name: str, steps: int, delta: float = 0.1):
    """`(m, seconds)`: the delay in samples this machine's solve time gives at `delta`."""
    if controller_name == "ideal":
        return 0, 0.0
    task = make_task(task_name, min(steps, 60), delta=delta)
    setup = arm_setup(task.reference, delta=delta, bound_samples=2000)
    seconds = solve_seconds(controller_name, setup, task)
    return delay_samples(seconds, delta), seconds


def realtime_study(
    deltas=(0.001, 0.002, 0.005, 0.01),
    seconds: float = 3.0,
    seed: int = 0,
    eta_1: float = 0.001,
    progress=None,
) -> list[dict]:
    """For each sampling interval: measured solve times, the delays they imply, and the
    reaching task's closed-loop cost over `seconds` with those delays."""
    rows = []
    for delta in deltas:
        steps = int(round(seconds / delta))
        task = make_task("reaching", 80, delta=delta)
        setup = arm_setup(task.reference, delta=delta, eta_1=eta_1, bound_samples=2000)
        t_ocp1 = solve_seconds("time-triggered", setup, task)
        t_ocp2 = solve_seconds("smooth", setup, task)
        m_tt, m_smooth = delay_samples(t_ocp1, delta), delay_samples(t_ocp2, delta)
        runs, _, _ = run_task(
            "reaching",
            delays={"time-triggered": m_tt, "smooth": m_smooth},
            steps=steps,
            seed=seed,
            eta_1=eta_1,
            repeats=1,
            delta=delta,
            progress=progress,
        )
        costs = {run.controller: run.metrics["accumulated_cost"] for run in runs}
        rows.append(
            {
                "delta_ms": 1e3 * delta,
                "ocp1_solve_ms": 1e3 * t_ocp1,
                "ocp2_period_ms": 1e3 * t_ocp2,
                "delay_time_triggered": m_tt,
                "delay_smooth": m_smooth,
                "cost_ideal": costs["ideal"],
                "cost_time_triggered": costs["time-triggered"],
                "cost_smooth": costs["smooth"],
                "smooth_over_ideal": costs["smooth"] / costs["ideal"],
                "time_triggered_over_ideal": costs["time-triggered"] / costs["ideal"],
            }
        )
    return rows
