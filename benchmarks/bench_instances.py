"""Benchmark instances: the reaching task, OCP-2 instances recorded along the smooth MPC's
closed loop, their condensed QPs exported to numpy, and random feasible batches.

An OCP-2 instance is exactly what `control.smooth_mpc` solves at a solve instant `t_k`
(every `m` samples): the predicted state `x*(t_k + m | t_k)`, the shifted plan as the
linearization guess, the reference time `t_k + m` and the robust-tube tightening. They are
recorded by wrapping the controller's `step` so that it also emits these inputs (computed with
the controller's own public helpers) and the plan the controller stored; `check_recording`
confirms that re-solving an instance reproduces that plan.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc.arm import model as arm
from jaxmpc.arm import tasks
from jaxmpc.control import Controller, ancillary_gain, rollout_with_feedback, smooth_mpc, tightening
from jaxmpc.experiments.paper import PAPER_DELAYS, closed_loop
from jaxmpc.mpc import (
    build_ocp,
    cold_guess,
    linearize_guess,
    shift_guess,
    solve_linear_ocp,
    terminal_weight,
)
from jaxmpc.ocp import Prediction, condense
from jaxmpc.plants.analytic import analytic_arm_plant
from jaxmpc.simulate import sample_disturbance
from jaxmpc.sqp import solve_nonlinear_ocp

QP_KEYS = ("H", "g", "C", "l", "u", "lb", "ub")


class Problem(NamedTuple):
    """The reaching task, its MPC setup (`tasks.ArmSetup`), plant and disturbance `(T, 5)`."""

    task: tasks.Task
    setup: tasks.ArmSetup
    plant: object
    w: jax.Array
    steps: int


class OCP2Instances(NamedTuple):
    """Stacked OCP-2 inputs (leading axis: instance): `x0: (K, 5)`, `guess_xs: (K, N + 1, 5)`,
    `guess_us: (K, N, 3)`, `t: (K,)`, `x_tight: (K, N, 5)`, `u_tight: (K, N, 3)`, and the
    controller's stored plan `plan_us: (K, N, 3)` with its `fallback: (K,)` flag."""

    x0: np.ndarray
    guess_xs: np.ndarray
    guess_us: np.ndarray
    t: np.ndarray
    x_tight: np.ndarray
    u_tight: np.ndarray
    plan_us: np.ndarray
    fallback: np.ndarray

    def args(self, k):
        """The traced arguments of `ocp2_function` for instance `k` (jax arrays)."""
        fields = (self.x0, self.guess_xs, self.guess_us, self.t, self.x_tight, self.u_tight)
        return tuple(jnp.asarray(f[k]) for f in fields)

    def __len__(self):
        return self.x0.shape[0]


def make_problem(steps=300, horizon=arm.PAPER_HORIZON, seed=0, bound_samples=20_000):
    """The paper's reaching task (float64) with a seeded uniform-ball disturbance."""
    task = tasks.reaching_task(steps, horizon)
    setup = tasks.arm_setup(task.reference, horizon=horizon, bound_samples=bound_samples)
    plant = analytic_arm_plant(setup.spec.delta)
    w = sample_disturbance(
        jax.random.key(seed), "uniform_ball", setup.eta_1, steps, arm.NX, jnp.float64
    )
    return Problem(task, setup, plant, w, steps)


def recording_controller(spec, delay=PAPER_DELAYS["smooth"], tube="robust") -> Controller:
    """`smooth_mpc(spec, delay, tube)` whose `step` also returns the OCP-2 inputs of a solve at
    this sample (mirroring `smooth_mpc`'s `solve`) and the plan it stored."""
    base, m = smooth_mpc(spec, delay, tube), delay

    def step(state, x, params):
        active = state.next.nominal
        gap = rollout_with_feedback(spec, params, x, active, state.next.K, m)
        x_pred = gap[0][m]
        guess = shift_guess(spec, params, x_pred, active.us, m)
        K = ancillary_gain(spec, params, x_pred)
        model = linearize_guess(spec, params, guess)
        tight = tightening(spec, params, gap, model, state.next.K, K, tube)
        u, new, info = base.step(state, x, params)
        record = (x_pred, guess.xs, guess.us, state.t + m, tight.x_tight, tight.u_tight)
        return u, new, (info, record + (new.next.nominal.us, new.fallback))

    return Controller(base.name, m, base.init, step)


def record_ocp2_instances(problem: Problem, count: int | None = None, delay=None):
    """OCP-2 instances at the smooth MPC's solve instants `t = 0, m, 2m, ...` of the closed loop
    (`count` of them; default: all of `problem.steps`). Returns `(OCP2Instances, trajectory)`."""
    m = PAPER_DELAYS["smooth"] if delay is None else delay
    steps = problem.steps if count is None else min(problem.steps, count * m)
    loop = closed_loop(recording_controller(problem.setup.spec, m), problem.plant)
    traj = loop(jnp.asarray(problem.task.x0), problem.w[:steps], problem.setup.params)
    _, record = traj.info
    record = [np.asarray(r)[::m] for r in record]
    return OCP2Instances(*record), traj


@functools.cache  # one jitted function per spec: its compiled executables are reused
def ocp2_function(spec):
    """The jitted OCP 2 of one instance: linearize + condense + QP in one call,
    `(params, x0, guess_xs, guess_us, t, x_tight, u_tight, terminal=None) -> (z, status, qp
    iterations)`. `terminal`: the terminal weight `terminal_weight(spec, params, t)` where the
    caller holds it (the controllers keep it in a `TerminalMemo` and solve its Riccati
    equation only when the reference at the horizon's end changes); `None` solves it inside."""

    def f(params, x0, guess_xs, guess_us, t, x_tight, u_tight, terminal=None):
        guess = Prediction(guess_xs, guess_us)
        sol = solve_linear_ocp(spec, params, x0, guess, t, x_tight, u_tight, terminal=terminal)
        return sol.qp.z, sol.status, sol.qp.iterations

    return jax.jit(f)


def terminal_weights(spec, params, inst: OCP2Instances) -> list:
    """`terminal_weight(spec, params, t)` of each instance (the `terminal` of `ocp2_function`)."""
    weights = jax.jit(jax.vmap(lambda t: terminal_weight(spec, params, t)))(jnp.asarray(inst.t))
    return [jax.tree.map(lambda x, k=k: x[k], weights) for k in range(len(inst))]


def ocp1_function(spec):
    """The jitted OCP 1 (SQP) from a guess: `(params, x0, guess_xs, guess_us, t) ->
    (us, cost, status, sqp iterations)`."""

    def f(params, x0, guess_xs, guess_us, t):
        sol = solve_nonlinear_ocp(spec, params, x0, Prediction(guess_xs, guess_us), t)
        return sol.plan.us, sol.cost, sol.status, sol.iterations

    return jax.jit(f)


def export_qps(spec, params, inst: OCP2Instances) -> list[dict]:
    """The condensed QP of each instance (`mpc.build_ocp` + `ocp.condense`) as numpy float64."""

    def one(x0, xs, us, t, xt, ut):
        ocp, _ = build_ocp(spec, params, x0, Prediction(xs, us), t, xt, ut)
        return condense(ocp, spec.state_rows)

    fields = (inst.x0, inst.guess_xs, inst.guess_us, inst.t, inst.x_tight, inst.u_tight)
    qps = jax.jit(jax.vmap(one))(*map(jnp.asarray, fields))
    arrays = {k: np.asarray(getattr(qps, k), np.float64) for k in QP_KEYS}
    return [{k: arrays[k][i] for k in QP_KEYS} for i in range(len(inst))]


def zero_guess(spec, params, x0):
    """Zero inputs and their nominal rollout from `x0` (the controllers' cold guess)."""
    return cold_guess(spec, params, x0)


def cast_params(params, dtype):
    """`MPCParams` with every floating leaf cast to `dtype`."""

    def cast(a):
        a = jnp.asarray(a)
        return a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a

    return jax.tree.map(cast, params)


def random_states(key, size: int, dtype, margin=0.05):
    """`(size, 5)` consistent states with joint angles uniform in the bounds shrunk by
    `margin` rad (feasible: zero input keeps them inside)."""
    limits = arm.paper_limits()
    lo = jnp.asarray(limits.x_lower[2:], dtype) + margin
    hi = jnp.asarray(limits.x_upper[2:], dtype) - margin
    theta = jax.random.uniform(key, (size, arm.NU), dtype, lo, hi)
    model = arm.ArmParams(jnp.asarray(arm.PAPER_LENGTHS, dtype))
    return jax.vmap(lambda th: arm.state_from_angles(th, model))(theta)


def batch_function(spec):
    """`(params, x0s: (B, 5)) -> (z: (B, N nu), status: (B,))`: OCP 2 from the zero guess of
    each state (no tightening, `t = 0`), vmapped over the batch and jitted."""

    def one(params, x0):
        guess = zero_guess(spec, params, x0)
        zeros_x = jnp.zeros((spec.horizon, spec.nx), x0.dtype)
        zeros_u = jnp.zeros((spec.horizon, spec.nu), x0.dtype)
        sol = solve_linear_ocp(spec, params, x0, guess, 0, zeros_x, zeros_u)
        return sol.qp.z, sol.status

    return jax.jit(jax.vmap(one, in_axes=(None, 0)))
