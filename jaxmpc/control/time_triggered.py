"""The time-triggered MPC: OCP 1 solved every `m` samples, each plan applied `m` samples late.

At `t_k = k m` it measures `x(t_k)` and solves OCP 1 from it (guess and QP warm start: the
plan that becomes active now and its QP solution, advanced `m` samples); the plan arrives at
`t_k + m`, when its first `m` inputs are applied open loop. Until the first plan arrives the
input is the safe default, zero velocity. A failed solve, or a plan that is late
(`fault.overrun` at a period start), is replaced by the previous plan advanced `m` samples
(zero velocity once it runs out).

With `MPCSpec.soft_state_weight` set, OCP 1's state rows are an exact L1 penalty
(`ocp.soften`): the soft-constrained baseline, whose OCPs stay feasible when the late plan
has let the state leave the state box.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..mpc import TerminalMemo, is_usable, shift_guess, terminal_memo
from ..ocp import shift_solution, zero_solution
from ..solvers.qp import QPSolution
from ..spec import MPCSpec, check_delay, check_spec, safe_inputs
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


class TimeTriggeredState(NamedTuple):
    """`active: (N, nu)` the inputs applied during the current period and `active_qp` their
    QP solution; `pending: (N, nu)` the plan computed at the current period's start (applied
    from the next one) and `pending_qp`; the last solve's `status` and `fallback`;
    `monitor`; `terminal`: the last solve's terminal weight (`mpc.terminal_memo`, reused
    while its inputs stay)."""

    t: jax.Array
    active: jax.Array
    active_qp: QPSolution
    pending: jax.Array
    pending_qp: QPSolution
    status: jax.Array
    fallback: jax.Array
    monitor: Monitor
    terminal: TerminalMemo


def time_triggered_mpc(spec: MPCSpec, delay: int) -> Controller:
    """OCP 1 solved every `delay` samples; each plan is applied `delay` samples late. A failed
    solve, or a plan that is late (`fault.overrun` at a period start), is replaced by the
    previous plan advanced `delay` samples (zero velocity once it runs out)."""
    check_spec(spec)
    check_delay(delay, spec.horizon)
    m, N = delay, spec.horizon

    def init(x0, params):
        x0 = check_setup(spec, params, x0)
        zeros = safe_inputs(spec, params, N, x0.dtype)  # the pre-plan input: u_safe
        qp = zero_solution(N, spec.nu, len(spec.state_rows), x0.dtype)
        false, t0 = jnp.bool_(False), jnp.int32(0)
        terminal = terminal_memo(spec, params, t0)
        return TimeTriggeredState(
            t0, zeros, qp, zeros, qp, jnp.int32(0), false, monitor_init(x0), terminal
        )

    def solve(state, x, params, overrun):
        # The plan computed m samples ago becomes active, unless it is late: then the active
        # plan goes on, advanced by m samples.
        active = jnp.where(overrun, stop_shift(state.active, m, params.u_safe), state.pending)
        active_qp = select(overrun, shift_solution(state.active_qp, m, N), state.pending_qp)
        # It was computed m samples ago: shifted, it is the guess and the warm start.
        guess = shift_guess(spec, params, x, active, m)
        warm = warm_start(active_qp, guess.us, m, N)
        terminal = terminal_memo(spec, params, state.t, state.terminal)
        sol = solve_nonlinear_ocp(
            spec, params, x, guess, state.t, warm_start=warm, terminal=terminal.solution
        )
        ok = is_usable(sol.status) & jnp.all(jnp.isfinite(sol.plan.us))
        pending = jnp.where(ok, sol.plan.us, stop_shift(active, m, params.u_safe))
        pending_qp = select(ok, sol.qp, warm)
        new = state._replace(
            active=active,
            active_qp=active_qp,
            pending=pending,
            pending_qp=pending_qp,
            status=sol.status,
            fallback=~ok | overrun,
            terminal=terminal,
        )
        count = (~ok).astype(jnp.int32) + overrun.astype(jnp.int32)
        return new, sol.iterations, sol.qp.iterations, count

    def skip(state, x, params, overrun):
        return state, jnp.int32(0), jnp.int32(0), jnp.int32(0)

    def step(state, x, params, fault=None):
        seen = begin(spec, params, state.monitor, x, fault)
        phase = state.t % m
        state, iterations, qp_iterations, count = jax.lax.cond(
            phase == 0, solve, skip, state, seen.x, params, seen.overrun
        )
        solve_info = Solve(
            phase == 0, state.status, state.fallback, iterations, qp_iterations, count
        )
        u, monitor, info = finish(
            spec, params, state.monitor, seen, state.active[phase], solve_info, seen.x
        )
        return u, state._replace(t=state.t + 1, monitor=monitor), info

    soft = "" if spec.soft_state_weight is None else ", soft"
    return Controller(f"time-triggered(m={m}{soft})", m, init, step, spec)
