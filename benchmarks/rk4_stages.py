"""RK4's four stages unrolled or as one loop body, on the examples' models (`jaxmpc.dynamics`).

    python benchmarks/rk4_stages.py [--examples arm torque_arm cart_pole quadrotor unicycle]
                                    [--repeats 5] [--out DIR]

For each example at its quick size (`QUICK`; the torque arm, which has none, at horizon 8, 30
samples; `arm`: the paper arm's reaching task, horizon 10, 24 samples), float64, no persistent
compile cache, one process: the operations of the vector field's jaxpr, then for each form
(`dynamics.LOOP_STAGES_ABOVE` forced) the operations of the SQP's lowered program (OCP 1 from
the cold guess), the smooth MPC closed loop's compile (`jit(...).lower().compile()`) and its
median run time after compilation, and the largest difference of its inputs between the forms
(rounding only: the same arithmetic reordered).
Writes DIR/rk4_stages.{json,md}; the form `rk4` picks is marked.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import statistics
import sys
import time

os.environ["JAXMPC_COMPILE_CACHE"] = "0"
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [HERE, os.path.dirname(HERE), os.path.join(os.path.dirname(HERE), "examples")]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from bench import machine_info  # noqa: E402

jax.config.update("jax_enable_x64", True)

from jaxmpc import dynamics  # noqa: E402
from jaxmpc.control import smooth_mpc  # noqa: E402
from jaxmpc.mpc import cold_guess  # noqa: E402
from jaxmpc.report import markdown_table  # noqa: E402
from jaxmpc.simulate import simulate  # noqa: E402
from jaxmpc.sqp import solve_nonlinear_ocp  # noqa: E402

FORMS = {"unrolled": 10**9, "looped": -1}


class PaperArm:
    """The paper arm's reaching task in the examples' interface (`--examples arm`): its
    kinematic vector field (RK4 nominal model), the exact sampled plant, the smooth MPC's
    delay 3."""

    QUICK = (10, 24, 2_000)
    DELAY = 3
    __name__ = "arm"

    def __init__(self):
        from jaxmpc.arm import model, tasks
        from jaxmpc.plants.analytic import analytic_arm_plant

        self._tasks, self._plant = tasks, analytic_arm_plant
        self.vector_field = model.vector_field
        self.X0 = tasks.reaching_task(self.QUICK[1], self.QUICK[0]).x0

    def make_problem(self, horizon, samples):
        task = self._tasks.reaching_task(self.QUICK[1], horizon)
        return self._tasks.arm_setup(task.reference, horizon=horizon, bound_samples=samples)

    def plant(self):
        return self._plant(self._tasks.PAPER_DELTA)


def _operations(lowered) -> int:
    return len(re.findall(r"= (?:stablehlo|chlo)\.", lowered.as_text()))


def one_form(module, threshold: int, repeats: int) -> tuple[int, dict, np.ndarray]:
    """The vector field's operations, the row of one form and the closed loop's inputs."""
    horizon, steps, samples = getattr(module, "QUICK", (8, 30, 2_000))
    dynamics.LOOP_STAGES_ABOVE = threshold
    problem = module.make_problem(horizon, samples)
    spec, params = problem.spec, problem.params
    x0 = jnp.asarray(module.X0, params.Q.dtype)
    u0 = jnp.zeros((spec.nu,), params.Q.dtype)
    size = dynamics._operations(module.vector_field, x0, u0, params.model)
    sqp = jax.jit(lambda p, x: solve_nonlinear_ocp(spec, p, x, cold_guess(spec, p, x), 0))
    controller = smooth_mpc(spec, module.DELAY)
    loop = jax.jit(lambda p, ws: simulate(controller, module.plant(), x0, ws, p))
    ws = jnp.zeros((steps, spec.nx), params.Q.dtype)
    start = time.perf_counter()
    lowered = loop.lower(params, ws)
    compiled = lowered.compile()
    compile_s = time.perf_counter() - start
    us = np.asarray(compiled(params, ws).us)
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        compiled(params, ws).us.block_until_ready()
        runs.append(time.perf_counter() - start)
    row = {
        "sqp_operations": _operations(sqp.lower(params, x0)),
        "loop_operations": _operations(lowered),
        "loop_lower_compile_s": compile_s,
        "loop_run_ms": 1e3 * statistics.median(runs),
    }
    return size, row, us


COLUMNS = [
    "example",
    "field_operations",
    "form",
    "rk4_picks",
    "sqp_operations",
    "loop_operations",
    "loop_lower_compile_s",
    "loop_run_ms",
    "max_du_between_forms",
]


def write_markdown(path, meta: dict, threshold: int, rows: list) -> None:
    """The Markdown page of a run (`meta`: the JSON's, with `cores_in_use` and `argv`)."""
    lines = [
        "# RK4's stages unrolled or looped",
        "",
        f"Machine: {meta['machine'].get('processor', '?')}, {meta['cores_in_use']} of "
        f"{meta['cores']} cores in use, jax {meta['jax']}, CPU, float64, no persistent compile "
        f"cache, XLA's default code generation. `rk4` loops above {threshold} operations of the "
        f"vector field. Command: `python benchmarks/rk4_stages.py {' '.join(meta['argv'])}`.",
        "",
        markdown_table(rows, COLUMNS, digits=3),
    ]
    with open(path, "w") as f:
        f.write("\n".join(lines))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--examples",
        nargs="+",
        default=["arm", "torque_arm", "cart_pole", "quadrotor", "unicycle"],
    )
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", default=os.path.join(HERE, "results"))
    args = parser.parse_args(argv)
    chosen_threshold = dynamics.LOOP_STAGES_ABOVE
    rows = []
    for name in args.examples:
        module = PaperArm() if name == "arm" else importlib.import_module(name)
        inputs = {}
        for form, threshold in FORMS.items():
            size, row, inputs[form] = one_form(module, threshold, args.repeats)
            picked = (size > chosen_threshold) == (form == "looped")
            rows.append({"example": name, "field_operations": size, "form": form, **row})
            rows[-1]["rk4_picks"] = picked
            print(json.dumps(rows[-1]), flush=True)
        rows[-1]["max_du_between_forms"] = float(
            np.max(np.abs(inputs["looped"] - inputs["unrolled"]))
        )
    dynamics.LOOP_STAGES_ABOVE = chosen_threshold
    meta = {
        "machine": machine_info(),
        "argv": sys.argv[1:],
        "jax": jax.__version__,
        "cores_in_use": len(os.sched_getaffinity(0)),
        "cores": os.cpu_count(),
    }
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "rk4_stages.json"), "w") as f:
        json.dump({"meta": meta, "threshold": chosen_threshold, "rows": rows}, f, indent=2)
    write_markdown(os.path.join(args.out, "rk4_stages.md"), meta, chosen_threshold, rows)


if __name__ == "__main__":
    main()
