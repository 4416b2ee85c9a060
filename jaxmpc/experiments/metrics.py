"""Closed-loop metrics of an episode and the solve-time model (delay in samples).

All metrics are computed in numpy from a `simulate.Trajectory` and the task's reference.
"""

import math
import time

import jax
import numpy as np

from ..simulate import Trajectory


def stage_costs(traj: Trajectory, reference, Q, R) -> np.ndarray:
    """`(T,)` stage costs `||x_t - xr_t||_Q^2 + ||u_t||_R^2` along the episode."""
    xs, us = np.asarray(traj.xs[:-1]), np.asarray(traj.us)
    dx = xs - np.asarray(reference)[: xs.shape[0]]
    return np.einsum("ti,ij,tj->t", dx, Q, dx) + np.einsum("ti,ij,tj->t", us, R, us)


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
    """The metrics table row of one episode (`params` an `mpc.MPCParams`)."""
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


def time_call(fn, *args, repeats: int = 20) -> dict:
    """Compile time and run times (s) of a jitted `fn(*args)`: first call, then `repeats`."""
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - start
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - start)
    runs = np.asarray(runs)
    return {
        "compile_s": compile_s,
        "median_s": float(np.median(runs)),
        "min_s": float(np.min(runs)),
        "max_s": float(np.max(runs)),
        "repeats": repeats,
    }


def delay_samples(solve_time_s: float, delta: float) -> int:
    """Samples a solve occupies at sampling interval `delta`: `max(1, ceil(t / delta))`."""
    if not delta > 0:
        raise ValueError(f"delta must be > 0, got {delta!r}")
    if not solve_time_s >= 0:
        raise ValueError(f"solve_time_s must be >= 0, got {solve_time_s!r}")
    return max(1, math.ceil(solve_time_s / delta - 1e-9))
