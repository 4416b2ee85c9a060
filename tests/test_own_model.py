"""Bring your own model (issue 30): the messages a new user meets, and models that are not
finite on the sampling box. Small models only; nothing here compiles a closed loop."""

import jax.numpy as jnp
import numpy as np
import pytest
from _setup_args import DELTA, setup_kwargs

import jaxmpc
from jaxmpc.control.base import StepInfo
from jaxmpc.plants import mjcf
from jaxmpc.problem import setup


def double_integrator(x, u, p):
    return jnp.stack([x[0] + DELTA * x[1], x[1] + DELTA * u[0]])


def cart(x, u, p):
    """A 4-state model (two double integrators driven by one input)."""
    return jnp.stack([x[0] + DELTA * x[1], x[1] + DELTA * u[0], x[2] + DELTA * x[3], x[3]])


def _linear():
    return setup(
        double_integrator, **setup_kwargs(2, 1, horizon=3, eta_H=0.0, curvature=np.zeros(3))
    )


def test_additive_plant_names_the_model_size():
    with pytest.raises(
        ValueError,
        match=r"returned shape \(4,\) for x: \(3,\).*nx=3 passed to additive_plant.*nx=4",
    ):
        jaxmpc.additive_plant(cart, nx=3, nu=1)
    with pytest.raises(ValueError, match=r"step\(x, u, p\) failed for x: \(2,\), u: \(3,\)"):
        jaxmpc.additive_plant(lambda x, u, p: x + jnp.ones((2, 2)) @ u, nx=2, nu=3)
    plant = jaxmpc.additive_plant(cart, nx=4, nu=1)
    step = plant.step(jnp.ones(4), jnp.ones(1), jnp.zeros(4), ())
    np.testing.assert_allclose(step, [1.1, 1.1, 1.1, 1.0])
    problem = _linear()
    controller = jaxmpc.smooth_mpc(problem.spec, delay=1)
    with pytest.raises(ValueError, match=r"^x0: expected shape \(4,\) \(plant.nx"):
        jaxmpc.simulate(controller, plant, jnp.zeros(2), jnp.zeros((3, 4)), problem.params)


def test_crossed_input_bounds_are_named_as_such():
    problem = _linear()
    crossed = problem.params._replace(u_lower=jnp.ones(1), u_upper=-jnp.ones(1))
    controller = jaxmpc.smooth_mpc(problem.spec, delay=1)
    message = (
        r"^params.u_lower <= params.u_upper expected elementwise: crossed input bounds at "
        r"index \(0,\) \(params.u_lower\[0\] = 1.0 > params.u_upper\[0\] = -1.0"
    )
    with pytest.raises(ValueError, match=message):
        controller.init(jnp.zeros(2), crossed)
    with pytest.raises(ValueError, match="^u_lower <= u_upper expected elementwise: crossed input"):
        setup(
            double_integrator,
            **setup_kwargs(2, 1, horizon=3, u_lower=np.ones(1), u_upper=-np.ones(1)),
        )
    with pytest.raises(ValueError, match="crossed state bounds at index \\(1,\\)"):
        setup(double_integrator, **setup_kwargs(2, 1, horizon=3, x_lower=np.array([-1.0, 2.0])))
    # u_safe outside valid bounds: an input, not "a state".
    outside = problem.params._replace(u_safe=jnp.array([2.0]))
    with pytest.raises(ValueError, match="params.u_safe.*expected an input inside"):
        controller.init(jnp.zeros(2), outside)


def test_terminal_fallback_names_the_riccati_status():
    def unicycle(x, u, p):
        return x + DELTA * jnp.stack([u[0] * jnp.cos(x[2]), u[0] * jnp.sin(x[2]), u[1]])

    kw = setup_kwargs(3, 2, horizon=3, x_lower=-2 * np.ones(3), x_upper=2 * np.ones(3), eta_H=1.0)
    kw["curvature"] = np.ones(3)  # given: nothing sampled
    with pytest.warns(UserWarning, match=r"\(tried dare: NOT_STABILIZABLE\); using terminal"):
        setup(unicycle, **kw)
    with pytest.raises(ValueError, match=r"does not solve at the goal \(dare: NOT_STABILIZABLE\)"):
        setup(unicycle, **kw, terminal="dare")


def test_docstrings_name_what_exists():
    assert "angle" not in StepInfo.__doc__.split("tube_radius")[1].split(";")[0]
    assert "spec.nonlinear_rows" in StepInfo.__doc__
    assert "load_joint_plant" not in mjcf.__doc__ and "load_joint_arm" in mjcf.__doc__
    assert callable(mjcf.load_joint_arm)


def _table(x, u, p):
    """A pendulum-like model read from a table that covers |x[0]| <= 0.5 only (NaN outside):
    its curvature is largest at |x[0]| = pi / 10, inside the table."""
    nxt = jnp.stack([x[0] + DELTA * x[1], x[1] + DELTA * (-3.0 * jnp.sin(5.0 * x[0]) + u[0])])
    return jnp.where(jnp.abs(x[0]) > 0.5, jnp.nan, nxt)


def _count(message):
    """`(count, total)` of a non-finite message."""
    import re

    count, total = re.search(r"at (\d+) of (\d+) sample points", message).groups()
    return int(count), int(total)


def test_setup_refuses_a_model_nan_on_part_of_the_box():
    kw = setup_kwargs(2, 1, horizon=3, bound_samples=2000)
    with pytest.raises(ValueError, match=r"^model\(x, u, p\) is not finite at \d+ of 2009 ") as err:
        setup(_table, **kw)
    # Half the box has |x[0]| > 0.5: 2000 uniform points, the 8 vertices (all outside) and
    # the centre (inside).
    count, total = _count(str(err.value))
    assert total == 2000 + 8 + 1
    assert abs(count - (1000 + 8)) < 4 * np.sqrt(2000 * 0.25)
    assert f"({100 * count / total:.3g}%)" in str(err.value)
    # On a box where the table is defined, the estimate is the true curvature: the xx block
    # is 0.1 * 3 * 25 |sin(5 x0)| <= 7.5, times the margin 1.1.
    box = jaxmpc.Box(np.array([-0.5, -1.0]), np.array([0.5, 1.0]), -np.ones(1), np.ones(1))
    problem = setup(_table, **kw, box=box)
    np.testing.assert_allclose(problem.curvature.value, [8.25, 0.0, 0.0], rtol=1e-4, atol=1e-12)


def test_setup_refuses_an_always_nan_model():
    def nan_model(x, u, p):
        return jnp.sqrt(-1.0 - x**2) + u[0]

    with pytest.raises(ValueError, match=r"^model\(x, u, p\) is not finite at 209 of 209 .*100%"):
        setup(nan_model, **setup_kwargs(2, 1, horizon=3))
    # Bounds given, nothing sampled: the terminal, the linearization at the goal, names it.
    with pytest.raises(ValueError, match=r"at the goal \(x_ref\[-1\], u_ref\[-1\]\): its value"):
        setup(nan_model, **setup_kwargs(2, 1, horizon=3, eta_H=0.0, curvature=np.zeros(3)))


def test_setup_refuses_a_nan_plant_model_and_a_nan_hessian():
    def plant(x, u, p):
        return jnp.where(x[1] > 0.9, jnp.inf, double_integrator(x, u, p))

    with pytest.raises(ValueError, match=r"^plant_model\(x, u, p\) is not finite at \d+ of 209"):
        setup(double_integrator, **setup_kwargs(2, 1, horizon=3), plant_model=plant)

    def kink(x, u, p):  # finite, but not twice differentiable at x = 0 (the box's centre)
        return jnp.stack([x[0] + DELTA * jnp.linalg.norm(x), x[1] + DELTA * u[0]])

    message = r"^the Hessian norm of the model is NaN at 1 of 209 .*x=\[0.0, 0.0\]"
    with pytest.raises(ValueError, match=message):
        setup(kink, **setup_kwargs(2, 1, horizon=3, x_ref=np.array([0.3, 0.0])))
