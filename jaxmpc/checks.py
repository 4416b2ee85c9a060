"""Input validation for the public entry points: check in Python, before tracing.

Every check raises `TypeError` (wrong kind of object, non-floating dtype) or `ValueError`
(wrong shape, non-finite value, inconsistent bounds, indefinite weight, out-of-range option)
with a message that names the argument, says what was passed and what is expected.

Shape and dtype checks always run (shapes are static under `jit`/`vmap`). Value checks
(finite, ordered bounds, definiteness, ranges) run only on concrete values: a `jax.core.Tracer`
is skipped, so the checks never break `jit`, `vmap` or `grad`. Failures that can only be seen
while running (an infeasible QP, a NaN from the model) are reported as status codes instead
(see `mpc.OCPStatus`, `controllers.StepInfo`).
"""

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


def is_concrete(*values) -> bool:
    """True when no leaf of `values` is a tracer (its values can be inspected in Python)."""
    return not any(isinstance(v, jax.core.Tracer) for v in jax.tree.leaves(values))


def _short(value) -> str:
    text = np.array2string(np.asarray(value), precision=4, threshold=12)
    return text if len(text) <= 120 else text[:117] + "..."


def as_array(name: str, value, ndim: int | None = None, shape: tuple | None = None):
    """`value` as an array of a floating dtype with the given `ndim`/`shape` (`None` in `shape`
    matches any size); raises naming `name`."""
    if value is None:
        raise TypeError(f"{name}: expected an array, got None")
    if not hasattr(value, "dtype"):
        try:
            value = np.asarray(value)
        except (TypeError, ValueError) as err:
            raise TypeError(f"{name}: expected an array, got {type(value).__name__}") from err
    if not (jnp.issubdtype(value.dtype, jnp.floating) or jnp.issubdtype(value.dtype, jnp.integer)):
        raise TypeError(f"{name}: expected a real floating array, got dtype {value.dtype}")
    got = tuple(np.shape(value))
    if ndim is not None and len(got) != ndim:
        raise ValueError(f"{name}: expected a {ndim}-D array, got shape {got}")
    fits = shape is None or (
        len(got) == len(shape) and all(s is None or s == g for s, g in zip(shape, got, strict=True))
    )
    if not fits:
        want = tuple("*" if s is None else s for s in shape)
        raise ValueError(f"{name}: expected shape {want}, got {got}")
    return value


def finite(name: str, value, allow_inf: bool = False) -> None:
    """Raise if a concrete `value` has NaN (or, unless `allow_inf`, an infinite entry)."""
    if not is_concrete(value):
        return
    a = np.asarray(value)
    bad = np.isnan(a) if allow_inf else ~np.isfinite(a)
    if np.any(bad):
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        what = "NaN" if allow_inf else "finite values"
        expected = f"no {what}" if allow_inf else what
        raise ValueError(
            f"{name}: expected {expected}, got {a[index]!r} at index {index} in {_short(a)}"
        )


def scalar(name: str, value, lower: float | None = None, strict: bool = False) -> None:
    """A real scalar, finite and `>= lower` (`> lower` when `strict`) where concrete."""
    arr = as_array(name, value)
    if np.ndim(arr) != 0:
        raise ValueError(f"{name}: expected a scalar, got shape {np.shape(arr)}")
    finite(name, arr)
    if lower is not None and is_concrete(arr):
        v = float(np.asarray(arr))
        if (v <= lower) if strict else (v < lower):
            raise ValueError(f"{name}: expected a value {'>' if strict else '>='} {lower}, got {v}")


def nonnegative(name: str, value) -> None:
    """Every entry finite and `>= 0` where concrete (any shape)."""
    arr = as_array(name, value)
    finite(name, arr)
    if is_concrete(arr) and np.any(np.asarray(arr) < 0):
        raise ValueError(f"{name}: expected values >= 0, got {_short(arr)}")


def integer(name: str, value, lower: int = 1, upper: int | None = None) -> None:
    """A static Python int in `[lower, upper]` (bools are rejected)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(
            f"{name}: expected a static Python int, got {type(value).__name__} {value!r}"
        )
    if value < lower or (upper is not None and value > upper):
        span = f">= {lower}" if upper is None else f"in [{lower}, {upper}]"
        raise ValueError(f"{name}: expected an int {span}, got {value}")


def positive_float(name: str, value) -> None:
    """A static positive finite Python number."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name}: expected a Python float, got {type(value).__name__} {value!r}")
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name}: expected a finite value > 0, got {value!r}")


def callable_(name: str, value) -> None:
    if not callable(value):
        raise TypeError(f"{name}: expected a callable, got {type(value).__name__}")


def ordered(lower_name: str, lower, upper_name: str, upper, allow_inf: bool = True) -> None:
    """`lower <= upper` elementwise where concrete; NaN is rejected."""
    finite(lower_name, lower, allow_inf=allow_inf)
    finite(upper_name, upper, allow_inf=allow_inf)
    if not is_concrete(lower, upper):
        return
    lo, hi = np.broadcast_arrays(np.asarray(lower), np.asarray(upper))
    bad = lo > hi
    if np.any(bad):
        i = tuple(int(j) for j in np.argwhere(bad)[0])
        raise ValueError(
            f"{lower_name} <= {upper_name} expected elementwise; violated at index {i}: "
            f"{lo[i]!r} > {hi[i]!r}"
        )


def semidefinite(name: str, M, definite: bool = False) -> None:
    """Symmetric part of a concrete square `M` positive semidefinite (definite if asked)."""
    M = as_array(name, M, ndim=2)
    if M.shape[0] != M.shape[1]:
        raise ValueError(f"{name}: expected a square matrix, got shape {M.shape}")
    finite(name, M)
    if not is_concrete(M) or M.shape[0] == 0:
        return
    a = np.asarray(M, dtype=np.float64)
    eig = np.linalg.eigvalsh(0.5 * (a + a.T))
    scale = max(1.0, float(np.max(np.abs(eig))))
    tol = 1e-10 * scale
    low = float(eig[0])
    if (definite and low <= tol) or (not definite and low < -tol):
        kind = "positive definite" if definite else "positive semidefinite"
        raise ValueError(f"{name}: expected a {kind} matrix, smallest eigenvalue is {low:.4g}")


def inside(name: str, x, lower, upper, rows=None, bound_names=("x_lower", "x_upper")) -> None:
    """A concrete `x` inside `[lower, upper]` on `rows` (default all), with a tolerance of
    `1e-9 (1 + |bound|)`; the message names `x`, the coordinate and the bound."""
    if not is_concrete(x, lower, upper):
        return
    x, lo, hi = (np.asarray(v, dtype=np.float64) for v in (x, lower, upper))
    rows = range(x.shape[-1]) if rows is None else rows
    for i in rows:
        if x[i] < lo[i] - 1e-9 * (1 + abs(lo[i])):
            raise ValueError(
                f"{name}[{i}] = {x[i]!r} is below its bound {bound_names[0]}[{i}] = {lo[i]!r}: "
                f"expected a state inside the constraints"
            )
        if x[i] > hi[i] + 1e-9 * (1 + abs(hi[i])):
            raise ValueError(
                f"{name}[{i}] = {x[i]!r} is above its bound {bound_names[1]}[{i}] = {hi[i]!r}: "
                f"expected a state inside the constraints"
            )


# Composite checks -------------------------------------------------------------------------


def check_spec(spec) -> None:
    """An `mpc.MPCSpec` with consistent static fields."""
    from .mpc import MPCSpec

    if not isinstance(spec, MPCSpec):
        raise TypeError(f"spec: expected a jaxmpc.MPCSpec, got {type(spec).__name__}")
    callable_("spec.model", spec.model)
    callable_("spec.terminal", spec.terminal)
    integer("spec.horizon", spec.horizon, 1)
    integer("spec.nx", spec.nx, 1)
    integer("spec.nu", spec.nu, 1)
    positive_float("spec.delta", spec.delta)
    integer("spec.qp_iterations", spec.qp_iterations, 1)
    integer("spec.sqp_iterations", spec.sqp_iterations, 1)
    positive_float("spec.qp_tol", spec.qp_tol)
    positive_float("spec.sqp_tol", spec.sqp_tol)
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
    integer("delay", delay, 1, horizon)


def check_params(spec, params) -> None:
    """An `mpc.MPCParams` whose arrays fit `spec`: shapes always, values where concrete."""
    from .mpc import MPCParams

    if not isinstance(params, MPCParams):
        raise TypeError(f"params: expected a jaxmpc.MPCParams, got {type(params).__name__}")
    nx, nu = spec.nx, spec.nu
    as_array("params.Q", params.Q, shape=(nx, nx))
    as_array("params.R", params.R, shape=(nu, nu))
    for name, n in (("x_lower", nx), ("x_upper", nx), ("u_lower", nu), ("u_upper", nu)):
        as_array(f"params.{name}", getattr(params, name), shape=(n,))
    as_array("params.reference", params.reference, shape=(None, nx))
    if np.shape(params.reference)[0] < 1:
        raise ValueError("params.reference: expected at least one row, got shape (0, nx)")
    as_array("params.curvature", params.curvature, shape=(3,))
    semidefinite("params.Q", params.Q)
    semidefinite("params.R", params.R, definite=True)
    ordered("params.x_lower", params.x_lower, "params.x_upper", params.x_upper)
    ordered("params.u_lower", params.u_lower, "params.u_upper", params.u_upper, allow_inf=False)
    finite("params.reference", params.reference)
    scalar("params.eta_w", params.eta_w, 0.0)
    scalar("params.eta_H", params.eta_H, 0.0)
    nonnegative("params.curvature", params.curvature)
    if is_concrete(params.model):
        for i, leaf in enumerate(jax.tree.leaves(params.model)):
            if hasattr(leaf, "dtype") and jnp.issubdtype(leaf.dtype, jnp.inexact):
                finite(f"params.model (leaf {i})", leaf)


def check_state(name: str, x, nx: int) -> Any:
    """A floating `(nx,)` state; finite where concrete."""
    x = as_array(name, x, shape=(nx,))
    finite(name, x)
    return x


def check_initial_state(spec, params, x0) -> None:
    """`x0: (nx,)` finite and inside the state bounds on `spec.state_rows`."""
    check_state("x0", x0, spec.nx)
    inside("x0", x0, params.x_lower, params.x_upper, spec.state_rows)


def check_prediction(name: str, guess, N: int, nx: int, nu: int) -> None:
    from .ocp import Prediction

    if not isinstance(guess, Prediction):
        raise TypeError(f"{name}: expected a jaxmpc.Prediction, got {type(guess).__name__}")
    as_array(f"{name}.xs", guess.xs, shape=(N + 1, nx))
    as_array(f"{name}.us", guess.us, shape=(N, nu))
    finite(f"{name}.xs", guess.xs)
    finite(f"{name}.us", guess.us)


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
            as_array(name, value, shape=(spec.horizon, n))
            nonnegative(name, value)


def check_lqocp(ocp, state_rows=None) -> None:
    """Values of an `ocp.LQOCP` (shapes are `ocp.check_ocp`'s): finite data, `Q, P >= 0`,
    `R > 0`, ordered bounds, valid `state_rows`."""
    from .ocp import LQOCP

    if not isinstance(ocp, LQOCP):
        raise TypeError(f"ocp: expected a jaxmpc.LQOCP, got {type(ocp).__name__}")
    for name in ("A", "B", "c"):
        as_array(f"ocp.model.{name}", getattr(ocp.model, name))
    for name in ("Q", "R", "P", "x0", "x_ref", "u_ref", "x_lower", "x_upper", "u_lower", "u_upper"):
        as_array(f"ocp.{name}", getattr(ocp, name))
    nx = np.shape(ocp.model.A)[-1] if np.ndim(ocp.model.A) == 3 else None
    if state_rows is not None:
        rows = tuple(state_rows)
        if not all(isinstance(r, int | np.integer) and not isinstance(r, bool) for r in rows):
            raise TypeError(f"state_rows: expected a tuple of ints, got {state_rows!r}")
        if nx is not None and any(not 0 <= r < nx for r in rows):
            raise ValueError(f"state_rows: expected indices in [0, {nx}), got {state_rows!r}")
    for name in ("A", "B", "c"):
        finite(f"ocp.model.{name}", getattr(ocp.model, name))
    for name in ("x0", "x_ref", "u_ref"):
        finite(f"ocp.{name}", getattr(ocp, name))
    if np.ndim(ocp.Q) == 2:
        semidefinite("ocp.Q", ocp.Q)
    if np.ndim(ocp.P) == 2:
        semidefinite("ocp.P", ocp.P)
    if np.ndim(ocp.R) == 2:
        semidefinite("ocp.R", ocp.R, definite=True)
    ordered("ocp.x_lower", ocp.x_lower, "ocp.x_upper", ocp.x_upper)
    ordered("ocp.u_lower", ocp.u_lower, "ocp.u_upper", ocp.u_upper)


def check_model_call(F: Callable, x, u, xs_name="x", us_name="u", trajectory=False) -> None:
    """`F` callable; `x, u` 1-D (or `(N, nx)`, `(N, nu)` of equal `N` for a trajectory)."""
    callable_("F", F)
    ndim = 2 if trajectory else 1
    x = as_array(xs_name, x, ndim=ndim)
    u = as_array(us_name, u, ndim=ndim)
    if trajectory and np.shape(x)[0] != np.shape(u)[0]:
        raise ValueError(
            f"{xs_name} and {us_name}: expected the same number of stages, got "
            f"{np.shape(x)} and {np.shape(u)}"
        )
    finite(xs_name, x)
    finite(us_name, u)


def check_rollout(F: Callable, x0, us) -> None:
    """`F` callable, `x0: (nx,)`, `us: (N, nu)`, finite where concrete."""
    callable_("F", F)
    as_array("x0", x0, ndim=1)
    as_array("us", us, ndim=2)
    finite("x0", x0)
    finite("us", us)


def check_transitions(name: str, Acl) -> None:
    """`Acl: (L, n, n)` finite."""
    Acl = as_array(name, Acl, ndim=3)
    if Acl.shape[1] != Acl.shape[2]:
        raise ValueError(f"{name}: expected shape (L, n, n), got {Acl.shape}")
    finite(name, Acl)


def check_reference_reachable(reference, lengths, tol: float = 1e-6) -> None:
    """Arm reference rows `(px, py, th1, th2, th3)`: positions within reach `sum(lengths)` of
    the base and equal (to `tol` relative to the reach) to the forward kinematics of the
    angles."""
    ref = np.asarray(reference, dtype=np.float64)
    finite("reference", ref)
    l = np.asarray(lengths, dtype=np.float64)
    reach = float(np.sum(l))
    distance = np.linalg.norm(ref[:, :2], axis=1)
    far = distance > reach * (1 + 1e-12)
    if np.any(far):
        i = int(np.argmax(far))
        raise ValueError(
            f"reference[{i}] position {tuple(ref[i, :2])} is {distance[i]:.6g} from the base, "
            f"beyond the arm's reach l1 + l2 + l3 = {reach:.6g}"
        )
    theta = ref[:, 2:5]
    fk = np.stack([np.cos(theta) @ l, np.sin(theta) @ l], axis=1)
    gap = np.linalg.norm(fk - ref[:, :2], axis=1)
    bad = gap > tol * reach
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(
            f"reference[{i}] is inconsistent: position {tuple(ref[i, :2])} but its angles "
            f"{tuple(theta[i])} put the end effector at {tuple(fk[i])} (gap {gap[i]:.3g}); "
            f"expected rows (p(theta), theta)"
        )


def check_nonnegative(**values) -> None:
    """Each named value a real array with entries finite and `>= 0` where concrete."""
    for name, value in values.items():
        nonnegative(name, value)


def check_tube_call(Acl, projection=None, directions=None, **scalars) -> None:
    """`Acl: (L, n, n)`, `projection: (p, n)`, `directions: (r, n)`, nonnegative scalars."""
    check_transitions("Acl", Acl)
    n = np.shape(Acl)[-1]
    for name, value in (("projection", projection), ("directions", directions)):
        if value is not None:
            as_array(name, value, shape=(None, n))
            finite(name, value)
    check_nonnegative(**{k: v for k, v in scalars.items() if v is not None})


def check_sampling_call(F, key) -> None:
    """A callable model and a JAX PRNG key (typed `jax.random.key` or raw `PRNGKey`)."""
    if F is not None:
        callable_("F", F)
    if key is None:
        return
    if hasattr(key, "dtype") and jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return
    if np.shape(key) == (2,) and hasattr(key, "dtype") and key.dtype == jnp.uint32:
        return
    raise TypeError(
        f"key: expected a JAX PRNG key (jax.random.key(seed)), got {type(key).__name__} "
        f"{getattr(key, 'dtype', '')} {np.shape(key)}"
    )


def check_arm_setup(reference, eta_1, horizon, delta, dtype, bound_samples, seed, lengths):
    """Arguments of `tasks.arm_setup`; the reference is checked against the links `lengths`."""
    from . import arm

    as_array("reference", reference, shape=(None, arm.NX))
    if np.shape(reference)[0] < 1:
        raise ValueError("reference: expected at least one row, got shape (0, 5)")
    scalar("eta_1", eta_1, 0.0)
    integer("horizon", horizon, 1)
    positive_float("delta", delta)
    integer("bound_samples", bound_samples, 1)
    integer("seed", seed, 0)
    try:
        floating = jnp.issubdtype(jnp.dtype(dtype), jnp.floating)
    except TypeError:
        floating = False
    if not floating:
        raise TypeError(f"dtype: expected a floating dtype (jnp.float32/float64), got {dtype!r}")
    lengths = as_array("lengths", lengths, shape=(3,))
    finite("lengths", lengths)
    if np.any(np.asarray(lengths) <= 0):
        raise ValueError(f"lengths: expected three positive link lengths, got {_short(lengths)}")
    check_reference_reachable(reference, lengths)
