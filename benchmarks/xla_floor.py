"""What one XLA kernel costs on this CPU, and how many kernels one OCP 2 runs.

    python benchmarks/xla_floor.py [--cores C] [--out DIR]

Times (median of 500 calls after `block_until_ready`, float64) a jitted no-op, an elementwise
update of a 90 x 90 array, a batched product of 30 5 x 5 matrices, a 90 x 90 matrix product and
a 90 x 90 Cholesky factorization, and counts the operations XLA schedules in the compiled OCP 2
of `bench.py` (the same jitted function: linearize + condense + solve, N = 30). The count is
static: every instruction of the entry computation and of the bodies of its loops and branches,
except parameters, constants, tuples and bitcasts (free at run time); a branch not taken costs
nothing, so it bounds the kernels of one call from above. Results go to
`benchmarks/results/xla_floor.{json,md}`.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
for _path in (HERE, os.path.dirname(HERE)):
    if _path not in sys.path:
        sys.path.insert(0, _path)

import bench_instances as bi  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _timing import median_us  # noqa: E402
from bench import machine_info, pin_to_cores  # noqa: E402

FREE = ("parameter", "constant", "tuple", "get-tuple-element", "bitcast")


def scheduled_ops(hlo_text: str) -> int:
    """Instructions outside fused computations (fusion bodies run inside one kernel)."""
    count, fused = 0, False
    for line in hlo_text.splitlines():
        head = line.strip()
        if head.startswith(("%", "ENTRY")) and head.endswith("{"):
            fused = "fused" in head or "wrapped" in head or "computation" in head
            continue
        m = re.match(r"(?:ROOT )?%\S+ = \S+ (\S+?)\(", head)
        if m and not fused and m.group(1) not in FREE:
            count += 1
    return count


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cores", default="1", help="as bench.py's (set before JAX starts)")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    args = ap.parse_args(argv)
    cores = pin_to_cores(args.cores)  # before the first computation starts XLA's CPU client
    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(0)
    A = jnp.asarray(rng.standard_normal((90, 90)))
    M = jnp.asarray(rng.standard_normal((30, 5, 5)))
    rows = {
        "no-op (x + 1, 5 values)": median_us(lambda x: x + 1, A[0, :5]),
        "elementwise 90x90": median_us(lambda x: x * x + 1, A),
        "batched 30 x (5x5 @ 5x5)": median_us(lambda m: jnp.einsum("kij,kjl->kil", m, m), M),
        "matmul 90x90": median_us(lambda x: x @ x, A),
        "cholesky 90x90": median_us(lambda x: jnp.linalg.cholesky(x @ x.T + 90 * jnp.eye(90)), A),
    }
    problem = bi.make_problem(30, 30, bound_samples=2_000)
    spec, params = problem.setup.spec, problem.setup.params
    inst, _ = bi.record_ocp2_instances(problem, 1)
    hlo = bi.ocp2_function(spec).lower(params, *inst.args(0)).compile().as_text()
    result = {
        "machine": machine_info(),
        "cores": args.cores,
        "cpu_affinity": cores,
        "median_us": rows,
        "ocp2_scheduled_ops": scheduled_ops(hlo),
    }
    write_report(
        args.out,
        "xla_floor",
        result,
        "# XLA's per-kernel floor on this CPU (float64)",
        "",
        [
            "| operation | median us |",
            "|---|---|",
            *(f"| {k} | {v:.1f} |" for k, v in rows.items()),
            "",
            f"Operations XLA schedules in one compiled OCP 2 (N = 30, every branch counted): "
            f"{result['ocp2_scheduled_ops']}.",
        ],
    )


def write_report(out_dir, name, result, title, note, table) -> None:
    """`result` (with `machine`, `cores`, `cpu_affinity`) as `<name>.json` and a Markdown page
    `<name>.md` (title, machine line plus `note`, then the lines of `table`), printed too."""
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, f"{name}.json"), "w") as f:
        json.dump(result, f, indent=1)
    md = [
        title,
        "",
        f"Machine: {result['machine']['processor']}, cores in use {result['cpu_affinity']} "
        f"(`--cores {result['cores']}`), jax {jax.__version__}.{note}",
        "",
        *table,
    ]
    with open(os.path.join(out_dir, f"{name}.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
