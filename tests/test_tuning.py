"""The closed-loop objective's gradient against finite differences, and one tuning run."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxmpc.arm import tasks
from jaxmpc.control import smooth_mpc
from jaxmpc.plants.analytic import analytic_arm_plant
from jaxmpc.tuning import (
    TunableWeights,
    closed_loop_objective,
    make_tuning_task,
    tracking_loss,
    tune,
)

# One worker runs this module: its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("test_tuning")

T, N = 8, 5


@pytest.fixture(scope="module")
def problem():
    task = tasks.tracking_task(steps=T, horizon=N, duration=3.0)
    setup = tasks.arm_setup(task.reference, horizon=N, bound_samples=500)
    spec = setup.spec._replace(qp_tol=1e-12, qp_iterations=80)
    # tube="none" keeps this short; the tube's own derivatives are tested in test_tube.py
    # and test_gradients.py.
    controller = smooth_mpc(spec, 2, tube="none")
    plant = analytic_arm_plant(spec.delta)
    tuning_task = make_tuning_task(plant, task.x0, setup.params, [0, 1], T, 0.001)
    return controller, tuning_task


def test_weights_round_trip(problem):
    _, task = problem
    theta = TunableWeights.from_params(task.params)
    params = theta.apply(task.params)
    np.testing.assert_allclose(params.Q, task.params.Q)
    np.testing.assert_allclose(params.eta_w, task.params.eta_w)


@pytest.mark.slow
def test_closed_loop_gradient_matches_central_differences(problem):
    controller, task = problem
    objective = closed_loop_objective(controller, task, tracking_loss)
    theta = TunableWeights.from_params(task.params)
    rng = np.random.default_rng(0)
    d = jax.tree.map(lambda a: jnp.asarray(rng.normal(size=a.shape)), theta)
    # The program `tune` compiles (its persistent-cache entry then serves the next test), and
    # its values for the central differences: one compile for both.
    value_and_grad = jax.jit(jax.value_and_grad(objective))
    _, grad = value_and_grad(theta)
    ad = sum(jnp.sum(g * v) for g, v in zip(grad, d, strict=True))

    def f(th):
        return value_and_grad(th)[0]

    # A constraint turns active within ~1e-4 of this point along d (central differences with
    # h >= 1e-4 straddle that kink and settle 1.3% away): keep the step inside the smooth piece.
    h = 1e-5
    fd = (
        f(jax.tree.map(lambda a, v: a + h * v, theta, d))
        - f(jax.tree.map(lambda a, v: a - h * v, theta, d))
    ) / (2 * h)
    assert abs(float(ad) - float(fd)) <= 1e-5 * abs(float(fd))
    forward = closed_loop_objective(controller, task, tracking_loss, gradient_mode="forward")
    jvp = jax.jit(lambda th: jax.jvp(forward, (th,), (d,))[1])(theta)
    np.testing.assert_allclose(jvp, ad, rtol=1e-8)


@pytest.mark.slow
def test_tune_lowers_the_loss(problem):
    controller, task = problem
    result = tune(
        controller, task, tracking_loss, optimizer=optax.adam(0.2), steps=3, progress=False
    )
    assert result.history.shape == (4,) and result.grad_norms.shape == (3,)
    assert float(jnp.min(result.history[1:])) < float(result.history[0])
    assert float(result.theta.log_eta_scale) == 0.0  # frozen by default


def test_tune_rejects_bad_arguments(problem):
    controller, task = problem
    with pytest.raises(ValueError, match="gradient_mode"):
        closed_loop_objective(controller, task, tracking_loss, gradient_mode="sideways")
    with pytest.raises(ValueError, match="freeze"):
        tune(controller, task, steps=0, freeze=("log_s",), progress=False)
