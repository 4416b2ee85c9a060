"""Affine models against central finite differences and a Python rollout loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc.arm import model as arm
from jaxmpc.dynamics import euler, rk4
from jaxmpc.linearize import linearize, linearize_trajectory, rollout

PARAMS = arm.ArmParams(jnp.asarray(arm.PAPER_LENGTHS, jnp.float64))
LIMITS = arm.paper_limits()
MODELS = {
    "rk4": rk4(arm.vector_field, arm.PAPER_DELTA),
    "euler": euler(arm.vector_field, arm.PAPER_DELTA),
    "rk4x3": rk4(arm.vector_field, 0.3, substeps=3),
}


def _random_points(seed, n):
    rng = np.random.default_rng(seed)
    theta = rng.uniform(LIMITS.x_lower[2:], LIMITS.x_upper[2:], (n, 3))
    p = rng.uniform(-5.0, 5.0, (n, 2))
    u = rng.uniform(-1.0, 1.0, (n, 3))  # beyond the input box: the Jacobians hold anywhere
    return np.concatenate([p, theta], axis=1), u


def _central_differences(F, x, u, h=1e-5):
    Fj = jax.jit(F)
    f = lambda x, u: np.asarray(Fj(jnp.asarray(x), jnp.asarray(u), PARAMS))  # noqa: E731
    A = np.stack([(f(x + h * e, u) - f(x - h * e, u)) / (2 * h) for e in np.eye(x.size)], axis=1)
    B = np.stack([(f(x, u + h * e) - f(x, u - h * e)) / (2 * h) for e in np.eye(u.size)], axis=1)
    return A, B


def _rel(a, b):
    return np.linalg.norm(np.asarray(a) - b) / np.linalg.norm(b)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_jacobians_equal_central_differences(name):
    F = MODELS[name]
    xs, us = _random_points(0, 6)
    lin = jax.jit(lambda x, u: linearize(F, x, u, PARAMS))
    for x, u in zip(xs, us, strict=True):
        A_fd, B_fd = _central_differences(F, x, u)
        model = lin(x, u)
        assert _rel(model.A, A_fd) <= 1e-7
        assert _rel(model.B, B_fd) <= 1e-7
        # The A of the arm is I plus a coupling of the angles into the position only.
        np.testing.assert_allclose(np.asarray(model.A)[2:], np.eye(5)[2:], atol=1e-15)
        np.testing.assert_allclose(np.asarray(model.A)[:, :2], np.eye(5)[:, :2], atol=1e-15)


def test_euler_jacobians_closed_form():
    F = MODELS["euler"]
    d = arm.PAPER_DELTA
    x, u = (v[0] for v in _random_points(1, 1))
    l, th = np.asarray(arm.PAPER_LENGTHS), x[2:]
    A = np.eye(5)
    A[0, 2:] = -d * l * np.cos(th) * u
    A[1, 2:] = -d * l * np.sin(th) * u
    B = d * np.concatenate([np.stack([-l * np.sin(th), l * np.cos(th)]), np.eye(3)])
    model = linearize(F, jnp.asarray(x), jnp.asarray(u), PARAMS)
    np.testing.assert_allclose(model.A, A, rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(model.B, B, rtol=1e-14, atol=1e-16)


@pytest.mark.parametrize("name", ["rk4", "euler"])
def test_trajectory_linearization_equals_pointwise_differences(name):
    F = MODELS[name]
    xs, us = _random_points(2, 8)
    model = jax.jit(lambda xs, us: linearize_trajectory(F, xs, us, PARAMS))(xs, us)
    assert model.A.shape == (8, 5, 5) and model.B.shape == (8, 5, 3) and model.c.shape == (8, 5)
    for k in range(8):
        A_fd, B_fd = _central_differences(F, xs[k], us[k])
        assert _rel(model.A[k], A_fd) <= 1e-7
        assert _rel(model.B[k], B_fd) <= 1e-7
        single = linearize(F, jnp.asarray(xs[k]), jnp.asarray(us[k]), PARAMS)
        for a, b in zip(single, model, strict=True):
            np.testing.assert_allclose(b[k], a, rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("name", ["rk4", "euler"])
def test_affine_term_makes_model_exact_at_point_and_second_order_nearby(name):
    F = MODELS[name]
    xs, us = _random_points(3, 4)
    rng = np.random.default_rng(4)
    for x, u in zip(xs, us, strict=True):
        x, u = jnp.asarray(x), jnp.asarray(u)
        A, B, c = linearize(F, x, u, PARAMS)
        np.testing.assert_allclose(A @ x + B @ u + c, F(x, u, PARAMS), rtol=1e-14, atol=1e-14)
        # Away from the point the error is quadratic in the step: ratio ~4 when halving it.
        dx, du = rng.normal(size=5), rng.normal(size=3)
        errors = []
        for s in (1e-2, 5e-3):
            xn, un = x + s * dx, u + s * du
            errors.append(float(jnp.linalg.norm(F(xn, un, PARAMS) - (A @ xn + B @ un + c))))
        assert 3.5 < errors[0] / errors[1] < 4.5, errors


def test_affine_model_of_affine_map_is_exact_everywhere():
    rng = np.random.default_rng(5)
    A0, B0, c0 = rng.normal(size=(4, 4)), rng.normal(size=(4, 2)), rng.normal(size=4)

    def F(x, u, p):
        return jnp.asarray(A0) @ x + jnp.asarray(B0) @ u + jnp.asarray(c0)

    A, B, c = linearize(F, jnp.asarray(rng.normal(size=4)), jnp.asarray(rng.normal(size=2)), None)
    np.testing.assert_allclose(A, A0, rtol=1e-15)
    np.testing.assert_allclose(B, B0, rtol=1e-15)
    np.testing.assert_allclose(c, c0, rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("name", ["rk4", "euler"])
def test_rollout_matches_python_loop(name):
    F = MODELS[name]
    rng = np.random.default_rng(6)
    x0 = arm.state_from_angles(jnp.asarray([2.0, 1.0, 0.5]), PARAMS)
    us = jnp.asarray(rng.uniform(-0.2, 0.2, (12, 3)))
    xs = jax.jit(lambda x0, us: rollout(F, x0, us, PARAMS))(x0, us)
    assert xs.shape == (13, 5)
    x = x0
    np.testing.assert_array_equal(xs[0], x0)
    for k in range(12):
        x = F(x, us[k], PARAMS)
        np.testing.assert_allclose(xs[k + 1], x, rtol=1e-14, atol=1e-14)
