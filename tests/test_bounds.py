"""Hessian bound, Lipschitz constants and remainder bounds checked on fresh samples."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import bounds
from jaxmpc.arm import model as arm
from jaxmpc.bounds import (
    Box,
    check_box,
    hessian_bound,
    hessian_norm,
    lipschitz_constants,
    mismatch_bound,
    paper_linearization_bound,
    sample_box,
    taylor_remainder_bound,
)
from jaxmpc.dynamics import euler, rk4
from jaxmpc.linearize import linearize

DELTA = arm.PAPER_DELTA
PARAMS = arm.ArmParams(jnp.asarray(arm.PAPER_LENGTHS, jnp.float64))
LIMITS = arm.paper_limits()
BOX = Box(*(jnp.asarray(v) for v in arm.arm_box(LIMITS, PARAMS)))
U_MAX = math.pi / 16
RK4 = rk4(arm.vector_field, DELTA)
EULER = euler(arm.vector_field, DELTA)
FRESH = jax.random.key(12345)  # never the key given to the estimators below


def _hessian_norms(F, xs, us):
    return jax.jit(jax.vmap(lambda x, u: hessian_norm(F, x, u, PARAMS)))(xs, us)


def test_hessian_bound_exceeds_fresh_samples():
    bound = hessian_bound(RK4, PARAMS, BOX, jax.random.key(0))
    assert bound.samples == 20_000 + 1 + 2**8  # samples, centre, vertices of the 8-d box
    np.testing.assert_allclose(bound.value, 1.1 * bound.sampled_max, rtol=1e-15)
    xs, us = sample_box(FRESH, BOX, 100_000)
    fresh = _hessian_norms(RK4, xs, us)
    assert float(jnp.max(fresh)) <= float(bound.value)
    # The estimate is not vacuous: the fresh maximum is within the 10% margin of it.
    assert float(jnp.max(fresh)) >= float(bound.value) / 1.1 * 0.98


def test_a_second_estimate_of_the_same_model_compiles_nothing():
    """The sampled maximum's program is kept per estimator and model: the same estimate again
    (a second `setup`) runs the program compiled for the first."""
    first = hessian_bound(EULER, PARAMS, BOX, jax.random.key(3), samples=64)
    program = bounds._batched(hessian_norm, (EULER,))
    compiled = program._cache_size()
    again = hessian_bound(EULER, PARAMS, BOX, jax.random.key(3), samples=64)
    assert float(again.value) == float(first.value)
    assert bounds._batched(hessian_norm, (EULER,)) is program
    assert program._cache_size() == compiled >= 1


def test_proven_arm_hessian_bound_covers_euler_model():
    eta = arm.arm_hessian_bound(PARAMS, U_MAX, DELTA)
    l_max = math.sqrt(10.0)
    np.testing.assert_allclose(
        eta, math.sqrt(2) * DELTA * l_max * (U_MAX + math.sqrt(U_MAX**2 + 4)) / 2, rtol=1e-15
    )
    xs, us = sample_box(FRESH, BOX, 100_000)
    fresh = _hessian_norms(EULER, xs, us)
    corners = hessian_bound(EULER, PARAMS, BOX, jax.random.key(1), samples=1000, margin=0.0)
    top = max(float(jnp.max(fresh)), float(corners.sampled_max))
    assert top <= eta
    assert top >= eta / 2  # and it is the right order of magnitude


def test_hessian_norm_against_finite_difference_hessian():
    rng = np.random.default_rng(0)
    F = jax.jit(jax.vmap(lambda z: RK4(z[:5], z[5:], PARAMS)))
    h = 1e-4
    E = np.eye(8) * h
    for _ in range(3):
        z = np.concatenate([rng.uniform(BOX.x_lower, BOX.x_upper), rng.uniform(-0.5, 0.5, 3)])
        # All four-point stencils f(z +- h e_i +- h e_j) in one batch: (4, 8, 8, 5).
        signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]])
        pts = (
            z
            + signs[:, 0, None, None, None] * E[None, :, None]
            + (signs[:, 1, None, None, None] * E[None, None, :])
        )
        vals = np.asarray(F(jnp.asarray(pts.reshape(-1, 8)))).reshape(4, 8, 8, 5)
        H = np.moveaxis(vals[0] - vals[1] - vals[2] + vals[3], -1, 0) / (4 * h * h)
        H = 0.5 * (H + np.swapaxes(H, 1, 2))
        expected = np.sqrt(sum(np.linalg.norm(Hi, 2) ** 2 for Hi in H))
        got = float(hessian_norm(RK4, jnp.asarray(z[:5]), jnp.asarray(z[5:]), PARAMS))
        np.testing.assert_allclose(got, expected, rtol=1e-5)


@pytest.mark.parametrize("name", ["euler", "rk4"])
def test_taylor_remainder_bounds_linearization_error(name):
    F = {"euler": EULER, "rk4": RK4}[name]
    if name == "euler":
        eta_H = arm.arm_hessian_bound(PARAMS, U_MAX, DELTA)  # proven (closed form)
    else:
        eta_H = float(hessian_bound(F, PARAMS, BOX, jax.random.key(2)).value)
    k1, k2, k3 = jax.random.split(FRESH, 3)
    xb, ub = sample_box(k1, BOX, 20_000)
    x2, u2 = sample_box(k2, BOX, 20_000)
    # Steps of many sizes (not so small that rounding dominates), the segment inside the box.
    t = 1e-3 + (1 - 1e-3) * jax.random.uniform(k3, (20_000, 1)) ** 3
    xs, us = xb + t * (x2 - xb), ub + t * (u2 - ub)

    def ratio(xb, ub, x, u):
        A, B, c = linearize(F, xb, ub, PARAMS)
        err = jnp.linalg.norm(F(x, u, PARAMS) - (A @ x + B @ u + c))
        bound = taylor_remainder_bound(eta_H, jnp.linalg.norm(x - xb), jnp.linalg.norm(u - ub))
        return err / bound

    r = jax.jit(jax.vmap(ratio))(xb, ub, xs, us)
    assert float(jnp.max(r)) <= 1.0
    assert float(jnp.max(r)) >= 0.2  # not vacuous


def test_paper_linearization_bound_closed_form():
    got = paper_linearization_bound(0.5, 2.0, 3.0, 4.0, 0.1, 0.2)
    np.testing.assert_allclose(got, 0.5 + 2.0 * (3.0 * 0.1 + 4.0 * 0.2), rtol=1e-15)
    np.testing.assert_allclose(taylor_remainder_bound(2.0, 0.3, 0.4), 0.25, rtol=1e-15)


@pytest.mark.parametrize("name", ["euler", "rk4"])
def test_lipschitz_constants_bound_differences(name):
    F = {"euler": EULER, "rk4": RK4}[name]
    l1, l2 = lipschitz_constants(F, PARAMS, BOX, jax.random.key(3))
    k1, k2 = jax.random.split(FRESH)
    xa, ua = sample_box(k1, BOX, 50_000)
    xb, ub = sample_box(k2, BOX, 50_000)
    # Pairs both close and far apart.
    t = jnp.concatenate([jnp.full((25_000, 1), 1e-3), jnp.ones((25_000, 1))])
    xb, ub = xa + t * (xb - xa), ua + t * (ub - ua)

    def ratio(xa, ua, xb, ub):
        gap = jnp.linalg.norm(F(xa, ua, PARAMS) - F(xb, ub, PARAMS))
        return gap / (l1.value * jnp.linalg.norm(xa - xb) + l2.value * jnp.linalg.norm(ua - ub))

    r = jax.jit(jax.vmap(ratio))(xa, ua, xb, ub)
    assert float(jnp.max(r)) <= 1.0
    assert float(jnp.max(r)) >= 0.5


def test_lipschitz_constant_of_inputs_closed_form():
    # Euler: B = delta [J; I], ||B||_2 = delta sqrt(1 + sigma_max(J)^2). Its sup over the box
    # on a fine grid of the angles bounds the sampled maximum and is within the margin.
    _, l2 = lipschitz_constants(EULER, PARAMS, BOX, jax.random.key(4), samples=20_000)
    l = np.asarray(arm.PAPER_LENGTHS)
    grid = [
        np.linspace(a, b, 41) for a, b in zip(LIMITS.x_lower[2:], LIMITS.x_upper[2:], strict=True)
    ]
    th = np.stack(np.meshgrid(*grid, indexing="ij"), -1).reshape(-1, 3)
    J = np.stack([-l * np.sin(th), l * np.cos(th)], axis=1)  # (n, 2, 3)
    sup = DELTA * np.sqrt(1 + np.linalg.norm(J, 2, axis=(1, 2)) ** 2).max()
    assert float(l2.sampled_max) <= sup * (1 + 1e-12)
    assert float(l2.sampled_max) >= sup * 0.995
    assert float(l2.value) >= sup


def test_mismatch_bound_covers_fresh_samples():
    bound = mismatch_bound(arm.exact_step(DELTA), EULER, PARAMS, BOX, jax.random.key(5))
    xs, us = sample_box(FRESH, BOX, 100_000)
    plant = arm.exact_step(DELTA)

    def gap(x, u):
        return jnp.linalg.norm(plant(x, u, PARAMS) - EULER(x, u, PARAMS))

    gap = jax.jit(jax.vmap(gap))(xs, us)
    assert float(jnp.max(gap)) <= float(bound.value)
    # Closed form: the gap is in the position only, ||sum l_i (e(th + d w) - e(th) - d w e'(th))||
    # <= sum l_i (d w_i)^2 / 2.
    l = np.asarray(arm.PAPER_LENGTHS)
    assert float(bound.sampled_max) <= np.sum(l * (DELTA * U_MAX) ** 2 / 2)


def test_sample_box_is_inside_and_uniform():
    xs, us = sample_box(FRESH, BOX, 50_000)
    assert xs.shape == (50_000, 5) and us.shape == (50_000, 3)
    assert bool(jnp.all((xs >= BOX.x_lower) & (xs <= BOX.x_upper)))
    assert bool(jnp.all((us >= BOX.u_lower) & (us <= BOX.u_upper)))
    np.testing.assert_allclose(jnp.mean(us, 0), 0.0, atol=0.01 * U_MAX)
    np.testing.assert_allclose(jnp.var(us, 0), (2 * U_MAX) ** 2 / 12, rtol=0.03)


def test_bad_inputs_raise():
    inf_box = Box(*(jnp.asarray(v) for v in LIMITS))  # px, py unbounded
    with pytest.raises(ValueError, match="finite"):
        check_box(inf_box)
    with pytest.raises(ValueError, match="finite"):
        hessian_bound(RK4, PARAMS, inf_box, jax.random.key(0), samples=10)
    swapped = BOX._replace(u_lower=BOX.u_upper, u_upper=BOX.u_lower)
    with pytest.raises(ValueError, match="u_lower must be <="):
        lipschitz_constants(RK4, PARAMS, swapped, jax.random.key(0), samples=10)
    with pytest.raises(ValueError, match="equal length"):
        check_box(BOX._replace(x_upper=BOX.x_upper[:3]))
    with pytest.raises(ValueError, match="samples"):
        hessian_bound(RK4, PARAMS, BOX, jax.random.key(0), samples=0)
    with pytest.raises(ValueError, match="margin"):
        mismatch_bound(RK4, EULER, PARAMS, BOX, jax.random.key(0), samples=10, margin=-0.1)
