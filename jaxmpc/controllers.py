"""The three controllers of the paper as pure `init` / `step` pairs.

    state = controller.init(x0, params)
    u, state, info = controller.step(state, x, params)     # once per sample delta

so a closed loop is one `lax.scan` (see `simulate.py`). `params` is an `mpc.MPCParams`.

* `ideal_mpc`: solves the nonlinear OCP 1 (SQP to convergence) at every sample and applies its
  first input at once: no delay, the theoretical best.
* `time_triggered_mpc(delay=m)`: samples the state every `m` samples and solves OCP 1; the plan
  arrives `m` samples later and its first `m` inputs are applied then, open loop. Until the
  first plan arrives the input is the safe default, zero velocity.
* `smooth_mpc(delay=m)`: the paper's Algorithm 1. At `t_k` (every `m` samples) it measures
  `x(t_k)`, predicts `x*(t_k + m | t_k)` with the nominal model and the plan being applied,
  linearizes along the shifted plan, solves the linear OCP 2 from that prediction with tightened
  constraints, and stores the plan. From `t_{k+1}` it applies `u = v + K (x - x*)`.

A solve whose status is not usable (`mpc.is_usable`) is replaced by a fallback: the shifted
previous plan (with ancillary feedback for the smooth MPC). Inputs are clipped to their bounds
(actuator saturation) and a non-finite input becomes zero; `StepInfo` reports each of these.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .linearize import linearize_trajectory, rollout
from .mpc import (
    MPCParams,
    MPCSpec,
    OCPStatus,
    is_usable,
    shift_guess,
    solve_linear_ocp,
    solve_nonlinear_ocp,
)
from .ocp import Prediction
from .tube import (
    certified_tube,
    closed_loop_curvature,
    paper_radius,
    spectral_radius,
    support_tightening,
    tube_is_consistent,
)

TUBES = ("certified", "paper", "none")


class StepInfo(NamedTuple):
    """Per-sample record. `solved`: a solve started at this sample; `status`: the last solve's
    `mpc.OCPStatus`; `fallback`: the applied plan is a fallback; `nominal: (nx,)`: the
    nominal state the input refers to; `tube_radius`: certified bound on the angle deviation
    from `nominal` (0 without a tube); `saturated`: the input was clipped; `nonfinite`: the
    computed input was not finite (zero applied); `iterations`: SQP iterations of this
    sample's solve (0 if none)."""

    solved: jax.Array
    status: jax.Array
    fallback: jax.Array
    nominal: jax.Array
    tube_radius: jax.Array
    saturated: jax.Array
    nonfinite: jax.Array
    iterations: jax.Array


class Controller(NamedTuple):
    """`init(x0, params) -> state`, `step(state, x, params) -> (u, state, StepInfo)`;
    `delay`: samples between a measurement and the use of its plan."""

    name: str
    delay: int
    init: Any
    step: Any


class IdealState(NamedTuple):
    t: jax.Array
    plan: Prediction
    status: jax.Array


class TimeTriggeredState(NamedTuple):
    t: jax.Array
    active: jax.Array  # (N, nu) inputs applied during the current period
    pending: jax.Array  # (N, nu) plan computed at the current period's start
    status: jax.Array
    fallback: jax.Array


class SmoothState(NamedTuple):
    t: jax.Array
    active: Prediction  # plan applied during the current period, with its nominal states
    active_K: jax.Array  # (nu, nx)
    active_radius: jax.Array  # (N + 1,) angle-deviation bound along the active plan
    next: Prediction  # plan computed during the current period for the next one
    next_K: jax.Array
    next_radius: jax.Array
    status: jax.Array
    fallback: jax.Array


def _zero_guess(spec: MPCSpec, params: MPCParams, x0) -> Prediction:
    us = jnp.zeros((spec.horizon, spec.nu), x0.dtype)
    return Prediction(rollout(spec.model, x0, us, params.model), us)


def _safe_input(u, params: MPCParams):
    finite = jnp.all(jnp.isfinite(u))
    u = jnp.where(finite, u, jnp.zeros_like(u))
    clipped = jnp.clip(u, params.u_lower, params.u_upper)
    saturated = jnp.any(jnp.abs(clipped - u) > 1e-9 * (1.0 + jnp.abs(u)))
    return clipped, saturated, ~finite


def _check_delay(delay, horizon):
    if not isinstance(delay, int) or not 1 <= delay <= horizon:
        raise ValueError(
            f"delay must be an int with 1 <= delay <= horizon={horizon}, got {delay!r}"
        )


def ideal_mpc(spec: MPCSpec) -> Controller:
    """Zero-delay nonlinear MPC (OCP 1 at every sample)."""

    def init(x0, params):
        sol = solve_nonlinear_ocp(spec, params, x0, _zero_guess(spec, params, x0), 0)
        return IdealState(jnp.int32(0), sol.plan, sol.status)

    def step(state, x, params):
        guess = shift_guess(spec, params, x, state.plan.us, jnp.minimum(state.t, 1))
        sol = solve_nonlinear_ocp(spec, params, x, guess, state.t)
        ok = is_usable(sol.status)
        plan = jax.tree.map(lambda a, b: jnp.where(ok, a, b), sol.plan, guess)
        u, saturated, nonfinite = _safe_input(plan.us[0], params)
        info = StepInfo(
            solved=jnp.bool_(True),
            status=sol.status,
            fallback=~ok,
            nominal=x,
            tube_radius=jnp.zeros((), x.dtype),
            saturated=saturated,
            nonfinite=nonfinite,
            iterations=sol.iterations,
        )
        return u, IdealState(state.t + 1, plan, sol.status), info

    return Controller("ideal", 0, init, step)


def time_triggered_mpc(spec: MPCSpec, delay: int) -> Controller:
    """OCP 1 solved every `delay` samples; each plan is applied `delay` samples late."""
    _check_delay(delay, spec.horizon)
    m = delay

    def init(x0, params):
        zeros = jnp.zeros((spec.horizon, spec.nu), x0.dtype)
        return TimeTriggeredState(jnp.int32(0), zeros, zeros, jnp.int32(0), jnp.bool_(False))

    def solve(state, x, params):
        # The last plan was computed m samples ago: shift it as the warm start.
        guess = shift_guess(spec, params, x, state.pending, m)
        sol = solve_nonlinear_ocp(spec, params, x, guess, state.t)
        ok = is_usable(sol.status)
        pending = jnp.where(ok, sol.plan.us, guess.us)
        new = TimeTriggeredState(state.t, state.pending, pending, sol.status, ~ok)
        return new, sol.iterations

    def step(state, x, params):
        phase = state.t % m
        state, iterations = jax.lax.cond(
            phase == 0, solve, lambda s, *_: (s, jnp.int32(0)), state, x, params
        )
        u, saturated, nonfinite = _safe_input(state.active[phase], params)
        info = StepInfo(
            solved=phase == 0,
            status=state.status,
            fallback=state.fallback,
            nominal=x,
            tube_radius=jnp.zeros((), x.dtype),
            saturated=saturated,
            nonfinite=nonfinite,
            iterations=iterations,
        )
        return u, state._replace(t=state.t + 1), info

    return Controller(f"time-triggered(m={m})", m, init, step)


def rollout_with_feedback(spec: MPCSpec, params: MPCParams, x0, plan: Prediction, K, steps):
    """Nominal states `(steps + 1, nx)` and inputs `(steps, nu)` from `x0` under
    `u_i = v_i + K (x_i - x*_i)` for the plan `(x*, v)`."""

    def body(x, i):
        u = plan.us[i] + K @ (x - plan.xs[i])
        x_next = spec.model(x, u, params.model)
        return x_next, (x_next, u)

    _, (xs, us) = jax.lax.scan(body, x0, jnp.arange(steps))
    return jnp.concatenate([x0[None], xs]), us


def tightening(
    spec: MPCSpec, params: MPCParams, gap: tuple, guess: Prediction, K_gap, K, tube: str
):
    """Constraint tightening `(x_tight: (N, nx), u_tight: (N, nu), radius: (N + 1,), ok)` for
    a plan that starts `m = len(gap inputs)` samples after the last measurement.

    `gap = (xs: (m + 1, nx), us: (m, nu))` is the nominal motion between the measurement and
    the plan's start (under the previous plan and `K_gap`); `guess` is the linearization
    trajectory of the new plan, applied with `K`. `ok` is False when the certified tube's
    remainder fixed point did not settle.
    """
    N, nx, nu = spec.horizon, spec.nx, spec.nu
    gap_xs, gap_us = gap
    m = gap_us.shape[0]
    dtype = guess.xs.dtype
    rows = jnp.asarray(spec.state_rows)
    selector = jnp.eye(nx, dtype=dtype)[rows]
    zeros_x, zeros_u = jnp.zeros((N, nx), dtype), jnp.zeros((N, nu), dtype)
    if tube == "none":
        return zeros_x, zeros_u, jnp.zeros((N + 1,), dtype), jnp.bool_(True)
    plan_model = linearize_trajectory(spec.model, guess.xs[:-1], guess.us, params.model)
    if tube == "paper":
        lam = spectral_radius(plan_model.A[0])
        r = paper_radius(lam, params.eta_w, max(m, 1))
        x_tight = zeros_x.at[:, rows].set(r)
        u_tight = zeros_u + r * jnp.linalg.norm(K, axis=1)
        return x_tight, u_tight, jnp.full((N + 1,), r, dtype), jnp.bool_(True)
    if tube != "certified":
        raise ValueError(f"tube must be one of {TUBES}, got {tube!r}")
    Acl_plan = plan_model.A + plan_model.B @ K
    if m > 0:
        gap_model = linearize_trajectory(spec.model, gap_xs[:-1], gap_us, params.model)
        Acl = jnp.concatenate([gap_model.A + gap_model.B @ K_gap, Acl_plan])
    else:
        Acl = Acl_plan
    nonlinear = spec.nonlinear_rows
    projection = None if nonlinear is None else jnp.eye(nx, dtype=dtype)[jnp.asarray(nonlinear)]
    K_norm = jnp.maximum(jnp.linalg.norm(K, ord=2), jnp.linalg.norm(K_gap, ord=2))
    curvature = closed_loop_curvature(params.curvature, K_norm)
    tube_bound = certified_tube(
        Acl, params.eta_w, params.eta_H, K_norm, projection, curvature=curvature
    )
    settled = tube_is_consistent(
        tube_bound, params.eta_w, params.eta_H, K_norm, curvature=curvature
    )
    h = support_tightening(Acl, tube_bound.eta, jnp.concatenate([selector, K]))
    ns = selector.shape[0]
    x_tight = zeros_x.at[:, rows].set(h[m + 1 : m + N + 1, :ns])
    u_tight = h[m : m + N, ns:]
    # The tube's radius bounds the deviation of the nonlinear coordinates (the arm's angles).
    return x_tight, u_tight, tube_bound.radius[m : m + N + 1], settled


def smooth_mpc(
    spec: MPCSpec, delay: int, tube: str = "certified", converge: bool = False
) -> Controller:
    """Robust tube-based smooth MPC (Algorithm 1) with computation time `delay` samples.

    Each period solves the linear OCP 2 once (linearized along the shifted plan); with
    `converge=True` it iterates it to convergence (OCP 1 from the predicted state).
    """
    _check_delay(delay, spec.horizon)
    if tube not in TUBES:
        raise ValueError(f"tube must be one of {TUBES}, got {tube!r}")
    m = delay
    online_solver = solve_nonlinear_ocp if converge else solve_linear_ocp

    def gain(x, params):
        return spec.terminal(x, params.model, params.Q, params.R).K.astype(x.dtype)

    def plan_from(x_start, guess, gap, K_gap, t, params, solver):
        K = gain(x_start, params)
        x_tight, u_tight, radius, settled = tightening(spec, params, gap, guess, K_gap, K, tube)
        sol = solver(spec, params, x_start, guess, t, x_tight, u_tight)
        ok = is_usable(sol.status) & jnp.all(jnp.isfinite(sol.plan.us))
        plan = jax.tree.map(lambda a, b: jnp.where(ok, a, b), sol.plan, guess)
        status = jnp.where(settled | ~ok, sol.status, OCPStatus.TUBE_UNSETTLED)
        return plan, K, radius, status.astype(jnp.int32), ~ok

    def init(x0, params):
        # Offline: the first plan, for x(t_0) itself (no prediction gap), solved by SQP.
        no_gap = (x0[None], jnp.zeros((0, spec.nu), x0.dtype))
        guess = _zero_guess(spec, params, x0)
        K0 = gain(x0, params)
        plan, K, radius, status, fallback = plan_from(
            x0, guess, no_gap, K0, jnp.int32(0), params, solve_nonlinear_ocp
        )
        return SmoothState(jnp.int32(0), plan, K, radius, plan, K, radius, status, fallback)

    def solve(state, x, params):
        active, K_act = state.next, state.next_K
        gap = rollout_with_feedback(spec, params, x, active, K_act, m)
        x_pred = gap[0][m]
        guess = shift_guess(spec, params, x_pred, active.us, m)
        plan, K, radius, status, fallback = plan_from(
            x_pred, guess, gap, K_act, state.t + m, params, online_solver
        )
        return SmoothState(
            state.t, active, K_act, state.next_radius, plan, K, radius, status, fallback
        )

    def step(state, x, params):
        phase = state.t % m
        state = jax.lax.cond(phase == 0, solve, lambda s, *_: s, state, x, params)
        nominal = state.active.xs[phase]
        v = state.active.us[phase]
        u, saturated, nonfinite = _safe_input(v + state.active_K @ (x - nominal), params)
        info = StepInfo(
            solved=phase == 0,
            status=state.status,
            fallback=state.fallback,
            nominal=nominal,
            tube_radius=state.active_radius[phase],
            saturated=saturated,
            nonfinite=nonfinite,
            iterations=(phase == 0).astype(jnp.int32),
        )
        return u, state._replace(t=state.t + 1), info

    return Controller(f"smooth(m={m}, tube={tube})", m, init, step)
