"""Bounds on the linearization error: Hessian bound, Lipschitz constants, eta_2 and eta.

Notation: `z = (x, u)`, `F: R^nx x R^nu -> R^nx` a discrete model, `H_i(z) = d^2 F_i / dz^2`.

* Hessian bound. `eta_H >= sup_z ||H(z)||` with the norm `||H|| = sqrt(sum_i ||H_i||_2^2)`, the
  one for which Taylor's theorem (Lagrange form, one intermediate point per component) gives
      ||F(z) - F(zbar) - DF(zbar)(z - zbar)||_2 <= 1/2 eta_H ||z - zbar||_2^2.
  `hessian_bound` evaluates `||H||` on a batch of points (uniform samples of the box, its
  vertices and centre) and multiplies the largest value by `1 + margin`. That is an estimate:
  for a model with a known closed form, compare with a proven bound (the arm has one,
  `arm_hessian_bound`).
* Lipschitz constants (paper's Assumption 2): `l1 >= sup ||dF/dx||_2`, `l2 >= sup ||dF/du||_2`
  over the box (convex, so the mean value theorem applies).
* eta_2, the paper's eq. (linearbound): `||Omega|| + eta_H (l1 ||dx|| + l2 ||du||)` with `Omega`
  the affine term the paper drops from its model. Keeping the affine term `c` in the model
  (as `linearize` does) zeroes `Omega`, and the Taylor bound above is the correct remainder
  (the paper's form is not a bound on the remainder: it is linear in the step, the remainder is
  quadratic). Both are provided; the controllers use the Taylor form.
* Total disturbance `eta = eta_1 + eta_2` (paper), where `eta_1` bounds `||w||`.
* Declared linear rows (`MPCSpec.linear_rows`): `probe_linear_rows` compares the rows' values
  at random points, the box's vertices and centre with the affine map `c + A_II x_I + B_I u`
  taken at the centre (and, given a plant model, the plant's rows with the model's). It can
  refute a declaration (a counterexample), never prove it: a sampled check.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _checks as checks
from ._memo import shared
from .dynamics import DiscreteModel
from .linalg import spectral_norm


class Box(NamedTuple):
    """A finite box of states and inputs: `x_lower, x_upper: (nx,)`, `u_lower, u_upper: (nu,)`."""

    x_lower: jax.Array
    x_upper: jax.Array
    u_lower: jax.Array
    u_upper: jax.Array


class EstimatedBound(NamedTuple):
    """A sampled estimate of a supremum, not a proof: `value = (1 + margin) * sampled_max`
    over `samples` points of the box. A larger value may exist between the samples; a tube
    built on it is an estimate too (`label`)."""

    value: jax.Array
    sampled_max: jax.Array
    margin: float
    samples: int

    label = "estimated"  # class constant, not a pytree leaf


def check_box(box: Box) -> Box:
    """Validate a `Box` (finite, ordered, matching shapes) in Python; returns it as arrays."""
    box = Box(*(jnp.asarray(v) for v in box))
    for name in ("x", "u"):
        lo, hi = getattr(box, f"{name}_lower"), getattr(box, f"{name}_upper")
        if lo.shape != hi.shape or lo.ndim != 1:
            raise ValueError(f"box.{name}_lower and box.{name}_upper must be 1-D of equal length")
        if not (bool(jnp.all(jnp.isfinite(lo))) and bool(jnp.all(jnp.isfinite(hi)))):
            raise ValueError(
                f"box.{name}_lower/upper must be finite (give a sampling range for unbounded "
                f"coordinates), got {lo} / {hi}"
            )
        if bool(jnp.any(lo > hi)):
            raise ValueError(f"box.{name}_lower must be <= box.{name}_upper, got {lo} > {hi}")
    return box


def sample_box(key: jax.Array, box: Box, n: int) -> tuple[jax.Array, jax.Array]:
    """`n` uniform points of the box: `xs: (n, nx)`, `us: (n, nu)`."""
    kx, ku = jax.random.split(key)
    xs = jax.random.uniform(kx, (n, box.x_lower.size), minval=box.x_lower, maxval=box.x_upper)
    us = jax.random.uniform(ku, (n, box.u_lower.size), minval=box.u_lower, maxval=box.u_upper)
    return xs, us


def hessian_norm(F: DiscreteModel, x: jax.Array, u: jax.Array, params: Any) -> jax.Array:
    """`sqrt(sum_i ||d^2 F_i / dz^2||_2^2)` at `(x, u)`, a scalar."""
    nx = x.shape[0]

    def Fz(z):
        return F(z[:nx], z[nx:], params)

    H = jax.hessian(Fz)(jnp.concatenate([x, u]))  # (nx, nz, nz)
    H = 0.5 * (H + jnp.swapaxes(H, -1, -2))
    spectral = jnp.max(jnp.abs(jnp.linalg.eigvalsh(H)), axis=-1)  # (nx,): ||H_i||_2
    return jnp.sqrt(jnp.sum(spectral**2))


def hessian_block_norms(F: DiscreteModel, x: jax.Array, u: jax.Array, params: Any) -> jax.Array:
    """Combined norms `(3,)` of the `xx`, `xu`, `uu` Hessian blocks at `(x, u)`:
    `sqrt(sum_i ||block_i||_2^2)` for each block."""
    nx = x.shape[0]

    def Fz(z):
        return F(z[:nx], z[nx:], params)

    H = jax.hessian(Fz)(jnp.concatenate([x, u]))
    blocks = (H[:, :nx, :nx], H[:, :nx, nx:], H[:, nx:, nx:])
    return jnp.stack([jnp.sqrt(jnp.sum(spectral_norm(b) ** 2)) for b in blocks])


def _batched(pointwise, models: tuple):
    """`jit(vmap)` of `pointwise(*models, x, u, p)` over the points `(xs, us)`, one per
    `(pointwise, models)` (`_memo.shared`): a second estimate for the same model functions (a
    second `setup`) runs the program compiled for the first."""
    return shared(_build_batched, pointwise, models)


def _build_batched(pointwise, models):
    return jax.jit(jax.vmap(lambda x, u, p: pointwise(*models, x, u, p), (0, 0, None)))


def _sampled_max(pointwise, models, params, box, key, samples, margin, what) -> EstimatedBound:
    """Evaluate `pointwise(*models, x, u, params)` on the box's sample points (`_batched`) and
    return its largest value (per output entry) times `1 + margin`; a NaN value (`what`, the
    quantity, names it) is a `ValueError`, not a bound from the other points."""
    xs, us = _evaluation_points(key, box, samples)
    values = _batched(pointwise, models)(xs, us, params)
    if checks.is_concrete(values):
        nan = np.any(np.isnan(np.asarray(values).reshape(xs.shape[0], -1)), axis=1)
        _raise_at(what, "NaN", nan, xs, us, "the model is not twice differentiable there")
    top = jnp.max(values, axis=0)
    return EstimatedBound((1.0 + margin) * top, top, margin, int(xs.shape[0]))


def _raise_at(what: str, kind: str, bad: np.ndarray, xs, us, hint: str) -> None:
    """A `ValueError` where `bad: (S,)` marks any of the `S` evaluation points `xs: (S, nx)`,
    `us: (S, nu)`: the count, the fraction and the first point."""
    if not np.any(bad):
        return
    i, count, total = int(np.argmax(bad)), int(np.sum(bad)), bad.size
    raise ValueError(
        f"{what} is {kind} at {count} of {total} sample points of the box "
        f"({100.0 * count / total:.3g}%), e.g. x={np.round(np.asarray(xs[i]), 6).tolist()}, "
        f"u={np.round(np.asarray(us[i]), 6).tolist()} ({hint}): bounds estimated from the "
        "finite points only would be wrong (too small). Expected a model that is finite and "
        "twice differentiable on the whole box: fix it there, or pass a box (jaxmpc.Box, "
        "the default is the constraint bounds) where it is"
    )


def check_finite_on_box(name: str, F: DiscreteModel, params: Any, box: Box, key, samples: int):
    """Raise a `ValueError` naming `name` if `F(x, u, params)` is not finite (NaN or inf in
    any entry) at any of the points the sampled bounds use (`samples` uniform points of `box`
    with this `key`, its vertices up to 12 coordinates and its centre); the message gives the
    fraction of such points and the first. The rule is strict, any one point, because the
    estimates of the remaining points are not bounds: a model that is NaN outside a region
    looks flatter than it is there. Under a trace it checks nothing."""
    box = check_box(box)
    _check_sampling(samples, 0.0, F, key)
    xs, us = _evaluation_points(key, box, samples)
    values = _batched(_next_state, (F,))(xs, us, params)
    if checks.is_concrete(values):
        bad = ~np.all(np.isfinite(np.asarray(values).reshape(xs.shape[0], -1)), axis=1)
        _raise_at(f"{name}(x, u, p)", "not finite", bad, xs, us, "NaN or inf in the next state")


def hessian_block_bounds(
    F: DiscreteModel,
    params: Any,
    box: Box,
    key: jax.Array,
    samples: int = 20_000,
    margin: float = 0.1,
) -> EstimatedBound:
    """Estimates `(eta_xx, eta_xu, eta_uu)` (a `(3,)` value) of the Hessian blocks over `box`,
    for `tube.closed_loop_curvature`."""
    box = check_box(box)
    _check_sampling(samples, margin, F, key)
    return _sampled_max(
        hessian_block_norms,
        (F,),
        params,
        box,
        key,
        samples,
        margin,
        "the Hessian block norms of the model",
    )


def jacobian_norms(F: DiscreteModel, x: jax.Array, u: jax.Array, params: Any):
    """`(||dF/dx||_2, ||dF/du||_2)` at `(x, u)`."""
    A, B = jax.jacfwd(F, argnums=(0, 1))(x, u, params)
    return jnp.linalg.norm(A, ord=2), jnp.linalg.norm(B, ord=2)


def _stacked_jacobian_norms(F, x, u, params):
    return jnp.stack(jacobian_norms(F, x, u, params))


def _mismatch_norm(F_true, F_model, x, u, params):
    return jnp.linalg.norm(F_true(x, u, params) - F_model(x, u, params))


def _next_state(F, x, u, params):
    return F(x, u, params)


def _evaluation_points(key, box, samples):
    xs, us = sample_box(key, box, samples)
    z_lo = jnp.concatenate([box.x_lower, box.u_lower])
    z_hi = jnp.concatenate([box.x_upper, box.u_upper])
    nz = z_lo.size
    extra = [0.5 * (z_lo + z_hi)]
    if nz <= 12:  # all vertices of small boxes
        bits = (jnp.arange(2**nz)[:, None] >> jnp.arange(nz)) & 1
        extra.append(jnp.where(bits == 1, z_hi, z_lo))
    zs = jnp.concatenate([jnp.atleast_2d(e) for e in extra])
    nx = box.x_lower.size
    return jnp.concatenate([xs, zs[:, :nx]]), jnp.concatenate([us, zs[:, nx:]])


def hessian_bound(
    F: DiscreteModel,
    params: Any,
    box: Box,
    key: jax.Array,
    samples: int = 20_000,
    margin: float = 0.1,
) -> EstimatedBound:
    """Estimate `eta_H` over `box` from `samples` random points plus vertices and centre."""
    box = check_box(box)
    _check_sampling(samples, margin, F, key)
    return _sampled_max(
        hessian_norm,
        (F,),
        params,
        box,
        key,
        samples,
        margin,
        "the Hessian norm of the model",
    )


def lipschitz_constants(
    F: DiscreteModel,
    params: Any,
    box: Box,
    key: jax.Array,
    samples: int = 20_000,
    margin: float = 0.1,
) -> tuple[EstimatedBound, EstimatedBound]:
    """Estimate `(l1, l2)` of Assumption 2 over `box`."""
    box = check_box(box)
    _check_sampling(samples, margin, F, key)
    both = _sampled_max(
        _stacked_jacobian_norms,
        (F,),
        params,
        box,
        key,
        samples,
        margin,
        "the Jacobian norms of the model",
    )
    return tuple(
        EstimatedBound(both.value[i], both.sampled_max[i], margin, both.samples) for i in (0, 1)
    )


def mismatch_bound(
    F_true: DiscreteModel,
    F_model: DiscreteModel,
    params: Any,
    box: Box,
    key: jax.Array,
    samples: int = 20_000,
    margin: float = 0.1,
) -> EstimatedBound:
    """Estimate `sup ||F_true - F_model||` over `box` (plant versus nominal model)."""
    box = check_box(box)
    _check_sampling(samples, margin, F_true, key)
    checks.callable_("F_model", F_model)
    return _sampled_max(
        _mismatch_norm,
        (F_true, F_model),
        params,
        box,
        key,
        samples,
        margin,
        "||F_true - F_model||",
    )


class LinearityProbe(NamedTuple):
    """`probe_linear_rows`'s verdict: `ok` (no counterexample found), `max_error` (the largest
    `|F_I(x, u) - affine map|`, and `|plant_I - F_I|` where a plant was given, over the
    points), `tolerance` (rounding allowance), `x, u` (the worst point), `samples` (points)."""

    ok: bool
    max_error: float
    tolerance: float
    x: np.ndarray
    u: np.ndarray
    samples: int


def probe_linear_rows(
    F: DiscreteModel,
    params: Any,
    box: Box,
    rows: tuple[int, ...],
    key: jax.Array,
    samples: int = 1024,
    plant: DiscreteModel | None = None,
) -> LinearityProbe:
    """Probe the declaration that rows `I = rows` of `F(x, u, params)` are exactly affine in
    `(x_I, u)`: `F_I(x, u) = F_I(z_c) + A (x_I - x_cI) + B (u - u_c)` with `A, B` the Jacobian
    blocks at the box centre `z_c`, checked by value at `samples` uniform points of `box`, its
    vertices (up to 12 coordinates) and centre; where `plant` (a model of the same signature)
    is given, also `plant_I == F_I` there. A value test, not a derivative test: a term whose
    derivative vanishes almost everywhere (Coulomb friction `c sign x`) is caught wherever the
    points straddle its jumps. Float rounding is allowed for: `tolerance = 1e3 eps (1 + max
    |F_I| + max |x| + max |u|)`."""
    box = check_box(box)
    _check_sampling(samples, 0.0, F, key)
    if plant is not None:
        checks.callable_("plant", plant)
    index = np.asarray(tuple(rows), np.int64)
    xs, us = _evaluation_points(key, box, samples)
    xc = 0.5 * (box.x_lower + box.x_upper).astype(xs.dtype)
    uc = 0.5 * (box.u_lower + box.u_upper).astype(us.dtype)

    def rows_of(G):
        return lambda x, u: G(x, u, params)[index]

    model = rows_of(F)
    A, B = jax.jacfwd(model, argnums=(0, 1))(xc, uc)
    values = jax.vmap(model)(xs, us)
    affine = model(xc, uc) + (xs[:, index] - xc[index]) @ A[:, index].T + (us - uc) @ B.T
    error = jnp.max(jnp.abs(values - affine), axis=1, initial=0.0)
    if plant is not None:
        error = jnp.maximum(
            error, jnp.max(jnp.abs(jax.vmap(rows_of(plant))(xs, us) - values), axis=1, initial=0.0)
        )
    error = jnp.where(jnp.isfinite(error), error, jnp.inf)
    scale = (
        1.0
        + jnp.max(jnp.abs(values), initial=0.0)
        + jnp.max(jnp.abs(xs))
        + jnp.max(jnp.abs(us), initial=0.0)
    )
    tolerance = float(1e3 * jnp.finfo(xs.dtype).eps * scale)
    worst = int(jnp.argmax(error))
    max_error = float(error[worst])
    return LinearityProbe(
        bool(max_error <= tolerance),
        max_error,
        tolerance,
        np.asarray(xs[worst]),
        np.asarray(us[worst]),
        int(xs.shape[0]),
    )


def taylor_remainder_bound(eta_H, dx, du):
    """`1/2 eta_H (dx^2 + du^2)`: the remainder bound for steps `||x - xbar|| <= dx`, `||u -
    ubar|| <= du` around the linearization point."""
    checks.check_nonnegative(eta_H=eta_H, dx=dx, du=du)
    return 0.5 * eta_H * (dx**2 + du**2)


def paper_linearization_bound(omega_norm, eta_H, l1, l2, dx, du):
    """The paper's eq. (linearbound): `||Omega|| + eta_H (l1 dx + l2 du)`."""
    checks.check_nonnegative(omega_norm=omega_norm, eta_H=eta_H, l1=l1, l2=l2, dx=dx, du=du)
    return omega_norm + eta_H * (l1 * dx + l2 * du)


def total_disturbance(eta_1, eta_2):
    """`eta = eta_1 + eta_2`: process disturbance plus linearization error."""
    checks.check_nonnegative(eta_1=eta_1, eta_2=eta_2)
    return eta_1 + eta_2


def _check_sampling(samples, margin, F=None, key=None):
    checks.check_sampling_call(F, key)
    if not isinstance(samples, int) or samples < 1:
        raise ValueError(f"samples must be a positive int, got {samples!r}")
    if not margin >= 0:
        raise ValueError(f"margin must be >= 0, got {margin!r}")
