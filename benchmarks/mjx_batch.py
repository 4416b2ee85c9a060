"""Batched smooth MPC on randomized MJX worlds: one jit(vmap) over plant parameters.

    python benchmarks/mjx_batch.py --worlds 8 --steps 30              # CPU default, float64
    python benchmarks/mjx_batch.py --worlds 1024 --steps 300 --float32   # GPU

Each world is the paper arm (`plants.mjx.paper_arm_plant`) with payload, joint damping and
servo gain scaled by U(1 - spread, 1 + spread) (`randomize_params`), its own sensor-noise key
and a noise level scaled the same way; all worlds run the paper's reaching task with the smooth
MPC (m = 3, robust tube) on the kinematic model and the same seeded disturbance. Compilation
is timed apart from the runs (first call vs the median of `--repeats`); the final position
errors are checked finite before any timing is reported. float32 products run at
`jax_default_matmul_precision = "highest"` (no TF32 on a GPU) unless `--tf32`. Prints one JSON
row and writes `OUT/mjx_batch-<platform>.json` and `.md`.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--worlds", type=int, default=8)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--horizon", type=int, default=30)
    p.add_argument("--delay", type=int, default=3)
    p.add_argument("--eta-1", type=float, default=2e-3, help="tube's eta_1 (see mjx_results.md)")
    p.add_argument("--spread", type=float, default=0.2)
    p.add_argument("--sensor-noise", type=float, default=1e-4)
    p.add_argument("--float32", action="store_true")
    p.add_argument("--qp-method", default="auto", choices=["auto", "ipm", "admm"])
    p.add_argument("--qp-iterations", type=int, default=400, help="with --qp-method admm")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tf32", action="store_true", help="leave JAX's default matmul precision")
    p.add_argument("--out", default=str(Path(__file__).parent / "results"))
    return p.parse_args(argv)


def main(argv=None) -> dict:
    args = parse(argv)
    if not args.float32:
        jax.config.update("jax_enable_x64", True)
    if not args.tf32:
        jax.config.update("jax_default_matmul_precision", "highest")
    from jaxmpc.arm.tasks import arm_setup, reaching_task
    from jaxmpc.experiments.mjx import DISTURBANCE_ETA, mjx_plant, with_eta_1
    from jaxmpc.experiments.paper import make_controller
    from jaxmpc.plants.mjx import randomize_params
    from jaxmpc.simulate import sample_disturbance, simulate

    dtype = jnp.float32 if args.float32 else jnp.float64
    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind}; dtype {jnp.dtype(dtype).name}")
    plant = mjx_plant("paper")
    task = reaching_task(args.steps, args.horizon)
    setup = arm_setup(task.reference, eta_1=DISTURBANCE_ETA, horizon=args.horizon, dtype=dtype)
    setup = with_eta_1(setup, args.eta_1)
    if args.qp_method != "auto":  # "ipm" too (it was ignored once)
        spec = setup.spec._replace(qp_method=args.qp_method)
        if args.qp_method == "admm":
            spec = spec._replace(qp_iterations=args.qp_iterations)
        setup = setup._replace(spec=spec)
    controller = make_controller("smooth", setup.spec, args.delay)
    key = jax.random.key(args.seed)
    k_world, k_noise, k_w = jax.random.split(key, 3)
    base = plant.params._replace(sensor_noise=jnp.asarray(args.sensor_noise, dtype))
    worlds = randomize_params(k_world, base, args.worlds, args.spread)
    scale = jax.random.uniform(
        k_noise, (args.worlds,), minval=1 - args.spread, maxval=1 + args.spread
    )
    worlds = worlds._replace(sensor_noise=(worlds.sensor_noise * scale).astype(dtype))
    worlds = jax.tree.map(
        lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, worlds
    )
    w = sample_disturbance(k_w, "uniform_ball", DISTURBANCE_ETA, args.steps, plant.nx, dtype)
    x0 = jnp.asarray(task.x0, dtype)

    def episode(plant_params):
        traj = simulate(controller, plant, x0, w, setup.params, plant_params=plant_params)
        error = jnp.linalg.norm(traj.xs[-1, :2] - setup.params.reference[args.steps, :2])
        bad_u = jnp.any(jnp.abs(traj.us) > setup.params.u_upper * (1 + 1e-6))
        return error, traj.info.status, traj.info.solved, bad_u

    batched = jax.jit(jax.vmap(episode))
    start = time.perf_counter()
    errors, status, solved, bad_u = jax.block_until_ready(batched(worlds))
    compile_s = time.perf_counter() - start
    errors = np.asarray(errors)
    if not np.all(np.isfinite(errors)):
        raise SystemExit(f"non-finite final errors in {np.sum(~np.isfinite(errors))} worlds")
    times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        jax.block_until_ready(batched(worlds))
        times.append(time.perf_counter() - start)
    run_s = float(np.median(times))
    statuses = np.asarray(status)[np.asarray(solved)]
    initial = float(np.linalg.norm(task.x0[:2] - task.reference[args.steps, :2]))
    row = {
        "case": f"mjx_smooth_paper_{args.worlds}x{args.steps}x{args.horizon}",
        "platform": device.platform,
        "device_kind": device.device_kind,
        "dtype": jnp.dtype(dtype).name,
        "qp_method": args.qp_method,
        "worlds": args.worlds,
        "steps": args.steps,
        "horizon": args.horizon,
        "delay": args.delay,
        "eta_1": args.eta_1,
        "spread": args.spread,
        "sensor_noise": args.sensor_noise,
        "compile_s": compile_s,
        "run_s": run_s,
        "worlds_per_s": args.worlds / run_s,
        "world_samples_per_s": args.worlds * args.steps / run_s,
        "initial_error": initial,
        "final_error": {
            "min": float(np.min(errors)),
            "p5": float(np.percentile(errors, 5)),
            "median": float(np.median(errors)),
            "p95": float(np.percentile(errors, 95)),
            "max": float(np.max(errors)),
            "mean": float(np.mean(errors)),
        },
        "status_counts": {int(s): int(np.sum(statuses == s)) for s in np.unique(statuses)},
        "worlds_with_input_over_bound": int(np.sum(np.asarray(bad_u))),
        # Worlds with at least one solve instant not SOLVED (status: (worlds, steps)).
        "worlds_with_qp_failure": int(
            np.sum(np.any((np.asarray(status) != 0) & np.asarray(solved), axis=-1))
        ),
        "jax": jax.__version__,
        "matmul_precision": "default" if args.tf32 else "highest",
    }
    print(json.dumps(row))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / (f"mjx_batch-{device.platform}" + ("-admm" if args.qp_method == "admm" else ""))
    stem.with_suffix(".json").write_text(json.dumps(row, indent=1))
    fe = row["final_error"]
    stem.with_suffix(".md").write_text(
        f"# {row['case']} on {device.device_kind} ({row['dtype']}, QP {args.qp_method})\n\n"
        "| worlds | steps | compile s | run s | worlds/s | world-samples/s | final error "
        "min / median / p95 / max (m) | statuses |\n|---|---|---|---|---|---|---|---|\n"
        f"| {args.worlds} | {args.steps} | {compile_s:.1f} | {run_s:.3f} | "
        f"{row['worlds_per_s']:.1f} | {row['world_samples_per_s']:.0f} | {fe['min']:.4g} / "
        f"{fe['median']:.4g} / {fe['p95']:.4g} / {fe['max']:.4g} | {row['status_counts']} |\n\n"
        f"Initial error {initial:.4g} m; command: `python benchmarks/mjx_batch.py "
        f"{' '.join(sys.argv[1:] if argv is None else argv)}`\n"
    )
    return row


if __name__ == "__main__":
    main()
