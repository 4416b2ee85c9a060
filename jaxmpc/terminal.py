"""Terminal ingredients of the MPC for any model: the weight `P` and the ancillary gain `K`.

An `MPCSpec.lqr` is a function `lqr(x, model_params, Q, R) -> RiccatiSolution` (`P: (nx, nx)`,
`K: (nu, nx)`, `u = K (x - x_ref)`). This module builds one from a discrete model
`F(x, u, p) -> x+`, linearized at `(x, u_eq)` (`u_eq: (nu,)` the input that holds the goal,
e.g. zero velocity or gravity compensation), in one of four documented ways:

* `"dare"`: the stabilizing solution of the discrete algebraic Riccati equation of `(A, B)`
  (`solvers.lqr.solve_dare`). Needs `(A, B)` stabilizable.
* `"reduced"`: the DARE on the controllable subspace, lifted back (`solvers.lqr.reduced_lqr`).
  The subspace is spanned by the leading `rank` left singular vectors `T: (nx, rank)` of the
  controllability matrix `[B, AB, ..., A^(nx-1) B]` at `x`, with `S = T'`; `rank` is fixed when
  the terminal is chosen (`choose_terminal`), so it is static under `jit`. The lifted `P =
  S' P_r S` does not weigh the uncontrollable directions (a unicycle's sideways offset at rest).
* `"weight"`: a given constant `P` and no feedback (`K = 0`).
* `"none"`: `P = 0`, `K = 0`: no terminal cost and an open-loop tube.

`choose_terminal(..., terminal="auto")` tries them in that order at the goal and returns the
first that solves, so a model whose Riccati equation has no stabilizing solution does not fail
on every solve (`TERMINAL_FAILED`): it falls back, and says which it took.
"""

import warnings
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .linearize import linearize
from .solvers.lqr import RiccatiSolution, RiccatiStatus, reduced_lqr, solve_dare

TERMINALS = ("auto", "dare", "reduced", "weight", "none")
"""The terminal choices of `choose_terminal` and `setup`: the DARE, the LQR on the
controllable subspace, a given weight, none, or `"auto"` (the first of these that solves at
the goal)."""


def _jacobians(model, x, u_eq, model_params):
    lin = linearize(model, x, jnp.asarray(u_eq, x.dtype), model_params)
    return lin.A, lin.B


def controllability_matrix(A, B) -> jax.Array:
    """`[B, AB, ..., A^(nx-1) B]`: `(nx, nx nu)` for `A: (nx, nx)`, `B: (nx, nu)`."""
    blocks, block = [], B
    for _ in range(A.shape[0]):
        blocks.append(block)
        block = A @ block
    return jnp.concatenate(blocks, axis=1)


def controllable_rank(A, B, rtol: float = 1e-8) -> int:
    """Numerical rank of the controllability matrix (singular values above `rtol` times the
    largest), computed in numpy float64."""
    s = np.linalg.svd(np.asarray(controllability_matrix(A, B), np.float64), compute_uv=False)
    return int(np.sum(s > rtol * max(float(s[0]), 1e-300)))


def dare_terminal(model, u_eq) -> Callable[..., RiccatiSolution]:
    """`lqr(x, p, Q, R)`: the DARE of `model` linearized at `(x, u_eq)`."""

    def lqr(x, model_params, Q, R):
        A, B = _jacobians(model, x, u_eq, model_params)
        return solve_dare(A, B, Q.astype(A.dtype), R.astype(A.dtype))

    return lqr


def reduced_terminal(model, u_eq, rank: int) -> Callable[..., RiccatiSolution]:
    """`lqr(x, p, Q, R)`: the DARE on the leading `rank`-dimensional controllable subspace of
    `model` linearized at `(x, u_eq)`, lifted to the full state."""

    def lqr(x, model_params, Q, R):
        A, B = _jacobians(model, x, u_eq, model_params)
        U, _, _ = jnp.linalg.svd(controllability_matrix(A, B), full_matrices=False)
        T = U[:, :rank]
        return reduced_lqr(A, B, Q.astype(A.dtype), R.astype(A.dtype), T, T.T)

    return lqr


def weight_terminal(P, nu: int) -> Callable[..., RiccatiSolution]:
    """`lqr(x, p, Q, R)`: the constant weight `P: (nx, nx)`, gain zero, status solved."""
    P = np.asarray(P)

    def lqr(x, model_params, Q, R):
        dtype = jnp.result_type(x, jnp.float32)
        zero = jnp.zeros((), dtype)
        K = jnp.zeros((nu, P.shape[0]), dtype)
        return RiccatiSolution(jnp.asarray(P, dtype), K, jnp.int32(0), zero, zero)

    return lqr


def choose_terminal(
    model, x_goal, u_eq, model_params, Q, R, terminal: str = "auto", weight=None
) -> tuple[str, Callable[..., RiccatiSolution]]:
    """`(name, lqr)`: the terminal of `terminal` (one of `TERMINALS`), checked at the goal.

    `x_goal: (nx,)`, `u_eq: (nu,)` the point the terminal is checked at (the reference's last
    row and its input); `weight: (nx, nx)` for `"weight"` (and as `"auto"`'s third choice).
    `"auto"` takes the first of `dare`, `reduced`, `weight` (if given) that solves at the goal,
    else `none`, and warns when it does not take `dare`. An explicit choice that does not
    solve at the goal raises `ValueError` naming the Riccati status."""
    if terminal not in TERMINALS:
        raise ValueError(f"terminal: expected one of {TERMINALS}, got {terminal!r}")
    x_goal = jnp.asarray(x_goal)
    nx, nu = x_goal.shape[0], np.shape(u_eq)[0]
    if terminal in ("weight",) and weight is None:
        raise ValueError("terminal='weight' needs terminal_weight: (nx, nx)")
    A, B = _jacobians(model, x_goal, u_eq, model_params)
    at_goal = (("its value", model(x_goal, jnp.asarray(u_eq, x_goal.dtype), model_params)),)
    for what, value in at_goal + (("dF/dx", A), ("dF/du", B)):
        if not np.all(np.isfinite(np.asarray(value))):
            raise ValueError(
                f"model(x, u, p) at the goal (x_ref[-1], u_ref[-1]): {what} is not finite; "
                "expected a model that is finite and differentiable at the goal (the terminal "
                "is its linearization there)"
            )
    rank = controllable_rank(A, B)
    candidates = {
        "dare": lambda: dare_terminal(model, u_eq),
        "reduced": lambda: reduced_terminal(model, u_eq, rank),
        "weight": lambda: weight_terminal(weight, nu),
        "none": lambda: weight_terminal(np.zeros((nx, nx)), nu),
    }
    order = ("dare", "reduced", "weight", "none") if terminal == "auto" else (terminal,)
    tried = []
    for name in order:
        if name == "weight" and weight is None:
            continue
        if name == "reduced" and not 0 < rank < nx:
            continue
        lqr = candidates[name]()
        status = int(lqr(x_goal, model_params, jnp.asarray(Q), jnp.asarray(R)).status)
        if status == 0:
            if terminal == "auto" and name != "dare":
                warnings.warn(
                    f"the Riccati equation at the goal has no stabilizing solution (tried "
                    f"{'; '.join(tried)}); using terminal={name!r} (controllable rank {rank} "
                    f"of {nx})",
                    stacklevel=3,
                )
            return name, lqr
        known = status in {int(s) for s in RiccatiStatus}
        tried.append(f"{name}: {RiccatiStatus(status).name if known else f'status {status}'}")
    raise ValueError(
        f"terminal={terminal!r} does not solve at the goal ({'; '.join(tried)}); the "
        f"controllable rank is {rank} of {nx}: pass terminal='reduced', 'weight' or 'none'"
    )
