"""The largest eigenvalue of many small symmetric matrices by cyclic Jacobi rotations.

A batch of `p x p` symmetric matrices (`p` small: the tube's 3 x 3 Gram blocks) is
diagonalized by `sweeps` cyclic sweeps of Jacobi rotations (Golub and Van Loan, Alg. 8.5.3),
written entry by entry so that a whole sweep is one fused elementwise loop over the batch,
not one LAPACK call per matrix (`jnp.linalg.eigvalsh` on the CPU). Cyclic Jacobi converges
quadratically: with `SWEEPS = 5` the largest eigenvalue agrees with `eigvalsh` to a few ulps
(relative) for `p <= 6` (tests/test_tube.py). The derivative is the classical `d lambda =
v' dA v` (`v` the unit eigenvector, accumulated from the rotations), valid
where the largest eigenvalue is simple. Imports nothing of jaxmpc.
"""

import jax
import jax.numpy as jnp

SWEEPS = 5
MAX_SIZE = 6  # larger matrices go to eigvalsh


def _rotate(a, v, p, q, n):
    """One Jacobi rotation zeroing `a[p][q]` (lists of `(B,)` arrays, `a` symmetric)."""
    apq, app, aqq = a[p][q], a[p][p], a[q][q]
    nonzero = apq != 0.0
    tau = (aqq - app) / (2.0 * jnp.where(nonzero, apq, 1.0))
    t = jnp.where(tau >= 0.0, 1.0, -1.0) / (jnp.abs(tau) + jnp.sqrt(1.0 + tau * tau))
    t = jnp.where(nonzero, t, 0.0)
    c = 1.0 / jnp.sqrt(1.0 + t * t)
    s = t * c
    a = [row[:] for row in a]
    for k in range(n):
        if k in (p, q):
            continue
        akp, akq = a[k][p], a[k][q]
        a[k][p] = a[p][k] = c * akp - s * akq
        a[k][q] = a[q][k] = s * akp + c * akq
    a[p][p] = app - t * apq
    a[q][q] = aqq + t * apq
    a[p][q] = a[q][p] = jnp.zeros_like(apq)
    v = [row[:] for row in v]
    for k in range(n):
        vkp, vkq = v[k][p], v[k][q]
        v[k][p] = c * vkp - s * vkq
        v[k][q] = s * vkp + c * vkq
    return a, v


@jax.jit  # one program per shape when called outside `jit`, not one per call
def _max_eig_vec(A):
    """`(lambda_max: (...,), v: (..., n))` of symmetric `A: (..., n, n)`."""
    n = A.shape[-1]
    a = [[A[..., i, j] for j in range(n)] for i in range(n)]
    one, zero = jnp.ones_like(a[0][0]), jnp.zeros_like(a[0][0])
    v = [[one if i == j else zero for j in range(n)] for i in range(n)]

    def sweep(_, carry):
        a, v = carry
        for p in range(n - 1):
            for q in range(p + 1, n):
                a, v = _rotate(a, v, p, q, n)
        return a, v

    # A loop over the sweeps, not `SWEEPS` unrolled copies: the tube's program holds one sweep
    # (its compile time grew with each copy; one loop iteration of fused elementwise work).
    a, v = jax.lax.fori_loop(0, SWEEPS, sweep, (a, v))
    diag = jnp.stack([a[i][i] for i in range(n)], axis=-1)
    top = jnp.argmax(diag, axis=-1)
    V = jnp.stack([jnp.stack(row, axis=-1) for row in v], axis=-2)  # (..., n, n) columns
    vec = jnp.take_along_axis(V, top[..., None, None], axis=-1)[..., 0]
    return jnp.max(diag, axis=-1), vec


@jax.custom_jvp
def max_eigenvalue(A: jax.Array) -> jax.Array:
    """`lambda_max: (...,)` of symmetric `A: (..., n, n)` (Jacobi, module docstring)."""
    return _max_eig_vec(A)[0]


@max_eigenvalue.defjvp
def _max_eigenvalue_jvp(primals, tangents):
    (A,), (dA,) = primals, tangents
    value, v = _max_eig_vec(A)
    return value, jnp.einsum("...i,...ij,...j->...", v, dA, v)
