"""What the bring-your-own-model examples share: run the three controllers on one problem.

`compare(problem, plant, x0, steps, delay, eta_1)` simulates the ideal, time-triggered
(delay `delay`) and smooth (delay `delay`) MPC from `x0` for `steps` samples, with a
disturbance drawn uniformly on the sphere of radius `eta_1` (seed 0), and returns one row of
`experiments.metrics.plant_metrics` per controller plus the largest disturbance the tube covers
(`disturbance.largest_disturbance`). Each controller's closed loop is compiled once (`loops`)
and reused for other disturbance levels (only `params` change). `print_rows` prints one JSON
line per controller, which the tests read back.
"""

import json

import jax
import jax.numpy as jnp

from jaxmpc.control import ideal_mpc, smooth_mpc, time_triggered_mpc
from jaxmpc.disturbance import largest_disturbance
from jaxmpc.experiments.metrics import plant_metrics
from jaxmpc.problem import with_disturbance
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


def compare(problem, plant, x0, steps, delay, eta_1, rows=None, compiled=None, seed=0, bound=None):
    """`(rows_by_controller, bound)`; see the module docstring. `rows`: the state rows of the
    tracking error; `compiled`: the result of `loops` (built here if `None`); `bound`: the
    `largest_disturbance` (computed here if `None`; it does not depend on `eta_1`)."""
    problem = with_disturbance(problem, eta_1)
    compiled = loops(problem, plant, x0, delay) if compiled is None else compiled
    dtype = problem.params.Q.dtype
    ws = sample_disturbance(jax.random.key(seed), "sphere", eta_1, steps, plant.nx, dtype)
    results = {}
    for name in CONTROLLERS:
        traj = compiled[name](problem.params, ws)
        metrics = plant_metrics(traj, problem.params, problem.spec.delta, rows)
        results[name] = {"steps": steps, **metrics}
    bound = largest_disturbance(problem, delay) if bound is None else bound
    return results, bound


def print_rows(title, eta_1, results, bound) -> None:
    """One JSON line per controller and one for the bound."""
    ideal = results["ideal"]["accumulated_cost"]
    for name, row in results.items():
        ratio = row["accumulated_cost"] / ideal if ideal > 0 else float("nan")
        print(
            json.dumps(
                {"example": title, "eta_1": eta_1, "controller": name, "cost_ratio": ratio, **row}
            )
        )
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
