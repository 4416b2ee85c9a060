"""What the bring-your-own-model examples share: run the three controllers on one problem.

`compare(problem, plant, x0, steps, delay, eta_1)` simulates the ideal, time-triggered
(delay `delay`) and smooth (delay `delay`) MPC from `x0` for `steps` samples, with a
disturbance drawn uniformly on the sphere of radius `eta_1` (seed 0), and returns one row of
`jaxmpc.summary` per controller (the metrics of `experiments.metrics.plant_metrics`, the cost
relative to the ideal MPC's, the named statuses) plus the largest disturbance the tube covers
(`disturbance.largest_disturbance`); with `plot=path` it also writes `jaxmpc.plot_run`'s
figure of the three runs. Each controller's closed loop is compiled once (`loops`) and reused
for other disturbance levels (only `params` change). `print_rows` prints one JSON line per
controller, which the tests read back, and `print_table` the Markdown table. `run_levels`
is the whole comparison the nonlinear examples print: the bound from the start `x0`, then
disturbances below it and above it (`seed_sweep`: the smooth MPC over many seeds).
"""

import json
from pathlib import Path

import jax
import jax.numpy as jnp

from jaxmpc.control import ideal_mpc, smooth_mpc, time_triggered_mpc
from jaxmpc.disturbance import largest_disturbance
from jaxmpc.experiments.report_run import COLUMNS, plot_run, summary
from jaxmpc.mpc import OCPStatus
from jaxmpc.problem import with_disturbance
from jaxmpc.report import markdown_table
from jaxmpc.simulate import sample_disturbance, simulate

CONTROLLERS = ("ideal", "time-triggered", "smooth")


def loops(problem, plant, x0, delay: int, controllers=CONTROLLERS) -> dict:
    """One jitted closed loop `(params, disturbances) -> Trajectory` per controller (of
    `controllers`)."""
    spec = problem.spec
    makers = {
        "ideal": lambda: ideal_mpc(spec),
        "time-triggered": lambda: time_triggered_mpc(spec, delay),
        "smooth": lambda: smooth_mpc(spec, delay),
    }
    made = {name: makers[name]() for name in controllers}
    x0 = jnp.asarray(x0, problem.params.Q.dtype)
    return {
        name: jax.jit(lambda params, ws, c=c: simulate(c, plant, x0, ws, params))
        for name, c in made.items()
    }


def compare(
    problem,
    plant,
    x0,
    steps,
    delay,
    eta_1,
    rows=None,
    compiled=None,
    seed=0,
    bound=None,
    plot=None,
    **plot_options,
):
    """`(rows_by_controller, bound)`; see the module docstring. `rows`: the state rows of the
    tracking error; `compiled`: the result of `loops` (built here if `None`); `bound`: the
    `largest_disturbance` (computed here if `None`; it does not depend on `eta_1`); `plot`: a
    path for `plot_run`'s figure (`plot_options`: its `state_names`, `input_names`)."""
    problem = with_disturbance(problem, eta_1)
    compiled = loops(problem, plant, x0, delay) if compiled is None else compiled
    dtype = problem.params.Q.dtype
    ws = sample_disturbance(jax.random.key(seed), "sphere", eta_1, steps, plant.nx, dtype)
    runs = {name: compiled[name](problem.params, ws) for name in CONTROLLERS}
    results = {row["controller"]: row for row in summary(runs, problem, rows).rows}
    if plot is not None:
        plot_run(runs, problem, path=plot, **plot_options)
    bound = largest_disturbance(problem, delay) if bound is None else bound
    return results, bound


def plot_path(folder, example: str, level: int):
    """`folder/<example>_<level>.png` (the folder made), or `None` without a folder."""
    if folder is None:
        return None
    Path(folder).mkdir(parents=True, exist_ok=True)
    return Path(folder) / f"{example}_{level}.png"


def print_table(results) -> None:
    """The Markdown table of `compare`'s rows (`jaxmpc.summary`'s columns)."""
    print(markdown_table(list(results.values()), COLUMNS))


def print_rows(title, eta_1, results, bound) -> None:
    """One JSON line per controller and one for the bound."""
    for row in results.values():
        print(json.dumps({"example": title, "eta_1": eta_1, **row}))
    print(
        json.dumps(
            {
                "example": title,
                "eta_1": eta_1,
                "eta_w_max": bound.eta_w_max,
                "eta_1_max": bound.eta_1_max,
                "label": bound.label,
            }
        )
    )


def seed_sweep(problem, compiled, eta_1, steps, seeds: int) -> dict:
    """The smooth MPC's closed loop at `eta_1` over disturbance seeds `0..seeds-1`: the solve
    statuses summed, the largest state and input violations, the seeds with a
    `TUBE_UNSETTLED` solve (one JSON-able dict)."""
    problem = with_disturbance(problem._replace(bound=None), eta_1)
    dtype, nx = problem.params.Q.dtype, problem.spec.nx
    statuses, unsettled, worst = {}, 0, {"max_state_violation": 0.0, "max_input_violation": 0.0}
    for seed in range(seeds):
        ws = sample_disturbance(jax.random.key(seed), "sphere", eta_1, steps, nx, dtype)
        row = summary({"smooth": compiled["smooth"](problem.params, ws)}, problem).rows[0]
        for code, count in row["statuses"].items():
            statuses[code] = statuses.get(code, 0) + count
        unsettled += int(OCPStatus.TUBE_UNSETTLED) in row["statuses"]
        for key in worst:
            worst[key] = max(worst[key], row[key])
    return {"seeds": seeds, "statuses": statuses, "unsettled_seeds": unsettled, **worst}


def run_levels(
    title,
    problem,
    plant,
    x0,
    steps,
    delay,
    plot_folder=None,
    levels=(0.3, 3.0),
    seeds=1,
    **plot_options,
):
    """The comparison at each of `levels` times `eta_1_max` (the largest disturbance the tube
    covers from `x0`, `largest_disturbance`): prints the bound's JSON line, then each level's
    rows (`print_rows`) and table, and, with `seeds > 1`, the smooth MPC over that many seeds
    (`seed_sweep`, one JSON line); returns the compiled loops (`loops`). `plot_folder`:
    `plot_run`'s figures there, one per level. A level above the bound warns
    (`with_disturbance`, `disturbance.DisturbanceWarning`)."""
    bound = largest_disturbance(problem, delay, x0=x0)
    problem = problem._replace(bound=bound)
    compiled = loops(problem, plant, x0, delay)
    print(json.dumps({"eta_w_max": bound.eta_w_max, "eta_1_max": bound.eta_1_max}))
    print(f"bound over {bound.covered}")
    for level, factor in enumerate(levels):
        eta_1 = factor * bound.eta_1_max
        results, bound_at = compare(
            problem,
            plant,
            x0,
            steps,
            delay,
            eta_1,
            compiled=compiled,
            bound=bound,
            plot=plot_path(plot_folder, title, level),
            **plot_options,
        )
        print_rows(title, eta_1, results, bound_at)
        print_table(results)
        if seeds > 1:
            sweep = seed_sweep(problem, compiled, eta_1, steps, seeds)
            print(json.dumps({"example": title, "eta_1": eta_1, "factor": factor, **sweep}))
    return compiled
