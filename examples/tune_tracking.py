"""Tune the smooth MPC's weights on the tracking task by gradient descent through the episode.

    python examples/tune_tracking.py            # short episodes (60 steps, N = 10), ~3 min CPU
    python examples/tune_tracking.py --full     # the paper's sizes (300 steps, N = 30)

Trains `TunableWeights` (log-diagonal Q and R) with optax.adam on the mean squared
end-effector tracking error over a few disturbance seeds, then compares the tracking error
before and after on HELD-OUT seeds. Writes the loss curve to `--out` (PNG) and a JSON summary.
"""

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

from jaxmpc.arm import tasks  # noqa: E402
from jaxmpc.control import smooth_mpc  # noqa: E402
from jaxmpc.plants.analytic import analytic_arm_plant  # noqa: E402
from jaxmpc.tuning import (  # noqa: E402
    TunableWeights,
    closed_loop_objective,
    make_tuning_task,
    tracking_loss,
    tune,
)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="paper sizes: 300 steps, N = 30")
    parser.add_argument("--iterations", type=int, default=12)
    parser.add_argument("--lr", type=float, default=0.3)
    parser.add_argument("--eta-1", type=float, default=0.005)
    parser.add_argument("--train-seeds", type=int, default=3)
    parser.add_argument("--test-seeds", type=int, default=16)
    parser.add_argument("--out", default="examples/out/tune_tracking.png")
    args = parser.parse_args(argv)
    steps, horizon, duration = (300, 30, 20.0) if args.full else (60, 10, 6.0)
    start = time.perf_counter()

    task = tasks.tracking_task(steps=steps, horizon=horizon, duration=duration)
    setup = tasks.arm_setup(task.reference, eta_1=args.eta_1, horizon=horizon)
    # tube="none": the robust tube's tightening has NaN derivatives (tube.py, see the docs).
    controller = smooth_mpc(setup.spec, 3, tube="none")
    plant = analytic_arm_plant(setup.spec.delta)
    train = make_tuning_task(
        plant, task.x0, setup.params, range(args.train_seeds), steps, args.eta_1
    )
    test = make_tuning_task(
        plant, task.x0, setup.params, range(1000, 1000 + args.test_seeds), steps, args.eta_1
    )

    result = tune(
        controller, train, tracking_loss, optimizer=optax.adam(args.lr), steps=args.iterations
    )
    held_out = jax.jit(closed_loop_objective(controller, test, tracking_loss))
    before_theta = TunableWeights.from_params(setup.params)
    before, after = float(held_out(before_theta)), float(held_out(result.theta))
    rmse_before, rmse_after = np.sqrt(before), np.sqrt(after)
    summary = {
        "steps": steps,
        "horizon": horizon,
        "iterations": args.iterations,
        "train_loss": [float(v) for v in result.history],
        "held_out_mse_before": before,
        "held_out_mse_after": after,
        "held_out_rmse_before": float(rmse_before),
        "held_out_rmse_after": float(rmse_after),
        "rmse_reduction_percent": float(100 * (1 - rmse_after / rmse_before)),
        "tuned_Q_diag": np.exp(np.asarray(result.theta.log_q)).tolist(),
        "tuned_R_diag": np.exp(np.asarray(result.theta.log_r)).tolist(),
        "wall_s": time.perf_counter() - start,
    }
    print(json.dumps(summary, indent=2))
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(os.path.splitext(args.out)[0] + ".json", "w") as fh:
        json.dump(summary, fh, indent=2)
    _plot(result.history, summary, args.out)


def _plot(history, summary, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.5))
    ax1.semilogy(np.asarray(jnp.asarray(history)), marker="o")
    ax1.set(xlabel="adam step", ylabel="train loss (mean sq. tracking error)", title="tuning")
    ax2.bar(
        ["before", "after"],
        [summary["held_out_rmse_before"], summary["held_out_rmse_after"]],
        color=["tab:gray", "tab:blue"],
    )
    ax2.set(ylabel="held-out tracking RMSE", title="held-out seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
