"""The first call of your own plant's controllers and of its disturbance bound (issue 30).

    python benchmarks/own_plant_compile.py [--example cart_pole] [--out DIR]

Fresh process, no persistent compile cache (it is turned off here): the example's quick size
(`examples/<name>.py`'s `QUICK`), float64. Measures the first call of the smooth MPC's jitted
closed loop (`simulate`, trace / lower / compile / first run, `jit(...).trace().lower()
.compile()`), and `largest_disturbance(problem, delay, x0=X0)` twice on the same setup (the
first compiles one SQP tick, the second only runs it). Writes DIR/own_plant_compile.{json,md}.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time

os.environ["JAXMPC_COMPILE_CACHE"] = "0"
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [HERE, os.path.dirname(HERE), os.path.join(os.path.dirname(HERE), "examples")]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from bench import machine_info  # noqa: E402

jax.config.update("jax_enable_x64", True)

from jaxmpc.control import smooth_mpc  # noqa: E402
from jaxmpc.disturbance import largest_disturbance  # noqa: E402
from jaxmpc.simulate import simulate  # noqa: E402


def first_call(module) -> dict:
    """Seconds of each phase of the smooth MPC loop's first call, and of two bound calls."""
    horizon, steps, samples = module.QUICK
    problem = module.make_problem(horizon, samples)
    controller = smooth_mpc(problem.spec, module.DELAY)
    x0 = jnp.asarray(module.X0)
    ws = jnp.zeros((steps, problem.spec.nx))
    loop = jax.jit(lambda p, ws: simulate(controller, module.plant(), x0, ws, p))
    times = {}
    start = time.perf_counter()
    traced = loop.trace(problem.params, ws)
    times["trace_s"] = time.perf_counter() - start
    lowered = traced.lower()
    times["lower_s"] = time.perf_counter() - start - times["trace_s"]
    compiled = lowered.compile()
    times["compile_s"] = time.perf_counter() - start - times["trace_s"] - times["lower_s"]
    compiled(problem.params, ws).xs.block_until_ready()
    times["first_call_s"] = time.perf_counter() - start
    for key in ("bound_first_s", "bound_second_s"):
        start = time.perf_counter()
        bound = largest_disturbance(problem, module.DELAY, x0=module.X0)
        times[key] = time.perf_counter() - start
    times["eta_1_max"] = bound.eta_1_max
    return {"example": module.__name__, "horizon": horizon, "steps": steps, **times}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--example", default="cart_pole")
    parser.add_argument("--out", default=os.path.join(HERE, "results"))
    args = parser.parse_args(argv)
    row = first_call(importlib.import_module(args.example))
    print(json.dumps(row))
    meta = {"machine": machine_info(), "argv": sys.argv[1:], "jax": jax.__version__}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "own_plant_compile.json"), "w") as f:
        json.dump({"meta": meta, "row": row}, f, indent=2)
    lines = [
        "# First call of an own plant's smooth MPC and of its bound",
        "",
        f"Machine: {meta['machine'].get('processor', '?')}, {os.cpu_count()} cores, jax "
        f"{jax.__version__}, CPU, float64, no persistent compile cache. Command: "
        f"`python benchmarks/own_plant_compile.py {' '.join(sys.argv[1:])}`.",
        "",
        "| " + " | ".join(row) + " |",
        "|" + "---|" * len(row),
        "| "
        + " | ".join(f"{v:.3g}" if isinstance(v, float) else str(v) for v in row.values())
        + " |",
    ]
    with open(os.path.join(args.out, "own_plant_compile.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
