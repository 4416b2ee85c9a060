"""Discrete-time LQR: the algebraic Riccati equation (DARE) in JAX, with a status.

    P = A'PA - A'PB (R + B'PB)^{-1} B'PA + Q,     K = -(R + B'PB)^{-1} B'PA,

so `u = K x` and the closed loop is `A + B K` (the paper's sign convention). Solved by the
structure-preserving doubling algorithm (SDA; Chu, Fan, Lin 2005): quadratic convergence,
only matrix products and `nx x nx` solves, so it runs under `jit`, `vmap` and on GPUs.

A system with an uncontrollable mode on or outside the unit circle has no stabilizing solution;
the iteration then diverges and the status says so, with `P` and `K` set to NaN-free zeros
(`scipy.linalg.solve_discrete_are` then raises or, in older versions, returns a
non-solution with entries ~1e7). The paper's 5-state arm is
such a system: `reduced_lqr` solves the DARE on a controllable coordinate subspace and lifts it.

Differentiation. The doubling loop is a `lax.while_loop` (forward-differentiable only), so `P`
carries a `jax.custom_jvp` instead: differentiating `P = Acl' P Acl + Q + K' R K` (Joseph form,
stationary in `K`) gives the Stein equation of the closed loop `Acl = A + B K`,

    dP - Acl' dP Acl = sym(2 Acl' P (dA + dB K)) + dQ + K' dR K,

solved exactly by one `nx^2 x nx^2` linear solve for `nx <= 12` and by a fixed number of
doubling steps `X <- X + M' X M, M <- M^2` otherwise. Linear in the tangents, so reverse mode
works by transposition (`jax.grad`, `jax.vjp`) as well as forward mode, under `jit`/`vmap`. `K`,
the residual and the status are computed from `P` by ordinary autodiff. Where the solution is
not stabilizing the tangent is set to zero (the returned `P` is zero there too).
"""

import enum
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import _checks as checks


class RiccatiStatus(enum.IntEnum):
    """Outcome of `solve_dare` and `reduced_lqr` (an int32 scalar in `RiccatiSolution`)."""

    SOLVED = 0
    NOT_CONVERGED = 1
    NOT_STABILIZABLE = 2
    NUMERICAL_ERROR = 3


class RiccatiSolution(NamedTuple):
    """`P: (nx, nx)`, `K: (nu, nx)`, `status` (a `RiccatiStatus`), relative `residual`,
    `closed_loop_norm = ||(A + B K)^(2^12)||_2` (below 1 means stabilizing)."""

    P: jax.Array
    K: jax.Array
    status: jax.Array
    residual: jax.Array
    closed_loop_norm: jax.Array


def solve_dare(
    A: jax.Array, B: jax.Array, Q: jax.Array, R: jax.Array, max_iter: int = 60, tol: float = None
) -> RiccatiSolution:
    """Stabilizing solution of the DARE for `A: (nx, nx)`, `B: (nx, nu)`, `Q >= 0`, `R > 0`.

    Needs `(A, B)` stabilizable and `(A, Q^1/2)` detectable (the doubling iteration starts at
    `Q`; with an unstable mode that `Q` does not see it converges to a non-stabilizing
    solution). Either failure is reported as `NOT_STABILIZABLE`, never as `SOLVED`.
    """
    A, B, Q, R = (jnp.asarray(v) for v in (A, B, Q, R))
    nx = _check_square("A", A)
    if B.ndim != 2 or B.shape[0] != nx:
        raise ValueError(f"B must have shape ({nx}, nu), got {B.shape}")
    nu = B.shape[1]
    if Q.shape != (nx, nx):
        raise ValueError(f"Q must have shape ({nx}, {nx}), got {Q.shape}")
    if R.shape != (nu, nu):
        raise ValueError(f"R must have shape ({nu}, {nu}), got {R.shape}")
    dtype = jnp.result_type(A, B, Q, R, jnp.float32)
    A, B, Q, R = (v.astype(dtype) for v in (A, B, Q, R))
    checks.integer("max_iter", max_iter)
    if tol is not None:
        checks.positive_float("tol", tol)
    tol = float(100 * jnp.finfo(dtype).eps) if tol is None else float(tol)
    return _solve_dare(A, B, Q, R, max_iter, tol)


# One compiled program per shape, dtype and setting: called outside `jit` (as `setup` does),
# the loops below would otherwise be traced and compiled again on every call.
@functools.partial(jax.jit, static_argnums=(4, 5))
def _solve_dare(A, B, Q, R, max_iter, tol):
    P, iterations, change = _doubling(A, B, Q, R, max_iter, tol)

    S = R + B.T @ P @ B
    K = -jnp.linalg.solve(S, B.T @ P @ A)
    lhs = A.T @ P @ A + A.T @ P @ B @ K + Q
    residual = jnp.max(jnp.abs(lhs - P)) / (1.0 + jnp.max(jnp.abs(P)))
    closed_loop_norm = _power_norm(A + B @ K, squarings=12)

    finite = jnp.all(jnp.isfinite(P)) & jnp.all(jnp.isfinite(K))
    converged = change <= tol
    status = jnp.where(
        ~finite,
        RiccatiStatus.NUMERICAL_ERROR,
        jnp.where(
            ~converged,
            jnp.where(
                iterations >= max_iter, RiccatiStatus.NOT_STABILIZABLE, RiccatiStatus.NOT_CONVERGED
            ),
            jnp.where(
                (closed_loop_norm < 1.0) & (residual < 1e3 * tol),
                RiccatiStatus.SOLVED,
                RiccatiStatus.NOT_STABILIZABLE,
            ),
        ),
    ).astype(jnp.int32)
    ok = status == RiccatiStatus.SOLVED
    P = jnp.where(ok, P, jnp.zeros_like(P))
    K = jnp.where(ok, K, jnp.zeros_like(K))
    return RiccatiSolution(P, K, status, residual, closed_loop_norm)


def reduced_lqr(A, B, Q, R, T, S, max_iter: int = 60) -> RiccatiSolution:
    """LQR on the coordinates `r = S x` of a controllable subspace, lifted back to `x`.

    `T: (nx, nr)` spans the subspace (`x ~= T r`), `S: (nr, nx)` is a left inverse (`S T = I`).
    The reduced problem is `A_r = S A T`, `B_r = S B`, `Q_r = T' Q T`; the lifted terminal
    weight is `P = S' P_r S` (positive semi-definite) and the gain `K = K_r S`. Residual and
    closed-loop norm are those of the reduced problem.
    """
    A, B, Q, R, T, S = (jnp.asarray(v) for v in (A, B, Q, R, T, S))
    if T.ndim != 2 or S.shape != (T.shape[1], T.shape[0]):
        raise ValueError(f"T must be (nx, nr) and S (nr, nx); got T {T.shape}, S {S.shape}")
    reduced = solve_dare(S @ A @ T, S @ B, T.T @ Q @ T, R, max_iter=max_iter)
    return reduced._replace(P=S.T @ reduced.P @ S, K=reduced.K @ S)


def _doubling_loop(A, B, Q, R, max_iter, tol):
    nx = A.shape[0]
    dtype = A.dtype
    eye = jnp.eye(nx, dtype=dtype)
    G0 = B @ jnp.linalg.solve(R, B.T)

    def cond(carry):
        k, _, _, _, change = carry
        return (k < max_iter) & (change > tol) & jnp.isfinite(change)

    def body(carry):
        k, Ak, Gk, Hk, _ = carry
        # One LU of W for both right-hand sides (loop overhead, not flops, costs here).
        WinvA, WinvG = jnp.split(jnp.linalg.solve(eye + Gk @ Hk, jnp.hstack([Ak, Gk])), 2, axis=1)
        A_next = Ak @ WinvA
        G_next = Gk + Ak @ WinvG @ Ak.T
        H_next = Hk + Ak.T @ Hk @ WinvA
        G_next, H_next = _sym(G_next), _sym(H_next)
        change = jnp.max(jnp.abs(H_next - Hk)) / (1.0 + jnp.max(jnp.abs(H_next)))
        return k + 1, A_next, G_next, H_next, change

    init = (0, A, _sym(G0), _sym(Q), jnp.asarray(jnp.finfo(dtype).max, dtype))
    iterations, _, _, P, change = jax.lax.while_loop(cond, body, init)
    # Float outputs only, so that the custom JVP below needs no float0 tangents.
    return P, iterations.astype(dtype), change


@functools.partial(jax.custom_jvp, nondiff_argnums=(4, 5))
def _doubling_diff(A, B, Q, R, max_iter, tol):
    return _doubling_loop(A, B, Q, R, max_iter, tol)


@_doubling_diff.defjvp
def _doubling_jvp(max_iter, tol, primals, tangents):
    A, B, Q, R = primals
    dA, dB, dQ, dR = tangents
    P, iterations, change = _doubling_loop(A, B, Q, R, max_iter, tol)
    P = jax.lax.stop_gradient(P)
    K = -jnp.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    Acl = A + B @ K
    # Only a finite, stabilizing P has a derivative; elsewhere solve a harmless equation.
    good = jnp.all(jnp.isfinite(P)) & jnp.all(jnp.isfinite(K))
    good = good & (_power_norm(jnp.where(good, Acl, 0.0), squarings=12) < 1.0)
    Acl = jnp.where(good, Acl, jnp.zeros_like(Acl))
    P, K = (jnp.where(good, v, jnp.zeros_like(v)) for v in (P, K))
    dAcl = dA + dB @ K
    M = Acl.T @ P @ dAcl
    rhs = M + M.T + _sym(dQ) + K.T @ _sym(dR) @ K
    dP = jnp.where(good, solve_stein(Acl, rhs), jnp.zeros_like(rhs))
    zero = jnp.zeros_like(change)
    return (P, iterations, change), (dP, zero, zero)


def _doubling(A, B, Q, R, max_iter, tol):
    P, iterations, change = _doubling_diff(A, B, Q, R, max_iter, tol)
    return P, iterations.astype(jnp.int32), change


def solve_stein(Acl: jax.Array, M: jax.Array, doubling_steps: int = 40) -> jax.Array:
    """`X: (n, n)` solving `X - Acl' X Acl = M` for a Schur-stable `Acl: (n, n)`.

    For `n <= 12` one dense solve of `(I - kron(Acl', Acl')) vec X = vec M`; above, the
    doubling iteration `X <- X + Acl_j' X Acl_j`, `Acl_{j+1} = Acl_j^2` with a static number
    of steps (error `~ rho(Acl)^(2^steps)`). Both are linear in `M` and differentiable.
    """
    n = Acl.shape[0]
    if n <= 12:
        eye = jnp.eye(n * n, dtype=Acl.dtype)
        # Row-major vec: vec(Acl' X Acl) = kron(Acl', Acl') vec(X).
        op = eye - jnp.kron(Acl.T, Acl.T)
        return jnp.linalg.solve(op, M.reshape(-1)).reshape(n, n)

    def body(_, carry):
        X, Aj = carry
        return X + Aj.T @ X @ Aj, Aj @ Aj

    X, _ = jax.lax.fori_loop(0, doubling_steps, body, (M, Acl))
    return X


def _power_norm(M, squarings):
    def body(_, X):
        X = X @ X
        scale = jnp.maximum(jnp.max(jnp.abs(X)), 1e-30)
        # Keep the magnitude without overflow: once it is clearly above 1 it stays "unstable".
        return jnp.where(scale > 1e10, X / scale * 1e10, X)

    return jnp.linalg.norm(jax.lax.fori_loop(0, squarings, body, M), ord=2)


def _sym(M):
    return 0.5 * (M + M.T)


def _check_square(name, M):
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise ValueError(f"{name} must be a square matrix, got shape {M.shape}")
    return M.shape[0]
