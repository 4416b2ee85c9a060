"""The paper's two tasks on the planar arm, with its weights, bounds, sampling and horizon.

* Position reaching: from `p = (0, 4)` to `p = (2, 6)`. Both have exact joint solutions in the
  bounds: `th = (pi - atan 2, pi - atan 1/2, atan 1/3)` (link vectors (-1, 2), (-2, 1), (3, 1))
  and `th = (pi - atan 2, atan 1/2, atan 3)` ((-1, 2), (2, 1), (1, 3)). The reference is the
  goal state, held.
* Trajectory tracking: a quarter circle of radius 1 about (1, 4) from (0, 4) to (1, 5), then
  the oblique line to (2, 6), traversed at constant speed over `duration` seconds and held at
  its end. Angles along it come from inverse kinematics, continued from the start solution.

`arm_setup` builds the `MPCSpec` and `MPCParams` for a reference.
"""

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .. import _checks as checks
from ..bounds import Box
from ..dynamics import euler, rk4
from ..problem import setup
from ..spec import MPCParams, MPCSpec
from .model import (
    NX,
    PAPER_DELTA,
    PAPER_HORIZON,
    PAPER_LENGTHS,
    ArmParams,
    arm_box,
    exact_step,
    feasible_inverse_kinematics,
    joint_space_lqr,
    paper_limits,
    paper_params,
    paper_weights,
    planar_tip,
    state_from_angles,
    vector_field,
)

START_ANGLES = (math.pi - math.atan(2.0), math.pi - math.atan(0.5), math.atan(1.0 / 3.0))
GOAL_ANGLES = (math.pi - math.atan(2.0), math.atan(0.5), math.atan(3.0))
TASKS = ("reaching", "tracking")


class Task(NamedTuple):
    """`x0: (5,)`, `reference: (steps + horizon + 1, 5)` per sample, `path: (K, 2)` for plots."""

    name: str
    x0: np.ndarray
    reference: np.ndarray
    steps: int
    path: np.ndarray


def _state(theta, params):
    return np.asarray(state_from_angles(jnp.asarray(theta, jnp.float64), params))


def reaching_task(steps: int = 300, horizon: int = PAPER_HORIZON, lengths=None) -> Task:
    """Reach (2, 6) from (0, 4) in `steps` samples. With other link `lengths` the task keeps
    the paper's start and goal ANGLES (positions follow from those links)."""
    checks.integer("steps", steps, 1), checks.integer("horizon", horizon, 1)
    params = paper_params() if lengths is None else ArmParams(jnp.asarray(lengths))
    x0 = _state(START_ANGLES, params)
    goal = _state(GOAL_ANGLES, params)
    reference = np.tile(goal, (steps + horizon + 1, 1))
    return Task("reaching", x0, reference, steps, np.array([x0[:2], goal[:2]]))


def tracking_path(s: np.ndarray) -> np.ndarray:
    """Points `(len(s), 2)` at arc length fraction `s in [0, 1]` of the spliced path."""
    arc, line = math.pi / 2, math.sqrt(2.0)
    length = s * (arc + line)
    on_arc = length <= arc
    angle = math.pi - np.minimum(length, arc)  # radius 1: arc length = angle swept
    circle = np.stack([1.0 + np.cos(angle), 4.0 + np.sin(angle)], axis=-1)
    along = np.clip(length - arc, 0.0, line) / math.sqrt(2.0)
    oblique = np.stack([1.0 + along, 5.0 + along], axis=-1)
    return np.where(on_arc[:, None], circle, oblique)


def tracking_task(
    steps: int = 300,
    horizon: int = PAPER_HORIZON,
    duration: float = 20.0,
    delta: float = PAPER_DELTA,
) -> Task:
    """Track the quarter circle and oblique line over `duration` s, sampled every `delta`."""
    checks.integer("steps", steps, 1), checks.integer("horizon", horizon, 1)
    checks.positive_float("duration", duration), checks.positive_float("delta", delta)
    params, limits = paper_params(), paper_limits()
    times = np.arange(steps + horizon + 1) * delta
    points = tracking_path(np.clip(times / duration, 0.0, 1.0))
    theta = np.asarray(START_ANGLES)
    reference = []
    for point in points:
        theta = feasible_inverse_kinematics(point, params, limits, near=theta)
        reference.append(_state(theta, params))
    reference = np.asarray(reference)
    return Task("tracking", reference[0], reference, steps, tracking_path(np.linspace(0, 1, 200)))


def make_task(
    name: str, steps: int = 300, horizon: int = PAPER_HORIZON, delta=PAPER_DELTA, **kwargs
) -> Task:
    """`reaching_task` or `tracking_task` (at sampling interval `delta`) by name."""
    if name == "reaching":
        return reaching_task(steps, horizon)
    kwargs["delta"] = delta
    if name == "tracking":
        return tracking_task(steps, horizon, **kwargs)
    raise ValueError(f"task must be one of {TASKS}, got {name!r}")


class ArmSetup(NamedTuple):
    """What `arm_setup` returns: the `spec` and `params` of the arm's MPC problem, the
    disturbance bound `eta_1` and the bounds its tube uses (`mismatch`, `eta_H`)."""

    spec: MPCSpec
    params: MPCParams
    eta_1: float
    mismatch: float
    eta_H: float


def arm_setup(
    reference: np.ndarray,
    eta_1: float = 0.001,
    horizon: int = PAPER_HORIZON,
    delta: float = PAPER_DELTA,
    nominal: str = "rk4",
    dtype=jnp.float64,
    bound_samples: int = 20_000,
    seed: int = 0,
    lengths=PAPER_LENGTHS,
) -> ArmSetup:
    """The paper's MPC problem for a reference `(T_ref, 5)` (links `lengths`, default the
    paper's).

    The nominal model is the RK4 (or Euler) discretization of the kinematic model; the plant
    is `exact_step`. `eta_w = eta_1 + sup ||plant - model||` and `eta_H` (and its Hessian
    blocks) are estimated by
    `bounds` over the constraint box (10% margin). Float64 needs `jax_enable_x64`.
    """

    if nominal not in ("rk4", "euler"):
        raise ValueError(f"nominal must be 'rk4' or 'euler', got {nominal!r}")
    if not eta_1 >= 0:
        raise ValueError(f"eta_1 must be >= 0, got {eta_1!r}")
    reference = np.asarray(reference)
    if reference.ndim != 2 or reference.shape[1] != NX:
        raise ValueError(f"reference must have shape (T, {NX}), got {reference.shape}")
    check_arm_setup(reference, eta_1, horizon, delta, dtype, bound_samples, seed, lengths)
    limits = paper_limits()
    Q, R = paper_weights()
    model_params = ArmParams(jnp.asarray(lengths, dtype))
    F = (rk4 if nominal == "rk4" else euler)(vector_field, delta)
    box = Box(*arm_box(limits, model_params))

    def terminal(x_ref, mp, Q, R):
        return joint_space_lqr(x_ref[2:], mp, Q, R, delta)

    big = 1e6  # the unbounded position rows are not constraint rows (state_rows)
    problem = setup(
        F,
        x_ref=reference,
        x_lower=np.clip(limits.x_lower, -big, big),
        x_upper=np.clip(limits.x_upper, -big, big),
        u_lower=limits.u_lower,
        u_upper=limits.u_upper,
        Q=Q,
        R=R,
        horizon=horizon,
        delta=delta,
        eta_1=eta_1,
        model_params=model_params,
        plant_model=exact_step(delta),
        box=box,
        state_rows=(2, 3, 4),
        nonlinear_rows=(2, 3, 4),
        # The angle rows are exactly affine (`th+ = th + delta u`, in RK4, Euler and the
        # plant): `setup` probes that in the model and the exact plant.
        linear_rows=(2, 3, 4),
        terminal=terminal,
        dtype=dtype,
        bound_samples=bound_samples,
        seed=seed,
    )
    mismatch, eta_H = float(problem.mismatch.value), float(problem.eta_H.value)
    return ArmSetup(problem.spec, problem.params, eta_1, mismatch, eta_H)


# Argument checks ----------------------------------------------------------------------


def check_reference_reachable(reference, lengths, tol: float = 1e-6) -> None:
    """Arm reference rows `(px, py, th1, th2, th3)`: positions within reach `sum(lengths)` of
    the base and equal (to `tol` relative to the reach) to the forward kinematics of the
    angles."""
    ref = np.asarray(reference, dtype=np.float64)
    checks.finite("reference", ref)
    l = np.asarray(lengths, dtype=np.float64)
    reach = float(np.sum(l))
    distance = np.linalg.norm(ref[:, :2], axis=1)
    far = distance > reach * (1 + 1e-12)
    if np.any(far):
        i = int(np.argmax(far))
        raise ValueError(
            f"reference[{i}] position {tuple(ref[i, :2])} is {distance[i]:.6g} from the base, "
            f"beyond the arm's reach l1 + l2 + l3 = {reach:.6g}"
        )
    theta = ref[:, 2:5]
    fk = planar_tip(theta, l)
    gap = np.linalg.norm(fk - ref[:, :2], axis=1)
    bad = gap > tol * reach
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(
            f"reference[{i}] is inconsistent: position {tuple(ref[i, :2])} but its angles "
            f"{tuple(theta[i])} put the end effector at {tuple(fk[i])} (gap {gap[i]:.3g}); "
            f"expected rows (p(theta), theta)"
        )


def check_arm_setup(reference, eta_1, horizon, delta, dtype, bound_samples, seed, lengths):
    """Arguments of `tasks.arm_setup`; the reference is checked against the links `lengths`."""
    checks.as_array("reference", reference, shape=(None, NX))
    if np.shape(reference)[0] < 1:
        raise ValueError("reference: expected at least one row, got shape (0, 5)")
    checks.scalar("eta_1", eta_1, 0.0)
    checks.integer("horizon", horizon, 1)
    checks.positive_float("delta", delta)
    checks.integer("bound_samples", bound_samples, 1)
    checks.integer("seed", seed, 0)
    try:
        floating = jnp.issubdtype(jnp.dtype(dtype), jnp.floating)
    except TypeError:
        floating = False
    if not floating:
        raise TypeError(f"dtype: expected a floating dtype (jnp.float32/float64), got {dtype!r}")
    lengths = checks.as_array("lengths", lengths, shape=(3,))
    checks.finite("lengths", lengths)
    if np.any(np.asarray(lengths) <= 0):
        raise ValueError(
            f"lengths: expected three positive link lengths, got {checks._short(lengths)}"
        )
    check_reference_reachable(reference, lengths)
