"""The MPC problem's types: `MPCSpec` (static: functions, sizes, iteration counts) and
`MPCParams` (arrays that may be traced: weights, bounds, references, model parameters,
disturbance bounds), the references they define along the horizon, and their checks.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _checks as checks
from .dynamics import DiscreteModel
from .solvers.lqr import RiccatiSolution

SQP_HESSIANS = ("exact", "gauss_newton")
"""The QP Hessians of OCP 1's SQP (`MPCSpec.sqp_hessian`, `jaxmpc.sqp`)."""


class MPCSpec(NamedTuple):
    """Static description (functions, sizes, iteration counts).

    `lqr(x, model_params, Q, R) -> RiccatiSolution` is the infinite-horizon LQR of the nominal
    model linearized at the state `x: (nx,)` (`P: (nx, nx)`, `K: (nu, nx)`). It serves twice
    per tick, at two states: its `P` at the last reference state of the horizon is the OCP's
    terminal weight (`terminal_weight`), and its `K` at a plan's first state is the smooth
    MPC's ancillary feedback gain (`u = v + K (x - x*)`).

    `nonlinear_rows` (default all) are the rows the tube bounds. `linear_rows` (default `None`:
    no claim) declares state rows `I` whose nominal dynamics are exactly affine in `(x_I, u)`,
    depend on no other state row, and equal the plant's up to the additive disturbance (the
    arm's angles: `th+ = th + delta u`). Where they cover `state_rows` and `nonlinear_rows`, the
    smooth MPC checks the structure at run time and then uses the proven tube of these rows
    (`control.tightening`).

    `linear_rows_checked` (default false): the declaration was probed (`bounds.probe_linear_rows`
    on the model and, where given, the plant model; `setup` does this) and `eta_w` bounds the
    disturbance on those rows without a calibrated term. Only then does a step report
    `StepInfo.tube_proven`: "proven given linear_rows, eta_w". A spec built by hand, or one
    whose plant was not probed (the MJX runs), says "estimated" with the same tube.

    `soft_state_weight` (default `None`: hard): the state rows of every OCP become soft, an
    exact L1 penalty `soft_state_weight * sum(violations)` (plus `ocp.SOFT_QUADRATIC` times it
    over 2 on their squares) added to the cost (`ocp.soften`): the OCP is then never
    infeasible in its state rows, and equals the hard one wherever that is feasible and the
    weight exceeds its state-row multipliers. The soft baselines of the demo use
    `SOFT_STATE_WEIGHT` (`experiments.paper`).

    OCP 1's SQP (`jaxmpc.sqp`): `sqp_hessian` "exact" (default: the Hessian of the Lagrangian,
    convexified on the inputs at a bound; Newton steps) or "gauss_newton" (the condensed
    Hessian); `sqp_line_search` the most halvings of its merit line search (0: full steps);
    at most `sqp_iterations` QPs, converged when the full step `max |du| <= sqp_tol`."""

    model: DiscreteModel
    horizon: int
    delta: float
    nx: int
    nu: int
    state_rows: tuple[int, ...]
    lqr: Callable[..., RiccatiSolution]
    nonlinear_rows: tuple[int, ...] | None = None
    linear_rows: tuple[int, ...] | None = None
    qp_iterations: int = 50
    qp_tol: float = 1e-9
    qp_method: str = "auto"
    sqp_iterations: int = 30
    sqp_tol: float = 1e-7
    sqp_hessian: str = "exact"
    sqp_line_search: int = 10
    linear_rows_checked: bool = False
    soft_state_weight: float | None = None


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
    u_ref: jax.Array | None = None
    u_safe: jax.Array | None = None


def reference_window(params: MPCParams, t, length: int) -> jax.Array:
    """Rows `t .. t + length - 1` of the reference, clamped at its last row: `(length, nx)`."""
    index = jnp.minimum(t + jnp.arange(length), params.reference.shape[0] - 1)
    return params.reference[index]


def input_reference(spec: MPCSpec, params: MPCParams, t, length: int) -> jax.Array:
    """Rows `t .. t + length - 1` of `params.u_ref` (held at its last row): `(length, nu)`;
    zeros where `params.u_ref` is `None`."""
    if params.u_ref is None:
        return jnp.zeros((length, spec.nu), params.Q.dtype)
    index = jnp.minimum(t + jnp.arange(length), params.u_ref.shape[0] - 1)
    return params.u_ref[index]


def safe_inputs(spec: MPCSpec, params: MPCParams, length: int, dtype) -> jax.Array:
    """`params.u_safe` repeated `(length, nu)` (zeros where it is `None`): the input before
    the first plan and once a plan runs out."""
    if params.u_safe is None:
        return jnp.zeros((length, spec.nu), dtype)
    return jnp.broadcast_to(params.u_safe.astype(dtype), (length, spec.nu))


# Argument checks ----------------------------------------------------------------------


def check_spec(spec) -> None:
    """An `spec.MPCSpec` with consistent static fields."""
    if not isinstance(spec, MPCSpec):
        raise TypeError(f"spec: expected a jaxmpc.MPCSpec, got {type(spec).__name__}")
    checks.callable_("spec.model", spec.model)
    checks.callable_("spec.lqr", spec.lqr)
    checks.integer("spec.horizon", spec.horizon, 1)
    checks.integer("spec.nx", spec.nx, 1)
    checks.integer("spec.nu", spec.nu, 1)
    checks.positive_float("spec.delta", spec.delta)
    checks.integer("spec.qp_iterations", spec.qp_iterations, 1)
    checks.integer("spec.sqp_iterations", spec.sqp_iterations, 1)
    checks.positive_float("spec.qp_tol", spec.qp_tol)
    checks.positive_float("spec.sqp_tol", spec.sqp_tol)
    if spec.sqp_hessian not in SQP_HESSIANS:
        raise ValueError(
            f"spec.sqp_hessian: expected one of {SQP_HESSIANS}, got {spec.sqp_hessian!r}"
        )
    checks.integer("spec.sqp_line_search", spec.sqp_line_search, 0)
    if spec.soft_state_weight is not None:
        checks.positive_float("spec.soft_state_weight", spec.soft_state_weight)
    if not isinstance(spec.linear_rows_checked, bool):
        raise TypeError(
            f"spec.linear_rows_checked: expected a bool, got {spec.linear_rows_checked!r}"
        )
    for field in ("state_rows", "nonlinear_rows", "linear_rows"):
        rows = getattr(spec, field)
        if rows is None and field != "state_rows":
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
    """An `spec.MPCParams` whose arrays fit `spec`: shapes always, values where concrete."""
    if not isinstance(params, MPCParams):
        raise TypeError(f"params: expected a jaxmpc.MPCParams, got {type(params).__name__}")
    nx, nu = spec.nx, spec.nu
    check_model_output(spec, params)
    checks.as_array("params.Q", params.Q, shape=(nx, nx))
    checks.as_array("params.R", params.R, shape=(nu, nu))
    for name, n in (("x_lower", nx), ("x_upper", nx), ("u_lower", nu), ("u_upper", nu)):
        checks.as_array(f"params.{name}", getattr(params, name), shape=(n,))
    checks.as_array("params.reference", params.reference, shape=(None, nx))
    if np.shape(params.reference)[0] < 1:
        raise ValueError("params.reference: expected at least one row, got shape (0, nx)")
    checks.as_array("params.curvature", params.curvature, shape=(3,))
    if params.u_ref is not None:
        checks.as_array("params.u_ref", params.u_ref, shape=(None, nu))
        checks.finite("params.u_ref", params.u_ref)
    checks.ordered(
        "params.x_lower", params.x_lower, "params.x_upper", params.x_upper, what="state bounds"
    )
    checks.ordered(
        "params.u_lower",
        params.u_lower,
        "params.u_upper",
        params.u_upper,
        allow_inf=False,
        what="input bounds",
    )
    if params.u_safe is not None:  # after the bounds: crossed bounds are named as such
        checks.as_array("params.u_safe", params.u_safe, shape=(nu,))
        checks.inside(
            "params.u_safe",
            params.u_safe,
            params.u_lower,
            params.u_upper,
            bound_names=("params.u_lower", "params.u_upper"),
            what="an input",
        )
    checks.semidefinite("params.Q", params.Q)
    checks.semidefinite("params.R", params.R, definite=True)
    checks.finite("params.reference", params.reference)
    checks.scalar("params.eta_w", params.eta_w, 0.0)
    checks.scalar("params.eta_H", params.eta_H, 0.0)
    checks.nonnegative("params.curvature", params.curvature)
    if checks.is_concrete(params.model):
        for i, leaf in enumerate(jax.tree.leaves(params.model)):
            if hasattr(leaf, "dtype") and jnp.issubdtype(leaf.dtype, jnp.inexact):
                checks.finite(f"params.model (leaf {i})", leaf)


def check_model_output(spec, params) -> None:
    """`spec.model(x: (nx,), u: (nu,), params.model)` evaluates (abstractly) to `(nx,)`: a
    wrong `spec.nx` or model is named here, not as a `scan` carry error later."""
    dtype = jnp.result_type(jnp.asarray(params.Q).dtype, jnp.float32)
    x = jax.ShapeDtypeStruct((spec.nx,), dtype)
    u = jax.ShapeDtypeStruct((spec.nu,), dtype)
    try:
        out = jax.eval_shape(spec.model, x, u, params.model)
    except Exception as err:  # the user's model on inputs of the declared sizes
        raise ValueError(
            f"spec.model(x, u, params.model) failed for x: ({spec.nx},), u: ({spec.nu},) "
            f"(spec.nx, spec.nu): {type(err).__name__}: {err}"
        ) from err
    if getattr(out, "shape", None) != (spec.nx,):
        raise ValueError(
            f"spec.model(x, u, params.model) returned shape {getattr(out, 'shape', None)} for "
            f"x: ({spec.nx},), u: ({spec.nu},); expected ({spec.nx},) (spec.nx = {spec.nx})"
        )


def check_state(name: str, x, nx: int, dtype=None) -> Any:
    """A floating `(nx,)` state (of `dtype` where given: no silent promotion in a loop
    carry); finite where concrete."""
    x = checks.as_array(name, x, shape=(nx,))
    if not jnp.issubdtype(x.dtype, jnp.floating):
        raise TypeError(f"{name}: expected a floating state, got dtype {x.dtype}")
    if dtype is not None and x.dtype != dtype:
        raise TypeError(
            f"{name}: expected dtype {dtype} (the dtype of params.Q), got {x.dtype}; cast it"
        )
    checks.finite(name, x)
    return x


def check_initial_state(spec, params, x0) -> None:
    """`x0: (nx,)` finite and inside the state bounds on `spec.state_rows`."""
    check_state("x0", x0, spec.nx, jnp.asarray(params.Q).dtype)
    checks.inside("x0", x0, params.x_lower, params.x_upper, spec.state_rows)
