"""OCP 1's SQP (`jaxmpc.sqp`): its derivatives against central finite differences (float64).

Through one solve of the paper's arm (reverse mode for a scalar loss in every parameter
group, forward mode for the whole plan: zero at the saturated inputs, where the true
derivative is 0), through the ideal MPC's closed loop on the arm, and through a time-triggered
MPC's closed loop on a pendulum (a second plant, with a model parameter). The convergence
from random starts against IPOPT is in `test_ideal_vs_casadi.py`.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmpc
from jaxmpc.arm import model as arm
from jaxmpc.arm import tasks
from jaxmpc.control import ideal_mpc, time_triggered_mpc
from jaxmpc.experiments.paper import closed_loop
from jaxmpc.linearize import rollout
from jaxmpc.mpc import cold_guess, condensed_qp, terminal_weight
from jaxmpc.ocp import Prediction, cost
from jaxmpc.plants.analytic import analytic_arm_plant
from jaxmpc.sqp import held_at_bound, lagrangian_hessian, solve_nonlinear_ocp

# One worker runs this module: its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("test_sqp")

N = 5
H = 1e-6
RTOL = 2e-5
TIGHT = {"qp_tol": 1e-12, "qp_iterations": 100, "sqp_tol": 1e-11}


def _central(f, point, direction):
    moved = lambda s: jax.tree.map(lambda a, d: a + s * d, point, direction)  # noqa: E731
    return (f(moved(H)) - f(moved(-H))) / (2 * H)


def _dot(grad, direction):
    pairs = zip(jax.tree.leaves(grad), jax.tree.leaves(direction), strict=True)
    return sum(jnp.sum(g * d) for g, d in pairs)


def _close(ad, fd, rtol=RTOL, floor=1e-8):
    """Whether the AD and the central-difference directional derivatives agree: within `rtol`,
    or both below `floor` (where the difference quotient is rounding noise)."""
    ad, fd = float(ad), float(fd)
    scale = max(abs(ad), abs(fd))
    return scale < floor or abs(ad - fd) <= rtol * scale, (ad, fd)


def _noise(value) -> float:
    """The rounding noise of a central difference of a function of size `value` at step `H`
    (100 ulps of the value, over `H`): a derivative below it is indistinguishable from 0."""
    return 100 * float(np.finfo(np.float64).eps) * max(1.0, abs(float(value))) / H


def _direction(point, rng, *groups):
    """A direction in `(params, x0)`: zero except the named groups (random normal; "x0",
    "lengths" or a field of `MPCParams`)."""
    params, x0 = jax.tree.map(jnp.zeros_like, point)
    fields = {
        k: jnp.asarray(rng.normal(size=np.shape(getattr(params, k))))
        for k in groups
        if k not in ("x0", "lengths")
    }
    for weight in ("Q", "R"):  # weights stay symmetric
        if weight in fields:
            fields[weight] = fields[weight] + fields[weight].T
    if "lengths" in groups:
        fields["model"] = arm.ArmParams(jnp.asarray(rng.normal(size=3)))
    dx = jnp.asarray(rng.normal(size=x0.shape)) if "x0" in groups else x0
    return params._replace(**fields), dx


@pytest.fixture(scope="module")
def arm_solve():
    """The arm at N = 5 toward a goal its inputs saturate for at first, with joint 2's upper
    bound active and a lower bound on the tip's x (a row nonlinear in the inputs, whose
    curvature enters the Lagrangian): `(spec, point, loss, grad, plan_jvp, solve)`."""
    task = tasks.reaching_task(steps=4, horizon=N)
    setup = tasks.arm_setup(task.reference, horizon=N, bound_samples=500)
    spec = setup.spec._replace(state_rows=(0, 2, 3, 4), **TIGHT)
    x0 = jnp.asarray(task.x0)
    goal = x0.at[2:].add(jnp.asarray([0.5, -0.25, 0.02]))
    goal = goal.at[:2].set(arm.forward_kinematics(goal[2:], setup.params.model))
    params = setup.params._replace(
        reference=jnp.broadcast_to(goal, setup.params.reference.shape),
        x_upper=setup.params.x_upper.at[3].set(x0[3] + 0.03),
        x_lower=setup.params.x_lower.at[0].set(-0.15),  # the tip would pass -0.18
    )
    guess = cold_guess(spec, params, x0)
    weights = jnp.asarray(np.random.default_rng(0).normal(size=(N, arm.NU)))

    def solve(point):
        return solve_nonlinear_ocp(spec, point[0], point[1], guess, 0)

    def loss(point):
        sol = solve(point)
        return jnp.sum(weights * sol.plan.us) + jnp.sum(sol.plan.xs[1:, :2] ** 2) + sol.cost

    plan_jvp = jax.jit(lambda p, d: jax.jvp(lambda q: solve(q).plan.us, (p,), (d,)))
    point = (params, x0)
    return spec, point, jax.jit(loss), jax.jit(jax.grad(loss))(point), plan_jvp, jax.jit(solve)


def test_lagrangian_hessian_equals_autodiff_of_the_nonlinear_lagrangian(arm_solve):
    """The exact Hessian the SQP uses (Gauss-Newton part plus the dynamics' curvature, from the
    condensed blocks) equals `jax.hessian` of the objective plus `y'` times the state rows,
    both through the nonlinear rollout, at random inputs within their bounds, with random
    multipliers (the arm at N = 5, float64)."""
    spec, (params, x0) = arm_solve[0], arm_solve[1]
    rng = np.random.default_rng(3)
    rows = np.asarray(spec.state_rows)
    terminal = terminal_weight(spec, params, 0)
    zeros = (jnp.zeros((N, spec.nx)), jnp.zeros((N, spec.nu)))
    us = jnp.asarray(rng.uniform(-1.0, 1.0, size=(N, spec.nu))) * params.u_upper
    plan = Prediction(rollout(spec.model, x0, us, params.model), us)
    ocp, qp, _ = condensed_qp(spec, params, x0, plan, 0, *zeros, None, terminal)
    y = jnp.asarray(rng.normal(size=N * rows.size))

    def lagrangian(z):
        u = z.reshape(us.shape)
        xs = rollout(spec.model, x0, u, params.model)
        return cost(ocp, Prediction(xs, u)) + y @ xs[1:, rows].reshape(-1)

    ours = lagrangian_hessian(spec, params, ocp, plan, y, qp.H)
    reference = jax.hessian(lagrangian)(us.reshape(-1))
    scale = float(jnp.max(jnp.abs(reference)))
    np.testing.assert_allclose(ours, reference, rtol=0, atol=1e-9 * scale)
    # The curvature is not negligible here: the Gauss-Newton part alone is far off.
    assert float(jnp.max(jnp.abs(qp.H - reference))) > 1e-3 * scale


def test_the_arm_case_is_mixed(arm_solve):
    spec, point, *_, solve = arm_solve
    sol = solve(point)
    assert int(sol.status) == jaxmpc.OCPStatus.SOLVED
    saturated = np.abs(np.abs(np.asarray(sol.plan.us)) - np.pi / 16) < 1e-9
    assert 0 < saturated.sum() < saturated.size, saturated  # some inputs at a bound, not all
    y = np.asarray(sol.qp.y).reshape(N, len(spec.state_rows))
    assert np.max(y[:, 2]) > 1e-6  # joint 2's upper bound is active
    assert np.min(y[:, 0]) < -1e-3  # and the tip's lower bound


@pytest.mark.parametrize(
    "groups", [("x0",), ("Q",), ("R",), ("reference",), ("lengths",), ("x_lower", "u_upper")]
)
def test_reverse_mode_through_one_solve(arm_solve, groups):
    _, point, loss, grad, *_ = arm_solve
    direction = _direction(point, np.random.default_rng(len(groups[0])), *groups)
    ok, values = _close(_dot(grad, direction), _central(loss, point, direction))
    assert ok, (groups, values)


def test_forward_mode_plan_is_zero_at_saturated_inputs(arm_solve):
    _, point, *_, plan_jvp, solve = arm_solve
    direction = _direction(point, np.random.default_rng(7), "x0", "Q")
    us, dus = plan_jvp(point, direction)
    fd = np.asarray(_central(lambda p: solve(p).plan.us, point, direction))
    saturated = np.abs(np.abs(np.asarray(us)) - np.pi / 16) < 1e-9
    np.testing.assert_allclose(np.asarray(dus)[saturated], 0.0, atol=1e-10)
    np.testing.assert_allclose(fd[saturated], 0.0, atol=1e-7)
    np.testing.assert_allclose(np.asarray(dus), fd, rtol=1e-4, atol=1e-7)
    assert np.max(np.abs(fd[~saturated])) > 1e-2  # the interior inputs do move


@pytest.mark.slow
def test_reverse_mode_through_the_ideal_closed_loop():
    steps = 12
    task = tasks.reaching_task(steps=steps, horizon=N)
    setup = tasks.arm_setup(task.reference, horizon=N, bound_samples=500)
    spec = setup.spec._replace(**TIGHT)
    loop = closed_loop(ideal_mpc(spec), analytic_arm_plant(spec.delta))
    w = jnp.zeros((steps, arm.NX))

    def loss(point):
        traj = loop(point[1], w, point[0])
        return jnp.sum(traj.xs[:, :2] ** 2) + jnp.sum(traj.us**2)

    point = (setup.params, jnp.asarray(task.x0))
    grad = jax.jit(jax.grad(loss))(point)
    rng = np.random.default_rng(1)
    for groups in (("x0",), ("Q", "lengths")):
        direction = _direction(point, rng, *groups)
        ok, values = _close(_dot(grad, direction), _central(jax.jit(loss), point, direction))
        assert ok, (groups, values)


def pendulum(x, u, p):
    """A damped pendulum, one explicit Euler step of 0.1 s; `p = (gravity,)`."""
    theta, omega = x
    accel = -p[0] * jnp.sin(theta) - 0.2 * omega + u[0]
    return jnp.stack([theta + 0.1 * omega, omega + 0.1 * accel])


def _pendulum_problem(horizon, **spec):
    """The pendulum toward 1 rad, its speed bound reached on the way."""
    return jaxmpc.setup(
        pendulum,
        x_ref=jnp.asarray([1.0, 0.0]),
        x_lower=jnp.asarray([-1.0, -1.5]),
        x_upper=jnp.asarray([1.5, 0.8]),
        u_lower=-jnp.ones(1),
        u_upper=jnp.ones(1) * 2.5,
        Q=jnp.diag(jnp.asarray([2.0, 0.1])),
        R=jnp.eye(1) * 0.05,
        horizon=horizon,
        delta=0.1,
        model_params=(9.81,),
        bound_samples=500,
        **spec,
    )


def _cold_solve(spec, params, x0):
    return solve_nonlinear_ocp(spec, params, x0, cold_guess(spec, params, x0), 0)


def test_held_at_bound_ignores_an_interior_point_answers_tiny_multipliers():
    z = jnp.asarray([2.5, 1.0, -1.0, -0.3])
    y_box = jnp.asarray([0.4, 1e-15, -0.2, -1e-14])  # upper held, free, lower held, free
    held = held_at_bound(z, y_box, -jnp.ones(4), jnp.asarray([2.5, 2.5, 2.5, jnp.inf]))
    assert held.tolist() == [True, False, True, False]


def test_exact_hessian_sqp_converges_on_interior_point_answers():
    """OCP 1 of the pendulum from the cold guess with every QP answered by the interior point
    method (multipliers of about 1e-15 on the free inputs): the same plan as the default
    method's in as few SQP iterations. Counting those tiny multipliers as held bounds shifted
    every input's curvature: 30 iterations, not converged."""
    x0 = jnp.zeros(2)
    problem = _pendulum_problem(8, **TIGHT)
    plans = {}
    for method in ("ipm", "auto"):
        spec = problem.spec._replace(qp_method=method)
        sol = jax.jit(_cold_solve, static_argnums=0)(spec, problem.params, x0)
        assert int(sol.status) == 0 and int(sol.iterations) <= 5, (method, sol.status)
        plans[method] = np.asarray(sol.plan.us)
    assert np.max(plans["auto"]) == pytest.approx(2.5)  # an input bound is held
    np.testing.assert_allclose(plans["ipm"], plans["auto"], rtol=0, atol=1e-9)


@pytest.mark.slow
def test_reverse_mode_through_a_time_triggered_closed_loop_of_a_pendulum():
    steps, horizon = 12, 8
    problem = _pendulum_problem(horizon, **TIGHT)
    plant = jaxmpc.additive_plant(pendulum, nx=2, nu=1, params=(jnp.asarray(9.81),))
    loop = closed_loop(time_triggered_mpc(problem.spec, 2), plant)
    w = jnp.zeros((steps, 2))

    def loss(point):
        traj = loop(point[1], w, point[0])
        return jnp.sum((traj.xs[:, 0] - 1.0) ** 2) + jnp.sum(traj.us**2)

    point = (problem.params, jnp.asarray([0.0, 0.0]))
    traj = loop(point[1], w, point[0])
    assert np.all(np.asarray(traj.info.status) == 0), traj.info.status
    assert np.any(np.asarray(traj.xs[:, 1]) > 0.8 - 1e-6)  # the speed bound is reached
    grad = jax.jit(jax.grad(loss))(point)
    rng = np.random.default_rng(2)
    params, x0 = jax.tree.map(jnp.zeros_like, point)
    directions = [
        (params._replace(model=(jnp.asarray(1.0),)), x0),
        (params._replace(Q=jnp.diag(jnp.asarray(rng.normal(size=2)))), x0),
        (params, jnp.asarray([0.05, -0.1])),
    ]
    # A direction the loss hardly moves along gave 4.9e-12 (AD) against 1.07e-8 (differences)
    # in one CI run: the difference quotient's rounding noise, which the floor allows for.
    floor = _noise(loss(point))
    for direction in directions:
        ok, values = _close(
            _dot(grad, direction), _central(jax.jit(loss), point, direction), floor=floor
        )
        assert ok, values
