"""Bring your own model: `setup` builds the `MPCSpec` and `MPCParams` of any discrete model.

    problem = setup(model, x_ref=goal, x_lower=..., x_upper=..., u_lower=..., u_upper=...,
                    Q=..., R=..., horizon=20, delta=0.05, eta_1=1e-4)
    controller = smooth_mpc(problem.spec, delay=2)

`model(x, u, p) -> x+` is the nominal discrete model (`x: (nx,)`, `u: (nu,)`, `p` a pytree of
parameters, `model_params`); `nx`, `nu` are the lengths of the state and input bounds. What
`setup` does, in order:

1. Checks every argument in Python (shapes, dtypes, ordered bounds, definite weights) and the
   model's output: `jax.eval_shape` of `model` at `(nx,)`, `(nu,)` of `dtype` must give
   `(nx,)` of `dtype` (a wrong `nx` or a float64 constant in a float32 model is named here,
   not as a `scan` carry error later). Dtype rule: everything is cast to `dtype`; integer
   arrays are rejected where a state is expected.
2. Constraint rows: `state_rows` are the state rows with a finite bound (default); rows with
   infinite bounds are not constraints. `nonlinear_rows` (default all) are the rows the tube
   bounds. `linear_rows` (a `spec_options` entry, `MPCSpec.linear_rows`) declares rows exactly
   affine in `(x_I, u)`: they are probed (`bounds.probe_linear_rows`, the model's values against
   its affine map, and the plant model's against the model's) over `box`; a counterexample is a
   `ValueError`, otherwise `MPCSpec.linear_rows_checked` is set (the smooth MPC may then report
   its tube "proven given linear_rows, eta_w").
3. The bounds the tube needs, over `box` (default the finite constraint box; give it where a
   bound is infinite): `eta_H` and the Hessian blocks `curvature` of the model, and the model
   mismatch `sup ||plant_model - model||` when a `plant_model` is given. Each is either given
   (a float you can prove) or estimated by sampling (`bounds.EstimatedBound`, label
   `"estimated"`); `Problem.label` says which. `eta_w = eta_1 + mismatch`.
4. The terminal (`terminal.choose_terminal`): the DARE where it is stabilizable, otherwise the
   reduced controllable-subspace LQR, a given weight, or none; `Problem.terminal` names it.
5. References: `x_ref: (nx,)` or `(T, nx)`, `u_ref: (nu,)` or `(T, nu)` (default `u_safe`),
   `u_safe: (nu,)` the input applied before the first plan and when a plan runs out (default
   zero; e.g. gravity compensation). They go into `MPCParams` where it has the fields.
"""

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import _checks as checks
from .bounds import (
    Box,
    EstimatedBound,
    check_finite_on_box,
    hessian_block_bounds,
    hessian_bound,
    mismatch_bound,
    probe_linear_rows,
)
from .disturbance import check_disturbance, largest_disturbance
from .problem_record import Problem, bound_value
from .spec import MPCParams, MPCSpec, check_delay
from .terminal import TERMINALS, choose_terminal


def setup(
    model: Callable,
    *,
    x_ref,
    x_lower,
    x_upper,
    u_lower,
    u_upper,
    Q,
    R,
    horizon: int,
    delta: float,
    eta_1: float = 0.0,
    u_ref=None,
    u_safe=None,
    model_params: Any = None,
    plant_model: Callable | None = None,
    mismatch: float | None = None,
    eta_H: float | None = None,
    curvature=None,
    box: Box | None = None,
    state_rows: tuple[int, ...] | None = None,
    nonlinear_rows: tuple[int, ...] | None = None,
    terminal: str | Callable = "auto",
    terminal_weight=None,
    dtype=jnp.float64,
    bound_samples: int = 20_000,
    seed: int = 0,
    delay: int | None = None,
    x0=None,
    strict: bool = False,
    **spec_options,
) -> Problem:
    """The MPC problem of `model` (module docstring). `spec_options` go to `MPCSpec`
    (`qp_iterations`, `qp_method`, `sqp_iterations`, ...). `terminal` is one of
    `terminal.TERMINALS` or an `MPCSpec.lqr` function of your own. Float64 needs
    `jax_enable_x64`.

    With `delay` (the smooth MPC's, samples), `setup` also estimates the largest disturbance
    its tube covers from the closed loop's start `x0: (nx,)` (`disturbance.largest_disturbance`,
    one SQP program compiled; `Problem.bound`) and warns (`disturbance.DisturbanceWarning`),
    or raises `ValueError` where `strict`, when `eta_1` is above it.

    Examples:
        A linear model: its curvature bounds are exactly zero, so they are given, not sampled.

        >>> import jax, jax.numpy as jnp, jaxmpc
        >>> def model(x, u, p):  # a double integrator, delta = 0.1
        ...     return jnp.array([x[0] + 0.1 * x[1], x[1] + 0.1 * u[0]])
        >>> problem = jaxmpc.setup(
        ...     model, x_ref=jnp.zeros(2), x_lower=-jnp.ones(2), x_upper=jnp.ones(2),
        ...     u_lower=-jnp.ones(1), u_upper=jnp.ones(1), Q=jnp.eye(2), R=jnp.eye(1),
        ...     horizon=3, delta=0.1, eta_1=1e-3, mismatch=0.0, eta_H=0.0, curvature=jnp.zeros(3))
        >>> problem.terminal, problem.label, problem.spec.horizon
        ('dare', 'given', 3)
    """
    dtype = check_dtype(dtype)
    bounds = [_vector(n, v) for n, v in (("x_lower", x_lower), ("x_upper", x_upper))]
    bounds += [_vector(n, v) for n, v in (("u_lower", u_lower), ("u_upper", u_upper))]
    nx, nu = bounds[0].shape[0], bounds[2].shape[0]
    check_problem(bounds, Q, R, horizon, delta, eta_1, bound_samples, seed, nx, nu)
    _check_bound_arguments(delay, x0, strict, horizon, nx)
    x_ref = _reference("x_ref", x_ref, nx)
    u_safe = _safe_input(u_safe, bounds, nu)
    u_ref = _reference("u_ref", u_safe if u_ref is None else u_ref, nu)
    model_params = () if model_params is None else model_params
    check_model("model", model, nx, nu, model_params, dtype)
    if plant_model is not None:
        check_model("plant_model", plant_model, nx, nu, model_params, dtype)
    state_rows = _rows("state_rows", state_rows, nx, bounds)
    nonlinear_rows = _rows("nonlinear_rows", nonlinear_rows, nx, None)
    box = _box(box, bounds, dtype)
    cast = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    mp = jax.tree.map(lambda a: jnp.asarray(a, dtype) if _is_float(a) else a, model_params)
    measured = _estimate(
        model, plant_model, mp, box, mismatch, eta_H, curvature, bound_samples, seed
    )
    mismatch_v, eta_H_v, curvature_v = (bound_value(b) for b in measured)
    label = "estimated" if any(isinstance(b, EstimatedBound) for b in measured) else "given"
    name, lqr = "custom", terminal
    if not callable(terminal):
        ends = (cast(x_ref[-1]), cast(u_ref[-1]), mp, cast(Q), cast(R))
        name, lqr = choose_terminal(model, *ends, terminal, terminal_weight)
    linear = spec_options.pop("linear_rows", None)
    spec_options.update(_linear_rows(linear, model, plant_model, mp, box, nx, seed))
    sizes = dict(horizon=horizon, delta=delta, nx=nx, nu=nu, state_rows=state_rows)
    spec = MPCSpec(model=model, lqr=lqr, nonlinear_rows=nonlinear_rows, **sizes, **spec_options)
    values = (eta_1 + mismatch_v, eta_H_v, curvature_v)
    params = _params(mp, Q, R, bounds, x_ref, u_ref, u_safe, values, dtype)
    problem = Problem(spec, params, name, float(eta_1), *measured, label, u_safe, box)
    if delay is None:
        return problem
    problem = problem._replace(bound=largest_disturbance(problem, delay, x0=x0))
    check_disturbance(float(eta_1), problem.bound, strict)
    return problem


def _check_bound_arguments(delay, x0, strict, horizon: int, nx: int) -> None:
    """`setup`'s `delay` (`1..horizon`), `x0: (nx,)` finite and only with a delay, `strict`
    a bool: checked before any bound is sampled."""
    if not isinstance(strict, bool):
        raise TypeError(f"strict: expected a bool, got {strict!r}")
    if x0 is not None and delay is None:
        raise ValueError("x0: given without delay; pass delay= to estimate the bound from x0")
    if delay is not None:
        check_delay(delay, horizon)
    if x0 is not None:
        checks.finite("x0", checks.as_array("x0", x0, shape=(nx,)))


def _linear_rows(rows, model, plant_model, mp, box, nx: int, seed: int) -> dict:
    """`MPCSpec` fields of a `linear_rows` declaration (none: `{}`): validated and probed (the
    model's rows, then the plant model's against them, for exact affinity,
    `bounds.probe_linear_rows`); a counterexample is a `ValueError`."""
    if rows is None:
        return {}
    rows = _rows("linear_rows", rows, nx, None)
    key = jax.random.key(seed + 1)
    cases = [("model", None)] + [("plant_model (against model)", plant_model)] * (
        plant_model is not None
    )
    for what, plant in cases:
        probe = probe_linear_rows(model, mp, box, rows, key, plant=plant)
        if not probe.ok:
            raise ValueError(
                f"linear_rows={rows}: declared exactly affine in (x_I, u) and equal in the plant, "
                f"but {what} differs from the affine map by {probe.max_error:.3g} (tolerance "
                f"{probe.tolerance:.3g}) at x={np.round(probe.x, 6).tolist()}, "
                f"u={np.round(probe.u, 6).tolist()}; declare only rows whose next value is "
                "exactly c + A x_I + B u, or none (the tube is then the estimated one)"
            )
    return {"linear_rows": rows, "linear_rows_checked": True}


def _params(mp, Q, R, bounds, x_ref, u_ref, u_safe, values, dtype) -> MPCParams:
    """The `MPCParams` (cast to `dtype`); `values = (eta_w, eta_H, curvature)`. `u_ref`
    and `u_safe` go in where `MPCParams` has the fields."""
    cast = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    eta_w, eta_H, curvature = values
    fields = dict(model=mp, Q=cast(Q), R=cast(R), reference=cast(x_ref))
    for name, value in zip(("x_lower", "x_upper", "u_lower", "u_upper"), bounds, strict=True):
        fields[name] = cast(value)
    fields.update(eta_w=cast(eta_w), eta_H=cast(eta_H), curvature=cast(curvature))
    for name, value in (("u_ref", u_ref), ("u_safe", u_safe)):
        if name in MPCParams._fields:
            fields[name] = cast(value)
    return MPCParams(**fields)


def with_disturbance(problem: Problem, eta_1: float, strict: bool = False) -> Problem:
    """`problem` with the disturbance bound `eta_1` (`eta_w = eta_1 + mismatch`); warns (or
    raises where `strict`) when `eta_1` is above `problem.bound` (`setup`'s `delay`)."""
    checks.scalar("eta_1", eta_1, 0.0)
    check_disturbance(float(eta_1), problem.bound, strict)
    eta_w = jnp.asarray(eta_1 + bound_value(problem.mismatch), problem.params.eta_w.dtype)
    return problem._replace(params=problem.params._replace(eta_w=eta_w), eta_1=float(eta_1))


def _is_float(a) -> bool:
    return hasattr(a, "dtype") and jnp.issubdtype(a.dtype, jnp.floating) or isinstance(a, float)


def _estimate(model, plant_model, mp, box, mismatch, eta_H, curvature, samples, seed):
    """`(mismatch, eta_H, curvature)`: the given values, or sampled estimates over `box`.
    A model a bound is sampled from must first be finite at every sample point
    (`bounds.check_finite_on_box`: any non-finite point is a `ValueError`)."""
    key = jax.random.key(seed)
    sampled_mismatch = mismatch is None and plant_model is not None
    if eta_H is None or curvature is None or sampled_mismatch:
        check_finite_on_box("model", model, mp, box, key, samples)
    if sampled_mismatch:
        check_finite_on_box("plant_model", plant_model, mp, box, key, samples)
    if eta_H is None:
        eta_H = hessian_bound(model, mp, box, key, samples)
    if curvature is None:
        curvature = hessian_block_bounds(model, mp, box, key, samples)
    if mismatch is None:
        mismatch = (
            0.0
            if plant_model is None
            else mismatch_bound(plant_model, model, mp, box, key, samples)
        )
    for name, value in (("eta_H", eta_H), ("mismatch", mismatch)):
        if not isinstance(value, EstimatedBound):
            checks.scalar(name, value, 0.0)
    if not isinstance(curvature, EstimatedBound):
        checks.as_array("curvature", curvature, shape=(3,))
        checks.nonnegative("curvature", curvature)
    return mismatch, eta_H, curvature


# Argument checks ----------------------------------------------------------------------


def check_dtype(dtype):
    """A floating dtype; float64 only with `jax_enable_x64`."""
    try:
        floating = jnp.issubdtype(jnp.dtype(dtype), jnp.floating)
    except TypeError:
        floating = False
    if not floating:
        raise TypeError(f"dtype: expected a floating dtype (jnp.float32/float64), got {dtype!r}")
    if jnp.dtype(dtype) == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype float64 needs jax.config.update('jax_enable_x64', True)")
    return jnp.dtype(dtype)


def _vector(name, value, n=None):
    value = np.asarray(checks.as_array(name, value, ndim=1), np.float64)
    if n is not None and value.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {value.shape}")
    return value


def _safe_input(u_safe, bounds, nu: int) -> np.ndarray:
    """`u_safe: (nu,)` (default zero) inside the input bounds `bounds[2:]`."""
    u_safe = np.zeros(nu) if u_safe is None else _vector("u_safe", u_safe, nu)
    checks.inside(
        "u_safe", u_safe, bounds[2], bounds[3], bound_names=("u_lower", "u_upper"), what="an input"
    )
    return u_safe


def _reference(name, value, n):
    """A constant `(n,)` or trajectory `(T, n)` reference as `(T, n)` float64, finite."""
    value = np.asarray(checks.as_array(name, value), np.float64)
    if value.ndim == 1:
        value = value[None]
    if value.ndim != 2 or value.shape[1] != n or value.shape[0] < 1:
        raise ValueError(f"{name}: expected shape ({n},) or (T, {n}), got {np.shape(value)}")
    checks.finite(name, value)
    return value


def _rows(name, rows, nx, bounds):
    if rows is None:
        if bounds is None:
            return tuple(range(nx))
        finite = np.isfinite(bounds[0]) | np.isfinite(bounds[1])
        return tuple(int(i) for i in np.nonzero(finite)[0])
    if not isinstance(rows, tuple) or not all(isinstance(r, int) for r in rows):
        raise TypeError(f"{name}: expected a tuple of ints, got {rows!r}")
    if any(not 0 <= r < nx for r in rows) or len(set(rows)) != len(rows):
        raise ValueError(f"{name}: expected distinct state indices in [0, {nx}), got {rows!r}")
    return rows


def _box(box, bounds, dtype) -> Box:
    if box is None:
        if not all(np.all(np.isfinite(b)) for b in bounds):
            raise ValueError(
                "box: some bounds are infinite; pass box=jaxmpc.Box(x_lower, x_upper, "
                "u_lower, u_upper) with finite sampling ranges for the tube's bounds"
            )
        box = Box(*bounds)
    if not isinstance(box, Box):
        raise TypeError(f"box: expected a jaxmpc.Box, got {type(box).__name__}")
    for field, b in zip(Box._fields, bounds, strict=True):
        _vector(f"box.{field}", getattr(box, field), b.shape[0])
    return Box(*(jnp.asarray(v, dtype) for v in box))


def check_model(name, model, nx: int, nu: int, model_params, dtype) -> None:
    """`model(x: (nx,), u: (nu,), p)` evaluates (abstractly) to `(nx,)` of `dtype`."""
    checks.callable_(name, model)
    x, u = jax.ShapeDtypeStruct((nx,), dtype), jax.ShapeDtypeStruct((nu,), dtype)
    try:
        out = jax.eval_shape(model, x, u, model_params)
    except Exception as err:  # the user's model failed on inputs of the declared sizes
        raise ValueError(
            f"{name}(x, u, p) failed for x: ({nx},), u: ({nu},) of {dtype} (nx, nu are the "
            f"lengths of x_lower and u_lower): {type(err).__name__}: {err}"
        ) from err
    shape, out_dtype = getattr(out, "shape", None), getattr(out, "dtype", None)
    if shape != (nx,):
        raise ValueError(
            f"{name}(x, u, p) returned shape {shape} for x: ({nx},), u: ({nu},); expected "
            f"({nx},), the next state (nx is the length of x_lower)"
        )
    if out_dtype != dtype:
        raise TypeError(
            f"{name}(x, u, p) returned dtype {out_dtype} for inputs of dtype {dtype}; expected "
            f"{dtype} (cast constants and parameters to the state's dtype)"
        )


def check_problem(bounds, Q, R, horizon, delta, eta_1, samples, seed, nx, nu) -> None:
    """Bounds ordered, weights of the right shape and definiteness, static sizes."""
    for name, n in (("x_lower", nx), ("u_lower", nu)):
        if n < 1:
            what = "state (nx" if name[0] == "x" else "input (nu"
            raise ValueError(f"{name}: expected at least one {what} = len({name}) >= 1), got {n}")
    checks.ordered("x_lower", bounds[0], "x_upper", bounds[1], what="state bounds")
    checks.ordered("u_lower", bounds[2], "u_upper", bounds[3], allow_inf=False, what="input bounds")
    for name, value in (("x_upper", bounds[1]), ("u_upper", bounds[3])):
        lower = bounds[0] if name[0] == "x" else bounds[2]
        if value.shape != lower.shape:
            raise ValueError(f"{name}: expected shape {lower.shape}, got {value.shape}")
    Q = checks.as_array("Q", Q)
    R = checks.as_array("R", R)
    if np.shape(Q) != (nx, nx):
        raise ValueError(f"Q: expected shape ({nx}, {nx}) (nx = len(x_lower)), got {Q.shape}")
    if np.shape(R) != (nu, nu):
        raise ValueError(f"R: expected shape ({nu}, {nu}) (nu = len(u_lower)), got {R.shape}")
    checks.semidefinite("Q", Q)
    checks.semidefinite("R", R, definite=True)
    checks.integer("horizon", horizon, 1)
    checks.positive_float("delta", delta)
    checks.scalar("eta_1", eta_1, 0.0)
    checks.integer("bound_samples", samples, 1)
    checks.integer("seed", seed, 0)


__all__ = ["TERMINALS", "Problem", "setup", "with_disturbance", "check_model"]
