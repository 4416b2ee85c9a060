"""Closed-loop simulation: a controller, a plant and a disturbance sequence in one `lax.scan`.

`simulate` is written for one episode; `vmap` it over disturbance sequences (or plant
parameters) for Monte Carlo. Disturbance samplers draw `(steps, nx)` sequences with
`||w_t||_2 <= eta_1`:

* `uniform_ball`: uniform in the ball;
* `sphere`: uniform on the sphere (always the largest magnitude);
* `constant`: one random direction on the sphere, held for the whole episode (a bias);
* `bang_bang`: each coordinate `+-eta_1/sqrt(nx)`, signs random per sample (a vertex of the
  inscribed cube: worst-case-like for box constraints).

Faults (`Faults`, optional): a per-sample schedule of computation overruns, missing or NaN
measurements and disturbance scaling, threaded to `controller.step` as a
`control.StepFault`; `faults.py` draws random schedules.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from . import _checks as checks
from .control.base import Controller, StepFault, StepInfo
from .plant import Plant
from .progress import sample_callback

DISTURBANCES = ("uniform_ball", "sphere", "constant", "bang_bang", "zero")


class Trajectory(NamedTuple):
    """`xs: (T + 1, nx)` measured states (row 0 the initial one), `us: (T, nu)` applied
    inputs, `ws: (T, nx)` disturbances, `info`: `StepInfo` with a leading `T`."""

    xs: jax.Array
    us: jax.Array
    ws: jax.Array
    info: StepInfo


class Faults(NamedTuple):
    """A fault schedule over `T` samples (leaves with a leading `T`; vmap-able).

    `overrun: (T,) bool`: the plan due at that sample is late (acted on where a plan is due);
    `measurement_missing: (T,) bool`: the measurement is flagged stale/missing;
    `measurement_nan: (T,) bool`: the measurement arrives as NaN, unflagged;
    `disturbance_scale: (T,)`: multiplies the disturbance sample (above 1: larger than the
    assumed `eta_1`)."""

    overrun: jax.Array
    measurement_missing: jax.Array
    measurement_nan: jax.Array
    disturbance_scale: jax.Array


def no_faults(steps: int, dtype=None) -> Faults:
    """The empty schedule over `steps` samples."""
    false = jnp.zeros((steps,), bool)
    return Faults(false, false, false, jnp.ones((steps,), dtype or jnp.zeros(()).dtype))


def check_faults(faults: Faults, steps: int) -> None:
    """`faults` a `Faults` whose leaves have shape `(steps,)`; finite, nonnegative scales."""
    if not isinstance(faults, Faults):
        raise TypeError(f"faults: expected a jaxmpc.simulate.Faults or None, got {faults!r}")
    for name in Faults._fields:
        value = getattr(faults, name)
        if jnp.shape(value) != (steps,):
            raise ValueError(
                f"faults.{name}: expected shape ({steps},) (one entry per disturbance "
                f"sample), got {jnp.shape(value)}"
            )
    checks.nonnegative("faults.disturbance_scale", faults.disturbance_scale)


def sample_disturbance(key, kind: str, eta_1, steps: int, nx: int, dtype=None) -> jax.Array:
    """A `(steps, nx)` disturbance sequence of the given `kind` with `||w_t|| <= eta_1`."""
    if kind not in DISTURBANCES:
        raise ValueError(f"disturbance kind must be one of {DISTURBANCES}, got {kind!r}")
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be a positive int, got {steps!r}")
    checks.integer("nx", nx, 1)
    checks.nonnegative("eta_1", eta_1)
    if dtype is not None and not jnp.issubdtype(dtype, jnp.floating):
        raise TypeError(f"dtype: expected a floating dtype, got {dtype!r}")
    dtype = dtype or jnp.zeros(()).dtype
    k1, k2 = jax.random.split(key)
    if kind == "zero":
        return jnp.zeros((steps, nx), dtype)
    if kind == "bang_bang":
        signs = jax.random.rademacher(k1, (steps, nx), dtype=dtype)
        return signs * (eta_1 / jnp.sqrt(nx))
    directions = jax.random.normal(k1, (steps, nx), dtype)
    directions /= jnp.linalg.norm(directions, axis=1, keepdims=True)
    if kind == "sphere":
        return eta_1 * directions
    if kind == "constant":
        return jnp.broadcast_to(eta_1 * directions[0], (steps, nx))
    radius = eta_1 * jax.random.uniform(k2, (steps, 1), dtype) ** (1.0 / nx)
    return radius * directions


def simulate(
    controller: Controller,
    plant: Plant,
    x0,
    disturbances,
    params,
    plant_params: Any = None,
    faults: Faults | None = None,
    progress=None,
) -> Trajectory:
    """Run `disturbances.shape[0]` samples of the closed loop from `x0`.

    `progress`: `None`, an int `k` (a line `sample t/T` on stderr every `k` samples, through
    `jax.debug.callback`: it works under `jit`) or a callable `(t, T)` called every sample
    (`jaxmpc.progress.sample_callback`; `jaxmpc.compile_progress` reports the compile).

    `faults` (optional, a `Faults` of length `T`) injects faults: disturbances are scaled,
    measurements replaced by NaN, and `StepFault(overrun, measurement_missing)` is passed to
    `controller.step(state, x, params, fault)` (without `faults` the step is called with three
    arguments, as before). `Trajectory.xs` holds the true measured states and `ws` the applied
    (scaled) disturbances.

    Examples:
        Five samples of the smooth MPC on the double integrator of `jaxmpc.setup`'s example
        (its `model` and `problem`), the plant being the model plus the disturbance:

        >>> plant = jaxmpc.Plant(
        ...     init=lambda x0, p: x0, step=lambda x, u, w, p: model(x, u, p) + w,
        ...     measure=lambda x, p: x, params=(), nx=2, nu=1)
        >>> controller = jaxmpc.smooth_mpc(problem.spec, delay=1)
        >>> w = jaxmpc.sample_disturbance(jax.random.key(0), "sphere", 1e-3, 5, 2)
        >>> traj = jaxmpc.simulate(controller, plant, jnp.array([0.5, 0.0]), w, problem.params)
        >>> traj.xs.shape, traj.us.shape
        ((6, 2), (5, 1))
        >>> sorted({jaxmpc.OCPStatus(int(s)).name for s in traj.info.status})
        ['SOLVED']
        >>> bool(jnp.all(jnp.abs(traj.us) <= 1.0)), bool(traj.xs[-1, 0] < 0.5)
        (True, True)
    """
    if not isinstance(controller, Controller):
        raise TypeError(
            f"controller: expected a jaxmpc.Controller, got {type(controller).__name__}"
        )
    if not isinstance(plant, Plant):
        raise TypeError(f"plant: expected a jaxmpc.Plant, got {type(plant).__name__}")
    plant_params = plant.params if plant_params is None else plant_params
    x0 = checks.as_array("x0", x0)
    if x0.shape != (plant.nx,):
        raise ValueError(
            f"x0: expected shape ({plant.nx},) (plant.nx, the plant's state size), got {x0.shape}"
        )
    checks.finite("x0", x0)
    disturbances = checks.as_array("disturbances", disturbances)
    if disturbances.ndim != 2 or disturbances.shape[1] != plant.nx:
        raise ValueError(
            f"disturbances: expected shape (T, {plant.nx}) (plant.nx = {plant.nx}), got "
            f"{disturbances.shape}"
        )
    checks.finite("disturbances", disturbances)
    x0, disturbances = jnp.asarray(x0), jnp.asarray(disturbances)
    if faults is not None:
        check_faults(faults, disturbances.shape[0])

    tick = sample_callback(progress, disturbances.shape[0])

    def body(carry, inputs):
        plant_state, ctrl_state = carry
        w, fault, t = inputs
        if tick is not None:
            tick(t)
        x = plant.measure(plant_state, plant_params)
        if fault is None:
            u, ctrl_state, info = controller.step(ctrl_state, x, params)
        else:
            w = w * fault.disturbance_scale.astype(w.dtype)
            seen = jnp.where(fault.measurement_nan, jnp.full_like(x, jnp.nan), x)
            step_fault = StepFault(fault.overrun, fault.measurement_missing)
            u, ctrl_state, info = controller.step(ctrl_state, seen, params, step_fault)
        plant_state = plant.step(plant_state, u, w, plant_params)
        return (plant_state, ctrl_state), (plant.measure(plant_state, plant_params), u, w, info)

    init = (plant.init(x0, plant_params), controller.init(x0, params))
    samples = jnp.arange(disturbances.shape[0])
    _, (xs, us, ws, info) = jax.lax.scan(body, init, (disturbances, faults, samples))
    return Trajectory(jnp.concatenate([x0[None], xs]), us, ws, info)
