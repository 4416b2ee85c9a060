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
