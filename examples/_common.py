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
is the whole comparison the nonlinear examples print: the bound, then one disturbance below it
and one above.
"""

import json
from pathlib import Path

import jax
import jax.numpy as jnp

from jaxmpc.control import ideal_mpc, smooth_mpc, time_triggered_mpc
from jaxmpc.disturbance import largest_disturbance
from jaxmpc.experiments.report_run import COLUMNS, plot_run, summary
from jaxmpc.problem import with_disturbance
from jaxmpc.report import markdown_table
from jaxmpc.simulate import sample_disturbance, simulate

CONTROLLERS = ("ideal", "time-triggered", "smooth")


def loops(problem, plant, x0, delay: int) -> dict:
    """One jitted closed loop `(params, disturbances) -> Trajectory` per controller."""
    spec = problem.spec
    made = {
        "ideal": ideal_mpc(spec),
        "time-triggered": time_triggered_mpc(spec, delay),
        "smooth": smooth_mpc(spec, delay),
    }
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


def run_levels(title, problem, plant, x0, steps, delay, plot_folder=None, **plot_options):
    """The comparison at `0.3 eta_1_max` (the tube covers it) and `3 eta_w_max` (it cannot):
    prints the bound's JSON line, then each level's rows (`print_rows`) and table; returns the
    compiled loops (`loops`). `plot_folder`: `plot_run`'s figures there, one per level."""
    bound = largest_disturbance(problem, delay)
    compiled = loops(problem, plant, x0, delay)
    print(json.dumps({"eta_w_max": bound.eta_w_max, "eta_1_max": bound.eta_1_max}))
    for level, eta_1 in enumerate((0.3 * bound.eta_1_max, 3.0 * bound.eta_w_max)):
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
    return compiled
