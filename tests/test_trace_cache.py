"""Tracing once (`jaxmpc.tracing`): the SQP's model derivatives and the QP's method are traced
once per process and shapes, not once per place that calls them, with the same numbers bit for
bit; `largest_disturbance` traces and compiles once per problem and delay.

A pendulum, `x = (angle, rate)`, one RK4 step of 0.1 s; its Python vector field counts the
times it is traced, by kind of tracer.
"""

import collections

import jax
import jax.numpy as jnp
import numpy as np
from _setup_args import setup_kwargs

import jaxmpc
from jaxmpc.dynamics import rk4
from jaxmpc.mpc import cold_guess
from jaxmpc.sqp import solve_nonlinear_ocp
from jaxmpc.tracing import traced_once

CALLS = {"traces": 0}
KINDS = collections.Counter()


def field(x, u, p):
    KINDS[type(x).__name__] += 1  # the tracer the model is traced with
    return jnp.stack([x[1], -9.81 * jnp.sin(x[0]) - 0.1 * x[1] + u[0]])


def _count_trace(event, duration, **kwargs):
    if event == "/jax/core/compile/jaxpr_trace_duration":
        CALLS["traces"] += 1


jax.monitoring.register_event_duration_secs_listener(_count_trace)


def _problem():
    model = rk4(field, 0.1)
    return jaxmpc.setup(model, **setup_kwargs(2, 1, horizon=4, x_ref=np.array([0.3, 0.0])))


def _solve(problem, x0):
    spec, params = problem.spec, problem.params
    return solve_nonlinear_ocp(spec, params, x0, cold_guess(spec, params, x0), 0).plan.us


def test_a_second_trace_reuses_the_model_derivatives_and_the_qp():
    problem = _problem()
    x0 = jnp.array([0.1, 0.0])
    KINDS.clear()
    jax.jit(lambda x: _solve(problem, x)).trace(x0)
    first = dict(KINDS)
    KINDS.clear()
    # Another function (no cache hit for the outer one): the rollouts are traced again, the
    # stage Jacobians (`jacfwd`: batched tangents) and the curvature (`hessian`: a reverse
    # pass, `LinearizeTracer`) are not; the terminal weight's one linearization is.
    jax.jit(lambda x: 2.0 * _solve(problem, x)).trace(x0)
    again = dict(KINDS)
    assert first.get("BatchTracer", 0) > 0 and first.get("LinearizeTracer", 0) > 0, first
    assert "BatchTracer" not in again and "LinearizeTracer" not in again, again
    assert 0 < again["JVPTracer"] < first["JVPTracer"], (first, again)
    assert again["DynamicJaxprTracer"] == first["DynamicJaxprTracer"]


def test_the_cache_changes_no_number():
    """The pendulum's Lagrangian curvature along a plan, through `traced_once` and without."""
    model = rk4(field, 0.1)

    def curvature(model, xs, us, mu):
        def one(x, u, m):
            return jax.hessian(lambda v: m @ model(v[:2], v[2:], None))(jnp.concatenate([x, u]))

        return jax.vmap(one)(xs, us, mu)

    rng = np.random.default_rng(0)
    xs, us, mu = (jnp.asarray(rng.normal(size=s)) for s in ((6, 2), (6, 1), (6, 2)))
    once = traced_once(curvature)
    cached = jax.jit(lambda *a: once(model, *a) * 1.0)(xs, us, mu)
    plain = jax.jit(lambda *a: curvature(model, *a) * 1.0)(xs, us, mu)
    np.testing.assert_array_equal(np.asarray(cached), np.asarray(plain))
    assert np.max(np.abs(np.asarray(plain))) > 1e-3


def test_only_jax_arrays_take_the_cache():
    traced = []

    def f(scale, x, extra):
        traced.append(isinstance(x, jax.core.Tracer))
        return scale * x if extra.get("double") is None else 2 * scale * x

    g = traced_once(f, static_argnums=())
    assert float(g(jnp.asarray(3.0), jnp.ones(()), {})) == 3.0  # jitted: traced
    # A string leaf, a Python number, a NumPy array: run as written, on the values.
    assert float(g(jnp.asarray(3.0), jnp.ones(()), {"double": "yes"})) == 6.0
    assert float(g(3.0, jnp.ones(()), {})) == 3.0
    assert float(g(jnp.asarray(3.0), np.ones(()), {})) == 3.0
    assert traced == [True, False, False, False]


def test_an_unhashable_model_runs_as_written():
    class Model:  # a callable with __eq__ and no __hash__ (a plain dataclass, say)
        __hash__ = None

        def __eq__(self, other):
            return isinstance(other, Model)

        def __call__(self, x, u, p):
            return jnp.stack([x[1], -jnp.sin(x[0]) + u[0]])

    model = Model()
    xs, us = jnp.array([[0.1, 0.0], [0.2, 0.1]]), jnp.array([[0.0], [0.3]])
    lin = jax.jit(lambda xs, us: jaxmpc.linearize_trajectory(model, xs, us, None))(xs, us)
    np.testing.assert_allclose(lin.A[1], [[0.0, 1.0], [-np.cos(0.2), 0.0]], atol=1e-15)
    np.testing.assert_allclose(lin.B[1], [[0.0], [1.0]], atol=1e-15)


def test_largest_disturbance_traces_once():
    problem = _problem()
    first = jaxmpc.largest_disturbance(problem, 2)
    CALLS["traces"] = 0
    second = jaxmpc.largest_disturbance(problem, 2)
    assert CALLS["traces"] == 0
    np.testing.assert_array_equal(first.per_state, second.per_state)
    # One state at a time (`lax.map`) equals each state alone.
    states = np.asarray(problem.params.reference[jnp.asarray([0, -1])])
    alone = [jaxmpc.largest_disturbance(problem, 2, s[None]).eta_w_max for s in states]
    np.testing.assert_allclose(first.per_state, alone, rtol=1e-12)
