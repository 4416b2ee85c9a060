"""Discretizers and the planar arm against closed forms, scipy and exact kinematics."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from jaxmpc import _memo, dynamics
from jaxmpc.arm import model as arm
from jaxmpc.arm import tasks
from jaxmpc.dynamics import euler, rk4

PARAMS = arm.ArmParams(jnp.asarray(arm.PAPER_LENGTHS, jnp.float64))
LIMITS = arm.paper_limits()


def _linear_system(seed, nx=4, nu=2):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(nx, nx)) / np.sqrt(nx)
    B = rng.normal(size=(nx, nu))
    x = rng.normal(size=nx)
    u = rng.normal(size=nu)
    return A, B, x, u


def _linear_field(A, B):
    A, B = jnp.asarray(A), jnp.asarray(B)
    return lambda x, u, p: A @ x + B @ u


def _augmented(A, B):
    """`M = [[A, B], [0, 0]]`: the zero-order-hold flow is `expm(delta M)` on `(x, u)`."""
    nx, nu = B.shape
    M = np.zeros((nx + nu, nx + nu))
    M[:nx, :nx], M[:nx, nx:] = A, B
    return M


# `rk4`'s two forms of its stages (`dynamics.LOOP_STAGES_ABOVE` forced): looped, unrolled.
FORMS = {"looped": -1, "unrolled": 10**9}


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("seed", range(3))
def test_euler_and_rk4_on_linear_system_are_truncated_exponentials(seed, form, monkeypatch):
    # For x' = M z (z = (x, u), u held) one Euler step is (I + hM) z and one RK4 step is the
    # degree-4 Taylor polynomial of expm(hM) z, exactly.
    monkeypatch.setattr(dynamics, "LOOP_STAGES_ABOVE", FORMS[form])
    A, B, x, u = _linear_system(seed)
    h = 0.3
    M = _augmented(A, B)
    z = np.concatenate([x, u])
    nx = x.size
    taylor = sum(np.linalg.matrix_power(h * M, i) / math.factorial(i) for i in range(5))
    f = _linear_field(A, B)
    np.testing.assert_allclose(euler(f, h)(x, u, None), (z + h * M @ z)[:nx], rtol=1e-13)
    np.testing.assert_allclose(rk4(f, h)(x, u, None), (taylor @ z)[:nx], rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("seed", range(3))
def test_rk4_substeps_converge_to_expm(seed):
    A, B, x, u = _linear_system(seed)
    delta = 0.5
    exact = (scipy.linalg.expm(delta * _augmented(A, B)) @ np.concatenate([x, u]))[: x.size]
    f = _linear_field(A, B)
    err = [np.linalg.norm(rk4(f, delta, substeps=n)(x, u, None) - exact) for n in (4, 8, 16)]
    assert err[2] <= 1e-8 * np.linalg.norm(exact)
    for a, b in zip(err[:-1], err[1:], strict=True):
        assert 12.0 < a / b < 20.0, err  # fourth order in the substep


def test_rk4_loops_its_stages_above_the_size_rule(monkeypatch):
    """A vector field above `LOOP_STAGES_ABOVE` operations gets one `scan` over the stages,
    one at or below it none; both forms give the same step, Jacobian and Hessian (the arm's
    kinematics, forced into each form) to rounding."""
    x = arm.state_from_angles(jnp.asarray(tasks.START_ANGLES), PARAMS)
    u = jnp.asarray([0.7, -1.1, 0.9])
    size = dynamics._operations(arm.vector_field, x, u, PARAMS)
    assert 0 < size
    results, mu = {}, jnp.arange(1.0, 6.0)

    def rule(threshold):
        # rk4 hands out one model per vector field and settings, and JAX keeps its traces:
        # a changed rule reaches models built after it.
        monkeypatch.setattr(dynamics, "LOOP_STAGES_ABOVE", threshold)
        _memo._cached.cache_clear()

    for form, threshold in FORMS.items():
        rule(threshold)
        step = rk4(arm.vector_field, 0.1)
        forced = rk4(arm.vector_field, 0.1, loop_stages=form == "looped")
        assert str(jax.make_jaxpr(forced)(x, u, PARAMS)) == str(
            jax.make_jaxpr(step)(x, u, PARAMS)
        ), form
        jaxpr = str(jax.make_jaxpr(step)(x, u, PARAMS))
        assert ("scan" in jaxpr) == (form == "looped"), form
        results[form] = (
            step(x, u, PARAMS),
            jax.jacfwd(step)(x, u, PARAMS),
            jax.hessian(lambda v, step=step: mu @ step(v[:5], v[5:], PARAMS))(
                jnp.concatenate([x, u])
            ),
        )
    for looped, unrolled in zip(results["looped"], results["unrolled"], strict=True):
        np.testing.assert_allclose(looped, unrolled, rtol=1e-13, atol=1e-14)
    rule(size)
    assert "scan" not in str(jax.make_jaxpr(rk4(arm.vector_field, 0.1))(x, u, PARAMS))
    rule(size - 1)
    assert "scan" in str(jax.make_jaxpr(rk4(arm.vector_field, 0.1))(x, u, PARAMS))


def _global_error(method, n, x0, u, T):
    step = jax.jit(method(arm.vector_field, T / n))
    x = x0
    for _ in range(n):
        x = step(x, u, PARAMS)
    exact = arm.exact_step(T)(x0, u, PARAMS)
    return float(jnp.linalg.norm(x - exact))


def test_order_of_accuracy_against_exact_arm_flow():
    # Over a fixed time T, the global error of Euler is O(h) and of RK4 O(h^4): halving the
    # step divides them by ~2 and ~16.
    x0 = arm.state_from_angles(jnp.asarray(tasks.START_ANGLES), PARAMS)
    u = jnp.asarray([0.7, -1.1, 0.9])
    T = 1.0
    e_euler = [_global_error(euler, n, x0, u, T) for n in (20, 40, 80)]
    e_rk4 = [_global_error(rk4, n, x0, u, T) for n in (5, 10, 20)]
    for a, b in zip(e_euler[:-1], e_euler[1:], strict=True):
        assert 1.8 < a / b < 2.2, e_euler
    for a, b in zip(e_rk4[:-1], e_rk4[1:], strict=True):
        assert 13.0 < a / b < 19.0, e_rk4


def test_discretizers_reject_bad_arguments():
    for bad in (0.0, -0.1, "0.1", None):
        with pytest.raises(ValueError, match="delta"):
            euler(arm.vector_field, bad)
        with pytest.raises(ValueError, match="delta"):
            rk4(arm.vector_field, bad)
    for bad in (0, -1, 2.0):
        with pytest.raises(ValueError, match="substeps"):
            rk4(arm.vector_field, 0.1, substeps=bad)
    for bad in (1, "yes"):
        with pytest.raises(ValueError, match="loop_stages"):
            rk4(arm.vector_field, 0.1, loop_stages=bad)


def test_position_jacobian_is_derivative_of_forward_kinematics():
    rng = np.random.default_rng(0)
    for _ in range(5):
        th = rng.uniform(-np.pi, np.pi, 3)
        h = 1e-6
        fd = np.stack(
            [
                (
                    arm.forward_kinematics(th + h * e, PARAMS)
                    - arm.forward_kinematics(th - h * e, PARAMS)
                )
                / (2 * h)
                for e in np.eye(3)
            ],
            axis=1,
        )
        np.testing.assert_allclose(arm.position_jacobian(th, PARAMS), fd, rtol=1e-8, atol=1e-9)
        # The vector field (written as elementwise sums) is [J(th); I] u with this Jacobian.
        u = rng.uniform(-0.2, 0.2, 3)
        x = np.concatenate([rng.uniform(-1, 1, 2), th])
        np.testing.assert_allclose(
            arm.vector_field(x, u, PARAMS), np.concatenate([fd @ u, u]), rtol=1e-8, atol=1e-9
        )


@pytest.mark.parametrize("elbow", [1, -1])
def test_inverse_kinematics_round_trip(elbow):
    rng = np.random.default_rng(1 if elbow == 1 else 2)
    for _ in range(20):
        th1 = rng.uniform(-np.pi, np.pi)
        rel = elbow * rng.uniform(0.05, np.pi - 0.05)  # sign of the relative angle = branch
        theta = np.array([th1, th1 + rel, rng.uniform(-np.pi, np.pi)])
        p = np.asarray(arm.forward_kinematics(theta, PARAMS))
        back = arm.inverse_kinematics(p, theta[2], PARAMS, elbow=elbow)
        np.testing.assert_allclose(arm.forward_kinematics(back, PARAMS), p, atol=1e-12)
        wrapped = np.angle(np.exp(1j * (back - theta)))  # equal modulo 2 pi
        np.testing.assert_allclose(wrapped, 0.0, atol=1e-9)
        other = arm.inverse_kinematics(p, theta[2], PARAMS, elbow=-elbow)
        np.testing.assert_allclose(arm.forward_kinematics(other, PARAMS), p, atol=1e-12)
        assert abs(np.angle(np.exp(1j * (other[1] - back[1])))) > 1e-3  # the other branch


def test_inverse_kinematics_rejects_unreachable_and_bad_elbow():
    with pytest.raises(ValueError, match="out of reach"):
        arm.inverse_kinematics((20.0, 0.0), 0.0, PARAMS)
    with pytest.raises(ValueError, match="elbow"):
        arm.inverse_kinematics((0.0, 4.0), 0.3, PARAMS, elbow=0)


def test_task_angles_are_exact_and_inside_bounds():
    lengths = np.asarray(arm.PAPER_LENGTHS)
    cases = [
        (tasks.START_ANGLES, arm.PAPER_START, [(-1, 2), (-2, 1), (3, 1)]),
        (tasks.GOAL_ANGLES, arm.PAPER_GOAL, [(-1, 2), (2, 1), (1, 3)]),
    ]
    for theta, point, links in cases:
        theta = np.asarray(theta)
        link_vectors = lengths[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
        np.testing.assert_allclose(link_vectors, np.asarray(links, float), atol=1e-14)
        np.testing.assert_allclose(arm.forward_kinematics(theta, PARAMS), point, atol=1e-14)
        assert np.all(theta >= LIMITS.x_lower[2:]) and np.all(theta <= LIMITS.x_upper[2:])
    task = tasks.reaching_task(steps=5, horizon=3)
    np.testing.assert_allclose(task.x0[:2], arm.PAPER_START, atol=1e-14)
    np.testing.assert_allclose(task.reference[-1, :2], arm.PAPER_GOAL, atol=1e-14)


def test_feasible_inverse_kinematics_respects_bounds():
    lo, hi = LIMITS.x_lower[2:], LIMITS.x_upper[2:]
    points = [arm.PAPER_START, arm.PAPER_GOAL, (1.0, 5.0), (0.5, 3.0), (-2.0, 5.0)]
    points += list(tasks.tracking_path(np.linspace(0.0, 1.0, 7)))
    for point in points:
        theta = arm.feasible_inverse_kinematics(point, PARAMS, LIMITS)
        assert np.all(theta >= lo - 1e-12) and np.all(theta <= hi + 1e-12), (point, theta)
        np.testing.assert_allclose(arm.forward_kinematics(theta, PARAMS), point, atol=1e-10)
    # `near` picks the solution next to it: the start angles up to the grid spacing.
    near = np.asarray(tasks.START_ANGLES)
    theta = arm.feasible_inverse_kinematics(arm.PAPER_START, PARAMS, LIMITS, near=near)
    np.testing.assert_allclose(theta, near, atol=5e-4)


def test_feasible_inverse_kinematics_raises_on_unreachable():
    with pytest.raises(ValueError, match="no joint solution"):
        arm.feasible_inverse_kinematics((20.0, 0.0), PARAMS, LIMITS)  # beyond the reach
    # Within reach (|p| = 3 < 7.6) but every link points upward in the box: py >= 0.
    with pytest.raises(ValueError, match="no joint solution"):
        arm.feasible_inverse_kinematics((0.0, -3.0), PARAMS, LIMITS)


def _arm_field_numpy(x, u):
    l, th = np.asarray(arm.PAPER_LENGTHS), x[2:]
    return np.concatenate([[-np.sum(l * np.sin(th) * u), np.sum(l * np.cos(th) * u)], u])


def test_exact_step_keeps_offset_and_matches_fine_integration():
    rng = np.random.default_rng(3)
    delta = 0.1
    step = jax.jit(arm.exact_step(delta))
    fine = jax.jit(rk4(arm.vector_field, delta, substeps=40))
    for _ in range(5):
        theta = rng.uniform(LIMITS.x_lower[2:], LIMITS.x_upper[2:])
        offset = rng.normal(size=2) * 0.1
        x = np.concatenate([np.asarray(arm.forward_kinematics(theta, PARAMS)) + offset, theta])
        u = rng.uniform(-np.pi / 16, np.pi / 16, 3) * 4
        x_next = np.asarray(step(x, u, PARAMS))
        np.testing.assert_allclose(x_next[2:], theta + delta * u, rtol=1e-15)
        new_offset = x_next[:2] - np.asarray(arm.forward_kinematics(x_next[2:], PARAMS))
        np.testing.assert_allclose(new_offset, offset, atol=1e-14)
        ivp = scipy.integrate.solve_ivp(
            lambda t, y, u=u: _arm_field_numpy(y, u),
            (0.0, delta),
            x,
            method="DOP853",
            rtol=1e-13,
            atol=1e-13,
        )
        np.testing.assert_allclose(x_next, ivp.y[:, -1], atol=1e-11)
        np.testing.assert_allclose(x_next, fine(x, u, PARAMS), atol=1e-13)
    # The Euler model is NOT the true step: its one-step error is visible.
    x = arm.state_from_angles(jnp.asarray(tasks.START_ANGLES), PARAMS)
    u = jnp.full(3, np.pi / 16)
    gap = jnp.linalg.norm(euler(arm.vector_field, delta)(x, u, PARAMS) - step(x, u, PARAMS))
    assert gap > 1e-4


def test_additive_plant_adds_the_disturbance_to_the_model_step():
    from jaxmpc import additive_plant, analytic_arm_plant

    rng = np.random.default_rng(5)
    F = arm.exact_step(0.1)
    plant = analytic_arm_plant(0.1)  # built on additive_plant
    own = additive_plant(F, arm.NX, arm.NU, PARAMS)
    assert (own.nx, own.nu) == (arm.NX, arm.NU)
    for _ in range(3):
        theta = rng.uniform(LIMITS.x_lower[2:], LIMITS.x_upper[2:])
        x = np.concatenate([np.asarray(arm.forward_kinematics(theta, PARAMS)), theta])
        u, w = rng.uniform(-0.2, 0.2, 3), rng.normal(size=5) * 1e-3
        expected = np.asarray(F(x, u, PARAMS)) + w
        for p in (plant, own):
            state = p.init(jnp.asarray(x), p.params)
            np.testing.assert_array_equal(p.measure(state, p.params), x)
            np.testing.assert_allclose(p.step(state, u, w, p.params), expected, rtol=1e-15)
    # The disturbance is cast to the state's dtype; bad arguments are named.
    x32 = jnp.zeros(2, jnp.float32)
    out = additive_plant(lambda x, u, p: x + u, 2, 2).step(x32, x32, jnp.ones(2), ())
    assert out.dtype == jnp.float32
    with pytest.raises(TypeError, match="step"):
        additive_plant(None, 2, 2)
    with pytest.raises(ValueError, match="nx"):
        additive_plant(lambda x, u, p: x, 0, 2)
    with pytest.raises(TypeError, match="nu"):
        additive_plant(lambda x, u, p: x, 2, 2.0)


def test_equal_arguments_give_one_model():
    """One model object per vector field and settings (so a second `setup` reuses what was
    compiled for the first); an unhashable vector field still gets a model, built anew."""
    f = arm.vector_field
    assert rk4(f, 0.1) is rk4(f, 0.1) and euler(f, 0.1) is euler(f, 0.1)
    assert rk4(f, 0.1) is not rk4(f, 0.2) and rk4(f, 0.1) is not rk4(f, 0.1, substeps=2)
    assert rk4(f, 0.1, loop_stages=True) is not rk4(f, 0.1, loop_stages=False)

    class Field:
        __hash__ = None  # unhashable

        def __call__(self, x, u, p):
            return f(x, u, p)

    x = arm.state_from_angles(jnp.asarray(tasks.START_ANGLES), PARAMS)
    u = jnp.asarray([0.7, -1.1, 0.9])
    np.testing.assert_allclose(rk4(Field(), 0.1)(x, u, PARAMS), rk4(f, 0.1)(x, u, PARAMS))
