"""Cost of a gradient relative to the forward solve: one MPC tick and one closed-loop episode.

Run from the repo root: ``python benchmarks/gradients.py`` (``--quick`` skips the episode).
Writes benchmarks/results/gradients.json and gradients.md. Each case checks its gradient
against a central difference first, times compilation apart from running, and blocks on results.
"""

import argparse
import json
import os
import platform
import sys

import jax

jax.config.update("jax_enable_x64", True)  # benchmark script only

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from jaxmpc.arm import tasks  # noqa: E402
from jaxmpc.control import smooth_mpc  # noqa: E402
from jaxmpc.gradients import check_gradient, ocp_solution  # noqa: E402
from jaxmpc.mpc import cold_guess  # noqa: E402
from jaxmpc.plants.analytic import analytic_arm_plant  # noqa: E402
from jaxmpc.report import markdown_table, time_call  # noqa: E402
from jaxmpc.tuning import (  # noqa: E402
    TunableWeights,
    closed_loop_objective,
    make_tuning_task,
    tracking_loss,
)

RESULTS = os.path.join(os.path.dirname(__file__), "results")


def _time(fn, *args, repeats):
    """`(compile_s, median_s)` of `fn(*args)` (`report.time_call`: first call, then repeats)."""
    timing = time_call(fn, *args, repeats=repeats)
    return timing["compile_s"], timing["median_s"]


def tick_case(horizon, repeats):
    task = tasks.reaching_task(steps=4, horizon=horizon)
    setup = tasks.arm_setup(task.reference, horizon=horizon, bound_samples=2000)
    spec, params = setup.spec, setup.params
    x0 = jnp.asarray(task.x0)
    guess = cold_guess(spec, params, x0)
    w = jnp.asarray(np.random.default_rng(0).normal(size=(horizon, 3)))

    def f(theta):
        p = theta.apply(params)
        return jnp.sum(w * ocp_solution(spec, p, x0, guess).plan.us)

    theta = TunableWeights.from_params(params)
    forward = jax.jit(f)
    reverse = jax.jit(jax.value_and_grad(f))
    jac_params = jax.jit(jax.jacrev(lambda p: ocp_solution(spec, p, x0, guess).plan.us))
    check = check_gradient(forward, theta, jax.random.key(0), h=1e-5)
    cf, tf = _time(forward, theta, repeats=repeats)
    cr, tr = _time(reverse, theta, repeats=repeats)
    cj, tj = _time(jac_params, params, repeats=repeats)
    return {
        "case": f"ocp_tick_N{horizon}_nx5_nu3",
        "fd_rel_error": float(check.rel_error),
        "forward_ms": 1e3 * tf,
        "value_and_grad_ms": 1e3 * tr,
        "grad_ratio": tr / tf,
        "jacrev_plan_wrt_all_params_ms": 1e3 * tj,
        "jacrev_ratio": tj / tf,
        "compile_forward_s": cf,
        "compile_grad_s": cr,
    }


def episode_case(steps, horizon, seeds, repeats):
    task = tasks.tracking_task(steps=steps, horizon=horizon, duration=steps * 0.1)
    setup = tasks.arm_setup(task.reference, eta_1=0.005, horizon=horizon, bound_samples=2000)
    controller = smooth_mpc(setup.spec, 3, tube="none")
    plant = analytic_arm_plant(setup.spec.delta)
    tt = make_tuning_task(plant, task.x0, setup.params, range(seeds), steps, 0.005)
    objective = closed_loop_objective(controller, tt, tracking_loss)
    theta = TunableWeights.from_params(setup.params)
    forward = jax.jit(objective)
    reverse = jax.jit(jax.value_and_grad(objective))
    check = check_gradient(forward, theta, jax.random.key(0), h=1e-5, mode="reverse")
    cf, tf = _time(forward, theta, repeats=repeats)
    cr, tr = _time(reverse, theta, repeats=repeats)
    return {
        "case": f"episode_smooth_T{steps}_N{horizon}_x{seeds}",
        "fd_rel_error": float(check.rel_error),
        "forward_ms": 1e3 * tf,
        "value_and_grad_ms": 1e3 * tr,
        "grad_ratio": tr / tf,
        "compile_forward_s": cf,
        "compile_grad_s": cr,
    }


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    rows = [tick_case(n, args.repeats) for n in (10, 20, 30)]
    for row in rows:
        print(json.dumps(row))
    if not args.quick:
        rows.append(episode_case(30, 10, 2, max(1, args.repeats // 2)))
        print(json.dumps(rows[-1]))
    write(rows)


def write(rows):
    """Write `rows` to results/gradients.json and gradients.md."""
    meta = {
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "machine": platform.platform(),
        "cpus": os.cpu_count(),
    }
    os.makedirs(RESULTS, exist_ok=True)
    with open(os.path.join(RESULTS, "gradients.json"), "w") as fh:
        json.dump({"meta": meta, "rows": rows}, fh, indent=2)
    lines = [
        "# Gradient cost (float64, CPU)",
        "",
        f"jax {meta['jax']} on {meta['backend']}, {meta['cpus']} cpus. `grad_ratio` = "
        "value_and_grad time / forward time (median of runs, compilation excluded).",
        "",
    ]
    columns = [
        ("case", "case"),
        ("FD rel. error", lambda r: f"{r['fd_rel_error']:.1e}"),
        ("forward ms", lambda r: f"{r['forward_ms']:.2f}"),
        ("value+grad ms", lambda r: f"{r['value_and_grad_ms']:.2f}"),
        ("ratio", lambda r: f"{r['grad_ratio']:.2f}"),
        (
            "compile fwd / grad s",
            lambda r: f"{r['compile_forward_s']:.1f} / {r['compile_grad_s']:.1f}",
        ),
    ]
    lines += markdown_table(rows, columns).splitlines()
    ticks = [r for r in rows if "jacrev_ratio" in r]
    lines += ["", "Full Jacobian of the plan w.r.t. every MPCParams leaf (jacrev):", ""]
    lines += [
        f"- {r['case']}: {r['jacrev_plan_wrt_all_params_ms']:.2f} ms "
        f"({r['jacrev_ratio']:.1f}x forward)"
        for r in ticks
    ]
    with open(os.path.join(RESULTS, "gradients.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
