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


def ordered(
    lower_name: str, lower, upper_name: str, upper, allow_inf: bool = True, what: str = "bounds"
) -> None:
    """`lower <= upper` elementwise where concrete; NaN is rejected. `what` names the pair in
    the message (e.g. `"input bounds"`)."""
    finite(lower_name, lower, allow_inf=allow_inf)
    finite(upper_name, upper, allow_inf=allow_inf)
    if not is_concrete(lower, upper):
        return
    lo, hi = np.broadcast_arrays(np.asarray(lower), np.asarray(upper))
    bad = lo > hi
    if np.any(bad):
        i = tuple(int(j) for j in np.argwhere(bad)[0])
        at = ", ".join(str(j) for j in i)
        raise ValueError(
            f"{lower_name} <= {upper_name} expected elementwise: crossed {what} at index {i} "
            f"({lower_name}[{at}] = {float(lo[i])!r} > {upper_name}[{at}] = {float(hi[i])!r}, "
            f"{int(np.sum(bad))} of {bad.size} entries crossed)"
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


def inside(
    name: str, x, lower, upper, rows=None, bound_names=("x_lower", "x_upper"), what="a state"
) -> None:
    """A concrete `x` inside `[lower, upper]` on `rows` (default all), with a tolerance of
    `1e-9 (1 + |bound|)`; the message names `x`, the coordinate and the bound, and calls `x`
    `what` (`"a state"`, `"an input"`)."""
    if not is_concrete(x, lower, upper):
        return
    x, lo, hi = (np.asarray(v, dtype=np.float64) for v in (x, lower, upper))
    rows = range(x.shape[-1]) if rows is None else rows
    for i in rows:
        if x[i] < lo[i] - 1e-9 * (1 + abs(lo[i])):
            raise ValueError(
                f"{name}[{i}] = {float(x[i])!r} is below its bound {bound_names[0]}[{i}] = "
                f"{float(lo[i])!r}: expected {what} inside the constraints"
            )
        if x[i] > hi[i] + 1e-9 * (1 + abs(hi[i])):
            raise ValueError(
                f"{name}[{i}] = {float(x[i])!r} is above its bound {bound_names[1]}[{i}] = "
                f"{float(hi[i])!r}: expected {what} inside the constraints"
            )


def check_nonnegative(**values) -> None:
    """Each named value a real array with entries finite and `>= 0` where concrete."""
    for name, value in values.items():
        nonnegative(name, value)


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
