"""The generic setup (`jaxmpc.problem.setup`), its terminal choice, the largest coverable
disturbance and the value checks under `jit`, on small models with independent references
(scipy's DARE, closed forms)."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from _setup_args import DELTA, setup_kwargs

from jaxmpc.checked import checked, value_checks
from jaxmpc.disturbance import DisturbanceWarning, largest_disturbance, tick_values
from jaxmpc.mpc import cold_guess, solve_linear_ocp
from jaxmpc.problem import setup, with_disturbance

# One worker runs this module: its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("test_setup")


def double_integrator(x, u, p):
    return jnp.stack([x[0] + DELTA * x[1], x[1] + DELTA * u[0]])


def unicycle(x, u, p):
    return x + DELTA * jnp.stack([u[0] * jnp.cos(x[2]), u[0] * jnp.sin(x[2]), u[1]])


@pytest.fixture(scope="module")
def linear():
    return setup(double_integrator, **setup_kwargs(2, 1, eta_H=0.0, curvature=np.zeros(3)))


def test_dare_terminal_matches_scipy(linear):
    A = np.array([[1.0, DELTA], [0.0, 1.0]])
    B = np.array([[0.0], [DELTA]])
    P = scipy.linalg.solve_discrete_are(A, B, np.eye(2), 0.1 * np.eye(1))
    K = -np.linalg.solve(0.1 + B.T @ P @ B, B.T @ P @ A)
    sol = linear.spec.lqr(jnp.zeros(2), linear.params.model, linear.params.Q, linear.params.R)
    assert linear.terminal == "dare" and linear.label == "given"
    np.testing.assert_allclose(sol.P, P, rtol=1e-10)
    np.testing.assert_allclose(sol.K, K, rtol=1e-10)


def test_unstabilizable_falls_back_to_reduced():
    kw = setup_kwargs(3, 2, x_lower=-2 * np.ones(3), x_upper=2 * np.ones(3))
    with pytest.warns(UserWarning, match="no stabilizing solution"):
        problem = setup(unicycle, **kw)
    assert problem.terminal == "reduced"
    sol = problem.spec.lqr(jnp.zeros(3), (), problem.params.Q, problem.params.R)
    assert int(sol.status) == 0
    # The reduced problem at heading 0 is (px, heading) with A = I, B = delta I: its DARE by
    # scipy, lifted (the sideways row and column of P are zero).
    P_r = scipy.linalg.solve_discrete_are(
        np.eye(2), DELTA * np.eye(2), np.diag([1.0, 1.0]), 0.1 * np.eye(2)
    )
    np.testing.assert_allclose(np.asarray(sol.P)[np.ix_([0, 2], [0, 2])], P_r, rtol=1e-8)
    np.testing.assert_allclose(np.asarray(sol.P)[1], 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="terminal='dare' does not solve at the goal"):
        setup(unicycle, **kw, terminal="dare")
    weight = setup(unicycle, **kw, terminal="weight", terminal_weight=np.eye(3))
    np.testing.assert_allclose(weight.spec.lqr(jnp.zeros(3), (), np.eye(3), np.eye(2)).P, np.eye(3))


def test_model_output_is_checked():
    kw = setup_kwargs(2, 1)
    with pytest.raises(ValueError, match=r"returned shape \(3,\).*expected \(2,\)"):
        setup(lambda x, u, p: jnp.zeros(3), **kw)
    with pytest.raises(TypeError, match="returned dtype float32"):
        setup(lambda x, u, p: x.astype(jnp.float32), **kw)
    with pytest.raises(ValueError, match="failed for x"):
        setup(lambda x, u, p: x @ jnp.ones((5, 2)), **kw)
    with pytest.raises(ValueError, match=r"Q: expected shape \(2, 2\) \(nx = len\(x_lower\)\)"):
        setup(double_integrator, **{**kw, "Q": np.eye(5)})


def test_bad_arguments_raise():
    kw = setup_kwargs(2, 1)
    with pytest.raises(ValueError, match="x_lower <= x_upper"):
        setup(double_integrator, **{**kw, "x_lower": np.array([2.0, -1.0])})
    with pytest.raises(ValueError, match="u_safe"):
        setup(double_integrator, **kw, u_safe=np.array([3.0]))
    with pytest.raises(ValueError, match="box: some bounds are infinite"):
        setup(double_integrator, **{**kw, "x_upper": np.array([np.inf, 1.0])})
    with pytest.raises(ValueError, match="eta_1"):
        setup(double_integrator, **kw, eta_1=-1e-3)
    with pytest.raises(TypeError, match="real floating array"):
        setup(double_integrator, **{**kw, "x_ref": np.array(["a", "b"])})


def test_largest_disturbance_closed_form():
    """x+ = a x + b u with given curvature c (xx block): the tube's unit radius is
    `u = sum_{s < m + N} |a + b k|^s` and `eta_w_max = 1 / (4 (c / 2) u^2)`."""
    a, b, c, N, m = 1.05, 0.2, 0.3, 5, 2
    kwargs = setup_kwargs(1, 1, horizon=N, eta_H=c, curvature=np.array([c, 0.0, 0.0]))

    def scalar_model(x, u, p):
        return a * x + b * u

    problem = setup(scalar_model, **kwargs)
    P = scipy.linalg.solve_discrete_are(
        np.array([[a]]), np.array([[b]]), np.eye(1), 0.1 * np.eye(1)
    )
    P = float(P[0, 0])
    k = -(b * P * a) / (0.1 + b * P * b)
    acl = abs(a + b * k)
    unit = sum(acl**s for s in range(m + N))
    expected = 1.0 / (2.0 * c * unit**2)
    bound = largest_disturbance(problem, m, states=np.array([[0.0], [0.5]]))
    np.testing.assert_allclose(bound.per_state, expected, rtol=1e-9)
    assert bound.label == "given" and bound.eta_1_max == bound.eta_w_max
    # From a start x0: its first tube (no gap: N stages) and 3 ticks of the nominal loop.
    from_x0 = largest_disturbance(problem, m, x0=np.array([0.5]), ticks=3)
    np.testing.assert_allclose(from_x0.per_state, expected, rtol=1e-9)
    assert from_x0.states.shape == (4, 1) and from_x0.states[0, 0] == 0.5  # and the goal
    assert "3 ticks" in from_x0.covered and "x0" in from_x0.covered
    first_unit = sum(acl**s for s in range(N))
    tick = jax.jit(lambda p, x: tick_values(problem.spec, p, x, m))(problem.params, jnp.ones(1))
    np.testing.assert_allclose(tick[1], 1.0 / (2.0 * c * first_unit**2), rtol=1e-9)
    # setup with the smooth MPC's delay: the bound, and a warning (or an error) above it.
    with pytest.warns(DisturbanceWarning, match="eta_1_max"):
        above = setup(scalar_model, **kwargs, eta_1=2 * expected, delay=m, x0=np.array([0.5]))
    np.testing.assert_allclose(above.bound.eta_1_max, expected, rtol=1e-9)
    with pytest.raises(ValueError, match="eta_1_max"):
        setup(scalar_model, **kwargs, eta_1=2 * expected, delay=m, strict=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        below = setup(scalar_model, **kwargs, eta_1=0.5 * expected, delay=m, x0=np.array([0.5]))
        with pytest.warns(DisturbanceWarning):
            with_disturbance(below, 1.5 * expected)
    # From outside the state bounds OCP 1 is infeasible: no usable plan, nothing covered.
    outside = largest_disturbance(problem, m, states=np.array([[0.5], [5.0]]))
    assert outside.per_state[1] == 0.0 and outside.eta_w_max == 0.0
    np.testing.assert_allclose(outside.per_state[0], expected, rtol=1e-9)
    with pytest.raises(ValueError, match="x0: given without delay"):
        setup(scalar_model, **kwargs, x0=np.array([0.5]))
    assert np.isinf(
        largest_disturbance(
            setup(double_integrator, **setup_kwargs(2, 1, eta_H=0.0, curvature=np.zeros(3))), 1
        ).eta_w_max
    )


def test_with_disturbance(linear):
    assert float(with_disturbance(linear, 0.01).params.eta_w) == pytest.approx(0.01)
    with pytest.raises(ValueError, match="eta_1"):
        with_disturbance(linear, -1.0)


def test_bad_values_under_jit(linear):
    """Under jit: crossed bounds are a solve status (INFEASIBLE), a negative disturbance bound
    an error through checkify; eagerly both raise."""
    spec, p = linear.spec, linear.params
    x0 = jnp.array([0.5, 0.0])

    def status(params, x0):
        zx, zu = jnp.zeros((spec.horizon, 2)), jnp.zeros((spec.horizon, 1))
        return solve_linear_ocp(spec, params, x0, cold_guess(spec, params, x0), 0, zx, zu).status

    run = jax.jit(status)
    assert int(run(p, x0)) == 0
    assert int(run(p._replace(x_lower=p.x_upper + 0.1), x0)) == 2
    assert int(run(p._replace(u_lower=p.u_upper + 0.1), x0)) == 2
    guarded = checked(
        jax.jit(lambda params, x0: (value_checks(spec, params, x0), run(params, x0))[1])
    )
    assert int(guarded(p, x0)) == 0
    with pytest.raises(ValueError, match="params.eta_w: expected >= 0"):
        guarded(p._replace(eta_w=jnp.asarray(-1e-3, p.eta_w.dtype)), x0)  # no recompile
    with pytest.raises(ValueError, match="params.x_lower <= params.x_upper"):
        guarded(p._replace(x_lower=p.x_upper + 0.1), x0)
    with pytest.raises(ValueError, match="x0: expected inside"):
        guarded(p, jnp.array([2.0, 0.0]))
    with pytest.raises(ValueError, match="params.eta_w"):
        status(p._replace(eta_w=jnp.asarray(-1e-3)), x0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="x_lower"):
            status(p._replace(x_lower=p.x_upper + 0.1), x0)


def test_hand_built_spec_model_is_checked(linear):
    """A model of the wrong output shape, or a wrong `spec.nx`, is named before tracing."""
    from jaxmpc.control import ideal_mpc

    spec, params, x0 = linear.spec, linear.params, jnp.array([0.5, 0.0])
    bad_model = spec._replace(model=lambda x, u, p: x[:1])
    with pytest.raises(ValueError, match=r"spec.model\(x, u, params.model\) returned shape \(1,\)"):
        ideal_mpc(bad_model).init(x0, params)
    with pytest.raises(ValueError, match="spec.nx"):
        ideal_mpc(spec._replace(nx=3)).init(jnp.zeros(3), params)
    with pytest.raises(TypeError, match="x0: expected a floating state"):
        ideal_mpc(spec).init(jnp.array([0, 0]), params)
    with pytest.raises(TypeError, match="x0: expected dtype float64"):
        jax.jit(ideal_mpc(spec).init)(x0.astype(jnp.float32), params)


def test_empty_tightening_is_its_own_status(linear):
    """A tube wider than half an input's range leaves the tightened range empty: the smooth
    MPC reports TIGHTENING_EMPTY (not the QP's PRIMAL_INFEASIBLE), and only then. The
    reference is the tightening itself, computed apart (`tightening` along the plan's
    linearization), and the bounds' half range."""
    from jaxmpc.control import smooth_mpc
    from jaxmpc.control.smooth import ancillary_gain
    from jaxmpc.control.tightening import tightening
    from jaxmpc.mpc import OCPStatus, linearize_guess

    spec, x0 = linear.spec, jnp.array([0.2, 0.0])
    controller = smooth_mpc(spec, 1)
    first_status = jax.jit(lambda params: controller.init(x0, params).status)

    def widest(params):  # the largest input tightening over the horizon, the first plan's tube
        guess = cold_guess(spec, params, x0)
        K = ancillary_gain(spec, params, x0)
        model = linearize_guess(spec, params, guess)
        no_gap = (x0[None], jnp.zeros((0, 1)))
        return jnp.max(tightening(spec, params, no_gap, model, K, K, "robust").u_tight)

    half_range = 0.5 * float(linear.params.u_upper[0] - linear.params.u_lower[0])
    for eta_1, expected in ((1e-3, OCPStatus.SOLVED), (2.0, OCPStatus.TIGHTENING_EMPTY)):
        params = with_disturbance(linear, eta_1).params
        assert (float(jax.jit(widest)(params)) > half_range) == (expected != OCPStatus.SOLVED)
        assert int(first_status(params)) == expected


def test_bound_arguments_are_checked_before_any_work():
    kwargs = setup_kwargs(2, 1, eta_H=0.0, curvature=np.zeros(3))
    with pytest.raises(ValueError, match="delay"):
        setup(double_integrator, **kwargs, delay=0)
    with pytest.raises(ValueError, match="x0"):
        setup(double_integrator, **kwargs, delay=1, x0=np.zeros(3))
    with pytest.raises(ValueError, match="x0"):
        setup(double_integrator, **kwargs, delay=1, x0=np.array([np.nan, 0.0]))
    with pytest.raises(TypeError, match="strict"):
        setup(double_integrator, **kwargs, delay=1, strict="yes")
