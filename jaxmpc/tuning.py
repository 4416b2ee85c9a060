"""Tuning controller parameters by gradient descent on a closed-loop objective.

The objective is the mean of `loss(trajectory, params)` over a batch of disturbance sequences
(`vmap` of `simulate.simulate`), a function of explicitly parametrized controller parameters
`theta` (e.g. `TunableWeights`: log-diagonal weights and a log-scale of `eta_w`) mapped into
`spec.MPCParams`. Its gradient goes through the `lax.scan` of the closed loop, the controller's
`lax.cond`, the condensed QP (implicit differentiation of the KKT, `qp.solve_qp`) and the DARE
of the terminal weight (implicit, `lqr.solve_dare`).

Two modes (`gradient_mode`):

* `"reverse"` (default): `jax.grad` through the episode, every controller: the SQP of OCP 1
  (the smooth MPC's first plan, every solve of the ideal and time-triggered MPC) carries the
  implicit derivative of its converged plan (`jaxmpc.sqp`), the linear OCP the QP's.
* `"forward"`: `jax.jacfwd` of the whole objective, one tangent per parameter.

`tune` runs an optax optimizer on `theta` and returns the history of the loss.
"""

import sys
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from . import codegen
from .control import Controller
from .plant import Plant
from .simulate import Trajectory, sample_disturbance, simulate
from .spec import MPCParams

__all__ = [
    "TunableWeights",
    "TuningResult",
    "TuningTask",
    "closed_loop_objective",
    "make_tuning_task",
    "tracking_loss",
    "tune",
]

MODES = ("reverse", "forward")


class TunableWeights(NamedTuple):
    """Tuned parameters: `log_q: (nx,)`, `log_r: (nu,)` (log of diagonal `Q`, `R`) and
    `log_eta_scale: ()` (`eta_w <- exp(log_eta_scale) eta_w`, the tube's disturbance bound and
    hence its tightening margin). Leave a field out of the gradient with `tune(freeze=...)`."""

    log_q: jax.Array
    log_r: jax.Array
    log_eta_scale: jax.Array

    @classmethod
    def from_params(cls, params: MPCParams) -> "TunableWeights":
        """The diagonal of `params.Q`, `params.R` on a log scale, `eta_w` unscaled."""
        dtype = params.Q.dtype
        return cls(
            jnp.log(jnp.diag(params.Q)),
            jnp.log(jnp.diag(params.R)),
            jnp.zeros((), dtype),
        )

    def apply(self, params: MPCParams) -> MPCParams:
        """`params` with `Q = diag(exp(log_q))`, `R = diag(exp(log_r))`, `eta_w` scaled."""
        dtype = params.Q.dtype
        return params._replace(
            Q=jnp.diag(jnp.exp(self.log_q)).astype(dtype),
            R=jnp.diag(jnp.exp(self.log_r)).astype(dtype),
            eta_w=(params.eta_w * jnp.exp(self.log_eta_scale)).astype(dtype),
        )


class TuningTask(NamedTuple):
    """What an episode is: `plant`, `x0: (nx,)`, the untuned `params: MPCParams`,
    `disturbances: (S, T, nx)` (one sequence per sample) and the plant's parameters."""

    plant: Plant
    x0: jax.Array
    params: MPCParams
    disturbances: jax.Array
    plant_params: Any = None


class TuningResult(NamedTuple):
    """`theta`: the tuned parameters (the iterate with the lowest loss seen); `params`: them
    applied; `history: (steps + 1,)` the loss at each iterate (last: after the last update);
    `grad_norms: (steps,)`; `best_step`."""

    theta: Any
    params: MPCParams
    history: jax.Array
    grad_norms: jax.Array
    best_step: int


def make_tuning_task(
    plant: Plant, x0, params: MPCParams, seeds, steps: int, eta_1, kind: str = "uniform_ball"
) -> TuningTask:
    """A `TuningTask` with one disturbance sequence `(steps, nx)` per seed in `seeds`."""
    dtype = params.Q.dtype
    ws = jnp.stack(
        [
            sample_disturbance(jax.random.key(int(s)), kind, eta_1, steps, plant.nx, dtype)
            for s in seeds
        ]
    )
    return TuningTask(plant, jnp.asarray(x0, dtype), params, ws)


def tracking_loss(traj: Trajectory, params: MPCParams) -> jax.Array:
    """Mean squared end-effector distance to the reference, over samples `1..T`."""
    T = traj.us.shape[0]
    index = jnp.minimum(jnp.arange(1, T + 1), params.reference.shape[0] - 1)
    error = traj.xs[1:, :2] - params.reference[index, :2]
    return jnp.mean(jnp.sum(error**2, axis=-1))


def closed_loop_objective(
    controller: Controller,
    task: TuningTask,
    loss: Callable[[Trajectory, MPCParams], jax.Array],
    to_params: Callable[[Any], MPCParams] | None = None,
    gradient_mode: str = "reverse",
):
    """`theta -> mean_s loss(simulate(controller, ..., disturbances[s], to_params(theta)))`.

    `to_params` defaults to `theta.apply(task.params)`. With `gradient_mode="reverse"` the
    function is meant for `jax.grad`, with `"forward"` for `jax.jacfwd`/`jax.jvp` (module
    docstring).
    """
    if gradient_mode not in MODES:
        raise ValueError(f"gradient_mode must be one of {MODES}, got {gradient_mode!r}")
    to_params = (lambda theta: theta.apply(task.params)) if to_params is None else to_params

    def init(theta):
        return controller.init(task.x0, to_params(theta))

    def objective(theta):
        params = to_params(theta)
        state0 = init(theta)
        started = controller._replace(init=lambda x0, p: state0)

        def episode(w):
            traj = simulate(started, task.plant, task.x0, w, params, task.plant_params)
            return loss(traj, params)

        return jnp.mean(jax.vmap(episode)(task.disturbances))

    return objective


def tune(
    controller: Controller,
    task: TuningTask,
    loss: Callable[[Trajectory, MPCParams], jax.Array] = tracking_loss,
    theta=None,
    optimizer: optax.GradientTransformation | None = None,
    steps: int = 30,
    to_params: Callable[[Any], MPCParams] | None = None,
    gradient_mode: str = "reverse",
    freeze: tuple[str, ...] = ("log_eta_scale",),
    progress: bool = True,
) -> TuningResult:
    """Minimize the closed-loop objective over `theta` with `optimizer` (default
    `optax.adam(0.1)`) for `steps` updates.

    `theta` defaults to `TunableWeights.from_params(task.params)`; `freeze` names fields of a
    NamedTuple `theta` whose gradient is zeroed (default: the tube scale, since lowering the
    tightening always helps a tracking loss, at the cost of robustness). `progress` prints a
    bar to stderr. Non-finite gradients skip the update. Returns a `TuningResult`.
    """
    if not isinstance(steps, int) or steps < 0:
        raise ValueError(f"steps must be an int >= 0, got {steps!r}")
    theta = TunableWeights.from_params(task.params) if theta is None else theta
    optimizer = optax.adam(0.1) if optimizer is None else optimizer
    objective = closed_loop_objective(controller, task, loss, to_params, gradient_mode)
    if gradient_mode == "reverse":
        value_and_grad = codegen.jit(jax.value_and_grad(objective))
    else:

        def value_and_grad(theta):
            flat, unravel = ravel_pytree(theta)
            f = lambda v: objective(unravel(v))  # noqa: E731
            return f(flat), unravel(jax.jacfwd(f)(flat))

        value_and_grad = codegen.jit(value_and_grad)
    fields = getattr(theta, "_fields", ())
    for name in freeze:
        if fields and name not in fields:
            raise ValueError(f"freeze: {name!r} is not a field of theta ({fields})")

    def masked(grad):
        if not fields:
            return grad
        return grad._replace(**{n: jnp.zeros_like(getattr(grad, n)) for n in freeze})

    @jax.jit
    def update(theta, opt_state, grad):
        updates, opt_state = optimizer.update(grad, opt_state, theta)
        return optax.apply_updates(theta, updates), opt_state

    opt_state = optimizer.init(theta)
    history, norms = [], []
    best = (float("inf"), theta, 0)
    start = time.perf_counter()
    for step in range(steps + 1):
        value, grad = value_and_grad(theta)
        value = float(value)
        history.append(value)
        if value < best[0]:
            best = (value, theta, step)
        if progress:
            _progress(step, steps, value, best[0], time.perf_counter() - start)
        if step == steps:
            break
        grad = masked(grad)
        norm = float(optax.tree.norm(grad))
        norms.append(norm)
        if jnp.isfinite(norm):
            theta, opt_state = update(theta, opt_state, grad)
    if progress:
        sys.stderr.write("\n")
    _, best_theta, best_step = best
    params = (to_params or (lambda t: t.apply(task.params)))(best_theta)
    return TuningResult(best_theta, params, jnp.asarray(history), jnp.asarray(norms), best_step)


def _progress(step, steps, value, best, elapsed, width=30):
    done = int(width * step / max(steps, 1))
    bar = "#" * done + "-" * (width - done)
    sys.stderr.write(
        f"\rtune [{bar}] {step}/{steps} loss {value:.4e} best {best:.4e} {elapsed:6.1f}s"
    )
    sys.stderr.flush()
