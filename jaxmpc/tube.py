"""Error tubes: how far the real state can drift from the nominal prediction.

Error dynamics along a nominal trajectory: `e_{k+1} = Acl_k e_k + d_k`, `||d_k||_2 <= eta`,
`e_0 = 0`, where `Acl_k = A_k + B_k K` (ancillary feedback) or `A_k` (open loop) and `eta`
collects the disturbance, the plant/model mismatch and the linearization remainder. With
`Phi(k, s) = Acl_{k-1} ... Acl_s`,  `e_k = sum_{s<k} Phi(k, s+1) d_s`.

* `paper_radius`: the paper's `(lam^m - 1) / (lam - 1) eta` with `lam = max |eig A|`. It is
  exact for `A = lam I` but NOT a bound in general: for non-normal `A`, `||A^i||` can exceed
  `lam^i` (the arm's Euler model has all eigenvalues 1 yet `||A^i||` grows with `i`).
* `norm_radius`: `r_k = eta sum_{s<k} ||Phi(k, s+1)||_2`, a bound for any `A_k` (given `eta`).
* `support_tightening`: for a direction `d`, the exact worst case `sup d' e_k =
  eta sum_s ||Phi(k, s+1)' d||_2` (support function of a sum of ellipsoids). With `d` a unit
  coordinate vector it tightens a box constraint exactly; with `d` a row of `K` it tightens the
  inputs (`U (-) K X_e`). It is never larger than `||d|| r_k`.
* `robust_tube`: closes the loop on the linearization remainder. The remainder over a tube
  of radius `r` is at most `1/2 c r^2` with `c = eta_H (1 + ||K||^2)`, or the sharper
  `closed_loop_curvature` from Hessian blocks; it enlarges `eta`. With `u = max_k r_k / eta`
  and `g = c / 2`, a tube is self-consistent iff `eta >= eta_w + g u^2 eta^2`; the smallest
  such `eta` is the smaller root of `g u^2 eta^2 - eta + eta_w = 0`,
      `eta* = (1 - sqrt(1 - 4 g u^2 eta_w)) / (2 g u^2) = 2 eta_w / (1 + sqrt(1 - 4 g u^2 eta_w))`,
  which exists iff `4 g u^2 eta_w <= 1`: `eta_w_max = 1 / (4 g u^2)` is the largest
  disturbance-plus-mismatch bound for which the tube settles. The radii are a proof *given*
  their inputs: a tube is only as certain as `eta_w` and `c` (see `bounds`: sampled bounds are
  estimates).
* `linear_support`: the tube and support tightening of EXACTLY linear error dynamics (no
  remainder, no fixed point: it settles for every `eta_w`); `robust_support`: `robust_tube`
  and its support tightening. Both build the transition stack once and reduce only its
  `L (L + 1) / 2` nonzero blocks; the blocks' 2-norms come from a batched Jacobi eigenvalue
  (`jacobi`), one fused loop rather than one LAPACK call per block. `two_phase_support`:
  `linear_support` where the matrix is one `G` over the first `m` stages and one `F` over the
  rest (the proven tube: constant row Jacobian, one gain per phase), from the
  `(N + 1) max(m, 1)` distinct blocks `F^a G^b`.
* `terminal_radius`: the largest `eps` with `K x` inside the input box on `{x : ||x||_P <= eps}`.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _checks as checks
from .jacobi import MAX_SIZE, max_eigenvalue
from .linalg import bidiagonal_solve, safe_sqrt, spectral_norm


class Tube(NamedTuple):
    """A tube along a nominal trajectory.

    Attributes:
      radius: `(L + 1,)` radii at steps `0..L` (`inf` where `settled` is false).
      eta: scalar, the per-step bound used: disturbance, mismatch and remainder (`inf` where
        `settled` is false).
      settled: bool scalar, the remainder fixed point exists (`eta_w <= eta_w_max`).
      eta_w_max: scalar, the largest `eta_w` for which it exists (`inf` without curvature).
    """

    radius: jax.Array
    eta: jax.Array
    settled: jax.Array
    eta_w_max: jax.Array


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
    from `Acl: (L, n, n)`.

    `Phi(k, s + 1) = Acl_{k-1} ... Acl_{s+1}` is block `(k - 1, s)` of `(I - L)^{-1}`,
    `L[j, j-1] = Acl_j` (`Acl_0` only ever multiplies `e_0 = 0`): one
    `linalg.bidiagonal_solve` of the block identity (a scan on a CPU, doubling elsewhere)."""
    L, n, _ = Acl.shape
    eye = jnp.einsum("ab,kj->kajb", jnp.eye(n, dtype=Acl.dtype), jnp.eye(L, dtype=Acl.dtype))
    inverse = bidiagonal_solve(Acl, eye.reshape(L, n, L * n)).reshape(L, n, L, n)
    zero = jnp.zeros((1, L, n, n), Acl.dtype)
    return jnp.concatenate([zero, jnp.transpose(inverse, (0, 2, 1, 3))])


def norm_radius(Acl: jax.Array, eta, projection: jax.Array | None = None) -> jax.Array:
    """Radii `(L + 1,)`: `r_k = eta sum_{s<k} ||M Phi(k, s+1)||_2`, `r_0 = 0` (a bound given
    `eta`).

    `projection: (p, n)` (`M`, default `I`) bounds `||M e_k||` instead, e.g. the angles only."""
    check_tube_call(Acl, projection=projection, eta=eta)
    return _scaled(eta, _unit_radius(transition_stack(Acl), projection))


def support_tightening(Acl: jax.Array, eta, directions: jax.Array) -> jax.Array:
    """`h: (L + 1, r)`, `h[k, j] = sup d_j' e_k = eta sum_s ||Phi(k, s+1)' d_j||_2` for
    `directions: (r, n)` (rows `d_j`)."""
    check_tube_call(Acl, directions=directions, eta=eta)
    return _scaled(eta, _unit_support(transition_stack(Acl), directions))


def _pairs(L: int):
    """Static indices `(k, s)`, `0 <= s < k <= L`: the blocks of `transition_stack` that are
    not structurally zero (about half of them), sorted by `k`."""
    return np.tril_indices(L + 1, -1, L)


def _unit_radius(stack: jax.Array, projection) -> jax.Array:
    """`(L + 1,)`: `sum_{s<k} ||M Phi(k, s+1)||_2` from `stack: (L + 1, L, n, n)`."""
    k, s = _pairs(stack.shape[1])
    return _radius_of(stack[k, s], k, stack.shape[1], projection)


def _radius_of(blocks: jax.Array, k, L: int, projection, index=None) -> jax.Array:
    """`(L + 1,)`: `sum_{s<k} ||M Phi(k, s+1)||_2` where the pairs `(k, s)` of `_pairs(L)`
    (`k`: their static first indices) have the blocks `blocks[index]` (`index`: static, one
    entry per pair; `None`: `blocks` are the pairs' own, in order)."""
    if projection is not None:
        blocks = jnp.einsum("pn,Pnm->Ppm", projection.astype(blocks.dtype), blocks)
    norms = _block_norms(blocks)
    norms = norms if index is None else norms[index]
    return jnp.zeros((L + 1,), blocks.dtype).at[k].add(norms, indices_are_sorted=True)


def _block_norms(M: jax.Array) -> jax.Array:
    """`||M||_2` of `M: (P, p, n)` blocks: `sqrt(lambda_max)` of the smaller Gram matrix by
    batched Jacobi (`jacobi`: one fused loop instead of `P` LAPACK calls) where it is at most
    `MAX_SIZE` square, else `linalg.spectral_norm`."""
    p, n = M.shape[-2:]
    if min(p, n) > MAX_SIZE:
        return spectral_norm(M)
    gram = M @ jnp.swapaxes(M, -1, -2) if p <= n else jnp.swapaxes(M, -1, -2) @ M
    return safe_sqrt(max_eigenvalue(gram))


def _unit_support(stack: jax.Array, directions) -> jax.Array:
    """`(L + 1, r)`: `sum_{s<k} ||Phi(k, s+1)' d_j||_2` from `stack: (L + 1, L, n, n)`."""
    k, s = _pairs(stack.shape[1])
    return _support_of(stack[k, s], k, stack.shape[1], directions)


def _support_of(blocks: jax.Array, k, L: int, directions, index=None) -> jax.Array:
    """`(L + 1, r)`: `sum_{s<k} ||Phi(k, s+1)' d_j||_2`, the blocks given as in `_radius_of`."""
    rows = jnp.einsum("jn,Pnm->Pjm", directions.astype(blocks.dtype), blocks)
    lengths = safe_sqrt(jnp.sum(rows**2, axis=-1))
    lengths = lengths if index is None else lengths[index]
    zero = jnp.zeros((L + 1, directions.shape[0]), blocks.dtype)
    return zero.at[k].add(lengths, indices_are_sorted=True)


def _scaled(eta, unit):
    """`eta * unit` with `0` where `unit == 0` (so an unsettled tube's `eta = inf` gives
    `inf` radii from step 1 on, never `inf * 0 = NaN` at step 0)."""
    return jnp.where(unit > 0.0, eta * unit, 0.0)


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


def robust_tube(
    Acl: jax.Array,
    eta_w,
    eta_H,
    K_norm,
    projection: jax.Array | None = None,
    curvature=None,
) -> Tube:
    """Radii `(L + 1,)` of `||M e_k||` that also cover the linearization remainder.

    `eta_w` bounds disturbance plus model mismatch per step. The remainder of the error
    dynamics `e+ = F(x* + e, v + K e) - F(x*, v) - (A + B K) e` is at most
    `1/2 eta_H ||(e, K e)||^2 <= 1/2 eta_H (1 + ||K||^2) ||M e||^2` when `F` is nonlinear only
    in the coordinates `M e` and `K` acts only on them (for the arm: the angles; pass
    `projection=None` to use the whole state). `curvature` (e.g. `closed_loop_curvature`)
    replaces the factor `eta_H (1 + ||K||^2)` when given. The per-step bound is the smallest
    fixed point of `eta = eta_w + 1/2 c (eta u)^2` in closed form (module docstring); where it
    does not exist the tube is not settled and its radii are `inf`.
    """
    check_tube_call(Acl, projection=projection, eta_w=eta_w, eta_H=eta_H, K_norm=K_norm)
    return _robust(
        Acl,
        eta_w,
        eta_H,
        K_norm,
        projection,
        curvature,
        _unit_radius(transition_stack(Acl), projection),
    )


def _robust(Acl, eta_w, eta_H, K_norm, projection, curvature, unit) -> Tube:
    gain = 0.5 * (eta_H * (1.0 + K_norm**2) if curvature is None else curvature)
    eta, settled, eta_w_max = remainder_fixed_point(eta_w, gain * jnp.max(unit) ** 2, Acl.dtype)
    return Tube(_scaled(eta, unit), eta, settled, eta_w_max)


def robust_support(
    Acl: jax.Array,
    eta_w,
    eta_H,
    K_norm,
    directions: jax.Array,
    projection: jax.Array | None = None,
    curvature=None,
) -> tuple[Tube, jax.Array]:
    """`robust_tube(Acl, eta_w, eta_H, K_norm, projection, curvature)` and the support
    tightening `h: (L + 1, r)` of `directions: (r, n)` with its `eta` (as
    `support_tightening(Acl, tube.eta, directions)`), from one transition stack."""
    check_tube_call(Acl, projection=projection, directions=directions, eta_w=eta_w, eta_H=eta_H)
    stack = transition_stack(Acl)
    tube = _robust(
        Acl, eta_w, eta_H, K_norm, projection, curvature, _unit_radius(stack, projection)
    )
    return tube, _scaled(tube.eta, _unit_support(stack, directions))


def linear_support(
    Acl: jax.Array, eta_w, directions: jax.Array, projection: jax.Array | None = None
) -> tuple[Tube, jax.Array]:
    """The tube of EXACTLY linear error dynamics `e+ = Acl_k e + d_k`, `||d_k|| <= eta_w` (no
    remainder term, so no fixed point: it settles for every `eta_w`), and the support
    tightening `h: (L + 1, r)` of `directions: (r, n)`. A proof given `eta_w` where the error
    dynamics are exactly these (e.g. `control.tightening`'s check of `MPCSpec.linear_rows`).
    Returns `(Tube(radius, eta_w, settled, inf), h)`; `settled` is false only for a negative or
    non-finite `eta_w` (possible only under `jit`)."""
    check_tube_call(Acl, projection=projection, directions=directions, eta_w=eta_w)
    stack = transition_stack(Acl)
    unit = _unit_radius(stack, projection), _unit_support(stack, directions)
    return _linear_tube(eta_w, *unit)


def two_phase_support(
    G: jax.Array,
    F: jax.Array,
    m: int,
    N: int,
    eta_w,
    directions: jax.Array,
    projection: jax.Array | None = None,
) -> tuple[Tube, jax.Array]:
    """`linear_support` of error dynamics whose matrix is `G: (n, n)` for the first `m`
    stages and `F: (n, n)` for the next `N` (static; `L = m + N`): equal to
    `linear_support(Acl, ...)` with `Acl = [G] * m + [F] * N` stacked, from far fewer blocks.

    Every transition block is `Phi(k, s+1) = F^a G^b` with `a = max(0, k - max(s+1, m))`
    and `b = max(0, min(k, m) - s - 1)`, so the `L (L + 1) / 2` blocks take only
    `(N + 1) max(m, 1)` values, whose norms are computed once each (the powers by repeated
    squaring, not a scan)."""
    check_tube_call(F[None], projection=projection, directions=directions, eta_w=eta_w)
    checks.as_array("G", G, shape=F.shape)
    if not (isinstance(m, int) and isinstance(N, int) and m >= 0 and N >= 1):
        raise ValueError(f"m, N: expected ints m >= 0, N >= 1, got {m!r}, {N!r}")
    L, width = m + N, max(m, 1)
    k, s = _pairs(L)
    a = np.maximum(0, k - np.maximum(s + 1, m))
    b = np.maximum(0, np.minimum(k, m) - s - 1)
    blocks = jnp.einsum("aij,bjk->abik", _powers(F, N + 1), _powers(G, width))
    blocks = blocks.reshape(-1, *F.shape)
    index = a * width + b
    unit_radius = _radius_of(blocks, k, L, projection, index)
    return _linear_tube(eta_w, unit_radius, _support_of(blocks, k, L, directions, index))


def _linear_tube(eta_w, unit_radius, unit_support) -> tuple[Tube, jax.Array]:
    """`(Tube, h)` of exactly linear error dynamics from the unit radii `(L + 1,)` and unit
    support `(L + 1, r)`: settled unless `eta_w` is negative or not finite."""
    eta = jnp.asarray(eta_w, unit_radius.dtype)
    settled = jnp.isfinite(eta) & (eta >= 0.0)
    eta = jnp.where(settled, eta, jnp.inf)
    tube = Tube(_scaled(eta, unit_radius), eta, settled, jnp.asarray(jnp.inf, eta.dtype))
    return tube, _scaled(eta, unit_support)


def _powers(M: jax.Array, count: int) -> jax.Array:
    """`(count, n, n)`: `M^0 .. M^(count-1)` by doubling (`[P, P M^d]`, `M^d` squared)."""
    P, Md = jnp.eye(M.shape[0], dtype=M.dtype)[None], M
    while P.shape[0] < count:
        P = jnp.concatenate([P, P @ Md])
        Md = Md @ Md
    return P[:count]


def remainder_fixed_point(eta_w, a, dtype=None):
    """Smallest `eta >= 0` with `eta = eta_w + a eta^2` (`a >= 0`), in closed form.

    Returns `(eta, settled, eta_w_max)`: `eta = 2 eta_w / (1 + sqrt(1 - 4 a eta_w))` where
    `4 a eta_w <= 1` (`settled`), else `inf`; `eta_w_max = 1 / (4 a)` (`inf` at `a = 0`). A
    negative or non-finite input (possible only under `jit`, where the argument checks cannot
    see values) is never settled. The form is exact at `a = 0` and has finite derivatives
    wherever `settled`."""
    dtype = dtype or jnp.result_type(float)
    eta_w, a = jnp.asarray(eta_w, dtype), jnp.asarray(a, dtype)
    disc = 1.0 - 4.0 * a * eta_w
    # Under jit a negative or non-finite input cannot raise: it leaves the tube unsettled.
    valid = (eta_w >= 0.0) & (a >= 0.0) & jnp.isfinite(eta_w) & jnp.isfinite(a)
    settled = (disc >= 0.0) & valid
    root = jnp.sqrt(jnp.where(settled, disc, 1.0))
    eta = jnp.where(settled, 2.0 * eta_w / (1.0 + root), jnp.inf)
    positive = a > 0.0
    eta_w_max = jnp.where(positive, 0.25 / jnp.where(positive, a, 1.0), jnp.inf)
    eta_w_max = jnp.where(valid, eta_w_max, 0.0)
    return eta, settled, eta_w_max


def tube_is_consistent(tube: Tube, eta_w, eta_H, K_norm, rtol=None, curvature=None):
    """True where the tube settled and the remainder at its own radius fits inside `tube.eta`
    to `rtol` (default `100 eps` of the tube's dtype): an independent check of the closed
    form in `robust_tube`."""
    rtol = 100.0 * float(jnp.finfo(tube.eta.dtype).eps) if rtol is None else rtol
    r_max = jnp.max(tube.radius)
    gain = 0.5 * (eta_H * (1.0 + K_norm**2) if curvature is None else curvature)
    needed = eta_w + gain * r_max**2
    return tube.settled & (needed <= tube.eta * (1.0 + rtol))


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
