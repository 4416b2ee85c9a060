"""The paper's planar 3-joint arm (a UR5 with joints 1, 5, 6 locked).

State `x = (px, py, th1, th2, th3)`: end-effector position and the ABSOLUTE angle of each link
in the plane; input `u = (w1, w2, w3)`: the angular velocities of those angles. Kinematics:

    p(th) = sum_i l_i (cos th_i, sin th_i),     dx/dt = [J(th); I] u,
    J(th) = [[-l1 s1, -l2 s2, -l3 s3], [l1 c1, l2 c2, l3 c3]].

The paper's numeric study: l = (sqrt5, sqrt5, sqrt10), pi/2 <= th1 <= pi, 0 <= th2 <= pi,
0 <= th3 <= pi/2, |w_i| <= pi/16, delta = 0.1 s, horizon 3 s (N = 30), Q = 0.1 I, R = 0.01 I.

`exact_step` is the true sampled system: with velocities held over a sample the angles move
linearly, and the position moves by the exact increment of the forward kinematics, so any
offset between `p` and `p(th)` (left by a disturbance) is carried along unchanged. The Euler and
RK4 discretizations of the vector field are the controller's nominal models and differ from it.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

NX = 5
"""State dimension: `x = (px, py, th1, th2, th3)`."""
NU = 3
"""Input dimension: `u = (w1, w2, w3)`."""


class ArmParams(NamedTuple):
    """Model parameters: `lengths: (3,)` link lengths."""

    lengths: jax.Array


class ArmLimits(NamedTuple):
    """Box constraints: `x_lower, x_upper: (5,)` (inf on px, py), `u_lower, u_upper: (3,)`."""

    x_lower: np.ndarray
    x_upper: np.ndarray
    u_lower: np.ndarray
    u_upper: np.ndarray


PAPER_LENGTHS = (math.sqrt(5.0), math.sqrt(5.0), math.sqrt(10.0))
PAPER_DELTA = 0.1
PAPER_HORIZON = 30
PAPER_START = (0.0, 4.0)
PAPER_GOAL = (2.0, 6.0)


def paper_params(dtype=None) -> ArmParams:
    """The paper's link lengths as `ArmParams` (float32 unless x64 is on, or `dtype`)."""
    return ArmParams(jnp.asarray(PAPER_LENGTHS, dtype=dtype))


def paper_limits() -> ArmLimits:
    """The paper's joint-angle and joint-velocity bounds (numpy, float64)."""
    inf, pi = np.inf, np.pi
    return ArmLimits(
        x_lower=np.array([-inf, -inf, pi / 2, 0.0, 0.0]),
        x_upper=np.array([inf, inf, pi, pi, pi / 2]),
        u_lower=np.full(3, -pi / 16),
        u_upper=np.full(3, pi / 16),
    )


def paper_weights() -> tuple[np.ndarray, np.ndarray]:
    """The paper's stage weights `Q = 0.1 I5`, `R = 0.01 I3`."""
    return 0.1 * np.eye(NX), 0.01 * np.eye(NU)


def planar_tip(theta, lengths):
    """Tip position `(..., 2)` of a planar chain with absolute link angles `theta: (..., n)`
    and link lengths `lengths: (n,)`: `sum_i l_i (cos th_i, sin th_i)`. NumPy in, NumPy out
    (float64 checks and reports); JAX arrays and tracers otherwise."""
    xp = np if isinstance(theta, np.ndarray | float) and isinstance(lengths, np.ndarray) else jnp
    return xp.stack(
        [xp.sum(lengths * xp.cos(theta), axis=-1), xp.sum(lengths * xp.sin(theta), axis=-1)],
        axis=-1,
    )


def forward_kinematics(theta: jax.Array, params: ArmParams) -> jax.Array:
    """End-effector position `(..., 2)` of absolute link angles `theta: (..., 3)`."""
    return planar_tip(theta, params.lengths)


def position_jacobian(theta: jax.Array, params: ArmParams) -> jax.Array:
    """`J(theta) = d p / d theta`, shape `(2, 3)`."""
    l = params.lengths
    return jnp.stack([-l * jnp.sin(theta), l * jnp.cos(theta)])


def vector_field(x: jax.Array, u: jax.Array, params: ArmParams) -> jax.Array:
    """The paper's kinematic model `dx/dt = [J(th); I] u`, shape `(5,)`.

    `J(th) u` is written as two sums of elementwise products, not as the `(2, 3) @ (3,)`
    product: on a CPU, XLA then fuses a whole RK4 step into a few kernels, where each small
    product was a kernel of its own (`benchmarks/cpu_forms.py`: a 30-step rollout 4 us
    against 23 us, its linearization 17 us against 57 us; results equal to 6e-17)."""
    theta, speed = x[2:], params.lengths * u
    tip = jnp.stack([-jnp.sum(speed * jnp.sin(theta)), jnp.sum(speed * jnp.cos(theta))])
    return jnp.concatenate([tip, u])


def exact_step(delta: float):
    """The true sampled arm: `x+ = (p + p(th + delta u) - p(th), th + delta u)`."""

    def step(x, u, params):
        theta = x[2:]
        theta_next = theta + delta * u
        p_next = x[:2] + forward_kinematics(theta_next, params) - forward_kinematics(theta, params)
        return jnp.concatenate([p_next, theta_next])

    return step


def state_from_angles(theta: jax.Array, params: ArmParams) -> jax.Array:
    """The consistent state `(p(theta), theta)`, shape `(5,)`."""
    return jnp.concatenate([forward_kinematics(theta, params), theta])


def inverse_kinematics(
    position, last_angle: float, params: ArmParams, elbow: int = 1
) -> np.ndarray:
    """Absolute angles `(3,)` that put the end effector at `position` with link 3 at `last_angle`.

    Solves the two-link problem for the wrist point `position - l3 (cos, sin)(last_angle)`;
    `elbow = +1 / -1` picks the branch. Raises `ValueError` when the wrist is out of reach.
    Runs in numpy (a set-up step, not a traced one).
    """
    if elbow not in (1, -1):
        raise ValueError(f"elbow must be +1 or -1, got {elbow!r}")
    l1, l2, l3 = (float(v) for v in np.asarray(params.lengths))
    px, py = (float(v) for v in np.asarray(position))
    wx, wy = px - l3 * math.cos(last_angle), py - l3 * math.sin(last_angle)
    r2 = wx * wx + wy * wy
    cos_rel = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if not -1.0 - 1e-12 <= cos_rel <= 1.0 + 1e-12:
        raise ValueError(
            f"position {position!r} with last_angle={last_angle!r} is out of reach "
            f"(wrist at distance {math.sqrt(r2):.4g}, links reach {l1 + l2:.4g})"
        )
    rel = elbow * math.acos(min(1.0, max(-1.0, cos_rel)))
    th1 = math.atan2(wy, wx) - math.atan2(l2 * math.sin(rel), l1 + l2 * math.cos(rel))
    return np.array([th1, th1 + rel, last_angle])


def feasible_inverse_kinematics(
    position, params: ArmParams, limits: ArmLimits, near=None, grid: int = 20001
) -> np.ndarray:
    """Angles `(3,)` inside the joint bounds reaching `position`, closest to `near` if given.

    Scans the last link's angle over its bounds (`grid` values, both elbow branches, in
    numpy) and keeps the solutions inside the box; raises `ValueError` if there is none.
    Without `near`, returns the solution with the last angle mid-range.
    """
    lo, hi = limits.x_lower[2:], limits.x_upper[2:]
    l1, l2, l3 = (float(v) for v in np.asarray(params.lengths))
    px, py = (float(v) for v in np.asarray(position))
    last = np.linspace(lo[2], hi[2], grid)
    wx, wy = px - l3 * np.cos(last), py - l3 * np.sin(last)
    cos_rel = (wx**2 + wy**2 - l1**2 - l2**2) / (2.0 * l1 * l2)
    reachable = np.abs(cos_rel) <= 1.0
    candidates = []
    for elbow in (1.0, -1.0):
        rel = elbow * np.arccos(np.clip(cos_rel, -1.0, 1.0))
        th1 = np.arctan2(wy, wx) - np.arctan2(l2 * np.sin(rel), l1 + l2 * np.cos(rel))
        theta = np.stack([th1, th1 + rel, last], axis=1)
        theta += 2 * np.pi * np.ceil((lo - theta) / (2 * np.pi) - 1e-12)
        inside = reachable & np.all((theta >= lo - 1e-12) & (theta <= hi + 1e-12), axis=1)
        candidates.append(theta[inside])
    theta = np.concatenate(candidates)
    if theta.shape[0] == 0:
        raise ValueError(f"position {tuple(position)!r} has no joint solution inside the bounds")
    anchor = np.array([np.nan, np.nan, 0.5 * (lo[2] + hi[2])]) if near is None else near
    score = np.nansum((theta - np.asarray(anchor, dtype=float)) ** 2, axis=1)
    return theta[np.argmin(score)]


def arm_hessian_bound(params: ArmParams, u_max: float, delta: float) -> float:
    """A proven `eta_H` for the Euler model `x + delta [J(th); I] u` on `|u_i| <= u_max`.

    Only `px, py` are nonlinear; their Hessians in `(th_i, w_i)` are block diagonal over links
    with blocks `delta l_i [[s_i w_i, -c_i], [-c_i, 0]]` (px) and `delta l_i [[-c_i w_i, -s_i],
    [-s_i, 0]]` (py), whose spectral norms are at most `delta l_i (|w| + sqrt(w^2 + 4)) / 2`.
    The combined norm of `bounds.hessian_norm` is then at most `sqrt(2)` times the largest.
    """
    l_max = float(np.max(np.asarray(params.lengths)))
    return math.sqrt(2.0) * delta * l_max * (u_max + math.sqrt(u_max**2 + 4.0)) / 2.0


def arm_box(limits: ArmLimits, params: ArmParams) -> "tuple[np.ndarray, ...]":
    """The constraint box with the unbounded position replaced by the workspace `|p| <= sum l`."""
    reach = float(np.sum(np.asarray(params.lengths)))
    x_lower = np.where(np.isfinite(limits.x_lower), limits.x_lower, -reach)
    x_upper = np.where(np.isfinite(limits.x_upper), limits.x_upper, reach)
    return x_lower, x_upper, limits.u_lower, limits.u_upper


def joint_space_lqr(theta: jax.Array, params: ArmParams, Q, R, delta: float):
    """Terminal weight and gain of the arm, from the DARE in joint coordinates.

    The 5-state linearization has two uncontrollable modes with eigenvalue 1 (the position is
    a function of the angles), so the full DARE has no stabilizing solution. In joint
    coordinates the arm is exactly `th+ = th + delta u`; with `x - x_ref ~= T (th - th_ref)`,
    `T = [J(theta); I]`, the reduced weight is `T' Q T`. Lifted with `S = [0 I]`: `P = S' P_r S`
    (it weighs the angles only) and `K = K_r S` (`u = K (x - x_ref)` acts on the angles).
    Returns a `lqr.RiccatiSolution` with `P: (5, 5)`, `K: (3, 5)`.
    """
    from ..solvers.lqr import reduced_lqr

    dtype = jnp.result_type(theta, jnp.float32)
    eye3 = jnp.eye(NU, dtype=dtype)
    T = jnp.concatenate([position_jacobian(theta, params), eye3]).astype(dtype)
    S = jnp.concatenate([jnp.zeros((NU, 2), dtype), eye3], axis=1)
    return reduced_lqr(jnp.eye(NX, dtype=dtype), delta * T, Q, R, T, S)
