"""Open-loop deviation tube of the arm: sampled deviations, exact linear and gradient worst cases.

Notation (see `validation` for the whole picture). A plan `u_0 .. u_{L-1}` is applied open loop
from `x_0` to the nominal model `F` (RK4 of `arm.vector_field`) and to the plant
`x_{k+1} = arm.exact_step(x_k, u_k) + w_k`, `||w_k|| <= eta_1`:

    x*_{k+1} = F(x*_k, u_k),   e_m = x_m - x*_m,   A_k = dF/dx (x*_k, u_k).

Linear error dynamics `e_{k+1} = A_k e_k + d_k`, `||d_k|| <= eta`, give
`e_m = sum_{s<m} Phi(m, s+1) d_s` and the exact worst case

    sup ||e_m|| = sup_{||d||=1} sup_{||d_s||<=eta} d' e_m = eta max_{||d||=1} g_m(d),
    g_m(d) = sum_{s<m} ||Phi(m, s+1)' d||,

attained at `d_s = eta Phi(m, s+1)' d / ||Phi(m, s+1)' d||`. `g_m` is convex and positively
homogeneous, so the normalized-gradient iteration `d <- grad g_m(d) / ||grad g_m(d)||` never
decreases it (`g(d+) >= <grad, d+> = ||grad|| >= <grad, d> = g(d)`); `linear_worst_case` runs it
from the best points of a dense random sample of the sphere. `g_m(d) <= sum_s ||Phi(m, s+1)||`
(the norm radius), with equality when all `Phi(m, s+1)` share their top left singular vector.

For the nonlinear plant `gradient_worst_case` maximizes `||e_m||` over disturbance sequences
by `optax.adam` (cosine-decayed step) on `z = w / eta_1`, projected onto the unit ball after
every step, from several restarts (one may be the linear worst case), vmapped over restarts
and over `m`, and polishes the result with block-aligned steps `w_s <- eta_1 g_s / ||g_s||`.
"""

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..arm import model as arm
from ..arm.tasks import GOAL_ANGLES, START_ANGLES
from ..bounds import Box, hessian_block_bounds, hessian_bound, mismatch_bound
from ..dynamics import rk4
from ..linearize import linearize_trajectory, rollout
from ..simulate import sample_disturbance
from ..tube import (
    closed_loop_curvature,
    norm_radius,
    paper_radius,
    robust_tube,
    spectral_radius,
    transition_stack,
    tube_is_consistent,
)

PLANS = ("reaching", "random")


class DeviationSetup(NamedTuple):
    """The open-loop experiment. `x0: (nx,)`, `us: (L, nu)`, `xs: (L + 1, nx)` nominal states,
    `A: (L, nx, nx)` Jacobians along them; `eta_1` disturbance bound, `mismatch` sampled
    `sup ||exact_step - F||`, `eta_H` Hessian bound, `curvature` the `xx`-block bound (the
    open-loop curvature, `K = 0`), `lam = max_k max |eig A_k|`, all scalars."""

    x0: jax.Array
    us: jax.Array
    xs: jax.Array
    A: jax.Array
    params: arm.ArmParams
    eta_1: jax.Array
    mismatch: jax.Array
    eta_H: jax.Array
    curvature: jax.Array
    lam: jax.Array
    delta: float


def nominal_model(delta: float = arm.PAPER_DELTA):
    """The controller's model: RK4 of the kinematic vector field (as `tasks.arm_setup`)."""
    return rk4(arm.vector_field, delta)


def arm_bound_box(params: arm.ArmParams) -> Box:
    """The constraint box of the arm (workspace for the positions), in the params' dtype."""
    dtype = params.lengths.dtype
    return Box(*(jnp.asarray(v, dtype) for v in arm.arm_box(arm.paper_limits(), params)))


def representative_plan(plan: str, steps: int, delta: float, key=None) -> np.ndarray:
    """Inputs `(steps, 3)` inside `|u| <= pi/16`: `reaching` heads from the start angles to
    the goal angles of the reaching task at the clipped speed; `random` is uniform in the box."""
    u_max = math.pi / 16
    if plan == "reaching":
        rate = (np.asarray(GOAL_ANGLES) - np.asarray(START_ANGLES)) / (steps * delta)
        return np.tile(np.clip(rate, -u_max, u_max), (steps, 1))
    if plan == "random":
        key = jax.random.key(0) if key is None else key
        return np.asarray(jax.random.uniform(key, (steps, arm.NU), minval=-u_max, maxval=u_max))
    raise ValueError(f"plan must be one of {PLANS}, got {plan!r}")


def deviation_setup(
    plan: str = "reaching",
    steps: int = 30,
    eta_1: float = 1e-3,
    delta: float = arm.PAPER_DELTA,
    seed: int = 0,
    bound_samples: int = 20_000,
    dtype=None,
) -> DeviationSetup:
    """Nominal trajectory, Jacobians and bounds for the open-loop experiment (in Python).

    `x0` is the reaching task's start (inside the joint bounds); the bounds come from
    `bounds` over the arm's box with 10% margin, as `tasks.arm_setup` computes them.
    """
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be a positive int, got {steps!r}")
    if not eta_1 >= 0:
        raise ValueError(f"eta_1 must be >= 0, got {eta_1!r}")
    dtype = dtype or (jnp.float64 if jax.config.jax_enable_x64 else jnp.float32)
    params = arm.ArmParams(jnp.asarray(arm.PAPER_LENGTHS, dtype))
    F = nominal_model(delta)
    key = jax.random.key(seed)
    us = jnp.asarray(representative_plan(plan, steps, delta, jax.random.fold_in(key, 1)), dtype)
    x0 = arm.state_from_angles(jnp.asarray(START_ANGLES, dtype), params)
    xs = rollout(F, x0, us, params)
    A = linearize_trajectory(F, xs[:-1], us, params).A
    box = arm_bound_box(params)
    mismatch = mismatch_bound(arm.exact_step(delta), F, params, box, key, bound_samples).value
    eta_H = hessian_bound(F, params, box, key, bound_samples).value
    blocks = hessian_block_bounds(F, params, box, key, bound_samples).value
    lam = jnp.max(jax.vmap(spectral_radius)(A)).real
    return DeviationSetup(
        x0,
        us,
        xs,
        A,
        params,
        jnp.asarray(eta_1, dtype),
        mismatch,
        eta_H,
        closed_loop_curvature(blocks, 0.0),
        lam,
        delta,
    )


def plant_rollout(setup: DeviationSetup, ws: jax.Array) -> jax.Array:
    """Plant states `(L + 1, nx)` under the plan and disturbances `ws: (L, nx)`."""
    exact = arm.exact_step(setup.delta)

    def body(x, uw):
        u, w = uw
        x_next = exact(x, u, setup.params) + w
        return x_next, x_next

    _, xs = jax.lax.scan(body, setup.x0, (setup.us, ws))
    return jnp.concatenate([setup.x0[None], xs])


def deviations(setup: DeviationSetup, ws: jax.Array) -> jax.Array:
    """`(L + 1,)` norms `||x_m - x*_m||`, `m = 0..L`, for one sequence `ws: (L, nx)`."""
    return jnp.linalg.norm(plant_rollout(setup, ws) - setup.xs, axis=-1)


@jax.jit
def _batch_deviations(setup, ws):
    return jax.vmap(deviations, (None, 0))(setup, ws)


def sample_deviations(
    setup: DeviationSetup, key, kind: str, samples: int, chunk: int = 20_000
) -> np.ndarray:
    """`(samples, L + 1)` deviations over `samples` sequences of `simulate.sample_disturbance`
    kind `kind` with bound `eta_1` (vmapped and jitted, in chunks of `chunk`)."""
    if not isinstance(samples, int) or samples < 1:
        raise ValueError(f"samples must be a positive int, got {samples!r}")
    L, nx = setup.us.shape[0], setup.xs.shape[1]
    dtype = setup.xs.dtype
    draw = jax.jit(
        jax.vmap(lambda k: sample_disturbance(k, kind, setup.eta_1, L, nx, dtype)),
    )
    out = []
    for begin in range(0, samples, chunk):
        size = min(chunk, samples - begin)
        keys = jax.random.split(jax.random.fold_in(key, begin), size)
        out.append(np.asarray(_batch_deviations(setup, draw(keys))))
    return np.concatenate(out)


class TubeBounds(NamedTuple):
    """Radii `(L + 1,)`: `paper` (eta = eta_1 + mismatch, lam of A), `linear` (norm radius,
    no remainder) and `robust` (norm radius with the remainder closed); `eta` the per-step
    bound of the robust tube and `settled` whether its fixed point holds."""

    paper: jax.Array
    linear: jax.Array
    robust: jax.Array
    eta: jax.Array
    settled: jax.Array


def tube_bounds(setup: DeviationSetup, extra_eta=0.0) -> TubeBounds:
    """The paper's and the robust radii for the open-loop deviation (`K = 0`).

    `extra_eta` is added to the paper's eta (e.g. its eta_2); the robust tube uses
    `eta_w = eta_1 + mismatch` and closes the Taylor remainder `1/2 curvature r^2`."""
    L = setup.us.shape[0]
    eta_w = setup.eta_1 + setup.mismatch
    paper = paper_radius(setup.lam, eta_w + extra_eta, jnp.arange(L + 1))
    tube = robust_tube(setup.A, eta_w, setup.eta_H, 0.0, None, curvature=setup.curvature)
    settled = tube_is_consistent(tube, eta_w, setup.eta_H, 0.0, curvature=setup.curvature)
    return TubeBounds(paper, norm_radius(setup.A, eta_w), tube.radius, tube.eta, settled)


class WorstCase(NamedTuple):
    """Per `m = 0..L`: `value: (L + 1,)` the largest deviation found, `disturbances:
    (L + 1, L, nx)` the sequence attaining it (entries `s >= m` are irrelevant), and for the
    linear case `direction: (L + 1, nx)` and `dual: (L + 1,)` = `eta g_m(direction)`."""

    value: jax.Array
    disturbances: jax.Array
    direction: jax.Array | None = None
    dual: jax.Array | None = None


def support_sum(Phi_m: jax.Array, d: jax.Array) -> jax.Array:
    """`g(d) = sum_s ||Phi_m[s]' d||` for `Phi_m: (L, n, n)`, `d: (n,)`."""
    return jnp.sum(jnp.linalg.norm(jnp.einsum("sij,i->sj", Phi_m, d), axis=-1))


def _ascend(Phi_m, d, iterations):
    def body(_, d):
        rows = jnp.einsum("sij,i->sj", Phi_m, d)
        norms = jnp.linalg.norm(rows, axis=-1, keepdims=True)
        unit = jnp.where(norms > 0, rows / jnp.where(norms > 0, norms, 1.0), 0.0)
        grad = jnp.einsum("sij,sj->i", Phi_m, unit)
        size = jnp.linalg.norm(grad)
        return jnp.where(size > 0, grad / jnp.where(size > 0, size, 1.0), d)

    return jax.lax.fori_loop(0, iterations, body, d)


def linear_worst_case_from_phi(
    Phi_m: jax.Array, eta, key, samples: int = 4096, refine: int = 16, iterations: int = 200
):
    """`(value, w: (L, n), d: (n,), dual)` of `sup ||sum_s Phi_m[s] w_s||` over `||w_s|| <=
    eta` for one `Phi_m: (L, n, n)` (zero blocks allowed): `samples` random unit directions
    plus the coordinate axes, the best `refine` of them ascended for `iterations` steps."""
    n = Phi_m.shape[-1]
    dirs = jax.random.normal(key, (samples, n), Phi_m.dtype)
    dirs = jnp.concatenate([jnp.eye(n, dtype=Phi_m.dtype), dirs])
    dirs = dirs / jnp.linalg.norm(dirs, axis=-1, keepdims=True)
    scores = jax.vmap(support_sum, (None, 0))(Phi_m, dirs)
    best = dirs[jnp.argsort(-scores)[:refine]]
    refined = jax.vmap(_ascend, (None, 0, None))(Phi_m, best, iterations)
    refined_scores = jax.vmap(support_sum, (None, 0))(Phi_m, refined)
    d = refined[jnp.argmax(refined_scores)]
    rows = jnp.einsum("sij,i->sj", Phi_m, d)
    norms = jnp.linalg.norm(rows, axis=-1, keepdims=True)
    w = eta * jnp.where(norms > 0, rows / jnp.where(norms > 0, norms, 1.0), 0.0)
    value = jnp.linalg.norm(jnp.einsum("sij,sj->i", Phi_m, w))
    return value, w, d, eta * support_sum(Phi_m, d)


@jax.jit
def linear_worst_case(A: jax.Array, eta, key) -> WorstCase:
    """Exact worst case of `||e_m||`, `m = 0..L`, for `e_{k+1} = A_k e_k + d_k`,
    `||d_k|| <= eta`, `A: (L, n, n)` (vmapped over `m`)."""
    Phi = transition_stack(A)
    keys = jax.random.split(key, Phi.shape[0])
    value, w, d, dual = jax.vmap(linear_worst_case_from_phi, (0, None, 0))(Phi, eta, keys)
    return WorstCase(value, w, d, dual)


def _project_ball(z):
    size = jnp.linalg.norm(z, axis=-1, keepdims=True)
    return z / jnp.maximum(size, 1.0)


def gradient_worst_case(
    setup: DeviationSetup,
    key,
    restarts: int = 8,
    iterations: int = 300,
    learning_rate: float = 0.05,
    warm_start: WorstCase | None = None,
    polish: int = 30,
) -> WorstCase:
    """Largest `||e_m||` on the nonlinear plant found by projected Adam, `m = 0..L`.

    Optimizes `z = w / eta_1` (`||z_s|| <= 1`) from `restarts` random sphere sequences (the
    first replaced by `warm_start.disturbances[m] / ||.||` when given: the linear worst case),
    vmapped over restarts and `m`; then `polish` block-aligned steps `z_s <- g_s / ||g_s||`
    (monotone for a convex objective, which the near-linear deviation nearly is); keeps the
    best iterate of each run."""
    if not isinstance(restarts, int) or restarts < 1:
        raise ValueError(f"restarts must be a positive int, got {restarts!r}")
    L, nx = setup.us.shape[0], setup.xs.shape[1]
    dtype = setup.xs.dtype
    z0 = jax.random.normal(key, (L + 1, restarts, L, nx), dtype)
    z0 = z0 / jnp.linalg.norm(z0, axis=-1, keepdims=True)
    if warm_start is not None:
        lin = warm_start.disturbances
        lin = lin / jnp.maximum(jnp.linalg.norm(lin, axis=-1, keepdims=True), 1e-300)
        z0 = z0.at[:, 0].set(jnp.where(jnp.any(lin != 0, -1, keepdims=True), lin, z0[:, 0]))
    value, z = _gradient_runs(
        setup, z0, iterations, learning_rate, polish
    )  # (L+1, R), (L+1, R, L, nx)
    best = jnp.argmax(value, axis=1)
    take = jnp.arange(L + 1)
    return WorstCase(value[take, best], setup.eta_1 * z[take, best])


@functools.partial(jax.jit, static_argnames=("iterations", "polish_steps"))
def _gradient_runs(setup, z0, iterations, learning_rate, polish_steps):
    # A decaying step: projected Adam at a constant step oscillates around the sphere.
    schedule = optax.cosine_decay_schedule(learning_rate, iterations, alpha=1e-3)
    optimizer = optax.adam(schedule)

    def objective(z, m):
        e = plant_rollout(setup, setup.eta_1 * z) - setup.xs
        return jnp.sqrt(jnp.sum(e[m] ** 2) + 1e-300)

    def run(z, m):
        def body(carry, _):
            z, state, best_v, best_z = carry
            v, g = jax.value_and_grad(objective)(z, m)
            better = v > best_v
            best_v, best_z = jnp.where(better, v, best_v), jnp.where(better, z, best_z)
            updates, state = optimizer.update(-g, state, z)
            z = _project_ball(optax.apply_updates(z, updates))
            return (z, state, best_v, best_z), None

        def polish(carry, _):
            # Block-wise aligned steps z_s <- g_s / ||g_s||: the ascent of the linear case.
            # Projected Adam stalls short of the optimum (its per-coordinate scaling tilts the
            # step off the sphere's normal); this fixes the last digits.
            z, best_v, best_z = carry
            v, g = jax.value_and_grad(objective)(best_z, m)
            size = jnp.linalg.norm(g, axis=-1, keepdims=True)
            z = jnp.where(size > 0, g / jnp.where(size > 0, size, 1.0), best_z)
            v = objective(z, m)
            better = v > best_v
            return (z, jnp.where(better, v, best_v), jnp.where(better, z, best_z)), None

        init = (z, optimizer.init(z), jnp.asarray(-1.0, z.dtype), z)
        (z, _, best_v, best_z), _ = jax.lax.scan(body, init, None, length=iterations)
        v = objective(z, m)
        best_v, best_z = jnp.maximum(v, best_v), jnp.where(v > best_v, z, best_z)
        (_, best_v, best_z), _ = jax.lax.scan(
            polish, (z, best_v, best_z), None, length=polish_steps
        )
        return jnp.where(m == 0, 0.0, best_v), best_z

    ms = jnp.arange(z0.shape[0])
    return jax.vmap(lambda zs, m: jax.vmap(run, (0, None))(zs, m))(z0, ms)
