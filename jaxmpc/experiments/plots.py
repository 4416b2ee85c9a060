"""The paper's figures: trajectory, position error, cost and inputs, controllers overlaid."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .metrics import position_errors, stage_costs  # noqa: E402

COLORS = {
    "ideal": "tab:green",
    "ideal (soft)": "tab:olive",
    "time-triggered": "tab:red",
    "time-triggered (soft)": "tab:purple",
    "smooth": "tab:blue",
}


def task_figure(runs, task, setup, path) -> str:
    """Write the 6-panel comparison figure of one task to `path` (PNG); returns the path."""
    delta = setup.spec.delta
    Q, R = np.asarray(setup.params.Q), np.asarray(setup.params.R)
    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5), constrained_layout=True)
    ax_path, ax_err, ax_cost = axes[0]
    ax_path.plot(*task.path.T, "k--", lw=1.2, label="reference")
    for run in runs:
        xs = np.asarray(run.trajectory.xs)
        label = f"{run.controller}" + (f" (m={run.delay})" if run.delay else "")
        color = COLORS[run.controller]
        t = np.arange(xs.shape[0]) * delta
        ax_path.plot(xs[:, 0], xs[:, 1], color=color, label=label)
        ax_err.semilogy(
            t, position_errors(run.trajectory, task.reference) + 1e-12, color=color, label=label
        )
        ax_cost.semilogy(
            t[:-1],
            stage_costs(run.trajectory, task.reference, Q, R) + 1e-12,
            color=color,
            label=label,
        )
        us = np.asarray(run.trajectory.us)
        for j in range(3):
            axes[1, j].step(t[:-1], us[:, j], where="post", color=color, label=label)
    ax_path.plot(*task.x0[:2], "ko", ms=5)
    ax_path.set(
        xlabel="x (m)", ylabel="y (m)", title=f"{task.name}: end-effector path", aspect="equal"
    )
    ax_err.set(xlabel="time (s)", ylabel="position error (m)", title="position error")
    ax_cost.set(xlabel="time (s)", ylabel="stage cost", title="cost function value")
    u_max = float(np.asarray(setup.params.u_upper)[0])
    for j in range(3):
        ax = axes[1, j]
        ax.axhline(u_max, color="grey", lw=0.8, ls=":")
        ax.axhline(-u_max, color="grey", lw=0.8, ls=":")
        ax.set(xlabel="time (s)", ylabel=f"omega_{j + 1} (rad/s)", title=f"control input {j + 1}")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
