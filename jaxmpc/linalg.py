"""Small linear-algebra helpers shared by the pipeline stages (imports nothing of jaxmpc)."""

import jax
import jax.numpy as jnp


def symmetric(M: jax.Array) -> jax.Array:
    """`(M + M') / 2` over the last two axes."""
    return 0.5 * (M + jnp.swapaxes(M, -1, -2))


def safe_sqrt(x: jax.Array) -> jax.Array:
    """`sqrt(max(x, 0))` with a zero (not NaN) derivative at 0: the transition blocks of
    steps not yet reached are exactly zero."""
    positive = x > 0.0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def spectral_norm(M: jax.Array) -> jax.Array:
    """`||M||_2` over the last two axes `(..., p, n) -> (...)`, as `sqrt(lambda_max)` of the
    smaller Gram matrix (cheaper than an SVD for the small blocks here)."""
    p, n = M.shape[-2:]
    gram = M @ jnp.swapaxes(M, -1, -2) if p <= n else jnp.swapaxes(M, -1, -2) @ M
    return safe_sqrt(jnp.linalg.eigvalsh(gram)[..., -1])


@jax.jit  # one program per shape when called outside `jit`, not one per call
def bidiagonal_solve(A: jax.Array, Y: jax.Array) -> jax.Array:
    """`(I - L)^{-1} Y: (N, n, c)` for the unit lower block-bidiagonal `I - L` with
    `L[k, k-1] = A[k]` (`A: (N, n, n)`; `A[0]` is unused), `Y: (N, n, c)` in blocks of rows.

    Row block `k` of the result is `sum_{j<=k} A[k] A[k-1] ... A[j+1] Y[j]`: the states of
    `x_k = A[k] x_{k-1} + Y[k]` (`x_{-1} = 0`) for every column at once. By platform
    (`lax.platform_dependent`, resolved when lowering): on a CPU the recursion as a `lax.scan`
    (one small product per stage), elsewhere log-depth doubling (`doubling_solve`: fewer,
    larger kernels). On the 2-core CPU (`benchmarks/cpu_forms.py`) the scan took 25 us
    against 56 us for the doubling (N = 30, n = 5, c = 91, in a compiled loop) and the
    smooth-MPC loop 76 ms against 87 ms. On an NVIDIA H100 (`benchmarks/gpu_forms.py`,
    `benchmarks/results/gpu_forms-gpu.md`) one problem took 19-22 us by doubling against
    231-235 us by the scan, but a `vmap` batch of 1,024 535-699 us by the scan against
    898-1,243 us by doubling: the rule suits single solves; under `vmap` it does not see the
    batch size, so large GPU batches run the slower form (left as found)."""
    return jax.lax.platform_dependent(A, Y, cpu=scan_solve, default=doubling_solve)


# float32 products at full precision: on a GPU the default would be TF32 (10-bit mantissa),
# which moved this solve's float32 result by ~1e-2 on an H100 (`benchmarks/gpu_forms.py`).
HIGHEST = jax.lax.Precision.HIGHEST


def scan_solve(A: jax.Array, Y: jax.Array, precision=HIGHEST) -> jax.Array:
    def stage(x, inputs):
        A_k, Y_k = inputs
        x = jnp.matmul(A_k, x, precision=precision) + Y_k
        return x, x

    return jax.lax.scan(stage, jnp.zeros_like(Y[0]), (A, Y))[1]


def doubling_solve(A: jax.Array, Y: jax.Array, precision=HIGHEST) -> jax.Array:
    """`bidiagonal_solve` by doubling: `L` is nilpotent, so
    `(I - L)^{-1} = (I + L)(I + L^2)(I + L^4)...`: `ceil(log2 N)` doublings of two batched
    products each (`L^d` is block-subdiagonal at distance `d`, its blocks the products of `d`
    consecutive `A[k]`), in place of a scan over `N` stages."""
    N = A.shape[0]
    M, d = A, 1  # M[k] = A[k] A[k-1] ... A[k-d+1] for k >= d (entries k < d unused)
    while d < N:
        step = jnp.einsum("kij,kjc->kic", M[d:], Y[:-d], precision=precision)
        Y = Y + jnp.pad(step, ((d, 0), (0, 0), (0, 0)))
        if 2 * d < N:
            M = jnp.concatenate(
                [M[:d], jnp.einsum("kij,kjl->kil", M[d:], M[:-d], precision=precision)]
            )
        d *= 2
    return Y
