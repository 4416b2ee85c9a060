"""The constraint Monte Carlo (`jaxmpc montecarlo`) on this CPU, episodes/s per QP method, in
one process (issue 26: before and after the kernel took batches).

    python benchmarks/montecarlo_cpu.py [--task reaching] [--samples 1000] [--ipm-samples 100]
                                        [--steps 300] [--chunk 100] [--out DIR]

`auto` is the batched rule of `solve_qp` now (on a CPU: the kernel for the batch, the interior
point method for its rejected members only); `ipm` (the interior point method for every
member) is what `auto` ran under `vmap` before. Each method runs twice with JAX's persistent
compilation cache in a fresh temporary directory: the first run compiles, the second loads the
compiled loop from the cache, so its time is the loop's (episodes/s from it). The robust tube,
the sphere disturbance and seed 0 throughout; both methods' violation counts are printed
beside each other. Writes DIR/montecarlo_cpu.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [HERE, os.path.dirname(HERE)]

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", tempfile.mkdtemp(prefix="jaxmpc-mc-cache-"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

from bench import machine_info  # noqa: E402

from jaxmpc.experiments.montecarlo import constraint_monte_carlo  # noqa: E402
from jaxmpc.report import markdown_table  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="reaching")
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--ipm-samples", type=int, default=100)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--chunk", type=int, default=100)
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    args = ap.parse_args(argv)
    rows = []
    for method, samples in (("auto", args.samples), ("ipm", args.ipm_samples)):
        sizes = dict(samples=samples, steps=args.steps, chunk=args.chunk, qp_method=method)
        first, second = (constraint_monte_carlo(args.task, "robust", **sizes) for _ in range(2))
        row = {
            "method": method,
            "episodes": samples,
            "steps": args.steps,
            "first_run_s": first["seconds"],
            "cached_run_s": second["seconds"],
            "episodes_per_s": samples / second["seconds"],
            "episodes_with_state_violation": second["episodes_with_state_violation"],
            "episodes_with_fallback": second["episodes_with_fallback"],
            "episodes_tube_exceeded": second["episodes_tube_exceeded"],
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    meta = {"machine": machine_info(), "argv": sys.argv[1:]}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "montecarlo_cpu.json"), "w") as f:
        json.dump({"meta": meta, "rows": rows}, f, indent=1)
    lines = [
        f"# Constraint Monte Carlo on the CPU ({args.task}, robust tube, float64)",
        "",
        f"Machine: {meta['machine'].get('processor', '?')}, {os.cpu_count()} cores; "
        f"`python benchmarks/montecarlo_cpu.py {' '.join(sys.argv[1:])}`.",
        "",
    ]
    columns = [
        ("QP method under vmap", "method"),
        ("episodes x steps", lambda r: f"{r['episodes']} x {r['steps']}"),
        ("first run s (compiles)", lambda r: f"{r['first_run_s']:.1f}"),
        ("cached run s", lambda r: f"{r['cached_run_s']:.1f}"),
        ("episodes/s", lambda r: f"{r['episodes_per_s']:.2f}"),
        ("state violations", "episodes_with_state_violation"),
        ("fallbacks", "episodes_with_fallback"), ("tube exceeded", "episodes_tube_exceeded"),
    ]  # fmt: skip
    lines.append(markdown_table(rows, columns))
    with open(os.path.join(args.out, "montecarlo_cpu.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
