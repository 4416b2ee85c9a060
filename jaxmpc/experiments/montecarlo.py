"""Monte Carlo closed loops: many seeded disturbance sequences through one vmapped loop.

The smooth MPC solves at every `m`-th sample; the sample counter stays unbatched under `vmap`,
so its `lax.cond` stays a branch (no wasted solves) across the batch.

`episode_monte_carlo` runs the episodes in chunks, split over devices and processes
(`jaxmpc.distributed`): episode `i` of the chunk that starts at `begin` is disturbed with key
`i - begin` of `jax.random.split(fold_in(key(seed), begin), size)`, so the seed and the chunk
fix every episode whatever the layout; each process draws only its own devices' rows, reduces
them where they are (`reduce`) and every process gets the whole per-episode result.
"""

import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .. import _checks as checks
from .. import codegen
from ..arm import model as arm
from ..arm.tasks import arm_setup, make_task
from ..control import smooth_mpc
from ..distributed import gather, map_shards, resolve_mesh, rows_array, shard_batched
from ..plants.analytic import analytic_arm_plant
from ..simulate import sample_disturbance, simulate
from ..solvers.qp import METHODS
from .metrics import constraint_violation


def batched_closed_loop(controller, plant, devices=None):
    """`(x0, ws: (B, T, nx), params) -> Trajectory` with a leading batch axis, jitted.

    `devices` (a count, a device list or a `Mesh`) splits the batch over several devices
    (`distributed.shard_batched`); `None` runs on the default device in one process and over
    every process's devices when several run (`distributed.resolve_mesh`).
    """
    batched = jax.vmap(
        lambda x0, w, params: simulate(controller, plant, x0, w, params), (None, 0, None)
    )
    mesh = resolve_mesh(devices)
    if mesh is None:
        return codegen.jit(batched)
    return shard_batched(batched, mesh, (False, True, False))


def disturbance_rows(keys, kind, eta_1, steps, nx=arm.NX, dtype=None):
    """`(n, steps, nx)` sequences, one per key of `keys: (n,)`."""
    return jax.vmap(lambda k: sample_disturbance(k, kind, eta_1, steps, nx, dtype))(keys)


def disturbance_batch(key, kind, eta_1, samples, steps, nx=arm.NX, dtype=None):
    """`(samples, steps, nx)` sequences, one key each."""
    return disturbance_rows(jax.random.split(key, samples), kind, eta_1, steps, nx, dtype)


def _chunk_disturbances(mesh, keys, padded, kind, eta_1, steps, nx):
    """`(padded, steps, nx)` disturbances from `keys: (size,)` (rows past `size` repeat the
    last key), split over `mesh` with each process drawing its own rows (`None`: here)."""
    size = keys.shape[0]

    def make_rows(rows):
        return disturbance_rows(keys[np.minimum(rows, size - 1)], kind, eta_1, steps, nx)

    if mesh is None:
        return make_rows(np.arange(padded))
    return rows_array(mesh, (padded, steps, nx), make_rows)


def episode_monte_carlo(
    controller,
    plant,
    x0,
    params,
    reduce,
    samples: int,
    steps: int,
    eta_1: float,
    disturbance: str = "sphere",
    seed: int = 0,
    chunk: int = 250,
    devices=None,
    progress=None,
) -> dict:
    """`samples` closed-loop episodes of `steps` samples from `x0: (nx,)`, reduced per
    episode: `reduce(traj)` takes a `Trajectory` of NumPy arrays with a leading `n` (this
    process's rows of a chunk) and returns a dict of `(n, ...)` arrays; the result holds
    them as `(samples, ...)`, on every process.

    Chunks of `chunk` episodes bound memory; `devices` splits each over several devices
    (`batched_closed_loop`). Every chunk runs as `min(chunk, samples)` rows rounded up to a
    multiple of the devices (the last chunk too, so one loop is compiled); the padding rows
    repeat the chunk's last episode and are dropped. The disturbances depend on `seed` and
    `chunk` only (module docstring). `progress(episodes_done, seconds)`, if given, is called
    after each chunk (seconds since the call began; the first chunk's include compiling).
    """
    checks.integer("samples", samples, 1)
    checks.integer("steps", steps, 1)
    checks.integer("chunk", chunk, 1)
    mesh = resolve_mesh(devices)
    loop = batched_closed_loop(controller, plant, mesh)
    n = 1 if mesh is None else mesh.devices.size
    width = min(chunk, samples) + (-min(chunk, samples)) % n  # every chunk: one compiled loop
    key = jax.random.key(seed)
    parts, start = [], time.perf_counter()
    for begin in range(0, samples, chunk):
        size = min(chunk, samples - begin)
        keys = jax.random.split(jax.random.fold_in(key, begin), size)
        ws = _chunk_disturbances(mesh, keys, width, disturbance, eta_1, steps, plant.nx)
        per_episode = gather(map_shards(reduce, loop(x0, ws, params)))
        parts.append({k: v[:size] for k, v in per_episode.items()})
        if progress is not None:
            progress(begin + size, time.perf_counter() - start)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def episode_flags(traj, lower, upper) -> dict:
    """Per episode of `traj` (NumPy, leading `n`): `state_violation` (any joint angle outside
    `lower`/`upper: (3,)` by more than 1e-9), `worst` (the largest such violation),
    `input_clipped`, `fallback`, `tube_exceeded` (the angles' deviation from the nominal
    beyond the tube radius); each `(n,)`."""
    thetas = traj.xs[:, :, 2:]
    viol = constraint_violation(thetas, lower, upper)  # (n, T + 1)
    deviation = np.linalg.norm(thetas[:, :-1] - traj.info.nominal[:, :, 2:], axis=2)
    return {
        "state_violation": np.any(viol > 1e-9, axis=1),
        "worst": np.max(viol, axis=1),
        "input_clipped": np.any(traj.info.saturated, axis=1),
        "fallback": np.any(traj.info.fallback, axis=1),
        "tube_exceeded": np.any(deviation > traj.info.tube_radius + 1e-12, axis=1),
    }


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
    progress=None,
) -> dict:
    """Fraction of smooth-MPC episodes with any joint-angle or input violation.

    Inputs are counted before the actuator clip (`info.saturated`), so a violation there is a
    real one. `qp_method` picks the QP method of every OCP 2 (`MPCSpec.qp_method`: "auto", or
    "admm" for large batches on a GPU) and `qp_iterations` its iteration limit (default: the
    spec's for the others, 400 for "admm"). Runs in chunks of `chunk` episodes to bound memory;
    `devices` shards each chunk over several devices, and over every process's devices by
    default when several processes run (`episode_monte_carlo`: the same seed and chunk give
    the same episodes whatever the layout; `progress(episodes_done, seconds)` after each
    chunk).
    """
    if not isinstance(samples, int) or samples < 1:
        raise ValueError(f"samples must be a positive int, got {samples!r}")
    mesh = resolve_mesh(devices)
    task = make_task(task_name, steps)
    setup = arm_setup(task.reference, eta_1=eta_1)
    if qp_method not in METHODS:
        raise ValueError(f"qp_method: expected one of {METHODS}, got {qp_method!r}")
    spec = setup.spec._replace(qp_method=qp_method)
    if qp_iterations is not None or qp_method == "admm":
        spec = spec._replace(qp_iterations=400 if qp_iterations is None else int(qp_iterations))
    controller = smooth_mpc(spec, delay, tube)
    lower, upper = np.asarray(setup.params.x_lower)[2:], np.asarray(setup.params.x_upper)[2:]
    start = time.perf_counter()
    flags = episode_monte_carlo(
        controller,
        analytic_arm_plant(setup.spec.delta),
        jnp.asarray(task.x0),
        setup.params,
        partial(episode_flags, lower=lower, upper=upper),
        samples,
        steps,
        eta_1,
        disturbance,
        seed,
        chunk,
        mesh,
        progress,
    )
    seconds = time.perf_counter() - start
    state_bad = int(np.sum(flags["state_violation"]))
    return {
        "task": task_name,
        "tube": tube,
        "disturbance": disturbance,
        "eta_1": eta_1,
        "episodes": samples,
        "steps": steps,
        "episodes_with_state_violation": state_bad,
        "state_violation_rate": state_bad / samples,
        "max_state_violation": float(np.max(flags["worst"])),
        "episodes_with_input_clipped": int(np.sum(flags["input_clipped"])),
        "episodes_with_fallback": int(np.sum(flags["fallback"])),
        "episodes_tube_exceeded": int(np.sum(flags["tube_exceeded"])) if tube == "robust" else None,
        "qp_method": qp_method,
        "qp_iterations": spec.qp_iterations,
        "devices": 1 if mesh is None else int(mesh.devices.size),
        "processes": jax.process_count(),
        "seconds": seconds,
    }
