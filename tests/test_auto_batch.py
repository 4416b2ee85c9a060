"""`solve_qp(method="auto")` under `vmap` (its batched rule): on a CPU with the kernels, one
native call for the batch, the C++ interior point method inside it for the members the
active-set kernel left unaccepted only; without them, the interior point method for
everyone. Either way each member gets the answer and status it gets alone, and every SOLVED
member passes the acceptance test."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmpc
from jaxmpc.solvers import QP, QPStatus, accept, solve_qp

B, N_VAR, M_ROW = 150, 4, 3
INFEASIBLE = 140  # most members need the interior point method


def mixed_batch(seed=0, size=B, infeasible=INFEASIBLE):
    """`size` strictly convex QPs, `infeasible` of them (at random positions) with a row
    `sum(z) >= 10` that the box `|z| <= 1` cannot meet; the mask of those."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(size, N_VAR, N_VAR))
    H = np.einsum("bki,bkj->bij", M, M) + 0.5 * np.eye(N_VAR)
    g = 3.0 * rng.normal(size=(size, N_VAR))
    C = rng.normal(size=(size, M_ROW, N_VAR))
    l, u = -np.ones((size, M_ROW)), np.ones((size, M_ROW))
    bad = np.zeros(size, bool)
    bad[rng.permutation(size)[:infeasible]] = True
    C[bad, 0] = 1.0
    l[bad, 0], u[bad, 0] = 10.0, np.inf
    box = np.ones((size, N_VAR))
    qps = QP(*(jnp.asarray(a) for a in (H, g, C, l, u, -box, box)))
    return qps, bad


@pytest.mark.parametrize(
    "size, infeasible",
    [(B, INFEASIBLE), (5, 4)],
)
def test_batch_equals_loop_with_rejected_members(native, size, infeasible):
    qps, bad = mixed_batch(0, size, infeasible)
    before = jaxmpc.native.ipm_solves()
    sol = jax.block_until_ready(jax.jit(jax.vmap(solve_qp))(qps))
    one = jax.jit(solve_qp)
    status = np.asarray(sol.status)
    np.testing.assert_array_equal(status == QPStatus.PRIMAL_INFEASIBLE, bad)
    np.testing.assert_array_equal(status == QPStatus.SOLVED, ~bad)
    if native == "native":  # the kernel answered the feasible ones, the C++ IPM the rest
        assert jaxmpc.native.ipm_solves() - before == int(np.sum(bad))
    for b in range(size):
        member = jax.tree.map(lambda a, b=b: a[b], qps)
        alone = one(member)
        assert int(alone.status) == status[b]
        if not bad[b]:
            np.testing.assert_allclose(np.asarray(sol.z[b]), np.asarray(alone.z), atol=1e-8)
            y = jnp.concatenate([sol.y[b], sol.y_box[b]])
            assert bool(accept(member, sol.z[b], y, 1e-9, True).ok)


def test_batch_with_shared_data_and_a_nan_member():
    """`H` and `C` shared by the batch (`in_axes=None`), one member with a NaN bound: that one
    NUMERICAL_ERROR, the others SOLVED as alone (the kernel's path where it is built; the
    pure-JAX batch is the test above's)."""
    qps, _ = mixed_batch(seed=1)
    shared = jax.tree.map(lambda a: a[0], qps)
    u = jnp.ones((8, M_ROW)).at[3, 1].set(jnp.nan)
    g = qps.g[:8]
    f = jax.jit(jax.vmap(lambda g, u: solve_qp(shared._replace(g=g, l=-jnp.ones(M_ROW), u=u))))
    sol = f(g, u)
    status = np.asarray(sol.status)
    assert status[3] == QPStatus.NUMERICAL_ERROR
    assert np.all(np.delete(status, 3) == QPStatus.SOLVED)
    for b in (0, 5):
        alone = solve_qp(shared._replace(g=g[b], l=-jnp.ones(M_ROW), u=u[b]))
        np.testing.assert_allclose(np.asarray(sol.z[b]), np.asarray(alone.z), atol=1e-8)
