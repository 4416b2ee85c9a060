"""Derivatives of the MPC solve against central finite differences (float64).

Every parameter group of the linear OCP (x0, reference, Q, R, bounds, link lengths; P through
the LQOCP path), at a point where input and state bounds are active and at one where none is,
by reverse mode, forward mode and under vmap; and the DARE's implicit derivative.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc.arm import model as arm
from jaxmpc.arm import tasks
from jaxmpc.gradients import check_gradient, ocp_solution, solve_lqocp
from jaxmpc.mpc import build_ocp, cold_guess
from jaxmpc.solvers.lqr import solve_dare

# One worker runs this module: its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("test_gradients")

N = 5
H = 1e-5
RTOL = 1e-5
GROUPS = ("x0", "reference", "Q", "R", "x_lower", "x_upper", "u_lower", "u_upper", "lengths")


def _setup(active: bool):
    task = tasks.reaching_task(steps=4, horizon=N)
    setup = tasks.arm_setup(task.reference, horizon=N, bound_samples=500)
    spec = setup.spec._replace(qp_tol=1e-12, qp_iterations=100)
    params = setup.params
    x0 = jnp.asarray(task.x0)
    if active:
        # The goal is far: the inputs saturate; th2 decreases toward the goal: bound it.
        params = params._replace(x_lower=params.x_lower.at[3].set(x0[3] - 0.04))
    else:
        # A goal near the start: nothing is active.
        goal = x0.at[2:].add(jnp.asarray([0.02, -0.03, 0.01]))
        goal = goal.at[:2].set(arm.forward_kinematics(goal[2:], params.model))
        params = params._replace(reference=jnp.broadcast_to(goal, params.reference.shape))
    guess = cold_guess(spec, params, x0)
    return spec, params, x0, guess


def _objective(spec, guess, weights):
    def f(params, x0):
        sol = ocp_solution(spec, params, x0, guess)
        return jnp.sum(weights * sol.plan.us) + jnp.sum(sol.plan.xs[1:, 2:] ** 2)

    return f


def _group_direction(params, x0, group, rng):
    zeros = jax.tree.map(jnp.zeros_like, (params, x0))
    p_dir, x_dir = zeros
    if group == "x0":
        return p_dir, jnp.asarray(rng.normal(size=x0.shape))
    if group == "lengths":
        return p_dir._replace(model=arm.ArmParams(jnp.asarray(rng.normal(size=3)))), x_dir
    shape = getattr(params, group).shape
    v = rng.normal(size=shape)
    if group in ("Q", "R"):
        v = v + v.T  # weights stay symmetric
    return p_dir._replace(**{group: jnp.asarray(v)}), x_dir


def _close(ad, fd):
    ad, fd = float(ad), float(fd)
    scale = max(abs(ad), abs(fd))
    return scale < 1e-9 or abs(ad - fd) <= RTOL * scale, (ad, fd)


@pytest.fixture(scope="module", params=[True, False], ids=["active", "inactive"])
def case(request):
    spec, params, x0, guess = _setup(request.param)
    weights = jnp.asarray(np.random.default_rng(0).normal(size=(N, arm.NU)))
    f = _objective(spec, guess, weights)
    fj = jax.jit(f)
    grad = jax.jit(jax.grad(lambda z: f(*z)))((params, x0))
    return request.param, spec, params, x0, guess, f, fj, grad


def test_active_set_is_as_intended(case):
    active, spec, params, x0, guess, *_ = case
    sol = jax.jit(ocp_solution, static_argnums=0)(spec, params, x0, guess)
    assert int(sol.status) == 0
    n_active = int(jnp.sum(jnp.abs(sol.qp.y_box) > 1e-8) + jnp.sum(jnp.abs(sol.qp.y) > 1e-8))
    assert (n_active > 0) == active
    if active:
        assert float(jnp.max(jnp.abs(sol.qp.y))) > 1e-6  # a state bound row is active


@pytest.mark.parametrize("group", GROUPS)
def test_reverse_mode_matches_central_differences(case, group):
    _, _, params, x0, _, _, fj, grad = case
    direction = _group_direction(params, x0, group, np.random.default_rng(GROUPS.index(group)))
    ad = sum(
        jnp.sum(g * d)
        for g, d in zip(jax.tree.leaves(grad), jax.tree.leaves(direction), strict=True)
    )
    moved = lambda s: jax.tree.map(lambda a, d: a + s * d, (params, x0), direction)  # noqa: E731
    fd = (fj(*moved(H)) - fj(*moved(-H))) / (2 * H)
    ok, values = _close(ad, fd)
    assert ok, (group, values)


def test_forward_mode_matches_reverse_mode(case):
    _, _, params, x0, _, f, _, grad = case
    direction = _group_direction(params, x0, "lengths", np.random.default_rng(3))
    direction = (direction[0]._replace(Q=jnp.eye(5), u_upper=jnp.ones(3)), jnp.ones(5))
    jvp = jax.jit(lambda z, d: jax.jvp(lambda z: f(*z), (z,), (d,))[1])((params, x0), direction)
    ad = sum(
        jnp.sum(g * d)
        for g, d in zip(jax.tree.leaves(grad), jax.tree.leaves(direction), strict=True)
    )
    np.testing.assert_allclose(jvp, ad, rtol=1e-9)


def test_gradients_under_vmap(case):
    _, _, params, x0, _, f, fj, _ = case
    offsets = jnp.asarray([[0.0] * 5, [0.0, 0.0, 1e-3, -2e-3, 1e-3], [0.0, 0.0, -2e-3, 1e-3, 0.0]])
    x0s = x0 + offsets
    batched = jax.jit(jax.vmap(jax.grad(f, argnums=(0, 1)), in_axes=(None, 0)))(params, x0s)
    key = jax.random.key(0)
    for i in (1, 2):
        grads_i = jax.tree.map(lambda g: g[i], batched)  # noqa: B023
        check = check_gradient(lambda z: fj(params, z), x0s[i], key, h=H)  # noqa: B023
        ad = jnp.dot(grads_i[1], check.direction)
        ok, values = _close(ad, check.finite_difference)
        assert ok, values
        d_len = jnp.asarray([0.3, -0.5, 0.8])
        ad = jnp.dot(grads_i[0].model.lengths, d_len)
        fd = (
            fj(params._replace(model=arm.ArmParams(params.model.lengths + H * d_len)), x0s[i])
            - fj(params._replace(model=arm.ArmParams(params.model.lengths - H * d_len)), x0s[i])
        ) / (2 * H)
        ok, values = _close(ad, fd)
        assert ok, values


@pytest.mark.parametrize("active", [True, False], ids=["active", "inactive"])
def test_terminal_weight_P_through_the_lqocp(active):
    spec, params, x0, guess = _setup(active)
    zeros_x, zeros_u = jnp.zeros((N, 5)), jnp.zeros((N, 3))
    ocp, _ = build_ocp(spec, params, x0, guess, 0, zeros_x, zeros_u)
    w = jnp.asarray(np.random.default_rng(1).normal(size=(N, 3)))

    @jax.jit
    def f(P):
        sol = solve_lqocp(ocp._replace(P=P), spec.state_rows, max_iter=100, tol=1e-12)
        return jnp.sum(w * sol.plan.us) + jnp.sum(sol.plan.xs**2)

    v = np.random.default_rng(2).normal(size=(5, 5))
    check = check_gradient(f, ocp.P, None, h=H, direction=jnp.asarray(v + v.T))
    ok, values = _close(check.autodiff, check.finite_difference)
    assert ok, values


def test_dare_implicit_derivative():
    rng = np.random.default_rng(5)
    A = 1.2 * rng.normal(size=(4, 4)) / 2.0
    B = rng.normal(size=(4, 2))
    Q, R = np.eye(4), np.eye(2)
    W = jnp.asarray(rng.normal(size=(4, 4)))

    def f(args):
        sol = solve_dare(*args)
        return jnp.sum(W * sol.P) + jnp.sum(sol.K**2)

    args = tuple(jnp.asarray(v) for v in (A, B, Q, R))
    sym = lambda M: M + M.T  # noqa: E731
    direction = tuple(jnp.asarray(v) for v in (rng.normal(size=(4, 4)), rng.normal(size=(4, 2))))
    direction += (
        jnp.asarray(sym(rng.normal(size=(4, 4)))),
        jnp.asarray(sym(rng.normal(size=(2, 2)))),
    )
    for mode in ("reverse", "forward"):
        check = check_gradient(jax.jit(f), args, None, h=H, mode=mode, direction=direction)
        assert float(check.rel_error) <= 1e-7, check
    # A not stabilizable system: zero derivative, not NaN.
    theta = jnp.asarray([2.0, 1.0, 0.5])
    B5 = 0.1 * jnp.concatenate(
        [arm.position_jacobian(theta, arm.paper_params(jnp.float64)), jnp.eye(3)]
    )
    g = jax.grad(lambda q: solve_dare(jnp.eye(5), B5, q * jnp.eye(5), jnp.eye(3)).P.sum())(1.0)
    assert float(g) == 0.0


def test_tube_tightening_is_differentiable():
    from jaxmpc.tube import support_tightening

    Acl = jnp.broadcast_to(0.9 * jnp.eye(3) + 0.01, (4, 3, 3))
    f = lambda a: support_tightening(a * Acl, 0.01, jnp.eye(3)).sum()  # noqa: E731
    g = jax.grad(f)(1.0)
    assert jnp.isfinite(g)
    np.testing.assert_allclose(g, (f(1.0 + 1e-6) - f(1.0 - 1e-6)) / 2e-6, rtol=1e-6)
