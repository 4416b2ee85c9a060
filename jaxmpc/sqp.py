"""OCP 1 by sequential quadratic programming: Newton steps on the Hessian of the Lagrangian,
an exact-penalty line search, and the implicit derivative of the converged plan.

Iteration `k`, at the inputs `u_k: (N, nu)` and their nominal rollout from `x0`:

1. The OCP linearized along the plan and condensed (`mpc.condensed_qp`): the Gauss-Newton QP
   in `z = vec(u)`, whose gradient at `z = u_k` is the exact gradient of the objective `J`.
2. Its Hessian (`spec.sqp_hessian`). "exact": from the second iteration on (the first takes
   the Gauss-Newton step, which alone converges most warm-started solves of a closed loop:
   178 of the ideal MPC's 300 on the reaching task), the Hessian of the Lagrangian
   `L(u) = J(u) + y' x_rows(u)` at `u_k` (AD through the nominal rollout; `y` the current
   estimate of the state rows' multipliers), with every input the last QP held at a bound
   given its Gershgorin radius on the diagonal: those inputs stay put while their bounds stay
   active, so the Hessian on the free inputs is the exact one, and the shift makes the whole
   matrix positive definite wherever that block is. Where it is not (Cholesky), the
   Gauss-Newton Hessian. The linear term moves with it, `g + (H_gn - H) u_k`, so the QP's
   gradient at `u_k` stays exact. "gauss_newton" keeps the condensed Hessian: linear
   convergence where the cost's residuals are large (the paper's arm from 1,024 random
   states: 143 not converged after 30 iterations; none with "exact", at most 8 iterations;
   `benchmarks/sqp.py`).
3. The QP's solution `z` gives the direction `d = z - u_k`; the step is `u_k + alpha d` for
   the first `alpha = 1, 1/2, ...` (at most `spec.sqp_line_search` halvings; 0: full steps)
   with the Armijo decrease `phi(u_k + alpha d) <= phi(u_k) + 1e-4 alpha D` of the exact
   penalty `phi(u) = J(u) + mu * sum(violations of the tightened state rows by the rollout)`,
   `D = grad J' d + mu (violation of the linearized rows at z - violation at u_k)` (its
   directional derivative bound; negative for a positive definite Hessian once
   `mu >= max |y|`). Hard rows: `mu` is the largest `2 max |y|` seen so far; soft rows
   (`spec.soft_state_weight`): that weight, the penalty the OCP itself carries (the soft QP's
   small quadratic slack term is left out of `phi`). The multiplier estimate moves by the
   same `alpha`; where no `alpha` passes, the smallest is taken.
4. Stop when `max |d| <= spec.sqp_tol` (SOLVED), a QP fails (its status), or after
   `spec.sqp_iterations` (SQP_NOT_CONVERGED).

Under `vmap` each member runs its own iterations (`jaxmpc.compacting.while_loop`): on a CPU a
trip advances only the members still iterating, so a batch does not pay its finished members'
iterations while its slowest one goes on.

Derivatives: the loop runs on stopped gradients, and its result `u*` is re-attached by the
implicit function theorem on the fixed point `u* = Phi(u*, theta)` of one full step (steps
1-3 at `u*` with the loop's last Hessian held constant: at a fixed point the Hessian
multiplies `z - u = 0`, so every positive definite one gives the same derivative),

    du* = (I - dPhi/du)^{-1} dPhi/dtheta [dtheta],

`dPhi/du: (n, n)` from `n = N nu` forward tangents of one step (the QP's own implicit
derivative inside), inverted once; `theta` = `params`, `x0`, the tightenings and the terminal
weight `P`. A `custom_jvp`: `jax.jvp`, `jax.jacfwd`, `jax.grad`, `jax.jacrev` and `vmap` of
them. Exact where the QP's active set is locally constant (strict complementarity) and the
loop converged; at a weakly active bound only directional derivatives exist.
"""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import compacting
from .linearize import AffineModel, rollout
from .merit import line_search, linearized_violation, violation
from .mpc import (
    OCPSolution,
    OCPStatus,
    build_ocp,
    check_ocp_call,
    check_precomputed,
    condensed_qp,
    linearize_guess,
    solve_condensed_qp,
    terminal_weight,
)
from .ocp import Prediction, block_hessian, cost, prediction_matrices, zero_solution
from .solvers._contract import attach_derivatives
from .solvers._lapack import cholesky
from .solvers.lqr import RiccatiSolution
from .solvers.qp import QPSolution
from .spec import MPCParams, MPCSpec
from .tracing import traced_once


class Iterate(NamedTuple):
    """The SQP loop's carry: `k` iterations done; `plan` the current inputs `(N, nu)` with
    their rollout; `qp` the last QP solution (the next warm start); `y: (m,)` the multiplier
    estimate of the state rows; `mu` the merit penalty; `step` the last `max |d|`;
    `status` the last QP's."""

    k: jax.Array
    plan: Prediction
    qp: QPSolution
    y: jax.Array
    mu: jax.Array
    step: jax.Array
    status: jax.Array


def lagrangian_hessian(spec: MPCSpec, params: MPCParams, ocp, plan: Prediction, y, H_gn):
    """Hessian `(n, n)` in `vec(u)` of `J(u) + y' x_rows(u)` at `plan` (inputs `(N, nu)` and
    their nominal rollout): the OCP objective (`ocp`'s weights and references, `ocp.model` the
    linearization along `plan`) and the state rows `spec.state_rows` at stages `1..N`
    (`y: (N len(state_rows),)`, the condensed rows' order). `H_gn` is the Gauss-Newton part
    (the condensed Hessian); the rest is the dynamics' curvature weighted by the costates,
    `sum_k M_k' Hess_{x,u}(mu_{k+1}' f(x_k, u_k)) M_k`, with `mu` from the adjoint recursion
    and `M_k = d(x_k, u_k)/du` the condensed sensitivities."""
    A, B, _ = ocp.model
    N, nx, _ = B.shape
    rows = np.asarray(spec.state_rows, np.int64)
    W = jnp.broadcast_to(ocp.Q, (N, nx, nx)).at[N - 1].set(ocp.P)
    W = W + jnp.swapaxes(W, 1, 2)
    grad_x = jnp.einsum("kij,kj->ki", W, plan.xs[1:] - ocp.x_ref[1:])
    grad_x = grad_x.at[:, rows].add(y.reshape(N, rows.size))

    def back(mu_next, inputs):
        A_next, g = inputs
        mu = g + A_next.T @ mu_next
        return mu, mu

    A_next = jnp.concatenate([A[1:], jnp.zeros_like(A[:1])])
    _, mu = jax.lax.scan(back, jnp.zeros((nx,), A.dtype), (A_next, grad_x), reverse=True)

    G = _stage_curvatures(spec.model, params.model, plan.xs[:-1], plan.us, mu)
    _, S = prediction_matrices(ocp.model, plan.xs[0])
    H = H_gn + condensed_curvature(A, B, S, G)
    return 0.5 * (H + H.T)


def condensed_curvature(A, B, S, G):
    """`sum_k M_k' G_k M_k: (n, n)`, exactly symmetric, for stage curvatures `G: (N, nx + nu,
    nx + nu)` in `(x_k, u_k)` and `M_k = d(x_k, u_k)/dU` (`x_0` fixed; `x_k = S[k - 1]`,
    `S: (N, nx, N, nu)` from `prediction_matrices`), from the blocks: the state part is
    `ocp.block_hessian`'s recursion with `G_xx` of stage `k + 1` weighting `x_{k+1}`, `G_uu`
    the diagonal blocks, and the cross terms `S[k-1]' G_xu` in the columns of `u_k`. About
    `N` times fewer flops than the dense `M' G M` (`n = N nu`)."""
    N, nx, nu = B.shape
    n = N * nu
    sym = lambda X: 0.5 * (X + jnp.swapaxes(X, -1, -2))  # noqa: E731
    G_xx, G_xu, G_uu = sym(G[:, :nx, :nx]), G[:, :nx, nx:], sym(G[:, nx:, nx:])
    W = jnp.concatenate([G_xx[1:], jnp.zeros_like(G_xx[:1])])  # W_k weights x_{k+1} = S[k]
    H = block_hessian(A, B, W, S, G_uu)
    Sx = jnp.concatenate([jnp.zeros_like(S[:1]), S[:-1]])  # Sx[k] = d x_k / dU
    cross = jnp.einsum("kxia,kxb->iakb", Sx, 0.5 * (G_xu + jnp.swapaxes(G[:, nx:, :nx], 1, 2)))
    cross = cross.reshape(n, n)
    return H + cross + cross.T


def _curvatures(model, model_params, xs, us, mu):
    """`Hess_{x,u}(mu_{k+1}' f(x_k, u_k))`: `(N, nx + nu, nx + nu)` for `xs: (N, nx)`,
    `us: (N, nu)`, `mu: (N, nx)`."""
    nx = xs.shape[1]

    def one(x, u, m):
        xu = jnp.concatenate([x, u])
        return jax.hessian(lambda v: m @ model(v[:nx], v[nx:], model_params))(xu)

    return jax.vmap(one)(xs, us, mu)


_stage_curvatures = traced_once(_curvatures)


def held_at_bound(z, y_box, lb, ub):
    """The inputs `(n,)` (bool) a QP answer holds at a bound: the multiplier exceeds the
    distance to that bound (OSQP's active-set guess). An interior point answer leaves tiny
    multipliers (1e-15 here) on free inputs too: `y_box != 0` counted those as held, shifted
    every input's curvature, and the SQP converged linearly (the pendulum of
    `tests/test_sqp.py` with `qp_method="ipm"`: 30 iterations, not converged, against 4)."""
    return (ub - z < y_box) | (z - lb < -y_box)


def newton_hessian(H_gn, H_exact, fixed):
    """`H_exact` with the inputs `fixed: (n,)` (bool, `held_at_bound`) shifted by their
    Gershgorin radius, where that is positive definite, else `H_gn`: `(H, exact)`."""
    radius = jnp.sum(jnp.abs(H_exact), axis=1) + jnp.abs(jnp.diag(H_gn))
    H = H_exact + jnp.diag(jnp.where(fixed, radius, 0.0))
    margin = jnp.sqrt(jnp.finfo(H.dtype).eps) * jnp.max(jnp.abs(jnp.diag(H_gn)))
    exact = jnp.all(jnp.isfinite(cholesky(H - margin * jnp.eye(H.shape[0], dtype=H.dtype))))
    return jnp.where(exact, H, H_gn), exact


def with_hessian(qp, H, z):
    """The QP with Hessian `H` and the linear term moved so its gradient at `z` is kept."""
    return qp._replace(H=H, g=qp.g + (qp.H - H) @ z)


def solve_nonlinear_ocp(
    spec: MPCSpec,
    params: MPCParams,
    x0,
    guess: Prediction,
    t,
    x_tight=None,
    u_tight=None,
    warm_start: QPSolution | None = None,
    model: AffineModel | None = None,
    terminal: RiccatiSolution | None = None,
) -> OCPSolution:
    """OCP 1 by SQP (module docstring): Newton steps from `guess` with a merit line search until
    the full step `max |d| <= spec.sqp_tol`, at most `spec.sqp_iterations` QPs (traced once).

    The terminal weight is solved once, before the loop (it depends on `t` only). Each QP is
    warm-started from the previous iteration's; the first from `warm_start` (e.g. the previous
    sample's, advanced by `ocp.shift_solution`), or, without one, from the guess's inputs with
    zero multipliers (`ocp.zero_solution`). `model`: the linearization along `guess` when the
    caller has it (used by the first iteration); `terminal`: `terminal_weight(spec, params, t)`
    when the caller has it. `x_tight: (N, nx)`, `u_tight: (N, nu)`: bound tightenings (zero
    by default). The plan, its cost and its derivatives are those of the converged inputs;
    `qp` is the last QP's solution (its `z` the last full step's end, not the plan)."""
    check_ocp_call(spec, params, x0, guess, t, x_tight, u_tight)
    check_precomputed(spec, model, terminal)
    N, nu = spec.horizon, spec.nu
    dtype = guess.xs.dtype
    x_tight = jnp.zeros((N, spec.nx), dtype) if x_tight is None else x_tight
    u_tight = jnp.zeros((N, nu), dtype) if u_tight is None else u_tight
    if terminal is None:
        terminal = terminal_weight(spec, params, t)
    if warm_start is None:
        rows = len(spec.state_rows)
        warm_start = zero_solution(N, nu, rows, dtype)._replace(z=guess.us.reshape(-1))
    held = (params, x0, x_tight, u_tight, terminal, guess, warm_start, t, model)
    last = _iterate(spec, *jax.lax.stop_gradient(held))
    theta = (params, x0, x_tight, u_tight, terminal.P)
    frozen = jax.lax.stop_gradient((t, last.qp, terminal))
    us = _converged(spec, last.plan.us, theta, frozen)
    plan = Prediction(rollout(spec.model, x0, us, params.model), us)
    placeholder = AffineModel(
        jnp.zeros((N, spec.nx, spec.nx), dtype),
        jnp.zeros((N, spec.nx, nu), dtype),
        jnp.zeros((N, spec.nx), dtype),
    )
    ocp, _ = build_ocp(spec, params, x0, plan, t, x_tight, u_tight, placeholder, terminal)
    status = jnp.where(last.status != 0, last.status, OCPStatus.SOLVED)
    status = jnp.where(
        (status == 0) & (last.step > step_tolerance(spec, params, dtype)),
        OCPStatus.SQP_NOT_CONVERGED,
        status,
    )
    status = jnp.where(terminal.status != 0, OCPStatus.TERMINAL_FAILED, status).astype(jnp.int32)
    return OCPSolution(plan, last.qp, terminal, status, last.k, cost(ocp, plan))


def step_tolerance(spec, params, dtype) -> jax.Array:
    """The SQP's step tolerance: `spec.sqp_tol`, floored at `sqrt(eps) max(1, max |u
    bound|)` of `dtype`. Near a minimizer the objective is flat to second order, so rounding
    at `eps` of it moves the minimizer by about `sqrt(eps)`: steps below that are noise (float32:
    3.5e-4 per unit of input; float64: 1.5e-8, below the default 1e-7 for bounds up to 6.7)."""
    bounds = jnp.abs(jnp.concatenate([params.u_lower, params.u_upper]).astype(dtype))
    scale = jnp.maximum(1.0, jnp.max(jnp.where(jnp.isfinite(bounds), bounds, 0.0)))
    floor = float(np.sqrt(np.finfo(dtype).eps))
    return jnp.maximum(jnp.asarray(spec.sqp_tol, dtype), floor * scale)


def _iterate(spec, params, x0, x_tight, u_tight, terminal, guess, warm, t, model) -> Iterate:
    """The SQP loop on data without derivatives: the last `Iterate`."""
    dtype = guess.xs.dtype
    soft = spec.soft_state_weight is not None
    # Explicit operands (no closure over them): under `vmap` the loop advances only the
    # members still iterating (`compacting.while_loop`), gathering their operands.
    operands = (params, x0, x_tight, u_tight, terminal, jnp.asarray(t), model)

    def iteration(ops, it: Iterate) -> Iterate:
        params, x0, x_tight, u_tight, terminal, t, model = ops
        given = None
        if model is not None:  # the first iteration's linearization is the caller's
            relinearize = lambda: linearize_guess(spec, params, it.plan)  # noqa: E731
            given = jax.lax.cond(it.k == 0, lambda: model, relinearize)
        ocp, qp, _ = condensed_qp(spec, params, x0, it.plan, t, x_tight, u_tight, given, terminal)
        z0 = it.plan.us.reshape(-1)
        H = qp.H
        if spec.sqp_hessian == "exact":  # from the second iteration on (module docstring)

            def newton():
                H_exact = lagrangian_hessian(spec, params, ocp, it.plan, it.y, qp.H)
                fixed = held_at_bound(it.qp.z, it.qp.y_box, qp.lb, qp.ub)
                return newton_hessian(qp.H, H_exact, fixed)[0]

            H = jax.lax.cond(it.k > 0, newton, lambda: qp.H)
        sol = solve_condensed_qp(spec, with_hessian(qp, H, z0), it.qp)
        d = sol.z - z0
        mu = jnp.asarray(spec.soft_state_weight, dtype) if soft else it.mu
        mu = mu if soft else jnp.maximum(mu, 2 * jnp.max(jnp.abs(sol.y), initial=0.0))

        def merit(z):
            us = z.reshape(it.plan.us.shape)
            plan = Prediction(rollout(spec.model, x0, us, params.model), us)
            return cost(ocp, plan) + mu * violation(spec, ocp, plan.xs), plan

        violated = violation(spec, ocp, it.plan.xs)
        merit0 = cost(ocp, it.plan) + mu * violated
        slope = (qp.H @ z0 + qp.g) @ d + mu * (linearized_violation(qp, sol.z) - violated)
        alpha, plan, _ = line_search(merit, merit0, slope, z0, d, spec.sqp_line_search)
        ok = sol.status == 0
        new = Iterate(
            k=it.k + 1,
            plan=jax.tree.map(lambda a, b: jnp.where(ok, a, b), plan, it.plan),
            qp=sol,
            y=jnp.where(ok, it.y + alpha * (sol.y - it.y), it.y),
            mu=mu,
            step=jnp.where(ok, jnp.max(jnp.abs(d), initial=0.0), jnp.inf),
            status=sol.status,
        )
        return _like(new, it)

    def running(ops, it: Iterate):
        tol = step_tolerance(spec, ops[0], dtype)  # from the operands: no closed-over tracer
        going = (it.k < spec.sqp_iterations) & (it.step > tol) & (it.status == 0)
        return (it.k == 0) | going

    start = Iterate(
        k=jnp.int32(0),
        plan=guess,
        qp=warm,
        y=jnp.asarray(warm.y, dtype),
        mu=jnp.zeros((), dtype),
        step=jnp.asarray(jnp.inf, dtype),
        status=jnp.int32(0),
    )
    # The carry's types written out (integers int32, the rest the guess's dtype) rather than
    # read from `jax.eval_shape(iteration, start)`: that traced the whole iteration a second time.
    template = jax.tree.map(
        lambda a: jax.ShapeDtypeStruct(
            jnp.shape(a), jnp.int32 if jnp.issubdtype(jnp.result_type(a), jnp.integer) else dtype
        ),
        start,
    )
    return compacting.while_loop(running, iteration, operands, _like(start, template))


def _full_step(spec, us, theta, frozen):
    """`Phi(us, theta)`: the QP solution `(N, nu)` of one full SQP step from `us` whose
    Hessian is the Lagrangian's at `us` with the last multipliers, held constant (module
    docstring), differentiable in `theta`. Hard rows: the loop's last solution (its
    multipliers, their signs the active sides) carries the QP's implicit derivative, with no
    new solve; soft rows: the QP is solved again."""
    params, x0, x_tight, u_tight, P = theta
    t, last, terminal = frozen
    plan = Prediction(rollout(spec.model, x0, us, params.model), us)
    terminal = terminal._replace(P=P)
    ocp, qp, _ = condensed_qp(spec, params, x0, plan, t, x_tight, u_tight, None, terminal)
    H = lagrangian_hessian(spec, params, ocp, plan, last.y, qp.H)
    qp = with_hessian(qp, jax.lax.stop_gradient(H), us.reshape(-1))
    if spec.soft_state_weight is not None:
        return solve_condensed_qp(spec, qp, last).z.reshape(us.shape)
    yy = jnp.concatenate([last.y, last.y_box])
    sides = (yy < 0).astype(yy.dtype), (yy > 0).astype(yy.dtype)
    z, _ = attach_derivatives(qp, us.reshape(-1), yy, *sides)
    return z.reshape(us.shape)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _converged(spec, us, theta, frozen):
    """`us`, with the implicit derivative of the SQP's fixed point (module docstring)."""
    return us


@_converged.defjvp
def _converged_jvp(spec, primals, tangents):
    us, theta, frozen = primals
    _, dus = jax.jvp(lambda th: _full_step(spec, us, th, frozen), (theta,), (tangents[1],))
    return us, dus


def _like(tree, template):
    """`tree` cast leaf by leaf to the dtypes of `template` (a pytree of arrays or
    `ShapeDtypeStruct`s of the same structure): no dtype or weak-type drift in loop carries."""
    return jax.tree.map(lambda a, s: jnp.asarray(a).astype(s.dtype), tree, template)
