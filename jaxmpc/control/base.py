"""What the three controllers share: the interface, the per-sample record and its guards.

    state = controller.init(x0, params)
    u, state, info = controller.step(state, x, params, fault=None)     # once per sample delta

Every `step` opens with `begin` (read the fault flags, take the measurement or, when it is
missing or not finite, the one-step nominal prediction; compare it with that prediction) and
closes with `finish` (guard the input, `safe_input`: a non-finite input becomes `u_safe`,
then it is clipped to its bounds, or `u_safe` where the bounds are invalid; predict the next
measurement; build the `StepInfo`). `StepInfo` is built there only.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import _checks as checks
from ..ocp import shift_solution
from ..solvers.qp import QPSolution
from ..spec import MPCParams, MPCSpec, check_initial_state, check_params


class StepInfo(NamedTuple):
    """Per-sample record. `solved`: a solve started at this sample; `status`: the last solve's
    `mpc.OCPStatus`; `fallback`: the last solve's plan was replaced by the fallback, or the
    plan due at the last switch was late (`overrun`) and the previous one was shifted instead;
    `nominal: (nx,)`: the nominal state the input refers to; `tube_radius: ()`: the tube's
    radius at this sample, a bound on the Euclidean norm of the deviation from `nominal` of
    the rows the tube covers (`spec.nonlinear_rows`, default all; the arm's angles), 0
    without a tube; `saturated`: the input was clipped;
    `nonfinite`: the computed input was not finite (zero applied); `iterations`: SQP
    iterations of this sample's solve (1 for the smooth MPC's OCP 2, 0 if no solve);
    `qp_iterations`: iterations of the last QP of this sample's solve (`QPSolution.iterations`:
    on a CPU with the native kernels the sides the active-set kernel added plus any interior
    point iterations, elsewhere the JAX method's; 0 if no solve).

    Fault flags: `overrun`: the plan due at this sample was not ready (previous plan kept,
    shifted); `measurement_missing`: the measurement was flagged missing or was not finite, and
    the nominal one-step prediction was used instead; `tube_violated`: the measured deviation of
    the nonlinear coordinates from `nominal` exceeds `tube_radius` (only with a tube);
    `disturbance_exceeded`: the one-step prediction error `innovation = ||x - F(x_prev,
    u_prev)||` exceeds `params.eta_w` (the assumed disturbance-plus-mismatch bound is
    violated; needs the previous measurement); `fallbacks`: fallbacks so far (failed solves
    plus overruns); `tube_proven`: the basis of `tube_radius` and of the plan's tightening:
    true for the proven tube of exactly linear rows ("proven given linear_rows, eta_w":
    `MPCSpec.linear_rows` probed, `linear_rows_checked`, and its structure checked at the
    solve) where the proof's other assumptions held at this sample (not a fallback or late
    plan, no saturation, valid bounds, not `tube_violated`, not `disturbance_exceeded`);
    false for a tube built on estimated bounds, a downgraded sample, or no tube (reports say
    "proven given linear_rows, eta_w" or "estimated");
    `bounds_invalid`: the input bounds were inconsistent (`u_lower > u_upper` somewhere) or
    not finite (only possible under `jit`), so `u_safe` was applied unclipped
    (`control.base.safe_input`)."""

    solved: jax.Array
    status: jax.Array
    fallback: jax.Array
    nominal: jax.Array
    tube_radius: jax.Array
    saturated: jax.Array
    nonfinite: jax.Array
    iterations: jax.Array
    qp_iterations: jax.Array
    overrun: jax.Array
    measurement_missing: jax.Array
    tube_violated: jax.Array
    disturbance_exceeded: jax.Array
    innovation: jax.Array
    fallbacks: jax.Array
    tube_proven: jax.Array
    bounds_invalid: jax.Array


class StepFault(NamedTuple):
    """Faults seen by one `step` (bool scalars; `None` for `step`'s `fault` means none).

    `overrun`: the computation started one period ago has not finished, so the plan due now
    is not available (only acted on at a sample where a plan is due); `measurement_missing`:
    `x` is stale or missing (its value is ignored)."""

    overrun: Any = False
    measurement_missing: Any = False


class Controller(NamedTuple):
    """`init(x0, params) -> state`, `step(state, x, params, fault=None) -> (u, state,
    StepInfo)`; `delay`: samples between a measurement and the use of its plan; `spec`: the
    `MPCSpec` it was built for."""

    name: str
    delay: int
    init: Any
    step: Any
    spec: Any = None


class Monitor(NamedTuple):
    """What every controller carries to check its measurements: `predicted: (nx,)` the
    one-step nominal prediction `F(x_used, u)` of the next measurement; `valid`: it was made
    from a real measurement; `fallbacks`: fallbacks so far."""

    predicted: jax.Array
    valid: jax.Array
    fallbacks: jax.Array


class Measurement(NamedTuple):
    """What `begin` returns: `x: (nx,)` the state used (the measurement, or the prediction
    when it is missing); the fault flags `overrun`, `missing`, `exceeded`; `innovation`."""

    x: jax.Array
    overrun: jax.Array
    missing: jax.Array
    innovation: jax.Array
    exceeded: jax.Array


class Solve(NamedTuple):
    """What a step reports of its solve: `solved` (a solve started at this sample), `status`,
    `fallback`, `iterations` (SQP), `qp_iterations`, `new_fallbacks` (int32 count added)."""

    solved: jax.Array
    status: jax.Array
    fallback: jax.Array
    iterations: jax.Array
    qp_iterations: jax.Array
    new_fallbacks: jax.Array


def safe_input(u, params: MPCParams):
    """`(u, saturated, nonfinite, bounds_invalid)` for a computed input `u: (nu,)`.

    With consistent bounds (`params.u_lower <= params.u_upper`, both finite) the result is
    always inside them: a non-finite `u` becomes `params.u_safe` (zero where it is `None` or
    not finite), then it is clipped. With inconsistent or non-finite bounds (possible only
    under `jit`, where they are not checked) no input is inside them, so `u_safe` is applied
    unclipped and `bounds_invalid` is set."""
    finite = jnp.all(jnp.isfinite(u))
    safe = jnp.zeros_like(u) if params.u_safe is None else params.u_safe.astype(u.dtype)
    safe = jnp.where(jnp.isfinite(safe), safe, 0.0)
    lower, upper = (jnp.asarray(b).astype(u.dtype) for b in (params.u_lower, params.u_upper))
    valid = jnp.all(jnp.isfinite(lower) & jnp.isfinite(upper) & (lower <= upper))
    u = jnp.where(finite, u, safe)
    clipped = jnp.clip(u, lower, upper)
    saturated = valid & jnp.any(jnp.abs(clipped - u) > 1e-9 * (1.0 + jnp.abs(u)))
    return jnp.where(valid, clipped, safe), saturated, ~finite, ~valid


def stop_shift(us, steps, u_safe=None):
    """`us: (N, nu)` advanced by `steps` samples, padded with `u_safe: (nu,)` (default zero
    velocity: a stop) once the plan runs out: the fallback input sequence."""
    N = us.shape[0]
    index = jnp.arange(N) + steps
    pad = 0.0 if u_safe is None else u_safe.astype(us.dtype)[None]
    return jnp.where((index < N)[:, None], us[jnp.minimum(index, N - 1)], pad).astype(us.dtype)


def warm_start(qp: QPSolution, guess_us, steps, horizon: int) -> QPSolution:
    """The warm start of the next QP: `qp` (the last solution of the plan being applied)
    advanced by `steps` stages (`ocp.shift_solution`: multipliers, hence the active set, shift
    with it), its primal part the next linearization guess's inputs `guess_us: (N, nu)`."""
    shifted = shift_solution(qp, steps, horizon)
    return shifted._replace(z=guess_us.reshape(-1).astype(shifted.z.dtype))


def select(flag, a, b):
    """`a` where the bool scalar `flag` holds, else `b`, leaf by leaf (same tree, `b`'s
    dtypes: no dtype or weak-type drift in a loop carry)."""
    return jax.tree.map(lambda u, v: jnp.where(flag, u, v).astype(v.dtype), a, b)


def read_fault(fault):
    """`(overrun, measurement_missing)` bool scalars from a `StepFault` or `None`."""
    if fault is None:
        return jnp.bool_(False), jnp.bool_(False)
    if not isinstance(fault, StepFault):
        raise TypeError(f"fault: expected a jaxmpc.control.StepFault or None, got {fault!r}")
    for name in ("overrun", "measurement_missing"):
        if jnp.shape(getattr(fault, name)) != ():
            raise ValueError(
                f"fault.{name}: expected a bool scalar, got shape {jnp.shape(getattr(fault, name))}"
            )
    return jnp.asarray(fault.overrun, bool), jnp.asarray(fault.measurement_missing, bool)


def check_setup(spec: MPCSpec, params: MPCParams, x0):
    """`init`'s arguments: `params` fit `spec`, `x0: (nx,)` finite and inside the bounds."""
    check_params(spec, params)
    check_initial_state(spec, params, x0)
    return jnp.asarray(x0)


def monitor_init(x0, fallbacks=None) -> Monitor:
    count = jnp.int32(0) if fallbacks is None else jnp.asarray(fallbacks).astype(jnp.int32)
    return Monitor(x0, jnp.bool_(True), count)


def begin(spec: MPCSpec, params: MPCParams, monitor: Monitor, x, fault) -> Measurement:
    """The shared preamble of a step: fault flags, the state used (the prediction when the
    measurement is missing or not finite), the prediction error and whether it exceeds
    `eta_w`."""
    overrun, missing_flag = read_fault(fault)
    checks.as_array("x", x, shape=(spec.nx,))
    missing = missing_flag | ~jnp.all(jnp.isfinite(x))
    x_used = jnp.where(missing, monitor.predicted, x)
    innovation = jnp.where(missing, 0.0, jnp.linalg.norm(x_used - monitor.predicted))
    eps = jnp.finfo(x_used.dtype).eps
    threshold = params.eta_w * (1.0 + 1e-6) + 100.0 * eps * (1.0 + jnp.max(jnp.abs(x_used)))
    exceeded = ~missing & monitor.valid & (innovation > threshold)
    return Measurement(x_used, overrun, missing, innovation.astype(x_used.dtype), exceeded)


def finish(
    spec: MPCSpec,
    params: MPCParams,
    monitor: Monitor,
    seen: Measurement,
    u,
    solve: Solve,
    nominal,
    radius=None,
    has_tube: bool = False,
    proven=False,
):
    """The shared close of a step: the guarded input, the next `Monitor` and the one
    `StepInfo` of this sample. `u: (nu,)` the computed input, `nominal: (nx,)` the state it
    refers to, `radius` the tube radius there (`None`: no tube), `proven` its basis (bool
    scalar, `StepInfo.tube_proven`). Returns
    `(u, monitor, info)`."""
    x = seen.x
    u, saturated, nonfinite, bounds_invalid = safe_input(u, params)
    predicted = spec.model(x, u, params.model)
    predicted = jnp.where(jnp.all(jnp.isfinite(predicted)), predicted, x).astype(x.dtype)
    count = monitor.fallbacks + solve.new_fallbacks.astype(jnp.int32)
    monitor = Monitor(predicted, ~seen.missing, count)
    radius = jnp.zeros((), x.dtype) if radius is None else radius
    violated = _tube_violated(spec, x, nominal, radius, seen.missing, has_tube)
    # "Proven" only where the proof's assumptions held at this sample: the plan's tube was
    # proven (not a fallback), the input was applied unclipped and the bounds were valid, the
    # state stayed in the tube and the prediction error within eta_w.
    held = ~saturated & ~bounds_invalid & ~violated & ~seen.exceeded
    info = StepInfo(
        solved=jnp.asarray(solve.solved, bool),
        status=jnp.asarray(solve.status).astype(jnp.int32),
        fallback=jnp.asarray(solve.fallback, bool),
        nominal=nominal,
        tube_radius=radius,
        saturated=saturated,
        nonfinite=nonfinite,
        iterations=jnp.asarray(solve.iterations).astype(jnp.int32),
        qp_iterations=jnp.asarray(solve.qp_iterations).astype(jnp.int32),
        overrun=seen.overrun & jnp.asarray(solve.solved, bool),
        measurement_missing=seen.missing,
        tube_violated=violated,
        disturbance_exceeded=seen.exceeded,
        innovation=seen.innovation,
        fallbacks=count,
        tube_proven=jnp.asarray(proven, bool) & has_tube & held,
        bounds_invalid=bounds_invalid,
    )
    return u, monitor, info


def _tube_violated(spec: MPCSpec, x, nominal, radius, missing, has_tube: bool):
    if not has_tube:
        return jnp.bool_(False)
    rows = spec.nonlinear_rows if spec.nonlinear_rows is not None else tuple(range(spec.nx))
    deviation = jnp.linalg.norm((x - nominal)[np.asarray(rows, np.int64)])
    return ~missing & (deviation > radius * (1.0 + 1e-9) + 1e-12)
