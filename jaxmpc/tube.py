"""Error tubes: how far the real state can drift from the nominal prediction.

Error dynamics along a nominal trajectory: `e_{k+1} = Acl_k e_k + d_k`, `||d_k||_2 <= eta`,
`e_0 = 0`, where `Acl_k = A_k + B_k K` (ancillary feedback) or `A_k` (open loop) and `eta`
collects the disturbance, the plant/model mismatch and the linearization remainder. With
`Phi(k, s) = Acl_{k-1} ... Acl_s`,  `e_k = sum_{s<k} Phi(k, s+1) d_s`.

* `paper_radius`: the paper's `(lam^m - 1) / (lam - 1) eta` with `lam = max |eig A|`. It is
  exact for `A = lam I` but NOT a bound in general: for non-normal `A`, `||A^i||` can exceed
  `lam^i` (the arm's Euler model has all eigenvalues 1 yet `||A^i||` grows with `i`).
* `norm_radius`: `r_k = eta sum_{s<k} ||Phi(k, s+1)||_2`, a certified bound for any `A_k`.
* `support_tightening`: for a direction `d`, the exact worst case `sup d' e_k =
  eta sum_s ||Phi(k, s+1)' d||_2` (support function of a sum of ellipsoids). With `d` a unit
  coordinate vector it tightens a box constraint exactly; with `d` a row of `K` it tightens the
  inputs (`U (-) K X_e`). It is never larger than `||d|| r_k`.
* `certified_tube`: closes the loop on the linearization remainder. The remainder over a tube
  of radius `r` is at most `1/2 c r^2` with `c = eta_H (1 + ||K||^2)`, or the sharper
  `closed_loop_curvature` from Hessian blocks; it enlarges `eta`, and the fixed point is found
  by a few monotone iterations.
* `terminal_radius`: the largest `eps` with `K x` inside the input box on `{x : ||x||_P <= eps}`.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _checks as checks


class Tube(NamedTuple):
    """`radius: (L + 1,)` certified radii at steps `0..L`; `eta`: the per-step bound used."""

    radius: jax.Array
    eta: jax.Array


def paper_radius(lam, eta, m):
    """`(lam^m - 1) / (lam - 1) * eta`, with its limit `m eta` at `lam = 1`. `m` may be an
    array of step counts. Computed as `expm1(m log1p(d)) / d` (`d = lam - 1`), accurate for
    every `d != 0`."""
    checks.check_nonnegative(lam=lam, eta=eta, m=m)
    lam, eta, m = jnp.asarray(lam), jnp.asarray(eta), jnp.asarray(m)
    dtype = jnp.promote_types(jnp.result_type(lam, eta), jnp.float32)
    lam, eta, m = lam.astype(dtype), eta.astype(dtype), m.astype(dtype)
    d = lam - 1.0
    at_one = d == 0.0
    safe = jnp.where(at_one, 1.0, d)
    geometric = jnp.expm1(m * jnp.log1p(safe)) / safe
    return jnp.where(at_one, m, geometric) * eta


def spectral_radius(A):
    """`max |eig(A)|` of `A: (n, n)`."""
    return jnp.max(jnp.abs(jnp.linalg.eigvals(A)))


def transition_stack(Acl: jax.Array) -> jax.Array:
    """`Phi: (L + 1, L, n, n)` with `Phi[k, s] = Phi(k, s + 1)` for `s < k`, zero otherwise,
    from `Acl: (L, n, n)`."""
    L, n, _ = Acl.shape
    eye = jnp.eye(n, dtype=Acl.dtype)

    def body(stack, inputs):
        k, A = inputs
        stack = jnp.einsum("ij,sjk->sik", A, stack)
        stack = stack.at[k].set(eye)
        return stack, stack

    zero = jnp.zeros((L, n, n), Acl.dtype)
    # Step k turns Phi(k, .) into Phi(k + 1, .): multiply by Acl_k, then Phi(k + 1, k + 1) = I.
    # Acl_0 only ever multiplies e_0 = 0, so step 0 multiplies by I.
    left = jnp.concatenate([eye[None], Acl[1:]])
    _, stacks = jax.lax.scan(body, zero, (jnp.arange(L), left))
    return jnp.concatenate([zero[None], stacks])


def norm_radius(Acl: jax.Array, eta, projection: jax.Array | None = None) -> jax.Array:
    """Certified radii `(L + 1,)`: `r_k = eta sum_{s<k} ||M Phi(k, s+1)||_2`, `r_0 = 0`.

    `projection: (p, n)` (`M`, default `I`) bounds `||M e_k||` instead, e.g. the angles only."""
    check_tube_call(Acl, projection=projection, eta=eta)
    stack = transition_stack(Acl)
    if projection is not None:
        stack = jnp.einsum("pn,ksnm->kspm", projection, stack)
    return eta * jnp.sum(spectral_norm(stack), axis=-1)


def spectral_norm(M: jax.Array) -> jax.Array:
    """`||M||_2` over the last two axes, as `sqrt(lambda_max(M M'))` of the smaller Gram matrix
    (cheaper than an SVD for the small blocks here)."""
    p, n = M.shape[-2:]
    gram = M @ jnp.swapaxes(M, -1, -2) if p <= n else jnp.swapaxes(M, -1, -2) @ M
    return _safe_sqrt(jnp.linalg.eigvalsh(gram)[..., -1])


def _safe_sqrt(x):
    """`sqrt(max(x, 0))` with a zero (not NaN) derivative at 0: the transition blocks of
    steps not yet reached are exactly zero."""
    positive = x > 0.0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def support_tightening(Acl: jax.Array, eta, directions: jax.Array) -> jax.Array:
    """`h: (L + 1, r)`, `h[k, j] = sup d_j' e_k = eta sum_s ||Phi(k, s+1)' d_j||_2` for
    `directions: (r, n)` (rows `d_j`)."""
    check_tube_call(Acl, directions=directions, eta=eta)
    stack = transition_stack(Acl)
    rows = jnp.einsum("jn,ksnm->ksjm", directions, stack)
    return eta * jnp.sum(_safe_sqrt(jnp.sum(rows**2, axis=-1)), axis=1)


def closed_loop_curvature(blocks, K_norm):
    """Bound on `||d^2/de^2 F(x + e, u + K e)||` from Hessian block bounds.

    `blocks = (eta_xx, eta_xu, eta_uu)` bound the combined norms of the `xx`, `xu` and `uu`
    blocks of the Hessian (`bounds.hessian_block_bounds`); with `M = [I; K]`,
    `M' H_i M = H_xx + H_xu K + K' H_ux + K' H_uu K`, so the bound is
    `eta_xx + 2 eta_xu ||K|| + eta_uu ||K||^2` (triangle inequality over components). Never
    larger than `eta_H (1 + ||K||)^2`, and much smaller than `eta_H (1 + ||K||^2)` when the
    curvature in `u` is small (the arm is linear in `u`: `eta_uu = 0`).
    """
    checks.as_array("blocks", blocks, shape=(3,))
    checks.check_nonnegative(blocks=blocks, K_norm=K_norm)
    eta_xx, eta_xu, eta_uu = blocks[0], blocks[1], blocks[2]
    return eta_xx + 2.0 * eta_xu * K_norm + eta_uu * K_norm**2


def certified_tube(
    Acl: jax.Array,
    eta_w,
    eta_H,
    K_norm,
    projection: jax.Array | None = None,
    iterations: int = 6,
    curvature=None,
) -> Tube:
    """Radii `(L + 1,)` of `||M e_k||` that also cover the linearization remainder.

    `eta_w` bounds disturbance plus model mismatch per step. The remainder of the error
    dynamics `e+ = F(x* + e, v + K e) - F(x*, v) - (A + B K) e` is at most
    `1/2 eta_H ||(e, K e)||^2 <= 1/2 eta_H (1 + ||K||^2) ||M e||^2` when `F` is nonlinear only
    in the coordinates `M e` and `K` acts only on them (for the arm: the angles; pass
    `projection=None` to use the whole state). Starting from `eta = eta_w`, each iteration
    recomputes the radii with `eta = eta_w + 1/2 eta_H (1 + ||K||^2) r_max^2`; the sequence is
    nondecreasing. `tube_is_consistent` tells whether it settled (a fixed point exists only
    for small enough tubes). `curvature` (e.g. `closed_loop_curvature`) replaces the factor
    `eta_H (1 + ||K||^2)` when given.
    """
    check_tube_call(Acl, projection=projection, eta_w=eta_w, eta_H=eta_H, K_norm=K_norm)
    checks.integer("iterations", iterations, 1)
    gain = 0.5 * (eta_H * (1.0 + K_norm**2) if curvature is None else curvature)
    eta = jnp.asarray(eta_w, Acl.dtype)
    unit = norm_radius(Acl, 1.0, projection)
    for _ in range(iterations):
        eta = eta_w + gain * (eta * jnp.max(unit)) ** 2
    return Tube(eta * unit, eta)


def tube_is_consistent(tube: Tube, eta_w, eta_H, K_norm, rtol: float = 1e-3, curvature=None):
    """True where the remainder at the tube's own radius fits inside `tube.eta`."""
    r_max = jnp.max(tube.radius)
    gain = 0.5 * (eta_H * (1.0 + K_norm**2) if curvature is None else curvature)
    needed = eta_w + gain * r_max**2
    return needed <= tube.eta * (1.0 + rtol)


def terminal_radius(P_reduced: jax.Array, K_reduced: jax.Array, u_bound: jax.Array):
    """Largest `eps` with `|K_r r|_i <= u_bound_i` on `{r : r' P_r r <= eps^2}` (`P_r > 0`).

    `sup_{r' P r <= eps^2} k_i' r = eps sqrt(k_i' P^{-1} k_i)`.
    """
    Pinv_k = jnp.linalg.solve(P_reduced, K_reduced.T)  # (nr, nu)
    spread = jnp.sqrt(jnp.sum(K_reduced.T * Pinv_k, axis=0))
    return jnp.min(u_bound / spread)


# Argument checks ----------------------------------------------------------------------


def check_transitions(name: str, Acl) -> None:
    """`Acl: (L, n, n)` finite."""
    Acl = checks.as_array(name, Acl, ndim=3)
    if Acl.shape[1] != Acl.shape[2]:
        raise ValueError(f"{name}: expected shape (L, n, n), got {Acl.shape}")
    checks.finite(name, Acl)


def check_tube_call(Acl, projection=None, directions=None, **scalars) -> None:
    """`Acl: (L, n, n)`, `projection: (p, n)`, `directions: (r, n)`, nonnegative scalars."""
    check_transitions("Acl", Acl)
    n = np.shape(Acl)[-1]
    for name, value in (("projection", projection), ("directions", directions)):
        if value is not None:
            checks.as_array(name, value, shape=(None, n))
            checks.finite(name, value)
    checks.check_nonnegative(**{k: v for k, v in scalars.items() if v is not None})
