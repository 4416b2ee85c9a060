"""Fault injection: random fault schedules and a batched closed-loop fault campaign.

A schedule is a `simulate.Faults` over `T` samples (overruns, flagged-missing and NaN
measurements, disturbance scaling); `simulate(..., faults=...)` applies it and the controller
reports each fault in its `StepInfo`. `fault_campaign` runs many randomized episodes of the
smooth MPC on the analytic arm (random initial angles inside the joint bounds, random
schedules, disturbances on the sphere `||w|| = eta_1` then scaled), vmapped in batches, and
counts what was injected, what the controller flagged, and what it emitted:

* emitted inputs: non-finite, outside `[u_lower, u_upper]` (both must be 0);
* overruns, missing measurements: injected vs flagged (`info.overrun`,
  `info.measurement_missing`); missed and spurious flags;
* oversized disturbances (scale > 1, drawn in `[scale_low, max_scale]`): a disturbance
  applied after sample `t` is visible at `t + 1` as `info.disturbance_exceeded` when both
  measurements `t` and `t + 1` are present; counted as detectable / detected / missed /
  undetectable (last sample, or a missing measurement), plus false alarms;
* tube exceedances: `info.tube_violated` against `||theta - theta*|| > tube_radius`
  recomputed from the trajectory (disagreements must be 0);
* fallbacks, saturated inputs, solve statuses.
"""

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import codegen
from ..arm import model as arm
from ..arm.tasks import ArmSetup, arm_setup, reaching_task
from ..control import Controller, smooth_mpc
from ..plant import Plant
from ..plants.analytic import analytic_arm_plant
from ..simulate import Faults, sample_disturbance, simulate

__all__ = ["Campaign", "Faults", "fault_campaign", "make_campaign", "random_faults"]


def random_faults(
    key,
    steps: int,
    delay: int = 1,
    p_overrun: float = 0.1,
    p_missing: float = 0.05,
    p_nan: float = 0.05,
    p_large: float = 0.1,
    scale_low: float = 2.0,
    max_scale: float = 50.0,
    dtype=None,
) -> Faults:
    """A random `Faults` schedule over `steps` samples. Overruns fall only on samples where a
    plan is due (multiples of `delay`); each is drawn with its probability per sample;
    a large disturbance scale is uniform in `[scale_low, max_scale]`."""
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps: expected a positive int, got {steps!r}")
    if not isinstance(delay, int) or delay < 1:
        raise ValueError(f"delay: expected a positive int, got {delay!r}")
    for name, p in (
        ("p_overrun", p_overrun),
        ("p_missing", p_missing),
        ("p_nan", p_nan),
        ("p_large", p_large),
    ):
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"{name}: expected a probability in [0, 1], got {p!r}")
    if not 0.0 <= scale_low <= max_scale:
        raise ValueError(
            f"scale_low, max_scale: expected 0 <= low <= max, got {scale_low}, {max_scale}"
        )
    dtype = dtype or jnp.zeros(()).dtype
    k = jax.random.split(key, 5)
    due = jnp.arange(steps) % delay == 0
    large = jax.random.bernoulli(k[3], p_large, (steps,))
    scale = jax.random.uniform(k[4], (steps,), dtype, scale_low, max_scale)
    return Faults(
        overrun=jax.random.bernoulli(k[0], p_overrun, (steps,)) & due,
        measurement_missing=jax.random.bernoulli(k[1], p_missing, (steps,)),
        measurement_nan=jax.random.bernoulli(k[2], p_nan, (steps,)),
        disturbance_scale=jnp.where(large, scale, jnp.ones((), dtype)),
    )


class Campaign(NamedTuple):
    """What a campaign runs: the arm `setup`, the `controller`, the `plant` and the jitted
    batched `loop(x0s: (B, nx), ws: (B, T, nx), faults: Faults (B, T), params)`."""

    setup: ArmSetup
    controller: Controller
    plant: Plant
    loop: object
    steps: int
    eta_1: float


def make_campaign(
    steps: int = 20,
    horizon: int = 10,
    delay: int = 3,
    eta_1: float = 0.001,
    tube: str = "robust",
    bound_samples: int = 2000,
) -> Campaign:
    """Build (once) the smooth-MPC reaching problem and its batched, jitted faulty loop."""
    task = reaching_task(steps, horizon)
    setup = arm_setup(task.reference, eta_1=eta_1, horizon=horizon, bound_samples=bound_samples)
    controller = smooth_mpc(setup.spec, delay, tube)
    plant = analytic_arm_plant(setup.spec.delta)

    def one(x0, w, f, params):
        return simulate(controller, plant, x0, w, params, faults=f)

    loop = codegen.jit(jax.vmap(one, (0, 0, 0, None)))
    return Campaign(setup, controller, plant, loop, steps, eta_1)


def random_initial_states(key, setup: ArmSetup, count: int, margin: float = 0.1):
    """`(count, 5)` consistent states with angles uniform in the joint box shrunk by
    `margin` of its width on each side."""
    lo = np.asarray(setup.params.x_lower)[2:]
    hi = np.asarray(setup.params.x_upper)[2:]
    width = hi - lo
    theta = jax.random.uniform(
        key, (count, 3), setup.params.Q.dtype, lo + margin * width, hi - margin * width
    )
    return jax.vmap(lambda th: arm.state_from_angles(th, setup.params.model))(theta)


def episode_batch(campaign: Campaign, key, count: int):
    """`(x0s, ws, faults)` for `count` random episodes."""
    kx, kw, kf = jax.random.split(key, 3)
    setup, steps = campaign.setup, campaign.steps
    dtype = setup.params.Q.dtype
    x0s = random_initial_states(kx, setup, count)
    ws = jax.vmap(lambda k: sample_disturbance(k, "sphere", campaign.eta_1, steps, arm.NX, dtype))(
        jax.random.split(kw, count)
    )
    delay = campaign.controller.delay
    faults = jax.vmap(lambda k: random_faults(k, steps, delay, dtype=dtype))(
        jax.random.split(kf, count)
    )
    return x0s, ws, faults


def tally(campaign: Campaign, traj, faults: Faults, keep=None) -> dict:
    """Counts (see the module docstring) over a batch of trajectories `(B, T, ...)`; `keep:
    (B,) bool` selects the episodes that count."""
    params = campaign.setup.params
    us, xs, info = np.asarray(traj.us), np.asarray(traj.xs), traj.info
    B = us.shape[0]
    keep = np.ones(B, bool) if keep is None else np.asarray(keep)
    f = jax.tree.map(lambda a: np.asarray(a)[keep], faults)
    info = jax.tree.map(lambda a: np.asarray(a)[keep], info)
    us, xs = us[keep], xs[keep]
    lo, hi = np.asarray(params.u_lower), np.asarray(params.u_upper)
    finite = np.isfinite(us)
    out = (us < lo - 1e-12) | (us > hi + 1e-12)
    bad_meas = f.measurement_missing | f.measurement_nan
    large = f.disturbance_scale > 1.0
    detectable = large.copy()
    detectable[:, -1] = False
    detectable[:, :-1] &= ~bad_meas[:, 1:] & ~bad_meas[:, :-1]
    flagged_next = np.zeros_like(large)
    flagged_next[:, :-1] = info.disturbance_exceeded[:, 1:]
    alarms = info.disturbance_exceeded.copy()
    alarms[:, 1:] &= ~large[:, :-1]
    rows = list(campaign.setup.spec.nonlinear_rows)
    deviation = np.linalg.norm(xs[:, :-1, rows] - info.nominal[:, :, rows], axis=-1)
    radius = info.tube_radius
    exceeded = (deviation > radius * (1 + 1e-9) + 1e-12) & ~bad_meas
    statuses = info.status[info.solved]
    return {
        "episodes": int(keep.sum()),
        "steps": int(us.shape[0] * us.shape[1]),
        "nonfinite_inputs": int(np.sum(~np.all(finite, axis=-1))),
        "out_of_bound_inputs": int(np.sum(np.any(out, axis=-1))),
        "overruns_injected": int(f.overrun.sum()),
        "overruns_flagged": int(info.overrun.sum()),
        "overruns_missed": int(np.sum(f.overrun & ~info.overrun)),
        "overrun_flags_spurious": int(np.sum(info.overrun & ~f.overrun)),
        "measurements_missing_injected": int(f.measurement_missing.sum()),
        "measurements_nan_injected": int(f.measurement_nan.sum()),
        "measurements_flagged": int(info.measurement_missing.sum()),
        "measurements_missed": int(np.sum(bad_meas & ~info.measurement_missing)),
        "measurement_flags_spurious": int(np.sum(info.measurement_missing & ~bad_meas)),
        "large_disturbances_injected": int(large.sum()),
        "large_disturbances_detectable": int(detectable.sum()),
        "large_disturbances_detected": int(np.sum(detectable & flagged_next)),
        "large_disturbances_missed": int(np.sum(detectable & ~flagged_next)),
        "large_disturbances_undetectable": int(np.sum(large & ~detectable)),
        "disturbance_false_alarms": int(alarms.sum()),
        "tube_violations_flagged": int(info.tube_violated.sum()),
        "tube_violations_recomputed": int(exceeded.sum()),
        "tube_flag_disagreements": int(np.sum(exceeded != info.tube_violated)),
        "episodes_tube_violated_without_fault": int(
            np.sum(
                np.any(info.tube_violated, axis=1) & ~np.any(large | f.overrun | bad_meas, axis=1)
            )
        ),
        "fallbacks": int(info.fallbacks[:, -1].sum()),
        "saturated_inputs": int(info.saturated.sum()),
        "solves": int(statuses.size),
        "solve_status_counts": {int(s): int(np.sum(statuses == s)) for s in np.unique(statuses)},
    }


def _merge(total: dict, part: dict) -> dict:
    for k, v in part.items():
        if isinstance(v, dict):
            bucket = total.setdefault(k, {})
            for s, n in v.items():
                bucket[s] = bucket.get(s, 0) + n
        else:
            total[k] = total.get(k, 0) + v
    return total


def fault_campaign(
    episodes: int,
    steps: int = 20,
    horizon: int = 10,
    seed: int = 0,
    batch: int = 64,
    campaign: Campaign | None = None,
    progress=None,
) -> dict:
    """Run `episodes` randomized faulty episodes in vmapped batches of `batch` (the last one
    padded, so one compilation serves all); returns the summed counts of `tally` plus
    `seconds`. Pass a prebuilt `campaign` (its `steps` win) to reuse its compiled loop."""
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes: expected a positive int, got {episodes!r}")
    if not isinstance(batch, int) or batch < 1:
        raise ValueError(f"batch: expected a positive int, got {batch!r}")
    campaign = make_campaign(steps, horizon) if campaign is None else campaign
    key = jax.random.key(seed)
    total: dict = {}
    start = time.perf_counter()
    for begin in range(0, episodes, batch):
        x0s, ws, faults = episode_batch(campaign, jax.random.fold_in(key, begin), batch)
        traj = campaign.loop(x0s, ws, faults, campaign.setup.params)
        keep = np.arange(batch) < episodes - begin
        _merge(total, tally(campaign, traj, faults, keep))
        if progress is not None:
            progress(begin + batch, total)
    total["seconds"] = time.perf_counter() - start
    total["horizon"] = campaign.setup.spec.horizon
    total["steps_per_episode"] = campaign.steps
    total["delay"] = campaign.controller.delay
    return total
