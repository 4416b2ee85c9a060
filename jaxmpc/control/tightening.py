"""Constraint tightening of the smooth MPC: the tube around a plan that starts `m` samples
after its measurement.

The nominal motion from the measurement to the plan's start (the "gap", under the plan being
applied and its gain `K_gap`) and the new plan (linearized along its guess, applied with `K`)
give the closed-loop matrices `A_k + B_k K` of the error dynamics. `tube = "robust"`
bounds the deviation by `tube.robust_tube` (remainder fixed point) and tightens every state
row and input by its support function (`tube.support_tightening`); `"paper"` uses the paper's
radius `tube.paper_radius` on the angle rows; `"none"` does not tighten.

The paper's tube is a reconstruction: the paper leaves its use in OCP 2 open. Here it is one
radius `(lam^m - 1) / (lam - 1) eta` for all stages of the plan, with `lam` the spectral
radius of the open-loop `A` of the plan's first stage and `eta = eta_w` (disturbance plus
mismatch) in place of the paper's `eta_1 + eta_2` (its `eta_2` makes the tube vacuous, see the
README), subtracted from the angle bounds and, times `||K_i||`, from the inputs. The paper's
initial-set constraint `x(t_{k+1}|t_k) in X_w(x*(t_k), m)` is replaced, for every tube, by
fixing the plan's nominal start at the prediction `x*(t_k + m | t_k)`: the tube then starts
at the measurement, not at the plan.

Proven or estimated. Where `spec.linear_rows` (rows `I` whose nominal dynamics are declared
exactly affine in `(x_I, u)` and equal to the plant's up to the disturbance) covers
`spec.state_rows` and the rows the tube bounds, `tightening` checks at run time, on exact
zeros, that no other row enters rows `I` in the gap's and the plan's closed-loop matrices and
that `K` and `K_gap` read only rows `I`, and that the rows' Jacobian is the same at every stage.
Then the error on `I` obeys `e_I+ = Acl_II e_I + w_I` exactly, with `||w_I|| <= ||w|| <=
eta_w`: `tube.linear_support` with `eta_w` and no remainder term (computed by
`tube.two_phase_support`, equal to it here) is a proof (given `eta_w`),
whatever the sampled `eta_H`, curvature and mismatch, and it does not depend on the guess
the plan was linearized along (the rows' Jacobian is constant). `Tightening.proven` says which
basis a solve used; otherwise the tube is the robust one, only as certain as its estimated
bounds.

The linearization along the guess is the caller's (`mpc.linearize_guess`): the same model
then builds the OCP, so a tick linearizes along its guess once.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..linearize import AffineModel, linearize_trajectory
from ..ocp import Prediction
from ..spec import MPCParams, MPCSpec
from ..tube import (
    closed_loop_curvature,
    paper_radius,
    robust_support,
    spectral_radius,
    tube_is_consistent,
    two_phase_support,
)

TUBES = ("robust", "paper", "none")
"""The tubes of `smooth_mpc` and `tightening`: the library's robust tube (proven for exactly
linear rows, else built on estimated bounds), the paper's radius (reconstructed), or none."""


class Tightening(NamedTuple):
    """`x_tight: (N, nx)`, `u_tight: (N, nu)` (subtracted from the upper bounds, added to the
    lower), `radius: (N + 1,)` the bound on the nonlinear coordinates' deviation along the plan
    (zero without a tube), `settled`: the tube exists: the robust tube's remainder fixed
    point settled (always where proven), the paper's radius is finite with `eta_w >= 0` and
    finite (false: a plan with this tightening is not used), `proven`: bool, the tube is the
    proven one of exactly linear rows (`spec.linear_rows`, checked), not the robust one built
    on estimated bounds, with `spec.linear_rows_checked` (the declaration probed)."""

    x_tight: jax.Array
    u_tight: jax.Array
    radius: jax.Array
    settled: jax.Array
    proven: jax.Array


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
    spec: MPCSpec,
    params: MPCParams,
    gap: tuple,
    plan_model: AffineModel,
    K_gap,
    K,
    tube: str,
) -> Tightening:
    """The tightening for a plan that starts `m = len(gap inputs)` samples after the last
    measurement.

    `gap = (xs: (m + 1, nx), us: (m, nu))` is the nominal motion between the measurement and
    the plan's start (under the previous plan and `K_gap: (nu, nx)`); `plan_model` is the new
    plan's model linearized along its guess (`mpc.linearize_guess`, leaves `(N, ...)`),
    applied with `K: (nu, nx)`.
    """
    if tube not in TUBES:
        raise ValueError(f"tube must be one of {TUBES}, got {tube!r}")
    N, nx, nu = spec.horizon, spec.nx, spec.nu
    gap_xs, gap_us = gap
    m = gap_us.shape[0]
    dtype = plan_model.A.dtype
    rows = _index(spec.state_rows)
    zeros_x, zeros_u = jnp.zeros((N, nx), dtype), jnp.zeros((N, nu), dtype)
    no_claim = (jnp.bool_(True), jnp.bool_(False))
    if tube == "none":
        return Tightening(zeros_x, zeros_u, jnp.zeros((N + 1,), dtype), *no_claim)
    if tube == "paper":
        # Under jit `eta_w` is not checked: a negative or non-finite one would loosen the
        # bounds, so the tube is unsettled (radius inf, as the robust tube's) instead.
        eta_w = jnp.asarray(params.eta_w, dtype)
        settled = jnp.isfinite(eta_w) & (eta_w >= 0.0)
        lam = spectral_radius(plan_model.A[0])
        r = paper_radius(lam, jnp.where(settled, eta_w, 0.0), max(m, 1))
        settled &= jnp.isfinite(r)
        r = jnp.where(settled, r, jnp.inf).astype(dtype)
        x_tight = zeros_x.at[:, rows].set(r)
        u_tight = zeros_u + r * jnp.linalg.norm(K, axis=1)
        radius = jnp.full((N + 1,), r, dtype)
        return Tightening(x_tight, u_tight, radius, settled, jnp.bool_(False))
    models, gains = [plan_model], [K]
    if m > 0:
        models.insert(0, linearize_trajectory(spec.model, gap_xs[:-1], gap_us, params.model))
        gains.insert(0, K_gap)
    Acl = jnp.concatenate([md.A + md.B @ G for md, G in zip(models, gains, strict=True)])
    selector = jnp.eye(nx, dtype=dtype)[rows]
    directions = jnp.concatenate([selector, K])
    bounded = tuple(range(nx)) if spec.nonlinear_rows is None else spec.nonlinear_rows
    estimated = lambda: _estimated(spec, params, Acl, directions, bounded, K, K_gap)  # noqa: E731
    linear = spec.linear_rows
    if linear is None or not set(spec.state_rows) | set(bounded) <= set(linear):
        bound, h, settled, proven = estimated() + (jnp.bool_(False),)
    else:
        exact = is_decoupled(models, gains, linear)
        proven_branch = lambda: _proven(params, Acl, directions, bounded, linear, m)  # noqa: E731
        bound, h, settled = jax.lax.cond(exact, proven_branch, estimated)
        # The same tube either way; it is called proven only where the declaration was probed
        # (`MPCSpec.linear_rows_checked`, set by `setup`).
        proven = exact & spec.linear_rows_checked
    ns = selector.shape[0]
    x_tight = zeros_x.at[:, rows].set(h[m + 1 : m + N + 1, :ns])
    u_tight = h[m : m + N, ns:]
    # The tube's radius bounds the deviation of the rows it bounds (the arm's angles).
    return Tightening(x_tight, u_tight, bound.radius[m : m + N + 1], settled, proven)


def _estimated(spec, params, Acl, directions, bounded, K, K_gap):
    """The robust tube (remainder fixed point) and its support tightening."""
    nx, dtype = spec.nx, Acl.dtype
    projection = None if len(bounded) == nx else jnp.eye(nx, dtype=dtype)[_index(bounded)]
    K_norm = jnp.maximum(jnp.linalg.norm(K, ord=2), jnp.linalg.norm(K_gap, ord=2))
    curvature = closed_loop_curvature(params.curvature, K_norm)
    args = (params.eta_w, params.eta_H, K_norm)
    bound, h = robust_support(Acl, *args, directions, projection, curvature=curvature)
    settled = tube_is_consistent(bound, *args, curvature=curvature)
    return bound, h, settled


def _proven(params, Acl, directions, bounded, linear, m):
    """The tube of the exactly linear rows `linear` alone: their block of `Acl`, the
    directions' columns on them, no remainder term. Where this runs (`is_decoupled`), the
    rows' Jacobian is the same at every stage and each phase has one gain, so the block is
    one matrix over the `m` gap stages and one over the plan's (`tube.two_phase_support`; stages
    `0` and `m` stand for them)."""
    index = _index(linear)
    G, F = (Acl[j][index][:, index] for j in (0, m))
    projection = None
    if tuple(bounded) != tuple(linear):
        projection = jnp.eye(len(linear), dtype=Acl.dtype)[
            _index([linear.index(r) for r in bounded])
        ]
    N = Acl.shape[0] - m
    bound, h = two_phase_support(G, F, m, N, params.eta_w, directions[:, index], projection)
    return bound, h, bound.settled


def is_decoupled(models, gains, linear) -> jax.Array:
    """Bool scalar: the rows `linear` are closed under the error dynamics of the stages of
    `models` (`AffineModel`s, leaves `(L_i, ...)`) under the gains `gains` (`(nu, nx)` each),
    checked on exact zeros: `A[:, linear, other] == 0` and `K[:, other] == 0` for every gain,
    and the rows' Jacobian `(A[:, linear, linear], B[:, linear])` equal at every stage (a
    necessary condition for affine rows)."""
    nx = models[0].A.shape[-1]
    index = _index(linear)
    other = _index([i for i in range(nx) if i not in linear])
    A = jnp.concatenate([md.A for md in models])[:, index]
    B = jnp.concatenate([md.B for md in models])[:, index]
    ok = jnp.all(A[:, :, other] == 0.0)
    for G in gains:
        ok &= jnp.all(G[:, other] == 0.0)
    ok &= jnp.all(A[:, :, index] == A[:1, :, index]) & jnp.all(B == B[:1])
    return ok


def _index(rows) -> np.ndarray:
    """Static row indices as an integer array (`int64` even for no rows: `jnp.asarray(())` is
    a float array, which JAX refuses as an index)."""
    return np.asarray(tuple(rows), np.int64)
