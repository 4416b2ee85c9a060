"""A table and a figure of closed loops on any plant: `summary` and `plot_run`.

    runs = {"ideal": traj_ideal, "smooth": traj_smooth}     # name -> simulate.Trajectory
    table = jaxmpc.summary(runs, problem)                    # .rows (dicts), .table (Markdown)
    fig = jaxmpc.plot_run(runs, problem, path="run.png")     # states, inputs, tube, statuses

`runs` maps a controller's name to its `simulate.Trajectory` (`xs: (T + 1, nx)`, `us: (T, nu)`,
`info` a `StepInfo` of `(T,)` leaves), all of the same `problem` (a `problem.Problem`, or
anything with its `spec: MPCSpec` and `params: MPCParams`): its references, bounds, weights
and sample time `spec.delta` are what the runs are measured against. The metrics are
`experiments.metrics.plant_metrics`'s; `summary` adds the cost relative to the ideal MPC's
(the run named `ideal`, else the first) and names the solve statuses
(`solvers.status.CODES`). Numpy and matplotlib only: nothing here compiles.
"""

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

from .. import _checks as checks
from ..report import markdown_table
from ..simulate import Trajectory
from ..solvers.status import CODES
from .metrics import plant_metrics

COLUMNS = (
    ("controller", "controller"),
    ("cost", "accumulated_cost"),
    ("cost / ideal", "cost_ratio"),
    ("max state violation", "max_state_violation"),
    ("max input violation", "max_input_violation"),
    ("solve statuses", "status_names"),
    ("final error", "final_error"),
)
"""The columns of `RunSummary.table`: `(label, key of a row)`."""


class RunSummary(NamedTuple):
    """`summary`'s result: `rows`, one dict per run in `runs`' order (`controller`, `steps`,
    the `plant_metrics` keys, `cost_ratio` against `reference`'s cost, `status_names` such as
    `"SOLVED: 20, TUBE_UNSETTLED: 2"`); `table`, those rows as Markdown (`COLUMNS`);
    `reference`: the run the costs are relative to."""

    rows: list[dict]
    table: str
    reference: str


def status_names(statuses: Mapping[int, int]) -> str:
    """`{code: count}` as `"NAME: count, ..."` in code order (`solvers.status.CODES`)."""
    names = {code: CODES[code][0] if code in CODES else f"status {code}" for code in statuses}
    return ", ".join(f"{names[c]}: {statuses[c]}" for c in sorted(statuses)) or "none"


def _check_runs(runs, problem) -> None:
    if not isinstance(runs, Mapping):
        raise TypeError(
            f"runs: expected a dict of controller name -> jaxmpc.Trajectory, got "
            f"{type(runs).__name__}"
        )
    if not runs:
        raise ValueError("runs: expected at least one controller name -> jaxmpc.Trajectory")
    spec = getattr(problem, "spec", None)
    if spec is None or getattr(problem, "params", None) is None:
        raise TypeError(
            "problem: expected a jaxmpc.Problem (its spec and params), got "
            f"{type(problem).__name__}"
        )
    for name, traj in runs.items():
        if not isinstance(traj, Trajectory):
            raise TypeError(
                f"runs[{name!r}]: expected a jaxmpc.Trajectory, got {type(traj).__name__}"
            )
        xs, us = np.shape(traj.xs), np.shape(traj.us)
        if len(xs) != 2 or xs[1] != spec.nx or us != (xs[0] - 1, spec.nu):
            raise ValueError(
                f"runs[{name!r}]: expected xs: (T + 1, {spec.nx}) and us: (T, {spec.nu}) "
                f"(problem.spec.nx, nu), got {xs} and {us}"
            )


def summary(runs: Mapping[str, Trajectory], problem: Any, rows=None) -> RunSummary:
    """One row of metrics per run (module docstring): `rows` are the state rows of the
    tracking error (default all)."""
    _check_runs(runs, problem)
    out = []
    for name, traj in runs.items():
        metrics = plant_metrics(traj, problem.params, problem.spec.delta, rows)
        row = {"controller": name, "steps": int(np.shape(traj.us)[0]), **metrics}
        row["status_names"] = status_names(metrics["statuses"])
        out.append(row)
    reference = "ideal" if "ideal" in runs else next(iter(runs))
    base = next(r["accumulated_cost"] for r in out if r["controller"] == reference)
    for row in out:
        row["cost_ratio"] = row["accumulated_cost"] / base if base > 0 else float("nan")
    return RunSummary(out, markdown_table(out, COLUMNS), reference)


def _panels(nx: int, nu: int, ncols: int):
    """A `Figure` (not registered with pyplot: nothing global) and its `nx + nu + 2` axes."""
    from matplotlib.figure import Figure

    count = nx + nu + 2
    ncols = min(ncols, count)
    nrows = -(-count // ncols)
    fig = Figure(figsize=(4.6 * ncols, 2.9 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for ax in axes.flat[count:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:count])


def _bounds(ax, lower: float, upper: float) -> None:
    for value in (lower, upper):
        if np.isfinite(value):
            ax.axhline(value, color="grey", lw=0.9, ls=":")


def plot_run(
    runs: Mapping[str, Trajectory],
    problem: Any,
    path=None,
    state_names=None,
    input_names=None,
    ncols: int = 3,
):
    """A figure of `runs` (module docstring), the controllers overlaid in one colour each:
    one panel per state (its bounds dotted, the reference dashed, and where a run has a tube
    the band `nominal +- tube_radius` on the tube's rows, `spec.nonlinear_rows`), one per input
    (bounds dotted), the tube radius `StepInfo.tube_radius` over time, and the solve statuses
    (one row of markers per run at the samples where a solve started). `state_names: (nx,)`,
    `input_names: (nu,)` label the panels. Written to `path` (PNG, ...) when given; returns
    the matplotlib `Figure`."""
    _check_runs(runs, problem)
    from matplotlib import rcParams

    checks.integer("ncols", ncols, 1)
    spec, params = problem.spec, problem.params
    nx, nu, delta = spec.nx, spec.nu, spec.delta
    state_names = state_names or [f"x[{i}]" for i in range(nx)]
    input_names = input_names or [f"u[{j}]" for j in range(nu)]
    if len(state_names) != nx or len(input_names) != nu:
        raise ValueError(
            f"state_names, input_names: expected {nx} and {nu} names, got {len(state_names)} "
            f"and {len(input_names)}"
        )
    fig, axes = _panels(nx, nu, ncols)
    x_lo, x_hi = np.asarray(params.x_lower), np.asarray(params.x_upper)
    u_lo, u_hi = np.asarray(params.u_lower), np.asarray(params.u_upper)
    tube_rows = range(nx) if spec.nonlinear_rows is None else spec.nonlinear_rows
    colors = rcParams["axes.prop_cycle"].by_key()["color"]
    ax_tube, ax_status = axes[nx + nu], axes[nx + nu + 1]
    seen = set()
    for k, (name, traj) in enumerate(runs.items()):
        color = colors[k % len(colors)]
        xs, us = np.asarray(traj.xs), np.asarray(traj.us)
        t = np.arange(xs.shape[0]) * delta
        info = traj.info
        radius = np.asarray(info.tube_radius, np.float64)
        nominal = np.asarray(info.nominal, np.float64)
        for i in range(nx):
            axes[i].plot(t, xs[:, i], color=color, label=name)
            if i in tube_rows and np.any(radius > 0):
                axes[i].fill_between(
                    t[:-1], nominal[:, i] - radius, nominal[:, i] + radius, color=color, alpha=0.15
                )
        for j in range(nu):
            axes[nx + j].step(t[:-1], us[:, j], where="post", color=color, label=name)
        ax_tube.plot(t[:-1], radius, color=color, label=name)
        solved = np.asarray(info.solved, bool)
        at, codes = t[:-1][solved], np.asarray(info.status)[solved]
        ax_status.scatter(at, np.full(at.shape, k), color=color, s=30, marker="|")
        bad = codes != 0
        ax_status.scatter(at[bad], np.full(int(bad.sum()), k), color="k", s=18, marker="x")
        seen |= {int(c) for c in codes}
    reference = np.asarray(params.reference)
    ref_t = np.arange(reference.shape[0]) * delta
    for i in range(nx):
        if reference.shape[0] > 1:
            axes[i].plot(ref_t, reference[:, i], "k--", lw=1.0, label="reference")
        else:
            axes[i].axhline(reference[0, i], color="k", ls="--", lw=1.0, label="reference")
        _bounds(axes[i], x_lo[i], x_hi[i])
        axes[i].set(title=state_names[i], xlabel="time (s)")
    for j in range(nu):
        _bounds(axes[nx + j], u_lo[j], u_hi[j])
        axes[nx + j].set(title=input_names[j], xlabel="time (s)")
    ax_tube.set(title="tube radius (StepInfo.tube_radius)", xlabel="time (s)")
    failed = sorted(c for c in seen if c != 0)
    names = ", ".join(CODES.get(c, (f"status {c}",))[0] for c in failed)
    ax_status.set(
        title=f"solves (x: {names})" if failed else "solves (all SOLVED)",
        xlabel="time (s)",
        yticks=range(len(runs)),
        yticklabels=list(runs),
        ylim=(-0.5, len(runs) - 0.5),
    )
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig
