"""Closed-loop metrics of an episode and the solve-time model (delay in samples).

All metrics are computed in numpy from a `simulate.Trajectory` and the task's reference.
`plant_metrics` serves any plant (cost, constraint violation, tracking error against the
state reference on chosen rows, solve statuses); `episode_metrics` is the arm's table row (end
effector distances on rows 0, 1).
"""

import math

import numpy as np

from ..simulate import Trajectory


def _rows_of(reference, count: int) -> np.ndarray:
    """The first `count` rows of a `(T_ref, n)` reference, held at its last row beyond."""
    reference = np.atleast_2d(np.asarray(reference))
    return reference[np.minimum(np.arange(count), reference.shape[0] - 1)]


def stage_costs(traj: Trajectory, reference, Q, R, u_reference=None) -> np.ndarray:
    """`(T,)` stage costs `||x_t - xr_t||_Q^2 + ||u_t - ur_t||_R^2` along the episode
    (`u_reference: (nu,)` or `(T_ref, nu)`, default zero; references held at their last row)."""
    xs, us = np.asarray(traj.xs[:-1]), np.asarray(traj.us)
    dx = xs - _rows_of(reference, xs.shape[0])
    du = us if u_reference is None else us - _rows_of(u_reference, us.shape[0])
    return np.einsum("ti,ij,tj->t", dx, Q, dx) + np.einsum("ti,ij,tj->t", du, R, du)


def tracking_errors(traj: Trajectory, reference, rows=None) -> np.ndarray:
    """`(T + 1,)` norms of `x_t - xr_t` on `rows` (default all) of the state."""
    xs = np.asarray(traj.xs)
    rows = slice(None) if rows is None else list(rows)
    gap = xs - _rows_of(reference, xs.shape[0])
    return np.linalg.norm(gap[:, rows], axis=1)


def plant_metrics(traj: Trajectory, params, delta: float, rows=None, tolerance=0.05) -> dict:
    """Metrics of one episode of any plant (`params` an `spec.MPCParams`; the references are
    `params.reference` and, where it has one, `params.u_ref`). `rows`: the state rows the
    tracking error measures (default all). Constraint violations are over every state row
    with a finite bound and every input."""
    Q, R = np.asarray(params.Q), np.asarray(params.R)
    u_ref = getattr(params, "u_ref", None)
    errors = tracking_errors(traj, params.reference, rows)
    lo, hi = np.asarray(params.x_lower), np.asarray(params.x_upper)
    bounded = np.isfinite(lo) | np.isfinite(hi)
    x_viol = constraint_violation(np.asarray(traj.xs)[:, bounded], lo[bounded], hi[bounded])
    u_viol = constraint_violation(traj.us, params.u_lower, params.u_upper)
    info = traj.info
    solved = np.asarray(info.solved)
    status = np.asarray(info.status)
    codes, counts = np.unique(status[solved], return_counts=True)
    return {
        "accumulated_cost": float(np.sum(stage_costs(traj, params.reference, Q, R, u_ref))),
        "final_error": float(errors[-1]),
        "final_state": np.asarray(traj.xs[-1], np.float64).tolist(),
        "tracking_rmse": float(np.sqrt(np.mean(errors**2))),
        "max_state_violation": float(np.max(x_viol)),
        "max_input_violation": float(np.max(u_viol)),
        "state_violation_samples": int(np.sum(x_viol > 1e-9)),
        "settling_time_s": settling_time(errors, delta, tolerance),
        "solves": int(np.sum(solved)),
        "statuses": {int(c): int(n) for c, n in zip(codes, counts, strict=True)},
        "fallbacks": int(np.sum(np.asarray(info.fallback) & solved)),
        "nonfinite_inputs": int(np.sum(np.asarray(info.nonfinite))),
        "disturbance_exceeded_samples": int(np.sum(np.asarray(info.disturbance_exceeded))),
    }


def position_errors(traj: Trajectory, reference) -> np.ndarray:
    """`(T + 1,)` end-effector distances to the reference position."""
    xs = np.asarray(traj.xs)
    return np.linalg.norm(xs[:, :2] - np.asarray(reference)[: xs.shape[0], :2], axis=1)


def constraint_violation(values, lower, upper) -> np.ndarray:
    """Per-row largest violation `max(lower - v, v - upper, 0)` of `values: (T, n)`."""
    values = np.asarray(values)
    gap = np.maximum(np.asarray(lower) - values, values - np.asarray(upper))
    return np.maximum(np.max(gap, axis=-1), 0.0)


def settling_time(errors, delta: float, tolerance: float = 0.05) -> float:
    """First time after which the position error stays below `tolerance` (inf if never)."""
    errors = np.asarray(errors)
    above = np.nonzero(errors >= tolerance)[0]
    if above.size == 0:
        return 0.0
    if above[-1] == errors.size - 1:
        return math.inf
    return float((above[-1] + 1) * delta)


def episode_metrics(traj: Trajectory, reference, params, delta: float) -> dict:
    """The metrics table row of one episode (`params` an `spec.MPCParams`)."""
    Q, R = np.asarray(params.Q), np.asarray(params.R)
    errors = position_errors(traj, reference)
    x_viol = constraint_violation(
        np.asarray(traj.xs)[:, 2:], np.asarray(params.x_lower)[2:], np.asarray(params.x_upper)[2:]
    )
    u_viol = constraint_violation(traj.us, params.u_lower, params.u_upper)
    info = traj.info
    return {
        "final_position_error": float(errors[-1]),
        "tracking_rmse": float(np.sqrt(np.mean(errors**2))),
        "accumulated_cost": float(np.sum(stage_costs(traj, reference, Q, R))),
        "state_violation_samples": int(np.sum(x_viol > 1e-9)),
        "max_state_violation": float(np.max(x_viol)),
        "input_violation_samples": int(np.sum(u_viol > 1e-9)),
        "settling_time_s": settling_time(errors, delta),
        "solves": int(np.sum(np.asarray(info.solved))),
        "fallbacks": int(np.sum(np.asarray(info.fallback) & np.asarray(info.solved))),
        "saturated_samples": int(np.sum(np.asarray(info.saturated))),
        "nonfinite_inputs": int(np.sum(np.asarray(info.nonfinite))),
        "nonzero_status_solves": int(
            np.sum((np.asarray(info.status) != 0) & np.asarray(info.solved))
        ),
    }


def delay_samples(solve_time_s: float, delta: float) -> int:
    """Samples a solve occupies at sampling interval `delta`: `max(1, ceil(t / delta))`."""
    if not delta > 0:
        raise ValueError(f"delta must be > 0, got {delta!r}")
    if not solve_time_s >= 0:
        raise ValueError(f"solve_time_s must be >= 0, got {solve_time_s!r}")
    return max(1, math.ceil(solve_time_s / delta - 1e-9))
