"""The robust tube-based smooth MPC: the paper's Algorithm 1 with computation time `m`.

At `t_k` (every `m` samples) it measures `x(t_k)`, predicts `x*(t_k + m | t_k)` with the
nominal model and the plan being applied (with its feedback), linearizes once along the
shifted plan, tightens the constraints by the tube around the new plan (`tightening.py`), and
solves the linear OCP 2 from that prediction with the same linearization, warm-started from
the applied plan's QP solution advanced `m` samples. The plan is stored and, from `t_{k+1}`,
applied as `u = v + K (x - x*)`; the ancillary gain `K` is `spec.lqr`'s at the plan's first
state (the terminal weight is `spec.lqr`'s at the horizon's last reference state).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..linearize import rollout
from ..mpc import (
    OCPStatus,
    TerminalMemo,
    cold_guess,
    is_usable,
    linearize_guess,
    shift_guess,
    solve_linear_ocp,
    terminal_memo,
)
from ..ocp import Prediction, shift_solution, zero_solution
from ..solvers.qp import QPSolution
from ..spec import MPCSpec, check_delay, check_spec
from ..sqp import solve_nonlinear_ocp
from .base import (
    Controller,
    Monitor,
    Solve,
    begin,
    check_setup,
    finish,
    monitor_init,
    select,
    stop_shift,
    warm_start,
)
from .tightening import TUBES, rollout_with_feedback, tightening


class Plan(NamedTuple):
    """A stored plan: `nominal` (its inputs and nominal states), `K: (nu, nx)` its ancillary
    gain, `radius: (N + 1,)` the tube radius along it, `qp` its QP solution, `proven` (bool)
    the radius is the proven tube's (`tightening.Tightening.proven`; false for a fallback or a
    late plan advanced)."""

    nominal: Prediction
    K: jax.Array
    radius: jax.Array
    qp: QPSolution
    proven: jax.Array


class SmoothState(NamedTuple):
    """`active`: the plan applied during the current period; `next`: the plan computed during
    it for the next one; the last solve's `status` and `fallback`; `monitor`; `terminal`: the
    last solve's terminal weight (`mpc.terminal_memo`, reused while its inputs stay)."""

    t: jax.Array
    active: Plan
    next: Plan
    status: jax.Array
    fallback: jax.Array
    monitor: Monitor
    terminal: TerminalMemo


def ancillary_gain(spec: MPCSpec, params, x) -> jax.Array:
    """`K: (nu, nx)` of `spec.lqr` at the plan's first state `x` (zeros where not finite)."""
    K = spec.lqr(x, params.model, params.Q, params.R).K.astype(x.dtype)
    return jnp.where(jnp.isfinite(K), K, jnp.zeros_like(K))


def advance(spec: MPCSpec, params, plan: Plan, steps: int) -> Plan:
    """`plan` advanced `steps` samples (zero velocity once it runs out, nominal states rolled
    out from its state at `steps`): what goes on when the next plan is late."""
    N = spec.horizon
    us = stop_shift(plan.nominal.us, steps, params.u_safe)
    nominal = Prediction(rollout(spec.model, plan.nominal.xs[steps], us, params.model), us)
    radius = plan.radius[jnp.minimum(jnp.arange(N + 1) + steps, N)]
    # A late plan's tube was not computed for the stop it pads with: not proven.
    qp = shift_solution(plan.qp, steps, N)
    return Plan(nominal, plan.K, radius, qp, jnp.zeros_like(plan.proven))


def _with_fallback(spec, params, ok, plan: Plan, x_start, fallback_us, warm) -> Plan:
    """`plan` where `ok`, else the fallback: `fallback_us: (N, nu)` rolled out from `x_start`,
    with `plan`'s gain and tube and `warm` as its QP solution. A cond, not a select: the
    fallback's rollout runs only where it is used."""

    def fallback():
        nominal = Prediction(rollout(spec.model, x_start, fallback_us, params.model), fallback_us)
        return select(True, plan._replace(nominal=nominal, qp=warm), plan)

    return jax.lax.cond(ok, lambda: plan, fallback)


def _plan_from(
    spec,
    tube,
    nonlinear,
    x_start,
    guess,
    fallback_us,
    gap,
    K_gap,
    K,
    warm,
    t,
    params,
    terminal,
    untightened=False,
    tube_guess=None,
):
    """The plan for `x_start`, and its status and fallback flag: OCP 1 by SQP where
    `nonlinear` (static), else OCP 2 (`terminal`: the `RiccatiSolution` of
    `mpc.terminal_weight` at `t`). `untightened` (bool, may be traced): solve without the
    tightening (the plan the first tube is then built along); `tube_guess`: the plan the
    tube is linearized along (default `guess`, which the solve starts from)."""
    model = linearize_guess(spec, params, guess)
    tube_model = model if tube_guess is None else linearize_guess(spec, params, tube_guess)
    tight = tightening(spec, params, gap, tube_model, K_gap, K, tube)
    tight = tight._replace(
        x_tight=jnp.where(untightened, 0.0, tight.x_tight).astype(tight.x_tight.dtype),
        u_tight=jnp.where(untightened, 0.0, tight.u_tight).astype(tight.u_tight.dtype),
        settled=tight.settled | untightened,
    )
    args = (spec, params, x_start, guess, t, tight.x_tight, tight.u_tight)
    solve = solve_nonlinear_ocp if nonlinear else solve_linear_ocp
    sol = solve(*args, warm_start=warm, model=model, terminal=terminal)
    # An unsettled tube (e.g. eta_w < 0 under jit) gives no plan, whatever the QP said.
    ok = is_usable(sol.status) & jnp.all(jnp.isfinite(sol.plan.us)) & tight.settled
    plan = Plan(sol.plan, K, tight.radius, sol.qp, tight.proven & ok)  # a fallback: not proven
    plan = _with_fallback(spec, params, ok, plan, x_start, fallback_us, warm)
    status = jnp.where(
        empty_tightening(spec, params, tight), OCPStatus.TIGHTENING_EMPTY, sol.status
    )
    status = jnp.where(tight.settled, status, OCPStatus.TUBE_UNSETTLED)
    return plan, status.astype(jnp.int32), ~ok, sol.qp.iterations


def empty_tightening(spec: MPCSpec, params, tight) -> jax.Array:
    """Bool scalar: the tightening leaves an empty range where the bounds themselves are
    ordered (`lower + tight > upper - tight` for an input or a constrained state row at some
    stage); crossed bounds are the QP's to report (INFEASIBLE)."""

    def empty(lower, upper, t):
        return jnp.any((lower <= upper) & (upper - lower < 2 * t))

    rows = np.asarray(spec.state_rows, np.int64)
    x_rows = (params.x_lower[rows], params.x_upper[rows], tight.x_tight[:, rows])
    return empty(params.u_lower, params.u_upper, tight.u_tight) | empty(*x_rows)


def _first_plan(spec, params, x0, terminal, plan_from):
    """The first plan, its status and fallback flag (`init`): OCP 1 solved twice from the
    cold guess, untightened, then with the tube built along that first plan (the tube
    `disturbance.largest_disturbance` evaluates; along the cold guess, e.g. a pole left to
    fall, it is far wider). The second solve starts from the cold guess, not from the
    untightened plan, which the tightening makes infeasible (on the arm its SQP then stopped
    short). One `scan`, so the SQP is traced once."""
    N = spec.horizon
    no_gap = (x0[None], jnp.zeros((0, spec.nu), x0.dtype))
    guess = cold_guess(spec, params, x0)
    K = ancillary_gain(spec, params, x0)
    zero = zero_solution(N, spec.nu, len(spec.state_rows), x0.dtype)
    warm = warm_start(zero, guess.us, 0, N)
    args = (x0, guess, guess.us, no_gap, K, K, warm, jnp.int32(0), params, terminal)

    def attempt(along, untightened):
        options = dict(untightened=untightened, tube_guess=along)
        plan, status, fallback, _ = plan_from(*args, first=True, **options)
        return plan.nominal, (plan, status, fallback)

    last = jax.lax.scan(attempt, guess, jnp.array([True, False]))[1]
    return jax.tree.map(lambda a: a[-1], last)


def smooth_mpc(
    spec: MPCSpec, delay: int, tube: str = "robust", converge: bool = False
) -> Controller:
    """Robust tube-based smooth MPC (Algorithm 1) with computation time `delay` samples.

    Each period solves the linear OCP 2 once (linearized along the shifted plan); `converge=True`
    iterates it to convergence (OCP 1 from the predicted state). A failed solve, or a late plan
    (`fault.overrun`), is replaced by the previous plan advanced `delay` samples (the safe input
    once it runs out), with the ancillary feedback; the next solve predicts along that fallback.

    Examples:
        >>> c = jaxmpc.smooth_mpc(problem.spec, delay=1)  # `problem`: `jaxmpc.setup`'s example
        >>> c.name, c.delay
        ('smooth(m=1, tube=robust)', 1)
    """
    check_spec(spec)
    check_delay(delay, spec.horizon)
    if tube not in TUBES:
        raise ValueError(f"tube must be one of {TUBES}, got {tube!r}")
    if not isinstance(converge, bool):
        raise TypeError(f"converge: expected a bool, got {converge!r}")
    m, N = delay, spec.horizon

    def plan_from(*args, first, **options):
        return _plan_from(spec, tube, first or converge, *args, **options)

    def init(x0, params):
        # Offline: the first plan, for x(t_0) itself (no prediction gap), solved by SQP.
        x0 = check_setup(spec, params, x0)
        t0 = jnp.int32(0)
        terminal = terminal_memo(spec, params, t0)
        plan, status, fallback = _first_plan(spec, params, x0, terminal.solution, plan_from)
        monitor = monitor_init(x0, fallback)
        return SmoothState(t0, plan, plan, status, fallback, monitor, terminal)

    def solve(state, x, params, overrun):
        # The plan due now becomes active, unless it is late: then the active one goes on.
        late = lambda: select(True, advance(spec, params, state.active, m), state.next)  # noqa: E731
        active = jax.lax.cond(overrun, late, lambda: state.next)
        gap = rollout_with_feedback(spec, params, x, active.nominal, active.K, m)
        x_pred = gap[0][m]
        x_pred = jnp.where(jnp.all(jnp.isfinite(x_pred)), x_pred, active.nominal.xs[m])
        guess = shift_guess(spec, params, x_pred, active.nominal.us, m)
        warm = warm_start(active.qp, guess.us, m, N)
        K = ancillary_gain(spec, params, x_pred)
        fallback_us = stop_shift(active.nominal.us, m, params.u_safe)
        t = state.t + m
        terminal = terminal_memo(spec, params, t, state.terminal)
        args = (x_pred, guess, fallback_us, gap, active.K, K, warm, t, params, terminal.solution)
        plan, status, fallback, qp_iterations = plan_from(*args, first=False)
        new = state._replace(
            active=active, next=plan, status=status, fallback=fallback | overrun, terminal=terminal
        )
        count = fallback.astype(jnp.int32) + overrun.astype(jnp.int32)
        return new, qp_iterations, count

    def skip(state, x, params, overrun):
        return state, jnp.int32(0), jnp.int32(0)

    def step(state, x, params, fault=None):
        seen = begin(spec, params, state.monitor, x, fault)
        phase = state.t % m
        state, qp_iterations, count = jax.lax.cond(
            phase == 0, solve, skip, state, seen.x, params, seen.overrun
        )
        solved = phase == 0
        active = state.active
        nominal = active.nominal.xs[phase]
        u = active.nominal.us[phase] + active.K @ (seen.x - nominal)
        report = Solve(solved, state.status, state.fallback, solved, qp_iterations, count)
        u, monitor, info = finish(
            spec,
            params,
            state.monitor,
            seen,
            u,
            report,
            nominal,
            active.radius[phase],
            tube != "none",
            active.proven,
        )
        return u, state._replace(t=state.t + 1, monitor=monitor), info

    return Controller(f"smooth(m={m}, tube={tube})", m, init, step, spec)
