"""Monte Carlo closed loops: many seeded disturbance sequences through one vmapped loop.

The smooth MPC solves at every `m`-th sample; the sample counter stays unbatched under `vmap`,
so its `lax.cond` stays a branch (no wasted solves) across the batch.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np

from ..arm import model as arm
from ..arm.tasks import arm_setup, make_task
from ..control import smooth_mpc
from ..distributed import sample_mesh, shard_batched
from ..plants.analytic import analytic_arm_plant
from ..simulate import sample_disturbance, simulate
from ..solvers.qp import METHODS
from .metrics import constraint_violation


def batched_closed_loop(controller, plant, devices=None):
    """`(x0, ws: (B, T, nx), params) -> Trajectory` with a leading batch axis, jitted.

    `devices` (a count, a device list or a `Mesh`) splits the batch over several devices
    (`distributed.shard_batched`); `None` runs on the default device.
    """
    batched = jax.vmap(
        lambda x0, w, params: simulate(controller, plant, x0, w, params), (None, 0, None)
    )
    if devices is None:
        return jax.jit(batched)
    return shard_batched(batched, sample_mesh(devices), (False, True, False))


def disturbance_batch(key, kind, eta_1, samples, steps, nx=arm.NX, dtype=None):
    """`(samples, steps, nx)` sequences, one key each."""
    keys = jax.random.split(key, samples)
    return jax.vmap(lambda k: sample_disturbance(k, kind, eta_1, steps, nx, dtype))(keys)


def constraint_monte_carlo(
    task_name: str,
    tube: str,
    samples: int = 1000,
    steps: int = 300,
    eta_1: float = 0.001,
    disturbance: str = "sphere",
    seed: int = 0,
    delay: int = 3,
    chunk: int = 250,
    devices=None,
    qp_method: str = "auto",
    qp_iterations: int | None = None,
) -> dict:
    """Fraction of smooth-MPC episodes with any joint-angle or input violation.

    Inputs are counted before the actuator clip (`info.saturated`), so a violation there is a
    real one. `qp_method` picks the QP method of every OCP 2 (`MPCSpec.qp_method`: "auto", or
    "admm" for large batches on a GPU) and `qp_iterations` its iteration limit (default: the
    spec's for the others, 400 for "admm"). Runs in chunks of `chunk` episodes to bound memory;
    `devices` shards each chunk over several devices (`chunk` must then be a multiple of
    their number).
    """
    if not isinstance(samples, int) or samples < 1:
        raise ValueError(f"samples must be a positive int, got {samples!r}")
    if devices is not None:
        n = sample_mesh(devices).devices.size
        if samples % n or min(chunk, samples) % n:
            raise ValueError(
                f"with {n} devices, samples ({samples}) and chunk ({chunk}) must be "
                f"multiples of {n}"
            )
    task = make_task(task_name, steps)
    setup = arm_setup(task.reference, eta_1=eta_1)
    if qp_method not in METHODS:
        raise ValueError(f"qp_method: expected one of {METHODS}, got {qp_method!r}")
    spec = setup.spec._replace(qp_method=qp_method)
    if qp_iterations is not None or qp_method == "admm":
        spec = spec._replace(qp_iterations=400 if qp_iterations is None else int(qp_iterations))
    controller = smooth_mpc(spec, delay, tube)
    loop = batched_closed_loop(controller, analytic_arm_plant(setup.spec.delta), devices)
    lower, upper = np.asarray(setup.params.x_lower)[2:], np.asarray(setup.params.x_upper)[2:]
    x0 = jnp.asarray(task.x0)
    key = jax.random.key(seed)
    state_bad, input_bad, fallback, worst, tube_exceeded = 0, 0, 0, 0.0, 0
    start = time.perf_counter()
    for begin in range(0, samples, chunk):
        size = min(chunk, samples - begin)
        ws = disturbance_batch(jax.random.fold_in(key, begin), disturbance, eta_1, size, steps)
        traj = loop(x0, ws, setup.params)
        thetas = np.asarray(traj.xs)[:, :, 2:]
        viol = constraint_violation(thetas, lower, upper)  # (B, T + 1)
        state_bad += int(np.sum(np.any(viol > 1e-9, axis=1)))
        worst = max(worst, float(np.max(viol)))
        input_bad += int(np.sum(np.any(np.asarray(traj.info.saturated), axis=1)))
        fallback += int(np.sum(np.any(np.asarray(traj.info.fallback), axis=1)))
        deviation = np.linalg.norm(thetas[:, :-1] - np.asarray(traj.info.nominal)[:, :, 2:], axis=2)
        tube_exceeded += int(
            np.sum(np.any(deviation > np.asarray(traj.info.tube_radius) + 1e-12, axis=1))
        )
    seconds = time.perf_counter() - start
    return {
        "task": task_name,
        "tube": tube,
        "disturbance": disturbance,
        "eta_1": eta_1,
        "episodes": samples,
        "steps": steps,
        "episodes_with_state_violation": state_bad,
        "state_violation_rate": state_bad / samples,
        "max_state_violation": worst,
        "episodes_with_input_clipped": input_bad,
        "episodes_with_fallback": fallback,
        "episodes_tube_exceeded": tube_exceeded if tube == "robust" else None,
        "qp_method": qp_method,
        "qp_iterations": spec.qp_iterations,
        "seconds": seconds,
    }
