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

from .. import _checks as checks
from ..linearize import linearize_trajectory, rollout
from ..mpc import (
    MPCParams,
    MPCSpec,
    OCPStatus,
    check_delay,
    check_initial_state,
    check_params,
    check_spec,
    is_usable,
    shift_guess,
    solve_linear_ocp,
    solve_nonlinear_ocp,
)
from ..ocp import Prediction
from ..tube import (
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
    `mpc.OCPStatus`; `fallback`: the last solve's plan was replaced by the fallback, or the
    plan due at the last switch was late (`overrun`) and the previous one was shifted instead;
    `nominal: (nx,)`: the nominal state the input refers to; `tube_radius`: certified bound on
    the angle deviation from `nominal` (0 without a tube); `saturated`: the input was clipped;
    `nonfinite`: the computed input was not finite (zero applied); `iterations`: SQP
    iterations of this sample's solve (0 if none).

    Fault flags: `overrun`: the plan due at this sample was not ready (previous plan kept,
    shifted); `measurement_missing`: the measurement was flagged missing or was not finite, and
    the nominal one-step prediction was used instead; `tube_violated`: the measured deviation of
    the nonlinear coordinates from `nominal` exceeds `tube_radius` (only with a tube);
    `disturbance_exceeded`: the one-step prediction error `innovation = ||x - F(x_prev,
    u_prev)||` exceeds `params.eta_w` (the assumed disturbance-plus-mismatch bound is
    violated; needs the previous measurement); `fallbacks`: fallbacks so far (failed solves
    plus overruns)."""

    solved: jax.Array
    status: jax.Array
    fallback: jax.Array
    nominal: jax.Array
    tube_radius: jax.Array
    saturated: jax.Array
    nonfinite: jax.Array
    iterations: jax.Array
    overrun: jax.Array
    measurement_missing: jax.Array
    tube_violated: jax.Array
    disturbance_exceeded: jax.Array
    innovation: jax.Array
    fallbacks: jax.Array


class StepFault(NamedTuple):
    """Faults seen by one `step` (bool scalars; `None` for `step`'s `fault` means none).

    `overrun`: the computation started one period ago has not finished, so the plan due now
    is not available (only acted on at a sample where a plan is due); `measurement_missing`:
    `x` is stale or missing (its value is ignored)."""

    overrun: Any = False
    measurement_missing: Any = False


class Controller(NamedTuple):
    """`init(x0, params) -> state`, `step(state, x, params, fault=None) -> (u, state,
    StepInfo)`; `delay`: samples between a measurement and the use of its plan; `spec`: the
    `MPCSpec` it was built for."""

    name: str
    delay: int
    init: Any
    step: Any
    spec: Any = None


class Monitor(NamedTuple):
    """What every controller carries to check its measurements: `predicted: (nx,)` the
    one-step nominal prediction `F(x_used, u)` of the next measurement; `valid`: it was made
    from a real measurement; `fallbacks`: fallbacks so far."""

    predicted: jax.Array
    valid: jax.Array
    fallbacks: jax.Array


class IdealState(NamedTuple):
    t: jax.Array
    plan: Prediction
    status: jax.Array
    monitor: Monitor


class TimeTriggeredState(NamedTuple):
    t: jax.Array
    active: jax.Array  # (N, nu) inputs applied during the current period
    pending: jax.Array  # (N, nu) plan computed at the current period's start
    status: jax.Array
    fallback: jax.Array
    monitor: Monitor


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
    monitor: Monitor


def _zero_guess(spec: MPCSpec, params: MPCParams, x0) -> Prediction:
    us = jnp.zeros((spec.horizon, spec.nu), x0.dtype)
    return Prediction(rollout(spec.model, x0, us, params.model), us)


def _safe_input(u, params: MPCParams):
    """`(u, saturated, nonfinite)`: a non-finite `u` becomes zero, then `u` is clipped to its
    bounds (a non-finite result of the clip, from non-finite bounds, becomes zero too)."""
    finite = jnp.all(jnp.isfinite(u))
    u = jnp.where(finite, u, jnp.zeros_like(u))
    clipped = jnp.clip(u, params.u_lower, params.u_upper)
    clipped = jnp.where(jnp.isfinite(clipped), clipped, jnp.zeros_like(clipped))
    saturated = jnp.any(jnp.abs(clipped - u) > 1e-9 * (1.0 + jnp.abs(u)))
    return clipped, saturated, ~finite


def stop_shift(us, steps):
    """`us: (N, nu)` advanced by `steps` samples, padded with zero velocity (a stop) once the
    plan runs out: the fallback input sequence."""
    N = us.shape[0]
    index = jnp.arange(N) + steps
    return jnp.where((index < N)[:, None], us[jnp.minimum(index, N - 1)], 0.0).astype(us.dtype)


def _fault(fault):
    if fault is None:
        return jnp.bool_(False), jnp.bool_(False)
    if not isinstance(fault, StepFault):
        raise TypeError(f"fault: expected a jaxmpc.control.StepFault or None, got {fault!r}")
    for name in ("overrun", "measurement_missing"):
        if jnp.shape(getattr(fault, name)) != ():
            raise ValueError(
                f"fault.{name}: expected a bool scalar, got shape {jnp.shape(getattr(fault, name))}"
            )
    return jnp.asarray(fault.overrun, bool), jnp.asarray(fault.measurement_missing, bool)


def _monitor_init(x0):
    return Monitor(x0, jnp.bool_(True), jnp.int32(0))


def _measure(spec: MPCSpec, params: MPCParams, monitor: Monitor, x, missing_flag):
    """`(x_used, missing, innovation, exceeded)`: the measurement, or the prediction when it
    is missing or not finite; the prediction error and whether it exceeds `eta_w`."""
    checks.as_array("x", x, shape=(spec.nx,))
    missing = missing_flag | ~jnp.all(jnp.isfinite(x))
    x_used = jnp.where(missing, monitor.predicted, x)
    innovation = jnp.where(missing, 0.0, jnp.linalg.norm(x_used - monitor.predicted))
    eps = jnp.finfo(x_used.dtype).eps
    threshold = params.eta_w * (1.0 + 1e-6) + 100.0 * eps * (1.0 + jnp.max(jnp.abs(x_used)))
    exceeded = ~missing & monitor.valid & (innovation > threshold)
    return x_used, missing, innovation.astype(x_used.dtype), exceeded


def _monitor_next(spec, params, monitor: Monitor, x_used, missing, u, new_fallbacks):
    predicted = spec.model(x_used, u, params.model)
    predicted = jnp.where(jnp.all(jnp.isfinite(predicted)), predicted, x_used).astype(x_used.dtype)
    count = monitor.fallbacks + new_fallbacks.astype(jnp.int32)
    return Monitor(predicted, ~missing, count)


def _tube_violated(spec: MPCSpec, x, nominal, radius, missing, has_tube: bool):
    if not has_tube:
        return jnp.bool_(False)
    rows = spec.nonlinear_rows if spec.nonlinear_rows is not None else tuple(range(spec.nx))
    deviation = jnp.linalg.norm((x - nominal)[jnp.asarray(rows)])
    return ~missing & (deviation > radius * (1.0 + 1e-9) + 1e-12)


def _check_setup(spec: MPCSpec, params: MPCParams, x0):
    check_params(spec, params)
    check_initial_state(spec, params, x0)
    return jnp.asarray(x0)


def ideal_mpc(spec: MPCSpec) -> Controller:
    """Zero-delay nonlinear MPC (OCP 1 at every sample). A failed (or, with
    `fault.overrun`, late) solve is replaced by the previous plan advanced one sample."""
    check_spec(spec)

    def init(x0, params):
        x0 = _check_setup(spec, params, x0)
        sol = solve_nonlinear_ocp(spec, params, x0, _zero_guess(spec, params, x0), 0)
        return IdealState(jnp.int32(0), sol.plan, sol.status, _monitor_init(x0))

    def step(state, x, params, fault=None):
        overrun, missing_flag = _fault(fault)
        x_used, missing, innovation, exceeded = _measure(
            spec, params, state.monitor, x, missing_flag
        )
        shift = jnp.minimum(state.t, 1)
        guess = shift_guess(spec, params, x_used, state.plan.us, shift)
        sol = solve_nonlinear_ocp(spec, params, x_used, guess, state.t)
        ok = is_usable(sol.status) & jnp.all(jnp.isfinite(sol.plan.us)) & ~overrun
        stop_us = stop_shift(state.plan.us, shift)
        fallback_plan = Prediction(rollout(spec.model, x_used, stop_us, params.model), stop_us)
        plan = jax.tree.map(lambda a, b: jnp.where(ok, a, b), sol.plan, fallback_plan)
        u, saturated, nonfinite = _safe_input(plan.us[0], params)
        monitor = _monitor_next(spec, params, state.monitor, x_used, missing, u, ~ok)
        info = StepInfo(
            solved=jnp.bool_(True),
            status=sol.status,
            fallback=~ok,
            nominal=x_used,
            tube_radius=jnp.zeros((), x_used.dtype),
            saturated=saturated,
            nonfinite=nonfinite,
            iterations=sol.iterations,
            overrun=overrun,
            measurement_missing=missing,
            tube_violated=jnp.bool_(False),
            disturbance_exceeded=exceeded,
            innovation=innovation,
            fallbacks=monitor.fallbacks,
        )
        return u, IdealState(state.t + 1, plan, sol.status, monitor), info

    return Controller("ideal", 0, init, step, spec)


def time_triggered_mpc(spec: MPCSpec, delay: int) -> Controller:
    """OCP 1 solved every `delay` samples; each plan is applied `delay` samples late. A failed
    solve, or a plan that is late (`fault.overrun` at a period start), is replaced by the
    previous plan advanced `delay` samples (zero velocity once it runs out)."""
    check_spec(spec)
    check_delay(delay, spec.horizon)
    m = delay

    def init(x0, params):
        x0 = _check_setup(spec, params, x0)
        zeros = jnp.zeros((spec.horizon, spec.nu), x0.dtype)
        return TimeTriggeredState(
            jnp.int32(0), zeros, zeros, jnp.int32(0), jnp.bool_(False), _monitor_init(x0)
        )

    def solve(state, x, params, overrun):
        # The plan computed m samples ago becomes active, unless it is late: then the active
        # plan goes on, advanced by m samples.
        active = jnp.where(overrun, stop_shift(state.active, m), state.pending)
        # The last plan was computed m samples ago: shift it as the warm start.
        guess = shift_guess(spec, params, x, active, m)
        sol = solve_nonlinear_ocp(spec, params, x, guess, state.t)
        ok = is_usable(sol.status) & jnp.all(jnp.isfinite(sol.plan.us))
        pending = jnp.where(ok, sol.plan.us, stop_shift(active, m))
        new = TimeTriggeredState(state.t, active, pending, sol.status, ~ok | overrun, state.monitor)
        return new, sol.iterations, (~ok).astype(jnp.int32) + overrun.astype(jnp.int32)

    def skip(state, x, params, overrun):
        return state, jnp.int32(0), jnp.int32(0)

    def step(state, x, params, fault=None):
        overrun, missing_flag = _fault(fault)
        x_used, missing, innovation, exceeded = _measure(
            spec, params, state.monitor, x, missing_flag
        )
        phase = state.t % m
        state, iterations, new_fallbacks = jax.lax.cond(
            phase == 0, solve, skip, state, x_used, params, overrun
        )
        u, saturated, nonfinite = _safe_input(state.active[phase], params)
        monitor = _monitor_next(spec, params, state.monitor, x_used, missing, u, new_fallbacks)
        info = StepInfo(
            solved=phase == 0,
            status=state.status,
            fallback=state.fallback,
            nominal=x_used,
            tube_radius=jnp.zeros((), x_used.dtype),
            saturated=saturated,
            nonfinite=nonfinite,
            iterations=iterations,
            overrun=overrun & (phase == 0),
            measurement_missing=missing,
            tube_violated=jnp.bool_(False),
            disturbance_exceeded=exceeded,
            innovation=innovation,
            fallbacks=monitor.fallbacks,
        )
        return u, state._replace(t=state.t + 1, monitor=monitor), info

    return Controller(f"time-triggered(m={m})", m, init, step, spec)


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
    `converge=True` it iterates it to convergence (OCP 1 from the predicted state). A failed
    solve is replaced by the previous plan advanced `delay` samples (zero velocity once it runs
    out), applied with the ancillary feedback; so is a plan that is late (`fault.overrun` at a
    period start), and the next solve starts from the prediction along that fallback.
    """
    check_spec(spec)
    check_delay(delay, spec.horizon)
    if tube not in TUBES:
        raise ValueError(f"tube must be one of {TUBES}, got {tube!r}")
    if not isinstance(converge, bool):
        raise TypeError(f"converge: expected a bool, got {converge!r}")
    m = delay
    N = spec.horizon
    online_solver = solve_nonlinear_ocp if converge else solve_linear_ocp

    def gain(x, params):
        K = spec.terminal(x, params.model, params.Q, params.R).K.astype(x.dtype)
        return jnp.where(jnp.isfinite(K), K, jnp.zeros_like(K))

    def plan_from(x_start, guess, fallback_us, gap, K_gap, t, params, solver):
        K = gain(x_start, params)
        x_tight, u_tight, radius, settled = tightening(spec, params, gap, guess, K_gap, K, tube)
        sol = solver(spec, params, x_start, guess, t, x_tight, u_tight)
        ok = is_usable(sol.status) & jnp.all(jnp.isfinite(sol.plan.us))
        fallback = Prediction(rollout(spec.model, x_start, fallback_us, params.model), fallback_us)
        plan = jax.tree.map(lambda a, b: jnp.where(ok, a, b), sol.plan, fallback)
        status = jnp.where(settled | ~ok, sol.status, OCPStatus.TUBE_UNSETTLED)
        return plan, K, radius, status.astype(jnp.int32), ~ok

    def init(x0, params):
        # Offline: the first plan, for x(t_0) itself (no prediction gap), solved by SQP.
        x0 = _check_setup(spec, params, x0)
        no_gap = (x0[None], jnp.zeros((0, spec.nu), x0.dtype))
        guess = _zero_guess(spec, params, x0)
        K0 = gain(x0, params)
        plan, K, radius, status, fallback = plan_from(
            x0, guess, guess.us, no_gap, K0, jnp.int32(0), params, solve_nonlinear_ocp
        )
        monitor = _monitor_init(x0)._replace(fallbacks=fallback.astype(jnp.int32))
        return SmoothState(
            jnp.int32(0), plan, K, radius, plan, K, radius, status, fallback, monitor
        )

    def solve(state, x, params, overrun):
        late = stop_shift(state.active.us, m)
        late_plan = Prediction(rollout(spec.model, state.active.xs[m], late, params.model), late)
        late_radius = state.active_radius[jnp.minimum(jnp.arange(N + 1) + m, N)]
        pick = lambda a, b: jnp.where(overrun, a, b)  # noqa: E731
        active = jax.tree.map(pick, late_plan, state.next)
        K_act = pick(state.active_K, state.next_K)
        radius_act = pick(late_radius, state.next_radius)
        gap = rollout_with_feedback(spec, params, x, active, K_act, m)
        x_pred = gap[0][m]
        x_pred = jnp.where(jnp.all(jnp.isfinite(x_pred)), x_pred, active.xs[m])
        guess = shift_guess(spec, params, x_pred, active.us, m)
        plan, K, radius, status, fallback = plan_from(
            x_pred,
            guess,
            stop_shift(active.us, m),
            gap,
            K_act,
            state.t + m,
            params,
            online_solver,
        )
        new = SmoothState(
            state.t,
            active,
            K_act,
            radius_act,
            plan,
            K,
            radius,
            status,
            fallback | overrun,
            state.monitor,
        )
        return new, fallback.astype(jnp.int32) + overrun.astype(jnp.int32)

    def skip(state, x, params, overrun):
        return state, jnp.int32(0)

    def step(state, x, params, fault=None):
        overrun, missing_flag = _fault(fault)
        x_used, missing, innovation, exceeded = _measure(
            spec, params, state.monitor, x, missing_flag
        )
        phase = state.t % m
        state, new_fallbacks = jax.lax.cond(phase == 0, solve, skip, state, x_used, params, overrun)
        nominal = state.active.xs[phase]
        v = state.active.us[phase]
        u, saturated, nonfinite = _safe_input(v + state.active_K @ (x_used - nominal), params)
        radius = state.active_radius[phase]
        monitor = _monitor_next(spec, params, state.monitor, x_used, missing, u, new_fallbacks)
        info = StepInfo(
            solved=phase == 0,
            status=state.status,
            fallback=state.fallback,
            nominal=nominal,
            tube_radius=radius,
            saturated=saturated,
            nonfinite=nonfinite,
            iterations=(phase == 0).astype(jnp.int32),
            overrun=overrun & (phase == 0),
            measurement_missing=missing,
            tube_violated=_tube_violated(spec, x_used, nominal, radius, missing, tube != "none"),
            disturbance_exceeded=exceeded,
            innovation=innovation,
            fallbacks=monitor.fallbacks,
        )
        return u, state._replace(t=state.t + 1, monitor=monitor), info

    return Controller(f"smooth(m={m}, tube={tube})", m, init, step, spec)
