"""Solving the OCPs of one MPC tick: the linear OCP 2 and the nonlinear OCP 1 (by SQP).

Both start from a guess `(xs: (N + 1, nx), us: (N, nu))`, linearize the nominal model along it
(one affine model per stage), condense and solve the QP. OCP 2 is one such solve (the paper's
linear OCP, here with stage-wise linearization of the warm start: a real-time iteration).
OCP 1 repeats it from the new plan until the inputs stop changing (Gauss-Newton SQP with full
steps; a fixed point satisfies the first-order conditions of OCP 1).

`MPCSpec` holds what is static (functions, sizes, iteration counts); `MPCParams` holds arrays
that may be traced (weights, bounds, reference, model parameters, disturbance bounds).
"""

import enum
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _checks as checks
from .dynamics import DiscreteModel
from .linearize import linearize_trajectory, rollout
from .ocp import LQOCP, Prediction, check_prediction, condense, cost, expand
from .solvers.lqr import RiccatiSolution
from .solvers.qp import QPSolution, solve_qp


class MPCSpec(NamedTuple):
    """Static description. `terminal(x_ref_N, model_params, Q, R) -> RiccatiSolution` gives
    the terminal weight `P` and the ancillary gain `K` at a state."""

    model: DiscreteModel
    horizon: int
    delta: float
    nx: int
    nu: int
    state_rows: tuple[int, ...]
    terminal: Callable[..., RiccatiSolution]
    nonlinear_rows: tuple[int, ...] | None = None
    qp_iterations: int = 50
    qp_tol: float = 1e-9
    sqp_iterations: int = 30
    sqp_tol: float = 1e-7


class MPCParams(NamedTuple):
    """Traced parameters. `reference: (T_ref, nx)` per sample (held at its last row beyond);
    bounds `(nx,)`, `(nu,)`; `eta_w`: bound on disturbance plus model mismatch per sample;
    `eta_H`: Hessian bound of the nominal model; `curvature: (3,)` bounds of its Hessian
    blocks `(xx, xu, uu)` (`bounds.hessian_block_bounds`)."""

    model: Any
    Q: jax.Array
    R: jax.Array
    x_lower: jax.Array
    x_upper: jax.Array
    u_lower: jax.Array
    u_upper: jax.Array
    reference: jax.Array
    eta_w: jax.Array
    eta_H: jax.Array
    curvature: jax.Array


class OCPStatus(enum.IntEnum):
    """QP statuses 0-4 (see `qp.QPStatus`), plus the SQP's own."""

    SOLVED = 0
    QP_MAX_ITER = 1
    INFEASIBLE = 2
    UNBOUNDED = 3
    NUMERICAL_ERROR = 4
    SQP_NOT_CONVERGED = 5
    TERMINAL_FAILED = 6
    TUBE_UNSETTLED = 7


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


def reference_window(params: MPCParams, t, length: int) -> jax.Array:
    """Rows `t .. t + length - 1` of the reference, clamped at its last row: `(length, nx)`."""
    index = jnp.minimum(t + jnp.arange(length), params.reference.shape[0] - 1)
    return params.reference[index]


def shift_guess(spec: MPCSpec, params: MPCParams, x0, us, steps) -> Prediction:
    """Drop the first `steps` inputs of `us: (N, nu)` (repeating the last), roll out from `x0`."""
    N = us.shape[0]
    index = jnp.minimum(jnp.arange(N) + steps, N - 1)
    shifted = us[index]
    return Prediction(rollout(spec.model, x0, shifted, params.model), shifted)


def build_ocp(spec: MPCSpec, params: MPCParams, x0, guess: Prediction, t, x_tight, u_tight):
    """The LQ OCP linearized along `guess`, with bounds tightened by `x_tight: (N, nx)`,
    `u_tight: (N, nu)`; returns `(LQOCP, RiccatiSolution)`."""
    N = spec.horizon
    model = linearize_trajectory(spec.model, guess.xs[:-1], guess.us, params.model)
    x_ref = reference_window(params, t, N + 1)
    terminal = spec.terminal(x_ref[-1], params.model, params.Q, params.R)
    dtype = model.A.dtype
    ocp = LQOCP(
        model=model,
        Q=params.Q.astype(dtype),
        R=params.R.astype(dtype),
        P=terminal.P.astype(dtype),
        x0=x0,
        x_ref=x_ref.astype(dtype),
        u_ref=jnp.zeros((N, spec.nu), dtype),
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
) -> OCPSolution:
    """One linearize + condense + QP solve (OCP 2)."""
    check_ocp_call(spec, params, x0, guess, t, x_tight, u_tight)
    ocp, terminal = build_ocp(spec, params, x0, guess, t, x_tight, u_tight)
    qp = condense(ocp, spec.state_rows)
    sol = solve_qp(qp, warm_start=warm_start, max_iter=spec.qp_iterations, tol=spec.qp_tol)
    us = expand(ocp, sol.z).us
    plan = Prediction(rollout(spec.model, x0, us, params.model), us)
    status = jnp.where(terminal.status != 0, OCPStatus.TERMINAL_FAILED, sol.status).astype(
        jnp.int32
    )
    return OCPSolution(plan, sol, terminal, status, jnp.int32(1), cost(ocp, plan))


def solve_nonlinear_ocp(
    spec: MPCSpec,
    params: MPCParams,
    x0,
    guess: Prediction,
    t,
    x_tight=None,
    u_tight=None,
) -> OCPSolution:
    """OCP 1 by SQP: repeat `solve_linear_ocp` along the last plan until `max |du| <= tol`
    (at most `spec.sqp_iterations` QPs; the QP is traced once, inside the loop)."""
    check_ocp_call(spec, params, x0, guess, t, x_tight, u_tight)
    N = spec.horizon
    dtype = guess.xs.dtype
    x_tight = jnp.zeros((N, spec.nx), dtype) if x_tight is None else x_tight
    u_tight = jnp.zeros((N, spec.nu), dtype) if u_tight is None else u_tight

    def linear(plan):
        return solve_linear_ocp(spec, params, x0, plan, t, x_tight, u_tight)

    template = jax.eval_shape(linear, guess)
    start = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), template)._replace(plan=guess)

    def cond(carry):
        k, sol, step = carry
        running = (k < spec.sqp_iterations) & (step > spec.sqp_tol) & (sol.status == 0)
        return (k == 0) | running

    def body(carry):
        k, sol, _ = carry
        new = linear(sol.plan)
        step = jnp.max(jnp.abs(new.plan.us - sol.plan.us))
        return k + 1, new._replace(iterations=k + 1), step

    inf = jnp.asarray(jnp.inf, dtype)
    k, sol, step = jax.lax.while_loop(cond, body, (jnp.int32(0), start, inf))
    status = jnp.where(
        (sol.status == 0) & (step > spec.sqp_tol), OCPStatus.SQP_NOT_CONVERGED, sol.status
    ).astype(jnp.int32)
    return sol._replace(status=status, iterations=k)


def is_usable(status) -> jax.Array:
    """Whether a plan may be applied: every QP solved (the SQP may stop short of its
    tolerance: each iterate is feasible for its linearization)."""
    return (status == OCPStatus.SOLVED) | (status == OCPStatus.SQP_NOT_CONVERGED)


# Argument checks ----------------------------------------------------------------------


def check_spec(spec) -> None:
    """An `mpc.MPCSpec` with consistent static fields."""
    if not isinstance(spec, MPCSpec):
        raise TypeError(f"spec: expected a jaxmpc.MPCSpec, got {type(spec).__name__}")
    checks.callable_("spec.model", spec.model)
    checks.callable_("spec.terminal", spec.terminal)
    checks.integer("spec.horizon", spec.horizon, 1)
    checks.integer("spec.nx", spec.nx, 1)
    checks.integer("spec.nu", spec.nu, 1)
    checks.positive_float("spec.delta", spec.delta)
    checks.integer("spec.qp_iterations", spec.qp_iterations, 1)
    checks.integer("spec.sqp_iterations", spec.sqp_iterations, 1)
    checks.positive_float("spec.qp_tol", spec.qp_tol)
    checks.positive_float("spec.sqp_tol", spec.sqp_tol)
    for field in ("state_rows", "nonlinear_rows"):
        rows = getattr(spec, field)
        if rows is None and field == "nonlinear_rows":
            continue
        if not isinstance(rows, tuple) or not all(
            isinstance(r, int) and not isinstance(r, bool) for r in rows
        ):
            raise TypeError(f"spec.{field}: expected a tuple of ints, got {rows!r}")
        if any(not 0 <= r < spec.nx for r in rows) or len(set(rows)) != len(rows):
            raise ValueError(
                f"spec.{field}: expected distinct state indices in [0, {spec.nx}), got {rows!r}"
            )


def check_delay(delay, horizon: int) -> None:
    """`1 <= delay <= horizon`, a static int."""
    checks.integer("delay", delay, 1, horizon)


def check_params(spec, params) -> None:
    """An `mpc.MPCParams` whose arrays fit `spec`: shapes always, values where concrete."""
    if not isinstance(params, MPCParams):
        raise TypeError(f"params: expected a jaxmpc.MPCParams, got {type(params).__name__}")
    nx, nu = spec.nx, spec.nu
    checks.as_array("params.Q", params.Q, shape=(nx, nx))
    checks.as_array("params.R", params.R, shape=(nu, nu))
    for name, n in (("x_lower", nx), ("x_upper", nx), ("u_lower", nu), ("u_upper", nu)):
        checks.as_array(f"params.{name}", getattr(params, name), shape=(n,))
    checks.as_array("params.reference", params.reference, shape=(None, nx))
    if np.shape(params.reference)[0] < 1:
        raise ValueError("params.reference: expected at least one row, got shape (0, nx)")
    checks.as_array("params.curvature", params.curvature, shape=(3,))
    checks.semidefinite("params.Q", params.Q)
    checks.semidefinite("params.R", params.R, definite=True)
    checks.ordered("params.x_lower", params.x_lower, "params.x_upper", params.x_upper)
    checks.ordered(
        "params.u_lower", params.u_lower, "params.u_upper", params.u_upper, allow_inf=False
    )
    checks.finite("params.reference", params.reference)
    checks.scalar("params.eta_w", params.eta_w, 0.0)
    checks.scalar("params.eta_H", params.eta_H, 0.0)
    checks.nonnegative("params.curvature", params.curvature)
    if checks.is_concrete(params.model):
        for i, leaf in enumerate(jax.tree.leaves(params.model)):
            if hasattr(leaf, "dtype") and jnp.issubdtype(leaf.dtype, jnp.inexact):
                checks.finite(f"params.model (leaf {i})", leaf)


def check_state(name: str, x, nx: int) -> Any:
    """A floating `(nx,)` state; finite where concrete."""
    x = checks.as_array(name, x, shape=(nx,))
    checks.finite(name, x)
    return x


def check_initial_state(spec, params, x0) -> None:
    """`x0: (nx,)` finite and inside the state bounds on `spec.state_rows`."""
    check_state("x0", x0, spec.nx)
    checks.inside("x0", x0, params.x_lower, params.x_upper, spec.state_rows)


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
