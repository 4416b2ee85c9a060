"""The ideal MPC: zero delay, OCP 1 solved to convergence at every sample.

At sample `t` it measures `x(t)`, solves the nonlinear OCP 1 from it by SQP (the guess and
the QP warm start are the previous plan and its QP solution advanced one sample) and applies
the plan's first input at once: the theoretical best, not realizable when a solve takes time.
A failed (or, with `fault.overrun`, late) solve is replaced by the previous plan advanced one
sample, zero velocity once it runs out. With `MPCSpec.soft_state_weight` its state rows are
an exact L1 penalty (`ocp.soften`).

`init` solves nothing: its plan is the cold guess (the safe inputs and their rollout) and its
QP solution zero, so the first `step` solves OCP 1 from the cold guess at the first
measurement, and a closed loop holds one SQP in its program, not two (the SQP is the largest
part of the loop's program). A failed first solve falls back to the safe inputs.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..linearize import rollout
from ..mpc import (
    TerminalMemo,
    cold_guess,
    is_usable,
    shift_guess,
    terminal_memo,
)
from ..ocp import Prediction, zero_solution
from ..solvers.qp import QPSolution
from ..spec import MPCSpec, check_spec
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


class IdealState(NamedTuple):
    """`t`: the sample index; `plan`: the plan of the last sample with its nominal states
    (before the first solve: the cold guess); `qp`: its last QP solution (the next warm start;
    before the first solve: zero); `status` (0 before the first solve); `monitor`;
    `terminal`: the last solve's terminal weight (`mpc.terminal_memo`, reused while its inputs
    stay)."""

    t: jax.Array
    plan: Prediction
    qp: QPSolution
    status: jax.Array
    monitor: Monitor
    terminal: TerminalMemo


def ideal_mpc(spec: MPCSpec) -> Controller:
    """Zero-delay nonlinear MPC (OCP 1 at every sample). A failed (or, with
    `fault.overrun`, late) solve is replaced by the previous plan advanced one sample."""
    check_spec(spec)
    N = spec.horizon

    def init(x0, params):
        x0 = check_setup(spec, params, x0)
        t0 = jnp.int32(0)
        terminal = terminal_memo(spec, params, t0)
        qp = zero_solution(N, spec.nu, len(spec.state_rows), x0.dtype)
        guess = cold_guess(spec, params, x0)
        return IdealState(t0, guess, qp, jnp.int32(0), monitor_init(x0), terminal)

    def step(state, x, params, fault=None):
        seen = begin(spec, params, state.monitor, x, fault)
        shift = jnp.minimum(state.t, 1)
        guess = shift_guess(spec, params, seen.x, state.plan.us, shift)
        warm = warm_start(state.qp, guess.us, shift, N)
        terminal = terminal_memo(spec, params, state.t, state.terminal)
        sol = solve_nonlinear_ocp(
            spec, params, seen.x, guess, state.t, warm_start=warm, terminal=terminal.solution
        )
        ok = is_usable(sol.status) & jnp.all(jnp.isfinite(sol.plan.us)) & ~seen.overrun
        stop_us = stop_shift(state.plan.us, shift, params.u_safe)
        fallback = Prediction(rollout(spec.model, seen.x, stop_us, params.model), stop_us)
        plan = select(ok, sol.plan, fallback)
        qp = select(ok, sol.qp, warm)
        solve = Solve(True, sol.status, ~ok, sol.iterations, sol.qp.iterations, ~ok)
        u, monitor, info = finish(spec, params, state.monitor, seen, plan.us[0], solve, seen.x)
        return u, IdealState(state.t + 1, plan, qp, sol.status, monitor, terminal), info

    return Controller(
        "ideal" + ("" if spec.soft_state_weight is None else "(soft)"), 0, init, step, spec
    )
