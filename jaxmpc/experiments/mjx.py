"""The paper's Section V on the MuJoCo/MJX plant: the kinematic MPC against real dynamics.

The controller's model is the kinematic arm of `tasks.arm_setup` (RK4 of `arm.vector_field`
with the MJX arm's link lengths); the plant is `plants.mjx` (rigid-body dynamics, velocity
servos with lag, gravity on an uncompensated payload). The one-step mismatch between the two,

    innovation_t = || x_t - F(x_{t-1}, u_{t-1}) ||_2      (full state, as the controllers'
                                                         `StepInfo.innovation` measures it)

is what the tube must absorb: `eta_w = eta_1 + sup ||exact - F||` in `MPCParams`. The tube
bounds the ANGLE deviation, and the angles evolve on their own (`th+ = th + delta u`, the gain
`K = K_r S` reads only the angles), so the part of the innovation that drives the tube is its
angle part `||th_t - th_{t-1} - delta u_{t-1}||`; the position part is `J` times it (the
measured position is the forward kinematics of the angles). `run_mjx_task(..., eta_1=None)`
measures both along a smooth-MPC calibration run and sets `eta_1 = MISMATCH_MARGIN * (largest
angle innovation)` before the runs that are reported.

Arms: `"paper"` (the paper-scaled MJCF, the paper's tasks) and `"ur5"` (the real UR5
geometry: the paper's start and goal ANGLES, positions from the UR5 links; tracking follows
the paper-arm reference's angle trajectory, positions recomputed by UR5 forward kinematics).
The MPC problem (weights, angle and speed bounds, horizon) is the paper's on both arms.
"""

import functools
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import codegen
from ..arm import model as kin
from ..arm.tasks import Task, arm_setup, reaching_task, tracking_task
from ..report import time_call
from ..simulate import sample_disturbance, simulate
from .metrics import episode_metrics
from .paper import PAPER_CONTROLLERS, PAPER_DELAYS, Run, make_controller

ARMS = ("paper", "ur5")
# The paper's additive disturbance bound; applied to the plant's angles (MJX ignores w[:2]).
DISTURBANCE_ETA = 0.001
DEFAULT_ETAS = (1e-3, 2e-3, 3e-3, 4e-3, 5e-3, 6e-3)
# eta_1 = MISMATCH_MARGIN * (largest one-step angle innovation of the calibration run); the
# margin covers the other controllers' runs (their inputs, hence the servo lag, differ).
MISMATCH_MARGIN = 1.2


@functools.cache
def mjx_plant(arm: str):
    """The MJX `Plant` of `arm` ("paper" or "ur5"); loaded once per process."""
    from ..plants import mjx

    if arm not in ARMS:
        raise ValueError(f"arm must be one of {ARMS}, got {arm!r}")
    return mjx.paper_arm_plant() if arm == "paper" else mjx.ur5_plant()


@functools.cache
def arm_lengths(arm: str) -> tuple[float, ...]:
    """Link lengths (m) of the loaded MJX arm, read off its MJCF by `load_arm`."""
    from ..plants import mjx

    if arm not in ARMS:
        raise ValueError(f"arm must be one of {ARMS}, got {arm!r}")
    loaded = mjx.paper_arm() if arm == "paper" else mjx.ur5_arm()
    return tuple(float(v) for v in loaded.lengths)


def mjx_task(task_name: str, arm: str = "paper", steps: int = 300, horizon: int = 30) -> Task:
    """The task on `arm`: the paper's tasks, or on the UR5 their angle trajectories with
    positions from the UR5 links (`reference: (steps + horizon + 1, 5)`)."""
    lengths = arm_lengths(arm)
    if task_name == "reaching":
        task = reaching_task(steps, horizon, lengths=None if arm == "paper" else lengths)
    elif task_name == "tracking":
        task = tracking_task(steps, horizon)
        if arm != "paper":
            params = kin.ArmParams(jnp.asarray(lengths, jnp.float64))
            ref = np.asarray(
                jax.vmap(kin.state_from_angles, (0, None))(
                    jnp.asarray(task.reference[:, 2:]), params
                )
            )
            task = task._replace(x0=ref[0], reference=ref, path=ref[:, :2])
    else:
        raise ValueError(f"task must be 'reaching' or 'tracking', got {task_name!r}")
    return task._replace(name=f"{task_name} ({arm} arm, MJX)")


def fk_inconsistency(xs, lengths) -> float:
    """Largest `|p - sum l (cos th, sin th)|` over the measured states `xs: (T, 5)`."""
    xs = np.asarray(xs, dtype=float)
    lengths = np.asarray(lengths, dtype=float)
    fk = kin.planar_tip(xs[:, 2:], lengths)
    return float(np.max(np.abs(xs[:, :2] - fk)))


def mismatch_stats(traj, delta: float = kin.PAPER_DELTA) -> dict:
    """One-step innovation `||x_t - F(x_{t-1}, u_{t-1})||` along a run (t >= 1), its largest
    angle part `max ||th_t - th_{t-1} - delta u_{t-1}||` (F is exact on the angles) and the
    sample where the largest innovation occurs."""
    innovation = np.asarray(traj.info.innovation)[1:]
    xs, us = np.asarray(traj.xs), np.asarray(traj.us)
    angles = np.linalg.norm(xs[1:, 2:] - xs[:-1, 2:] - delta * us, axis=1)
    return {
        "max": float(np.max(innovation)),
        "argmax": int(np.argmax(innovation)) + 1,
        "angles_max": float(np.max(angles)),
        "p99": float(np.percentile(innovation, 99)),
        "median": float(np.median(innovation)),
        "mean": float(np.mean(innovation)),
    }


def mjx_metrics(traj, task: Task, setup, lengths) -> dict:
    """`metrics.episode_metrics` plus the MJX-specific checks of one run."""
    info = traj.info
    statuses = np.asarray(info.status)[np.asarray(info.solved)]
    return {
        **episode_metrics(traj, task.reference, setup.params, setup.spec.delta),
        "mismatch": mismatch_stats(traj),
        "fk_inconsistency": fk_inconsistency(traj.xs, lengths),
        "tube_unsettled_solves": int(np.sum(statuses == 7)),
        "tube_violated_samples": int(np.sum(np.asarray(info.tube_violated))),
        "disturbance_exceeded_samples": int(np.sum(np.asarray(info.disturbance_exceeded))),
        "max_abs_input": float(np.max(np.abs(np.asarray(traj.us)))),
        "nonfinite_states": int(np.sum(~np.isfinite(np.asarray(traj.xs)))),
    }


def mjx_closed_loop(controller, plant):
    """The jitted closed loop `(x0, w, params, plant_params) -> Trajectory` on `plant`."""
    return codegen.jit(
        lambda x0, w, params, plant_params: simulate(
            controller, plant, x0, w, params, plant_params=plant_params
        )
    )


def mjx_arm_setup(reference, **kwargs):
    """`tasks.arm_setup(reference, **kwargs)` for a loop on an MJX plant: the same problem and
    tube, but `MPCSpec.linear_rows_checked = False`, so it reports "estimated". `arm_setup`
    probes the angle rows against the exact kinematic plant; MuJoCo's dynamics (servo lag,
    payload) are not that plant and were not probed."""
    setup = arm_setup(reference, **kwargs)
    return setup._replace(spec=setup.spec._replace(linear_rows_checked=False))


def with_eta_1(setup, eta_1: float):
    """`setup` with the tube's disturbance bound replaced: `eta_w = eta_1 + mismatch`. A
    calibrated `eta_1` (as the MJX runs set it) is an estimate, so the tube is no longer called
    proven (`MPCSpec.linear_rows_checked = False`)."""
    eta_w = jnp.asarray(eta_1 + setup.mismatch, setup.params.eta_w.dtype)
    spec = setup.spec._replace(linear_rows_checked=False)
    return setup._replace(spec=spec, params=setup.params._replace(eta_w=eta_w), eta_1=float(eta_1))


def run_mjx_task(
    task_name: str,
    arm: str = "paper",
    controllers=PAPER_CONTROLLERS,
    steps: int = 300,
    eta_1: float | None = None,
    seed: int = 0,
    delays: dict | None = None,
    tube: str = "robust",
    horizon: int = kin.PAPER_HORIZON,
    disturbance_eta: float = DISTURBANCE_ETA,
    plant_params=None,
    repeats: int = 1,
    loops: dict | None = None,
    progress=None,
) -> tuple[list[Run], Task, object, dict]:
    """Run `task_name` on the MJX `arm` with each controller; `(runs, task, setup, calib)`.

    `eta_1=None` measures the mismatch: a smooth-MPC run with `eta_1 = disturbance_eta`
    (`calib["mismatch"]`), then `eta_1 = MISMATCH_MARGIN * calib["mismatch"]["angles_max"]`.
    The plant gets a seeded `uniform_ball` disturbance of radius `disturbance_eta` on its
    angles. `loops` caches compiled closed loops (keyed by controller, arm, steps, horizon);
    runs use float64 (`jax_enable_x64` must be on). Each `Run.metrics` is `mjx_metrics`.
    """
    delays = {**PAPER_DELAYS, **(delays or {})}
    plant = mjx_plant(arm)
    plant_params = plant.params if plant_params is None else plant_params
    lengths = arm_lengths(arm)
    task = mjx_task(task_name, arm, steps, horizon)
    # The MJX plant is not the model and was not probed, and eta_1 is calibrated: the same
    # tube, reported "estimated" (`MPCSpec.linear_rows_checked`).
    setup = mjx_arm_setup(
        task.reference, eta_1=disturbance_eta, horizon=horizon, lengths=lengths, seed=seed
    )
    loops = {} if loops is None else loops
    w = sample_disturbance(
        jax.random.key(seed), "uniform_ball", disturbance_eta, steps, kin.NX, jnp.float64
    )
    x0 = jnp.asarray(task.x0)

    def loop(name):
        controller = make_controller(name, setup.spec, delays[name], tube)
        key = (controller.name, arm, steps, horizon)
        if key not in loops:
            loops[key] = mjx_closed_loop(controller, plant)
        return controller, loops[key]

    calib = {"eta_1": eta_1, "measured": eta_1 is None}
    if eta_1 is None:
        if progress is not None:
            progress(f"{task.name}: calibrating eta_1 (smooth)")
        _, fn = loop("smooth")
        traj = fn(x0, w, setup.params, plant_params)
        calib["mismatch"] = mismatch_stats(traj)
        eta_1 = MISMATCH_MARGIN * calib["mismatch"]["angles_max"]
        calib["eta_1"] = eta_1
    setup = with_eta_1(setup, eta_1)
    runs = []
    for name in controllers:
        controller, fn = loop(name)
        if progress is not None:
            progress(f"{task.name}: {controller.name}")
        timing = time_call(fn, x0, w, setup.params, plant_params, repeats=repeats)
        traj = fn(x0, w, setup.params, plant_params)
        metrics = mjx_metrics(traj, task, setup, lengths)
        timing = {**timing, "whole_run_s": timing["median_s"]}
        runs.append(Run(name, controller.delay, traj, metrics, timing))
    return runs, task, setup, calib


SUMMARY_KEYS = (
    "final_position_error",
    "tracking_rmse",
    "accumulated_cost",
    "settling_time_s",
    "state_violation_samples",
    "input_violation_samples",
    "saturated_samples",
    "tube_unsettled_solves",
    "tube_violated_samples",
    "disturbance_exceeded_samples",
    "fk_inconsistency",
)


def summary_rows(runs: list[Run], task: Task, arm: str) -> list[dict]:
    """One flat row per run (for JSON/markdown tables)."""
    rows = []
    for run in runs:
        row = {"arm": arm, "task": task.name.split(" ")[0], "controller": run.controller}
        row["delay"] = run.delay
        row.update({k: run.metrics[k] for k in SUMMARY_KEYS})
        row["max_innovation"] = run.metrics["mismatch"]["max"]
        row["run_s"] = run.timing["median_s"]
        row["compile_s"] = run.timing["compile_s"]
        rows.append(row)
    return rows


def eta_scan(runs_setup, task: Task, arm: str, etas, loops: dict, seed: int = 0, steps=None):
    """Smooth-MPC runs at each `eta_1` in `etas` (the compiled loop is reused: `eta_w` is a
    traced parameter); one row per value."""
    plant = mjx_plant(arm)
    steps = task.steps if steps is None else steps
    controller = make_controller("smooth", runs_setup.spec, PAPER_DELAYS["smooth"])
    key = (controller.name, arm, steps, runs_setup.spec.horizon)
    if key not in loops:
        loops[key] = mjx_closed_loop(controller, plant)
    w = sample_disturbance(
        jax.random.key(seed), "uniform_ball", DISTURBANCE_ETA, steps, kin.NX, jnp.float64
    )
    rows = []
    for eta in etas:
        setup = with_eta_1(runs_setup, float(eta))
        traj = loops[key](jnp.asarray(task.x0), w, setup.params, plant.params)
        m = mjx_metrics(traj, task, setup, arm_lengths(arm))
        statuses = np.asarray(traj.info.status)[np.asarray(traj.info.solved)]
        rows.append(
            {
                "eta_1": float(eta),
                "max_tube_radius": float(np.max(np.asarray(traj.info.tube_radius))),
                "status_counts": {int(s): int(np.sum(statuses == s)) for s in np.unique(statuses)},
                **{k: m[k] for k in ("final_position_error", "tracking_rmse", "fallbacks")},
                "disturbance_exceeded_samples": m["disturbance_exceeded_samples"],
                "tube_violated_samples": m["tube_violated_samples"],
            }
        )
    return rows


def mjx_task_figure(runs, task: Task, setup, path, extra=()) -> str:
    """`plots.task_figure` of `runs`, plus `extra` runs `(label, Run)` drawn dashed."""
    import matplotlib.pyplot as plt

    from .metrics import position_errors
    from .plots import COLORS, task_figure

    task_figure(runs, task, setup, path)
    if not extra:
        return str(path)
    # Redraw with the extra runs on the path and error panels.
    fig, (ax_path, ax_err) = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    ax_path.plot(*task.path.T, "k--", lw=1.2, label="reference")
    labelled = [(f"{r.controller} (m={r.delay})", r, "-") for r in runs]
    for label, run, style in labelled + [(label, run, ":") for label, run in extra]:
        xs = np.asarray(run.trajectory.xs)
        t = np.arange(xs.shape[0]) * setup.spec.delta
        color = COLORS[run.controller]
        ax_path.plot(xs[:, 0], xs[:, 1], style, color=color, label=label)
        errors = position_errors(run.trajectory, task.reference)
        ax_err.semilogy(t, errors + 1e-12, style, color=color, label=label)
    ax_path.set(xlabel="x (m)", ylabel="y (m)", title=task.name, aspect="equal")
    ax_err.set(xlabel="time (s)", ylabel="position error (m)", title="position error")
    for ax in (ax_path, ax_err):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    extra_path = str(path).replace(".png", "_eta.png")
    fig.savefig(extra_path, dpi=110)
    plt.close(fig)
    return str(path)


def run_mjx_experiments(
    out, steps=300, arms=ARMS, tasks=("reaching", "tracking"), etas=DEFAULT_ETAS, seed=0
) -> dict:
    """Both tasks x three controllers per arm, the eta_1 scan, figures, JSON and Markdown
    written to the folder `out` (`jaxmpc mjx`); float64 (`jax_enable_x64` must be on)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"steps": steps, "seed": seed, "results": []}
    for arm in arms:
        loops = {}
        for task_name in tasks:
            start = time.perf_counter()
            runs, task, setup, calib = run_mjx_task(
                task_name, arm, steps=steps, seed=seed, loops=loops, progress=print
            )
            etas = [*list(etas), calib["eta_1"], calib["mismatch"]["max"]]
            scan = eta_scan(setup, task, arm, etas, loops, seed)
            smooth_default, *_ = run_mjx_task(
                task_name, arm, ("smooth",), steps, DISTURBANCE_ETA, seed, loops=loops
            )[0]
            extra = [(f"smooth (m=3), eta_1={DISTURBANCE_ETA:g}", smooth_default)]
            fig = mjx_task_figure(runs, task, setup, out / f"mjx_{arm}_{task_name}.png", extra)
            entry = {
                "arm": arm,
                "task": task_name,
                "lengths": arm_lengths(arm),
                "eta_1": calib["eta_1"],
                "calibration_mismatch": calib.get("mismatch"),
                "eta_H": setup.eta_H,
                "model_mismatch": setup.mismatch,
                "rows": summary_rows(runs, task, arm),
                "smooth_at_default_eta": summary_rows([smooth_default], task, arm)[0],
                "mismatch_per_run": {r.controller: r.metrics["mismatch"] for r in runs},
                "eta_scan": scan,
                "figure": fig,
                "wall_s": time.perf_counter() - start,
            }
            report["results"].append(entry)
            print(json.dumps(entry, indent=1, default=float), flush=True)
            (out / "mjx_results.json").write_text(json.dumps(report, indent=1, default=float))
    (out / "mjx_results.md").write_text(results_markdown(report))
    return report


def results_markdown(report: dict) -> str:
    """The tables of `main`'s report."""
    lines = [f"# MJX closed-loop results ({report['steps']} samples, seed {report['seed']})", ""]
    cols = ("controller", "delay", "final_position_error", "tracking_rmse", "accumulated_cost")
    cols += ("settling_time_s", "state_violation_samples", "saturated_samples")
    cols += ("tube_unsettled_solves", "tube_violated_samples")
    cols += ("disturbance_exceeded_samples", "max_innovation", "fk_inconsistency")
    for e in report["results"]:
        lines += [
            f"## {e['arm']} arm, {e['task']} (eta_1 = {e['eta_1']:.4g}, measured)",
            "",
            f"Calibration innovation (smooth at eta_1 = 1e-3): {e['calibration_mismatch']}",
            "",
            "| " + " | ".join(cols) + " |",
            "|" + "---|" * len(cols),
        ]
        for row in [*e["rows"], {**e["smooth_at_default_eta"], "controller": "smooth@1e-3"}]:
            cells = [f"{row[c]:.4g}" if isinstance(row[c], float) else str(row[c]) for c in cols]
            lines.append("| " + " | ".join(cells) + " |")
        lines += ["", "| eta_1 | max radius | statuses | final error | RMSE | fallbacks |"]
        lines.append("|---|---|---|---|---|---|")
        for s in e["eta_scan"]:
            lines.append(
                f"| {s['eta_1']:.4g} | {s['max_tube_radius']:.4g} | {s['status_counts']} | "
                f"{s['final_position_error']:.4g} | {s['tracking_rmse']:.4g} | {s['fallbacks']} |"
            )
        lines.append("")
    return "\n".join(lines)
