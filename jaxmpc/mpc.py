"""Solving the linear OCP 2 of one MPC tick, and the pieces OCP 1's SQP (`jaxmpc.sqp`) shares.

Both start from a guess `(xs: (N + 1, nx), us: (N, nu))`, linearize the nominal model along it
(one affine model per stage), condense and solve the QP (`condensed_qp`, `solve_condensed_qp`).
OCP 2 is one such solve (the paper's linear OCP, here with stage-wise linearization of the warm
start: a real-time iteration). OCP 1 repeats it, with Newton steps and a line search, until
the inputs stop changing (`sqp.solve_nonlinear_ocp`).

Warm starts: the QP variables are the stacked inputs `z = vec(u_0..u_{N-1})`, so the previous
period's QP solution advanced by the period (`ocp.shift_solution`: primal, multipliers and with
them the active set) seeds the next solve; inside the SQP each QP starts from the last one's
solution. The terminal weight (`terminal_weight`) is solved once per OCP, and the controllers
keep it between solves (`terminal_memo`: solved again only when its inputs change).

The problem's types, `MPCSpec` (static) and `MPCParams` (traced), are in `jaxmpc.spec`.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _checks as checks
from .linearize import AffineModel, linearize_trajectory, rollout
from .ocp import (
    LQOCP,
    Prediction,
    check_prediction,
    condense,
    cost,
    harden_solution,
    soften,
    soften_solution,
)
from .solvers.lqr import RiccatiSolution
from .solvers.qp import ActiveSetOptions, QPSolution, solve_qp
from .solvers.status import CODES, StatusCode
from .spec import (
    MPCParams,
    MPCSpec,
    check_params,
    check_spec,
    check_state,
    input_reference,
    reference_window,
    safe_inputs,
)

OCPStatus = StatusCode(
    "OCPStatus",
    [(name, code) for code, (name, _) in sorted(CODES.items())]
    + [("QP_MAX_ITER", 1), ("INFEASIBLE", 2), ("UNBOUNDED", 3)],
    module=__name__,
)
"""The OCP's status codes (an `IntEnum` over `solvers.status.CODES`; `OCPStatus(s).remedy`):
the QP's under their names, plus SQP_NOT_CONVERGED, TERMINAL_FAILED, TUBE_UNSETTLED and
TIGHTENING_EMPTY."""
OCPStatus.__doc__ = """The QP's statuses under their names (`solvers.status.QPStatus`) plus
the SQP's and the tube's own; one vocabulary with remedies (`solvers.status.CODES`;
`OCPStatus(s).remedy`). `QP_MAX_ITER`, `INFEASIBLE` and `UNBOUNDED` are the older names of
1-3 (aliases)."""


class OCPSolution(NamedTuple):
    """`plan`: the inputs with the NONLINEAR nominal rollout of them (`xs: (N + 1, nx)`);
    `qp`: the last QP solution; `terminal`: P, K at the end of the horizon; `status`;
    `iterations` (SQP); `cost`: OCP objective of `plan`."""

    plan: Prediction
    qp: QPSolution
    terminal: RiccatiSolution
    status: jax.Array
    iterations: jax.Array
    cost: jax.Array


def shift_guess(spec: MPCSpec, params: MPCParams, x0, us, steps) -> Prediction:
    """Drop the first `steps` inputs of `us: (N, nu)` (repeating the last), roll out from `x0`."""
    N = us.shape[0]
    index = jnp.minimum(jnp.arange(N) + steps, N - 1)
    shifted = us[index]
    return Prediction(rollout(spec.model, x0, shifted, params.model), shifted)


def cold_guess(spec: MPCSpec, params: MPCParams, x0) -> Prediction:
    """Zero inputs `(N, nu)` and their nominal rollout from `x0: (nx,)`: the guess of a first
    solve."""
    us = safe_inputs(spec, params, spec.horizon, jnp.asarray(x0).dtype)
    return Prediction(rollout(spec.model, x0, us, params.model), us)


def linearize_guess(spec: MPCSpec, params: MPCParams, guess: Prediction) -> AffineModel:
    """The nominal model linearized at each stage of `guess`: leaves `(N, ...)`."""
    return linearize_trajectory(spec.model, guess.xs[:-1], guess.us, params.model)


def terminal_weight(spec: MPCSpec, params: MPCParams, t) -> RiccatiSolution:
    """`spec.lqr` at the reference state of sample `t + N` (the end of the horizon of a plan
    starting at sample `t`): its `P` is the terminal weight (`terminal_memo` without a memo)."""
    return terminal_memo(spec, params, t).solution


class TerminalMemo(NamedTuple):
    """A terminal weight with what it was computed from: `solution` is
    `terminal_weight(spec, params, t)` for the reference state `x_ref: (nx,)` at the end of the
    horizon and `inputs = (params.model, params.Q, params.R)`."""

    x_ref: jax.Array
    inputs: tuple
    solution: RiccatiSolution


def terminal_memo(spec: MPCSpec, params: MPCParams, t, memo: TerminalMemo | None = None):
    """`terminal_weight(spec, params, t)` as a `TerminalMemo`, reusing `memo.solution` where
    the reference state and `inputs` equal `memo`'s exactly (`lax.cond`: the Riccati equation
    is solved only when one of them changed, e.g. never again along a constant reference).
    Exact: the weight is a function of these inputs alone."""
    x_ref = reference_window(params, t, spec.horizon + 1)[-1]
    inputs = (params.model, params.Q, params.R)

    def fresh():
        return spec.lqr(x_ref, *inputs)

    if memo is None:
        return TerminalMemo(x_ref, inputs, fresh())
    same = jax.tree.map(lambda a, b: jnp.all(a == b), (x_ref, inputs), (memo.x_ref, memo.inputs))
    solution = jax.lax.cond(jnp.all(jnp.stack(jax.tree.leaves(same))), lambda: memo.solution, fresh)
    return TerminalMemo(x_ref, inputs, solution)


def build_ocp(
    spec: MPCSpec,
    params: MPCParams,
    x0,
    guess: Prediction,
    t,
    x_tight,
    u_tight,
    model: AffineModel | None = None,
    terminal: RiccatiSolution | None = None,
):
    """The LQ OCP linearized along `guess`, with bounds tightened by `x_tight: (N, nx)`,
    `u_tight: (N, nu)`; returns `(LQOCP, RiccatiSolution)`. `model` (the linearization along
    `guess`, `linearize_guess`) and `terminal` (`terminal_weight(spec, params, t)`) are
    computed here unless the caller already has them."""
    N = spec.horizon
    if model is None:
        model = linearize_guess(spec, params, guess)
    x_ref = reference_window(params, t, N + 1)
    if terminal is None:
        terminal = terminal_weight(spec, params, t)
    dtype = model.A.dtype
    ocp = LQOCP(
        model=model,
        Q=params.Q.astype(dtype),
        R=params.R.astype(dtype),
        P=terminal.P.astype(dtype),
        x0=x0,
        x_ref=x_ref.astype(dtype),
        u_ref=input_reference(spec, params, t, N).astype(dtype),
        x_lower=params.x_lower + x_tight,
        x_upper=params.x_upper - x_tight,
        u_lower=params.u_lower + u_tight,
        u_upper=params.u_upper - u_tight,
    )
    return ocp, terminal


def solve_linear_ocp(
    spec: MPCSpec,
    params: MPCParams,
    x0,
    guess: Prediction,
    t,
    x_tight,
    u_tight,
    warm_start: QPSolution | None = None,
    model: AffineModel | None = None,
    terminal: RiccatiSolution | None = None,
) -> OCPSolution:
    """One linearize + condense + QP solve (OCP 2).

    `warm_start`: a `QPSolution` of this QP's shape (e.g. the previous period's, advanced by
    `ocp.shift_solution`) seeding the QP solver; `None` starts it cold. `model` and
    `terminal`: see `build_ocp` (pass them to avoid computing them twice)."""
    check_ocp_call(spec, params, x0, guess, t, x_tight, u_tight)
    check_precomputed(spec, model, terminal)
    return _solve_linear(spec, params, x0, guess, t, x_tight, u_tight, warm_start, model, terminal)


def _solve_linear(spec, params, x0, guess, t, x_tight, u_tight, warm_start, model, terminal):
    ocp, qp, terminal = condensed_qp(spec, params, x0, guess, t, x_tight, u_tight, model, terminal)
    sol = solve_condensed_qp(spec, qp, warm_start)
    return finish_solution(spec, params, ocp, x0, sol, terminal, sol.z.reshape(spec.horizon, -1))


def condensed_qp(spec, params, x0, guess, t, x_tight, u_tight, model=None, terminal=None):
    """`build_ocp` and its condensed QP (`ocp.condense` on `spec.state_rows`): returns
    `(LQOCP, QP, RiccatiSolution)`."""
    ocp, terminal = build_ocp(spec, params, x0, guess, t, x_tight, u_tight, model, terminal)
    return ocp, condense(ocp, spec.state_rows), terminal


def solve_condensed_qp(spec: MPCSpec, qp, warm_start: QPSolution | None) -> QPSolution:
    """`solve_qp` of an OCP's condensed `qp` with the spec's method, iterations and tolerance;
    with `spec.soft_state_weight` its state rows are softened first (`ocp.soften`) and the
    solution is returned in the hard QP's shapes."""
    soft, options = spec.soft_state_weight is not None, None
    n = qp.g.shape[0]
    if soft:  # the state rows as an exact L1 penalty; the solution in the hard QP's shapes
        qp = soften(qp, spec.soft_state_weight)
        warm_start = None if warm_start is None else soften_solution(warm_start)
        if spec.qp_method == "auto":  # the slacks double n: keep the CPU kernel in the rule
            options = ActiveSetOptions(cold_max_n=max(128, qp.g.shape[0]))
    sol = solve_qp(
        qp,
        warm_start=warm_start,
        max_iter=spec.qp_iterations,
        tol=spec.qp_tol,
        method=spec.qp_method,
        options=options,
    )
    return harden_solution(sol, n) if soft else sol


def finish_solution(spec, params, ocp, x0, sol: QPSolution, terminal, us) -> OCPSolution:
    """The `OCPSolution` of the inputs `us: (N, nu)` rolled out through the nonlinear model,
    with the QP solution `sol`, one iteration and status `TERMINAL_FAILED` where the terminal
    weight failed, else the QP's."""
    plan = Prediction(rollout(spec.model, x0, us, params.model), us)
    status = jnp.where(terminal.status != 0, OCPStatus.TERMINAL_FAILED, sol.status).astype(
        jnp.int32
    )
    return OCPSolution(plan, sol, terminal, status, jnp.int32(1), cost(ocp, plan))


def is_usable(status) -> jax.Array:
    """Whether a plan may be applied: every QP solved (the SQP may stop short of its
    tolerance: each iterate is feasible for its linearization)."""
    return (status == OCPStatus.SOLVED) | (status == OCPStatus.SQP_NOT_CONVERGED)


# Argument checks ----------------------------------------------------------------------


def check_ocp_call(spec, params, x0, guess, t, x_tight=None, u_tight=None) -> None:
    """Arguments of `mpc.solve_linear_ocp` / `solve_nonlinear_ocp`."""
    check_spec(spec)
    check_params(spec, params)
    check_state("x0", x0, spec.nx)
    check_prediction("guess", guess, spec.horizon, spec.nx, spec.nu)
    if np.ndim(t) != 0:
        raise ValueError(f"t: expected a scalar sample index, got shape {np.shape(t)}")
    for name, value, n in (("x_tight", x_tight, spec.nx), ("u_tight", u_tight, spec.nu)):
        if value is not None:
            checks.as_array(name, value, shape=(spec.horizon, n))
            checks.nonnegative(name, value)


def check_precomputed(spec, model, terminal) -> None:
    """The optional `model` (an `AffineModel` with leaves `(N, nx, nx)`, `(N, nx, nu)`,
    `(N, nx)`) and `terminal` (a `RiccatiSolution` with `P: (nx, nx)`) of `build_ocp`."""
    N, nx, nu = spec.horizon, spec.nx, spec.nu
    if model is not None:
        if not isinstance(model, AffineModel):
            raise TypeError(f"model: expected a jaxmpc.AffineModel, got {type(model).__name__}")
        for name, shape in (("A", (N, nx, nx)), ("B", (N, nx, nu)), ("c", (N, nx))):
            checks.as_array(f"model.{name}", getattr(model, name), shape=shape)
    if terminal is not None:
        if not isinstance(terminal, RiccatiSolution):
            raise TypeError(
                f"terminal: expected a jaxmpc.RiccatiSolution, got {type(terminal).__name__}"
            )
        checks.as_array("terminal.P", terminal.P, shape=(nx, nx))
