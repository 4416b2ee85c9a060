"""OCP 1 (the SQP, `jaxmpc.sqp`) from random feasible starts of the paper's arm, against CasADi
+ IPOPT on the same starts in the same run, and the cost of its derivative (issue 29).

    python benchmarks/sqp.py [--states 1024] [--batch 256] [--loop-steps 300] [--out DIR]
    python benchmarks/sqp.py --ideal-loop-only    # the ideal MPC's loop time per Hessian

Each start is a random feasible state (`bench_instances.random_states`, seed 0) at t = 0 of
the reaching task, zero inputs as the guess, horizon 30, float64. Per Hessian
(`MPCSpec.sqp_hessian` "exact", the default, and "gauss_newton", the earlier SQP, both with
the merit line search): the SOLVED fraction, SQP iterations (median, max), the largest
relative objective difference to IPOPT where both solved, solves/s in a Python loop of the
jitted single solve and vmapped over `--batch` starts (one compiled call per batch). IPOPT
(tol 1e-10, `benchmarks/peers/casadi_mpc.py`) from the same zero inputs: its success fraction
and solves/s. The derivative: `jax.grad` of a scalar loss of one solve (`plan.us`, `cost`)
against the solve alone, both jitted, at the task's start. Writes DIR/sqp.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [HERE, os.path.dirname(HERE)]

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _timing import median_us  # noqa: E402
from bench import machine_info  # noqa: E402
from bench_instances import random_states  # noqa: E402
from peers.casadi_mpc import CasadiMPC  # noqa: E402

from jaxmpc.arm import tasks  # noqa: E402
from jaxmpc.mpc import cold_guess  # noqa: E402
from jaxmpc.report import markdown_table  # noqa: E402
from jaxmpc.spec import reference_window  # noqa: E402
from jaxmpc.sqp import solve_nonlinear_ocp  # noqa: E402


def ocp1(spec, params):
    """`x0 -> (status, iterations, cost)` of OCP 1 at t = 0 from zero inputs (not jitted)."""

    def one(x0):
        sol = solve_nonlinear_ocp(spec, params, x0, cold_guess(spec, params, x0), 0)
        return sol.status, sol.iterations, sol.cost

    return one


def ours(spec, params, x0s, batch):
    """Statuses, iterations, costs of every start; serial and batched solves/s."""
    one = ocp1(spec, params)
    single = jax.jit(one)
    jax.block_until_ready(single(x0s[0]))
    start = time.perf_counter()
    out = [jax.block_until_ready(single(x)) for x in x0s]
    serial = len(x0s) / (time.perf_counter() - start)
    batched = jax.jit(jax.vmap(one))
    jax.block_until_ready(batched(x0s[:batch]))
    start = time.perf_counter()
    chunks = [jax.block_until_ready(batched(x0s[i : i + batch])) for i in range(0, len(x0s), batch)]
    vmapped = len(x0s) / (time.perf_counter() - start)
    status, iters, cost = (np.array([float(o[k]) for o in out]) for k in range(3))
    same = np.concatenate([np.asarray(c[0]) for c in chunks]) == status
    return status.astype(int), iters.astype(int), cost, serial, vmapped, bool(np.all(same))


def ipopt(spec, params, x0s):
    """IPOPT's success flags, objectives and solves/s on the same starts."""
    peer = CasadiMPC(
        horizon=spec.horizon, delta=spec.delta, Q=np.asarray(params.Q), R=np.asarray(params.R)
    )
    window = np.asarray(reference_window(params, 0, spec.horizon + 1))
    P = np.asarray(spec.lqr(window[-1], params.model, params.Q, params.R).P)
    start = time.perf_counter()
    stats = [peer.solve(np.asarray(x), window, P)[1] for x in x0s]
    rate = len(x0s) / (time.perf_counter() - start)
    return np.array([s["success"] for s in stats]), np.array([s["objective"] for s in stats]), rate


def gradient_cost(spec, params, x0):
    """Microseconds of one jitted solve and of its `jax.grad` (params, x0)."""
    weights = jnp.linspace(-1.0, 1.0, spec.horizon * spec.nu).reshape(spec.horizon, spec.nu)

    def loss(point):
        p, x = point
        sol = solve_nonlinear_ocp(spec, p, x, cold_guess(spec, p, x), 0)
        return jnp.sum(weights * sol.plan.us) + sol.cost

    forward = median_us(loss, (params, x0), calls=30)
    reverse = median_us(jax.grad(loss), (params, x0), calls=30)
    return forward, reverse


def closed_loop_gradient(setup, task, steps):
    """`jax.grad` of a loss of the ideal MPC's closed loop over `steps` samples (no
    disturbance) against central differences (h = 1e-6) along two directions (a diagonal of
    `Q` with the link lengths; the start angles), and the seconds of the jitted loop and of
    its gradient."""
    from jaxmpc.arm import model as arm
    from jaxmpc.control import ideal_mpc
    from jaxmpc.experiments.paper import closed_loop
    from jaxmpc.plants.analytic import analytic_arm_plant

    spec = setup.spec._replace(qp_tol=1e-12, qp_iterations=100, sqp_tol=1e-11)
    loop = closed_loop(ideal_mpc(spec), analytic_arm_plant(spec.delta))
    w = jnp.zeros((steps, arm.NX))
    reference = jnp.asarray(task.reference[1 : steps + 1, :2])

    def loss(point):
        traj = loop(point[1], w, point[0])
        return jnp.sum((traj.xs[1:, :2] - reference) ** 2) + jnp.sum(traj.us**2)

    point = (setup.params, jnp.asarray(task.x0))
    zero_p, zero_x = jax.tree.map(jnp.zeros_like, point)
    directions = [
        (zero_p._replace(Q=jnp.diag(jnp.asarray([1.0, -0.5, 0.3, 0.2, -0.1])),
                         model=arm.ArmParams(jnp.asarray([0.2, -0.1, 0.05]))), zero_x),
        (zero_p, zero_x.at[2:].set(jnp.asarray([0.3, -0.2, 0.1]))),
    ]  # fmt: skip
    value, grad = jax.jit(jax.value_and_grad(loss)), None
    forward = jax.jit(loss)
    jax.block_until_ready(value(point))
    start = time.perf_counter()
    _, grad = jax.block_until_ready(value(point))
    grad_s = time.perf_counter() - start
    jax.block_until_ready(forward(point))
    start = time.perf_counter()
    jax.block_until_ready(forward(point))
    forward_s = time.perf_counter() - start
    h, errors = 1e-6, []
    for d in directions:
        moved = lambda s, d=d: jax.tree.map(lambda a, b: a + s * b, point, d)  # noqa: E731
        fd = (forward(moved(h)) - forward(moved(-h))) / (2 * h)
        ad = sum(
            jnp.sum(g * v) for g, v in zip(jax.tree.leaves(grad), jax.tree.leaves(d), strict=True)
        )
        errors.append(abs(float(ad - fd)) / max(abs(float(fd)), 1e-12))
        print(json.dumps({"closed_loop_direction": len(errors), "ad": float(ad), "fd": float(fd)}))
    return {
        "steps": steps,
        "rel_errors": errors,
        "forward_s": forward_s,
        "value_and_grad_s": grad_s,
    }


def ideal_loop_seconds(setup, task, args):
    """Seconds of the ideal MPC's 300-sample closed loop (the demo's spec, no disturbance)
    with each Hessian: compile + first run, and the best of 3 runs; its accumulated cost and
    SQP iterations. Writes DIR/sqp_ideal_loop.{json,md}."""
    from jaxmpc.control import ideal_mpc
    from jaxmpc.experiments import metrics
    from jaxmpc.experiments.paper import closed_loop
    from jaxmpc.plants.analytic import analytic_arm_plant

    x0, w, rows = jnp.asarray(task.x0), jnp.zeros((300, 5)), []
    Q, R = np.asarray(setup.params.Q), np.asarray(setup.params.R)
    for hessian in ("exact", "gauss_newton"):
        spec = setup.spec._replace(sqp_hessian=hessian)
        loop = closed_loop(ideal_mpc(spec), analytic_arm_plant(spec.delta))
        start = time.perf_counter()
        traj = jax.block_until_ready(loop(x0, w, setup.params))
        first = time.perf_counter() - start
        runs = []
        for _ in range(3):
            start = time.perf_counter()
            jax.block_until_ready(loop(x0, w, setup.params))
            runs.append(time.perf_counter() - start)
        row = {
            "hessian": hessian,
            "first_call_s": first,
            "loop_s": min(runs),
            "cost": float(np.sum(metrics.stage_costs(traj, task.reference, Q, R))),
            "sqp_iterations": int(np.sum(np.asarray(traj.info.iterations))),
            "statuses": {
                int(k): int(v)
                for k, v in zip(
                    *np.unique(np.asarray(traj.info.status), return_counts=True), strict=True
                )
            },
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    meta = {"machine": machine_info(), "argv": sys.argv[1:], "jax": jax.__version__}
    with open(os.path.join(args.out, "sqp_ideal_loop.json"), "w") as f:
        json.dump({"meta": meta, "rows": rows}, f, indent=1)
    columns = [
        ("Hessian", "hessian"), ("loop s (best of 3)", lambda r: f"{r['loop_s']:.3f}"),
        ("first call s (compiles)", lambda r: f"{r['first_call_s']:.1f}"),
        ("SQP iterations (300 solves)", "sqp_iterations"), ("cost", lambda r: f"{r['cost']:.10f}"),
        ("statuses", lambda r: str(r["statuses"])),
    ]  # fmt: skip
    lines = [
        "# The ideal MPC's 300-sample loop (reaching, no disturbance, float64) per SQP Hessian",
        "",
        f"Machine: {meta['machine'].get('processor', '?')}, {os.cpu_count()} cores, jax "
        f"{jax.__version__}; `python benchmarks/sqp.py {' '.join(sys.argv[1:])}`.",
        "",
        markdown_table(rows, columns),
    ]
    with open(os.path.join(args.out, "sqp_ideal_loop.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--states", type=int, default=1024)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--loop-steps", type=int, default=300, help="closed-loop gradient check")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    ap.add_argument("--ideal-loop-only", action="store_true", help="only the loop timing")
    args = ap.parse_args(argv)
    task = tasks.reaching_task(300)
    setup = tasks.arm_setup(task.reference, bound_samples=2000)
    os.makedirs(args.out, exist_ok=True)
    if args.ideal_loop_only:
        return ideal_loop_seconds(setup, task, args)
    params = setup.params
    x0s = random_states(jax.random.key(0), args.states, jnp.float64)
    ok_ipopt, obj_ipopt, rate_ipopt = ipopt(setup.spec, params, x0s)
    rows = []
    for hessian in ("exact", "gauss_newton"):
        spec = setup.spec._replace(sqp_hessian=hessian)
        status, iters, cost, serial, vmapped, same = ours(spec, params, x0s, args.batch)
        both = (status == 0) & ok_ipopt
        rel = np.abs(cost[both] - obj_ipopt[both]) / np.abs(obj_ipopt[both])
        forward, reverse = gradient_cost(spec, params, jnp.asarray(task.x0))
        row = {
            "solver": f"jaxmpc SQP, {hessian} Hessian",
            "states": args.states,
            "solved": int(np.sum(status == 0)),
            "statuses": {
                int(k): int(v) for k, v in zip(*np.unique(status, return_counts=True), strict=True)
            },
            "iterations_median": float(np.median(iters)),
            "iterations_max": int(iters.max()),
            "max_rel_objective_vs_ipopt": float(rel.max()) if rel.size else None,
            "solves_per_s_serial": serial,
            "solves_per_s_vmapped": vmapped,
            "batch": args.batch,
            "vmapped_statuses_equal_serial": same,
            "solve_us": forward,
            "grad_us": reverse,
            "grad_over_solve": reverse / forward,
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    peer = {
        "solver": "CasADi + IPOPT (tol 1e-10)",
        "states": args.states,
        "solved": int(ok_ipopt.sum()),
        "solves_per_s_serial": rate_ipopt,
    }
    rows.append(peer)
    print(json.dumps(peer), flush=True)
    loop = closed_loop_gradient(setup, task, args.loop_steps)
    print(json.dumps(loop), flush=True)
    write(args, rows, loop)


def iterations(row):
    """`median / max` SQP iterations of a row ("" for the peer)."""
    if "iterations_max" not in row:
        return ""
    return f"{row['iterations_median']:g} / {row['iterations_max']}"


def write(args, rows, loop):
    meta = {"machine": machine_info(), "argv": sys.argv[1:], "jax": jax.__version__}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "sqp.json"), "w") as f:
        json.dump({"meta": meta, "rows": rows, "closed_loop_gradient": loop}, f, indent=1)
    fmt = lambda key, spec: lambda r: "" if r.get(key) is None else format(r[key], spec)  # noqa: E731
    columns = [
        ("solver", "solver"),
        ("SOLVED", lambda r: f"{r['solved']} / {r['states']}"),
        ("iterations median / max", iterations),
        ("max rel. objective vs IPOPT", fmt("max_rel_objective_vs_ipopt", ".1e")),
        ("solves/s, loop", fmt("solves_per_s_serial", ".0f")),
        (f"solves/s, vmap {args.batch}", fmt("solves_per_s_vmapped", ".0f")),
        ("grad / solve", fmt("grad_over_solve", ".2f")),
    ]  # fmt: skip
    lines = [
        "# OCP 1 from random feasible arm states, against IPOPT (float64, one process)",
        "",
        f"Machine: {meta['machine'].get('processor', '?')}, {os.cpu_count()} cores, jax "
        f"{jax.__version__}; `python benchmarks/sqp.py {' '.join(sys.argv[1:])}`.",
        "",
        markdown_table(rows, columns),
        "",
        "grad / solve: `jax.grad` of a scalar loss of one solve over the solve alone, both "
        "jitted, at the reaching task's start.",
        "",
        f"The ideal MPC's closed loop, {loop['steps']} samples of the reaching task (tolerances "
        "1e-12 QP, 1e-11 SQP): `jax.value_and_grad` of a tracking loss against central "
        "differences (h = 1e-6) along two directions, relative errors "
        + ", ".join(f"{e:.1e}" for e in loop["rel_errors"])
        + f"; the loop {loop['forward_s']:.2f} s, value and gradient "
        f"{loop['value_and_grad_s']:.2f} s ({loop['value_and_grad_s'] / loop['forward_s']:.1f}x).",
    ]
    with open(os.path.join(args.out, "sqp.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
