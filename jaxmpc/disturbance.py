"""The largest disturbance the tube can cover: where the remainder fixed point stops existing.

The smooth MPC with delay `m` bounds the deviation from its plan by `tube.robust_tube`,
whose per-step bound is the smallest root of `eta = eta_w + g (u eta)^2`; it exists iff
`eta_w <= eta_w_max = 1 / (4 g u^2)` (`Tube.eta_w_max`). `u` and `g` depend on the plan (its
linearization along the gap and the horizon, and the ancillary gain), so `largest_disturbance`
evaluates the tube of one smooth-MPC tick at each of the given start states: the plan solved
from the state (OCP 1, no tightening), the gap of `m` samples under it and its gain, and the
next plan's linearization along the shifted plan; it returns the smallest `eta_w_max`.
`eta_1_max = eta_w_max - mismatch` is the largest process disturbance on top of the model
mismatch (negative: the mismatch alone leaves the tube unsettled). A tube is only as certain
as its inputs (`eta_H`, `curvature`, `mismatch`): `label` is `"estimated"` when any of them
was sampled (`problem.Problem.label`).

Other plans along a closed loop give other values (see the example scripts, which print it):
run above `eta_w_max` and the smooth MPC reports `TUBE_UNSETTLED`.
"""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _checks as checks
from .linearize import linearize_trajectory
from .mpc import cold_guess, linearize_guess, shift_guess
from .ocp import Prediction
from .problem import Problem, _value
from .spec import check_delay
from .sqp import solve_nonlinear_ocp
from .tracing import _hashable
from .tube import closed_loop_curvature, robust_tube


class DisturbanceBound(NamedTuple):
    """`eta_w_max`: the largest disturbance-plus-mismatch bound for which the tube settles (the
    smallest over the start states); `eta_1_max = eta_w_max - mismatch`; `per_state: (S,)`
    the value at each start state; `label`: `"estimated"` or `"given"` (the tube's inputs)."""

    eta_w_max: float
    eta_1_max: float
    per_state: np.ndarray
    label: str


def _gain(spec, params, x):
    K = spec.lqr(x, params.model, params.Q, params.R).K.astype(x.dtype)
    return jnp.where(jnp.isfinite(K), K, jnp.zeros_like(K))


def _feedback_rollout(spec, params, x0, plan: Prediction, K, steps):
    def body(x, i):
        u = plan.us[i] + K @ (x - plan.xs[i])
        return spec.model(x, u, params.model), (x, u)

    x_end, (xs, us) = jax.lax.scan(body, x0, jnp.arange(steps))
    return jnp.concatenate([xs, x_end[None]]), us


@functools.partial(jax.jit, static_argnums=(0, 3))
def _tick_values(spec, params, states, delay: int):
    """`tick_eta_w_max` at each of `states: (S, nx)`, one after another (`lax.map`: the program
    of one SQP solve, far smaller to compile than a batched one, for the few states this takes);
    compiled once per `spec`, `delay` and shapes."""
    return jax.lax.map(lambda x: tick_eta_w_max(spec, params, x, delay), states)


def tick_eta_w_max(spec, params, x0, delay: int):
    """`eta_w_max` of the smooth MPC's tube at a tick starting from the state `x0: (nx,)`
    (traceable; `inf` where the model is linear)."""
    sol = solve_nonlinear_ocp(spec, params, x0, cold_guess(spec, params, x0), 0)
    K_gap = _gain(spec, params, x0)
    gap_xs, gap_us = _feedback_rollout(spec, params, x0, sol.plan, K_gap, delay)
    x_pred = gap_xs[-1]
    guess = shift_guess(spec, params, x_pred, sol.plan.us, delay)
    K = _gain(spec, params, x_pred)
    model = linearize_guess(spec, params, guess)
    gap = linearize_trajectory(spec.model, gap_xs[:-1], gap_us, params.model)
    Acl = jnp.concatenate([gap.A + gap.B @ K_gap, model.A + model.B @ K])
    rows = spec.nonlinear_rows
    nx = spec.nx
    projection = None if rows is None else jnp.eye(nx, dtype=Acl.dtype)[np.asarray(rows, np.int64)]
    K_norm = jnp.maximum(jnp.linalg.norm(K, ord=2), jnp.linalg.norm(K_gap, ord=2))
    curvature = closed_loop_curvature(params.curvature, K_norm)
    tube = robust_tube(Acl, params.eta_w, params.eta_H, K_norm, projection, curvature)
    return tube.eta_w_max


def largest_disturbance(problem: Problem, delay: int, states=None) -> DisturbanceBound:
    """The largest disturbance bound for which the smooth MPC's tube (delay `delay`) settles
    at ticks starting from `states: (S, nx)` (default: the reference's first and last rows)."""
    if not isinstance(problem, Problem):
        raise TypeError(f"problem: expected a jaxmpc.Problem, got {type(problem).__name__}")
    spec, params = problem.spec, problem.params
    check_delay(delay, spec.horizon)
    if states is None:
        states = params.reference[jnp.asarray([0, -1])]
    states = checks.as_array("states", states, shape=(None, spec.nx))
    checks.finite("states", states)
    states = jnp.asarray(states, params.Q.dtype)
    # An unhashable spec (a list in a field) cannot key the compiled program: traced once here.
    if _hashable(spec):
        values = _tick_values(spec, params, states, delay)
    else:
        values = jax.jit(lambda p, xs: _tick_values.__wrapped__(spec, p, xs, delay))(params, states)
    values = np.asarray(values, np.float64)
    eta_w_max = float(np.min(values))
    mismatch = float(_value(problem.mismatch))
    return DisturbanceBound(eta_w_max, eta_w_max - mismatch, values, problem.label)
