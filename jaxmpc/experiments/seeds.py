"""Closed-loop statistics over many disturbance seeds, with the solve statuses.

One seed is an anecdote: `seed_statistics` runs each controller's compiled closed loop (the
same one `paper.run_task` uses, so nothing is compiled twice) under the disturbance sequences
of seeds `0 .. seeds - 1`, each drawn exactly as `run_task` draws seed `s`, and reports per
metric the mean, standard deviation, minimum and maximum, and the count of every solve status
over all solves of all seeds.
"""

import jax
import jax.numpy as jnp
import numpy as np

from ..arm import model as arm
from ..arm.tasks import arm_setup, make_task
from ..mpc import OCPStatus
from ..plants.analytic import analytic_arm_plant
from ..simulate import sample_disturbance
from .metrics import episode_metrics
from .paper import PAPER_CONTROLLERS, PAPER_DELAYS, closed_loop, make_controller

STATISTIC_KEYS = (
    "accumulated_cost",
    "final_position_error",
    "tracking_rmse",
    "state_violation_samples",
    "fallbacks",
    "nonzero_status_solves",
)


def status_counts(info) -> dict[str, int]:
    """`{status name: count}` over the samples where a solve started (`info.solved`)."""
    solved = np.asarray(info.solved, dtype=bool)
    codes, counts = np.unique(np.asarray(info.status)[solved], return_counts=True)
    return {OCPStatus(int(c)).name: int(n) for c, n in zip(codes, counts, strict=True)}


PROVEN = "proven given linear_rows, eta_w"
"""The label of an episode whose every sample had the proven tube with its assumptions
checked (`StepInfo.tube_proven`): the declared linear rows (probed by `setup`) and the bound
`eta_w` on the disturbance are what the proof rests on."""


def tube_basis(info) -> str:
    """What the tube of an episode rests on: `PROVEN` ("proven given linear_rows, eta_w":
    every sample's `StepInfo.tube_proven`, so the declaration was probed and no sample
    saturated, fell back, left its tube or exceeded eta_w), "estimated" (sampled bounds, or
    any sample downgraded: "estimated (proven k of n samples)"), or "no tube" (no radius
    anywhere: the ideal and time-triggered MPC, `tube="none"`)."""
    if not np.any(np.asarray(info.tube_radius) > 0):
        return "no tube"
    proven = np.asarray(info.tube_proven, dtype=bool)
    count, total = int(np.sum(proven)), proven.size
    if count == total:
        return PROVEN
    return "estimated" if count == 0 else f"estimated (proven {count} of {total} samples)"


def summarize(values) -> dict:
    """Mean, sample standard deviation, minimum and maximum of `values` (floats)."""
    v = np.asarray(values, dtype=float)
    std = float(np.std(v, ddof=1)) if v.size > 1 else 0.0
    return {"mean": float(np.mean(v)), "std": std, "min": float(v.min()), "max": float(v.max())}


def seed_statistics(
    task_name: str,
    controllers=PAPER_CONTROLLERS,
    seeds: int = 20,
    steps: int = 300,
    eta_1: float = 0.001,
    disturbance: str = "uniform_ball",
    tube: str = "robust",
    delays: dict | None = None,
    loops: dict | None = None,
    progress=None,
) -> list[dict]:
    """One row per controller: `{task, controller, delay, seeds, <metric>: {mean, std, min,
    max} for STATISTIC_KEYS, statuses: {name: count}, solves, tube: what the tube rests on
    (`tube_basis`)}` over seeds `0..seeds-1`.

    `loops` is `run_task`'s cache of compiled closed loops (shared, so the demo compiles each
    loop once)."""
    if not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds: expected an int >= 1, got {seeds!r}")
    delays = {**PAPER_DELAYS, **(delays or {})}
    task = make_task(task_name, steps)
    setup = arm_setup(task.reference, eta_1=eta_1)
    plant = analytic_arm_plant(setup.spec.delta)
    loops = {} if loops is None else loops
    x0 = jnp.asarray(task.x0)
    dtype = setup.params.Q.dtype
    rows = []
    for name in controllers:
        controller = make_controller(name, setup.spec, delays[name], tube)
        key = (controller.name, steps, setup.spec.horizon, setup.spec.delta)
        if key not in loops:
            loops[key] = closed_loop(controller, plant)
        if progress is not None:
            progress(f"{task_name}: {controller.name}, {seeds} seeds")
        per_seed, statuses, bases = [], {}, set()
        for seed in range(seeds):
            w = sample_disturbance(jax.random.key(seed), disturbance, eta_1, steps, arm.NX, dtype)
            traj = loops[key](x0, w, setup.params)
            per_seed.append(episode_metrics(traj, task.reference, setup.params, setup.spec.delta))
            bases.add(tube_basis(traj.info))
            for status, count in status_counts(traj.info).items():
                statuses[status] = statuses.get(status, 0) + count
        row = {"task": task_name, "controller": name, "delay": controller.delay, "seeds": seeds}
        row.update({k: summarize([m[k] for m in per_seed]) for k in STATISTIC_KEYS})
        row["statuses"] = dict(sorted(statuses.items()))
        row["tube"] = " / ".join(sorted(bases))
        row["solves"] = int(sum(m["solves"] for m in per_seed))
        rows.append(row)
    return rows


def statistics_table_rows(rows: list[dict]) -> list[dict]:
    """Flat rows for a Markdown table: `mean +- std [min, max]` per metric, statuses."""
    flat = []
    for r in rows:
        out = {"task": r["task"], "controller": r["controller"], "delay": r["delay"]}
        for k in STATISTIC_KEYS:
            s = r[k]
            out[k] = f"{s['mean']:.4g} +- {s['std']:.2g} [{s['min']:.4g}, {s['max']:.4g}]"
        out["solve statuses"] = ", ".join(f"{n} {c}" for n, c in r["statuses"].items())
        out["tube"] = r["tube"]
        flat.append(out)
    return flat
