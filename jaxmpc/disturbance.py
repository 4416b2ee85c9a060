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

Other plans along a closed loop give other values, so the states matter: given the closed
loop's start `x0`, `largest_disturbance` covers the first tube (`smooth_mpc`'s `init` builds it
along the plan solved from `x0`) and the ticks of the nominal closed loop from `x0` (each
tick's state is the last one's plan `m` samples on) and the reference's last row (where the
loop ends), which is where the smooth MPC's ticks are when the disturbance is small. It is
an estimate over those states, not a bound for every state the disturbed loop may visit
(the examples' tests check it over 20 disturbance seeds at 0.5 and 0.9 times it). Run above
`eta_w_max` and the smooth MPC reports `TUBE_UNSETTLED`; `check_disturbance` (called by
`problem.setup` and `problem.with_disturbance` where a `Problem.bound` is known) warns, or
raises with `strict=True`.
"""

import functools
import math
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _checks as checks
from .control.smooth import ancillary_gain
from .control.tightening import rollout_with_feedback
from .linearize import linearize_trajectory
from .mpc import cold_guess, is_usable, linearize_guess, shift_guess
from .problem_record import Problem, bound_value
from .spec import check_delay
from .sqp import solve_nonlinear_ocp
from .tracing import _hashable
from .tube import closed_loop_curvature, robust_tube


class DisturbanceBound(NamedTuple):
    """`eta_w_max`: the largest disturbance-plus-mismatch bound for which the tube settles (the
    smallest over what was covered); `eta_1_max = eta_w_max - mismatch`; `per_state: (S,)`
    the value at each start state (with `x0`, the first entry is the smaller of the first
    tube's and the first tick's); `label`: `"estimated"` or `"given"` (the tube's inputs);
    `states: (S, nx)` the start states covered; `covered`: what they are, in words."""

    eta_w_max: float
    eta_1_max: float
    per_state: np.ndarray
    label: str
    states: np.ndarray
    covered: str


class DisturbanceWarning(UserWarning):
    """`eta_1` is above the largest disturbance the smooth MPC's tube covers."""


@functools.partial(jax.jit, static_argnums=(0, 3))
def _tick(spec, params, x, delay: int):
    """`(tick, first, x_next)` of `tick_values` at one state `x: (nx,)`; compiled once per
    `spec`, `delay` and dtype (the states go one at a time, so their count never recompiles)."""
    return tick_values(spec, params, x, delay)


def _eta_w_max(spec, params, Acl, K_norm):
    """`Tube.eta_w_max` of the robust tube of the closed-loop matrices `Acl: (L, nx, nx)`."""
    rows = spec.nonlinear_rows
    projection = None
    if rows is not None:
        projection = jnp.eye(spec.nx, dtype=Acl.dtype)[np.asarray(rows, np.int64)]
    curvature = closed_loop_curvature(params.curvature, K_norm)
    return robust_tube(Acl, params.eta_w, params.eta_H, K_norm, projection, curvature).eta_w_max


def tick_values(spec, params, x0, delay: int):
    """At the state `x0: (nx,)` (traceable; `inf` where the model is linear):
    `tick`, the `eta_w_max` of the smooth MPC's tube at a tick starting there (the plan solved
    from `x0`, the gap of `delay` samples under it, the next plan linearized along it shifted);
    `first`, that of the first tube `init` builds there (along the plan solved from `x0`, no
    gap); both 0 where OCP 1 from `x0` gives no usable plan or the value is NaN; `x_next:
    (nx,)`, the plan's state `delay` samples on (the next tick's start)."""
    sol = solve_nonlinear_ocp(spec, params, x0, cold_guess(spec, params, x0), 0)
    K_gap = ancillary_gain(spec, params, x0)
    gap_xs, gap_us = rollout_with_feedback(spec, params, x0, sol.plan, K_gap, delay)
    x_pred = gap_xs[-1]
    guess = shift_guess(spec, params, x_pred, sol.plan.us, delay)
    K = ancillary_gain(spec, params, x_pred)
    model = linearize_guess(spec, params, guess)
    gap = linearize_trajectory(spec.model, gap_xs[:-1], gap_us, params.model)
    Acl = jnp.concatenate([gap.A + gap.B @ K_gap, model.A + model.B @ K])
    K_norm = jnp.maximum(jnp.linalg.norm(K, ord=2), jnp.linalg.norm(K_gap, ord=2))
    tick = _eta_w_max(spec, params, Acl, K_norm)
    first_model = linearize_guess(spec, params, sol.plan)
    first_Acl = first_model.A + first_model.B @ K_gap
    first = _eta_w_max(spec, params, first_Acl, jnp.linalg.norm(K_gap, ord=2))
    # No usable plan from x0 (e.g. an infeasible OCP 1): the tube covers nothing there.
    ok = is_usable(sol.status) & jnp.all(jnp.isfinite(sol.plan.us))
    covered = lambda v: jnp.where(ok & ~jnp.isnan(v), v, 0.0)  # noqa: E731
    return covered(tick), covered(first), x_pred


def largest_disturbance(
    problem: Problem, delay: int, states=None, *, x0=None, ticks: int | None = None
) -> DisturbanceBound:
    """The largest disturbance bound for which the smooth MPC's tube (delay `delay`) settles,
    estimated over start states (module docstring).

    `x0: (nx,)`, the closed loop's start: covers the first tube there, `ticks` ticks of the
    nominal closed loop from it (default `ceil(2 N / delay)`: two horizons) and a tick at the
    reference's last row (where the loop ends). `states: (S, nx)`: ticks starting at each of
    these states instead of that last row. Neither: the reference's first and last rows
    (`covered` says so; they may miss the start, pass `x0`). The tick's program is compiled
    once per spec, delay and dtype; later calls only run it."""
    if not isinstance(problem, Problem):
        raise TypeError(f"problem: expected a jaxmpc.Problem, got {type(problem).__name__}")
    spec, params = problem.spec, problem.params
    check_delay(delay, spec.horizon)
    dtype = params.Q.dtype
    if ticks is None:
        ticks = math.ceil(2 * spec.horizon / delay)
    checks.integer("ticks", ticks, 1)
    given = None
    if states is not None:
        given = checks.as_array("states", states, shape=(None, spec.nx))
        checks.finite("states", given)
    if x0 is not None:
        x0 = checks.as_array("x0", x0, shape=(spec.nx,))
        checks.finite("x0", x0)
    goal_only = given is None and x0 is not None
    if given is None:  # the loop's end (with x0), or both ends of the reference
        given = np.asarray(params.reference[jnp.asarray([-1] if goal_only else [0, -1])])
    # An unhashable spec (a list in a field) cannot key the compiled program: traced once here.
    if _hashable(spec):
        tick = functools.partial(_tick, spec)
    else:
        jitted = jax.jit(lambda p, x: tick_values(spec, p, x, delay))
        tick = lambda p, x, _: jitted(p, x)  # noqa: E731
    visited, values, parts = [], [], []
    if x0 is not None:
        x = jnp.asarray(x0, dtype)
        for i in range(ticks):
            value, first, x_next = tick(params, x, delay)
            visited.append(np.asarray(x, np.float64))
            values.append(min(float(value), float(first)) if i == 0 else float(value))
            x = x_next
        parts.append(
            f"x0's first tube and {ticks} ticks of the nominal closed loop from it "
            f"(replanning every {delay} samples)"
        )
    for x in np.asarray(given, np.float64):
        visited.append(x)
        values.append(float(tick(params, jnp.asarray(x, dtype), delay)[0]))
    if states is not None:
        parts.append(f"{len(given)} given states")
    elif goal_only:
        parts.append("the reference's last row (where the loop ends)")
    else:
        parts.append("the reference's first and last rows (not the closed loop's start: pass x0)")
    values = np.asarray(values, np.float64)
    eta_w_max = float(np.min(values))
    mismatch = float(bound_value(problem.mismatch))
    return DisturbanceBound(
        eta_w_max,
        eta_w_max - mismatch,
        values,
        problem.label,
        np.stack(visited),
        "; ".join(parts),
    )


def check_disturbance(eta_1: float, bound: DisturbanceBound | None, strict: bool = False):
    """Warn (`DisturbanceWarning`), or raise `ValueError` where `strict`, when `eta_1` is above
    `bound.eta_1_max` (nothing without a bound)."""
    if not isinstance(strict, bool):
        raise TypeError(f"strict: expected a bool, got {strict!r}")
    if bound is None or not eta_1 > bound.eta_1_max:
        return
    message = (
        f"eta_1={eta_1:.3g} is above eta_1_max={bound.eta_1_max:.3g}, the largest disturbance "
        f"the smooth MPC's tube covers ({bound.label}, over {bound.covered}): its solves will "
        "report TUBE_UNSETTLED and fall back; reduce eta_1, the delay or the horizon "
        "(docs/own_model.md, 'When the tube does not settle')"
    )
    if strict:
        raise ValueError(message)
    warnings.warn(message, DisturbanceWarning, stacklevel=3)
