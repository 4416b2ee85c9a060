"""Constraint Monte Carlo of the smooth MPC at full size (run on a GPU; see README).

    python benchmarks/gpu_montecarlo.py --samples 1000 --steps 300 --out DIR

writes DIR/montecarlo-<platform>.{json,md}: per task and tube, the episodes with a joint-angle
violation, clipped inputs, fallbacks and (robust tube) tube exceedances, with the device.
"""

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--chunk", type=int, default=1000)
    parser.add_argument("--eta1", type=float, default=0.001)
    parser.add_argument("--disturbance", default="sphere")
    parser.add_argument("--tasks", nargs="+", default=["reaching", "tracking"])
    parser.add_argument("--tubes", nargs="+", default=["robust", "paper"])
    parser.add_argument("--qp-method", default="auto", choices=["auto", "ipm", "admm"])
    parser.add_argument("--qp-iterations", type=int, default=None)
    parser.add_argument("--out", default="benchmarks/results")
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    from jaxmpc.experiments.montecarlo import constraint_monte_carlo

    device = jax.devices()[0]
    rows = []
    for task in args.tasks:
        for tube in args.tubes:
            start = time.perf_counter()
            row = constraint_monte_carlo(
                task,
                tube,
                args.samples,
                args.steps,
                args.eta1,
                args.disturbance,
                seed=0,
                chunk=args.chunk,
                qp_method=args.qp_method,
                qp_iterations=args.qp_iterations,
            )
            row["wall_s_with_compile"] = time.perf_counter() - start
            rows.append(row)
            print(json.dumps(row), flush=True)
            write(args, device, rows)  # after every row: a run cut short keeps what it did


def write(args, device, rows):
    meta = {
        "device": device.device_kind,
        "platform": device.platform,
        "precision": "float64",
        "qp_method": args.qp_method,
        "command": "python benchmarks/gpu_montecarlo.py " + " ".join(sys.argv[1:]),
        "python": sys.version.split()[0],
        "jax": jax.__version__,
        "machine": platform.platform(),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = f"montecarlo-{device.platform}" + ("-admm" if args.qp_method == "admm" else "")
    (out / f"{name}.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    keys = [
        "task",
        "tube",
        "episodes",
        "steps",
        "episodes_with_state_violation",
        "max_state_violation",
        "episodes_with_input_clipped",
        "episodes_with_fallback",
        "episodes_tube_exceeded",
        "seconds",
        "wall_s_with_compile",
    ]
    lines = [
        f"# Smooth-MPC constraint Monte Carlo on {meta['device']} ({meta['precision']}, "
        f"jax {meta['jax']}), eta_1 = {args.eta1}, {args.disturbance} disturbances, "
        f"QP method {args.qp_method}",
        "",
        f"Command: `{meta['command']}`",
        "",
        "| " + " | ".join(keys) + " |",
        "|" + "---|" * len(keys),
    ]
    lines += ["| " + " | ".join(str(r[k]) for k in keys) + " |" for r in rows]
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
