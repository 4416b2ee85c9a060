"""The paper arm's closed loops compiled in each `jaxmpc.codegen` mode: compile time against
run time.

    python benchmarks/codegen_modes.py [--controllers smooth ideal time-triggered]
                                       [--modes xla legacy fast] [--repeats 5] [--out DIR]

The reaching task, 300 samples, the paper's horizon and delays, float64, seed 0, no persistent
compile cache, one process (the modes are per-program compiler options): for each controller
and mode, the trace and lowering, `lower().compile()`, the first run, the median of
`--repeats` runs after it, and the largest difference of the inputs from the first mode's
(rounding only: the same program, compiled differently). "first call" is tracing and lowering
+ compile + first run (JAX's caches cleared before each): what a user waits for a first
result. Writes DIR/codegen_modes.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

os.environ["JAXMPC_COMPILE_CACHE"] = "0"
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [HERE, os.path.dirname(HERE)]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from bench import machine_info  # noqa: E402

jax.config.update("jax_enable_x64", True)

from jaxmpc import codegen  # noqa: E402
from jaxmpc.arm import model as arm  # noqa: E402
from jaxmpc.arm.tasks import arm_setup, make_task  # noqa: E402
from jaxmpc.experiments.paper import make_controller  # noqa: E402
from jaxmpc.plants.analytic import analytic_arm_plant  # noqa: E402
from jaxmpc.report import markdown_table  # noqa: E402
from jaxmpc.simulate import sample_disturbance, simulate  # noqa: E402

STEPS = 300


def measure(controller, plant, args, mode: str, repeats: int) -> dict:
    jax.clear_caches()  # every mode traces anew, as a fresh process would
    loop = codegen.jit(lambda x0, w, p: simulate(controller, plant, x0, w, p), mode=mode)
    start = time.perf_counter()
    lowered = loop.lower(*args)
    lower_s = time.perf_counter() - start
    start = time.perf_counter()
    compiled = lowered.compile()
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    traj = jax.block_until_ready(compiled(*args))
    first_run_s = time.perf_counter() - start
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - start)
    return {
        "lower_s": lower_s,
        "compile_s": compile_s,
        "first_run_s": first_run_s,
        "first_call_s": lower_s + compile_s + first_run_s,
        "run_median_s": statistics.median(runs),
        "run_min_s": min(runs),
        "statuses": np.bincount(np.asarray(traj.info.status), minlength=1).tolist(),
        "us": np.asarray(traj.us),
    }


def run(controllers, modes, repeats: int) -> list[dict]:
    task = make_task("reaching", STEPS, arm.PAPER_HORIZON)
    setup = arm_setup(task.reference, horizon=arm.PAPER_HORIZON)
    plant = analytic_arm_plant(setup.spec.delta)
    w = sample_disturbance(jax.random.key(0), "uniform_ball", 1e-3, STEPS, arm.NX, jnp.float64)
    args = (jnp.asarray(task.x0), w, setup.params)
    rows = []
    for name in controllers:
        controller = make_controller(name, setup.spec)
        first_us = None
        for mode in modes:
            row = measure(controller, plant, args, mode, repeats)
            us = row.pop("us")
            first_us = us if first_us is None else first_us
            row.update(
                controller=name,
                mode=mode,
                options=codegen.options(mode),
                max_du_vs_first_mode=float(np.max(np.abs(us - first_us))),
            )
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def write(rows, info, out: str) -> None:
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "codegen_modes.json"), "w") as f:
        json.dump({"machine": info, "rows": rows}, f, indent=1)
    first = rows[0]["mode"]
    base = {r["controller"]: r["run_median_s"] for r in rows if r["mode"] == first}
    columns = [
        "controller",
        "mode",
        ("lower s", lambda r: round(r["lower_s"], 2)),
        ("compile s", lambda r: round(r["compile_s"], 2)),
        ("first call s", lambda r: round(r["first_call_s"], 2)),
        ("run ms", lambda r: round(1e3 * r["run_median_s"], 1)),
        (f"run vs {first}", lambda r: round(r["run_median_s"] / base[r["controller"]], 2)),
        (f"max du vs {first}", "max_du_vs_first_mode"),
        ("statuses", lambda r: str(r["statuses"])),
    ]
    device = info["device"]
    text = (
        "# Closed loops by `jaxmpc.codegen` mode\n\n"
        f"`python benchmarks/codegen_modes.py`; {info['processor']}, {info['cpu_count']} CPUs "
        f"(cores in use: {len(os.sched_getaffinity(0))}), {device['platform']}, "
        f"jax {info['versions'].get('jax')}. The paper arm's reaching task, {STEPS} samples, "
        "float64, no persistent cache.\n\n" + markdown_table(rows, columns) + "\n"
    )
    with open(os.path.join(out, "codegen_modes.md"), "w") as f:
        f.write(text)
    print(text)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", nargs="+", default=["smooth", "ideal", "time-triggered"])
    ap.add_argument("--modes", nargs="+", default=list(codegen.MODES))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    args = ap.parse_args(argv)
    rows = run(args.controllers, [codegen.mode_of(m) for m in args.modes], args.repeats)
    write(rows, machine_info(), args.out)


if __name__ == "__main__":
    main()
