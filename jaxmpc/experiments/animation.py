"""The arm in motion: the three controllers side by side on one task, as a GIF.

Each panel draws, at a subsample of the closed loop's samples, the arm's three links (from the
measured angles `th = x[2:]`, by the forward kinematics `p(th) = sum_i l_i (cos th_i, sin
th_i)`), the end-effector path so far (the measured position state `x[:2]`, as the figures),
the reference path and, for a controller with a tube, the end-effector image of the tube.

What the tube drawing is. The tube is a set in state space: `StepInfo.tube_radius = r` bounds
the angle deviation `||th - th*||` from the nominal angles `th*` (`StepInfo.nominal[2:]`). Its
image under the kinematics lies in the disc of radius `L r` around `p(th*)`, with `L =
sup_th ||J(th)||_2 = ||l||_2` the Lipschitz constant of `p` (attained where all links are
aligned). The disc is that bound, drawn to scale, not the reachable set itself.

Matplotlib only (the Agg backend: no display needed); frames are written by `PillowWriter`.
"""

from typing import NamedTuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from ..arm.model import PAPER_LENGTHS  # noqa: E402
from .plots import COLORS  # noqa: E402


class Panel(NamedTuple):
    """One controller's closed loop: `label`, `xs: (T + 1, 5)` measured states, `nominal:
    (T, 5)` nominal states and `tube_radius: (T,)` angle-tube radii (zeros without a tube)."""

    label: str
    color: str
    xs: np.ndarray
    nominal: np.ndarray
    tube_radius: np.ndarray


class ArmAnimation(NamedTuple):
    """`figure`, the `FuncAnimation`, `samples: (F,)` the closed-loop sample of each frame,
    `update(i)` draws frame `i` and returns its artists, and per panel the `links` (Line2D of
    the four joint points, base to end effector) and `tubes` (the disc patch)."""

    figure: object
    animation: FuncAnimation
    samples: np.ndarray
    update: object
    links: list
    tubes: list


def link_points(theta: np.ndarray, lengths) -> np.ndarray:
    """Joint points `(..., 4, 2)` of absolute link angles `theta: (..., 3)`: the base (origin),
    the two inner joints and the end effector (the cumulative sums of `l_i (cos, sin)(th_i)`)."""
    theta = np.asarray(theta, dtype=float)
    lengths = np.asarray(lengths, dtype=float)
    steps = lengths[..., None] * np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    base = np.zeros(theta.shape[:-1] + (1, 2))
    return np.concatenate([base, np.cumsum(steps, axis=-2)], axis=-2)


def kinematics_lipschitz(lengths) -> float:
    """`sup_th ||J(th)||_2 = ||l||_2`: the Lipschitz constant of the end-effector position in
    the angles (2-norms), the factor from the angle tube to its end-effector disc."""
    return float(np.linalg.norm(np.asarray(lengths, dtype=float)))


def panels_from_runs(runs) -> list[Panel]:
    """`Panel`s from the demo's `paper.Run`s (their trajectories, not recomputed)."""
    panels = []
    for run in runs:
        if run.controller.endswith("(soft)"):  # the paper's three side by side
            continue
        info = run.trajectory.info
        label = run.controller + (f" (m = {run.delay})" if run.delay else "")
        panels.append(
            Panel(
                label,
                COLORS.get(run.controller, "tab:blue"),
                np.asarray(run.trajectory.xs, dtype=float),
                np.asarray(info.nominal, dtype=float),
                np.asarray(info.tube_radius, dtype=float),
            )
        )
    return panels


def frame_samples(steps: int, frames: int) -> np.ndarray:
    """`frames` closed-loop samples `0..steps`, evenly spaced, first and last included."""
    if frames < 2:
        raise ValueError(f"frames must be at least 2, got {frames!r}")
    return np.unique(np.linspace(0, steps, min(frames, steps + 1)).round().astype(int))


def _panel_axes(ax, panel, path, limits, title):
    ax.plot(*np.asarray(path).T, "k--", lw=1.0, label="reference")
    ax.set(xlim=limits[0], ylim=limits[1], aspect="equal")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)
    (trace,) = ax.plot([], [], color=panel.color, lw=1.2, label="end-effector path")
    (links,) = ax.plot([], [], "-o", color="0.25", lw=2.5, ms=3.5, label="links")
    tube = Circle((0.0, 0.0), 0.0, fill=False, color="tab:orange", lw=1.2)
    ax.add_patch(tube)
    tube.set_visible(False)
    return trace, links, tube, ax.title


def arm_animation(
    panels: list[Panel],
    path: np.ndarray,
    lengths=PAPER_LENGTHS,
    frames: int = 60,
    delta: float = 0.1,
    title: str = "",
    figsize=(8.4, 4.6),
    dpi: int = 64,
) -> ArmAnimation:
    """Build the side-by-side animation of `panels` (one per controller, equal sample counts)
    over the reference `path: (K, 2)`; `frames` evenly spaced samples. Nothing is written."""
    if not panels:
        raise ValueError("panels must name at least one closed loop")
    steps = panels[0].xs.shape[0] - 1
    if any(p.xs.shape[0] - 1 != steps for p in panels):
        raise ValueError("panels must all have the same number of samples")
    samples = frame_samples(steps, frames)
    lip = kinematics_lipschitz(lengths)
    joints = [link_points(p.xs[samples, 2:5], lengths).reshape(-1, 2) for p in panels]
    points = np.concatenate([np.asarray(path)] + [p.xs[:, :2] for p in panels] + joints)
    lo, hi = points.min(axis=0) - 0.4, points.max(axis=0) + 0.4
    limits = ((lo[0], hi[0]), (lo[1], hi[1]))
    fig, axes = plt.subplots(1, len(panels), figsize=figsize, dpi=dpi, squeeze=False)
    pairs = zip(axes[0], panels, strict=True)
    artists = [_panel_axes(ax, p, path, limits, p.label) for ax, p in pairs]
    axes[0, 0].set_ylabel("y (m)", fontsize=8)
    has_tube = any(np.any(p.tube_radius > 0) for p in panels)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if has_tube:
        handles.append(Circle((0, 0), 1, fill=False, color="tab:orange"))
        labels.append(f"tube: disc of radius ||l|| r = {lip:.2f} r around p(th*)")
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
    clock = fig.suptitle(title, fontsize=10)
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.2, top=0.88, wspace=0.12)

    def update(i):
        k = int(samples[i])
        clock.set_text(f"{title}  t = {k * delta:.1f} s")
        drawn = [clock]
        for panel, (trace, links, tube, note) in zip(panels, artists, strict=True):
            trace.set_data(panel.xs[: k + 1, 0], panel.xs[: k + 1, 1])
            links.set_data(*link_points(panel.xs[k, 2:5], lengths).T)
            j = min(k, panel.tube_radius.shape[0] - 1)
            radius = lip * float(panel.tube_radius[j])
            tube.set_visible(radius > 0)
            if radius > 0:
                tube.set_center(tuple(link_points(panel.nominal[j, 2:5], lengths)[-1]))
                tube.set_radius(radius)
                note.set_text(f"{panel.label}\ntube disc radius {radius:.2g} m")
            drawn += [trace, links, tube, note]
        return drawn

    anim = FuncAnimation(fig, update, frames=len(samples), blit=False)
    links, tubes = [a[1] for a in artists], [a[2] for a in artists]
    return ArmAnimation(fig, anim, samples, update, links, tubes)


def write_gif(animation: ArmAnimation, path, fps: int = 10) -> str:
    """Write `animation` to `path` (GIF, PillowWriter) and close its figure; returns the path."""
    try:
        animation.animation.save(str(path), writer=PillowWriter(fps=fps))
    finally:
        plt.close(animation.figure)
    return str(path)


def animate_task(runs, task, setup, path, frames: int = 60, fps: int = 10) -> str:
    """Write the demo's GIF of one task: its `runs` (three controllers) side by side."""
    anim = arm_animation(
        panels_from_runs(runs),
        task.path,
        frames=frames,
        delta=float(setup.spec.delta),
        title=f"{task.name}",
    )
    return write_gif(anim, path, fps=fps)
