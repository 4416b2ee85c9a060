"""The suite's code-generation flags (`conftest.CODEGEN_FLAGS`) change rounding, not results:
the smooth MPC's closed loop (offline OCP 1, OCP 2 every period, the robust tube), the same
lowered program compiled once more with XLA's default code generation (per-program options,
which take precedence over the process's flags), makes the same solves with the same statuses.
Rounding moves the iterates, so the plans agree to the solvers' tolerances, not bit for bit;
1e-6 is the demo's criterion for the same plans. (`JAXMPC_TEST_DEFAULT_CODEGEN=1` runs the
whole suite, setup included, with the defaults.)"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _arm import GROUP, STEPS, loop, reaching, x0
from conftest import CODEGEN_FLAGS

from jaxmpc import codegen
from jaxmpc.arm import model as arm
from jaxmpc.simulate import sample_disturbance

# Shares the compiled closed loops of `_arm`: one worker runs the group.
pytestmark = pytest.mark.xdist_group(GROUP)

# XLA's defaults for the two options `conftest.CODEGEN_FLAGS` changes.
XLA_DEFAULTS = {"xla_cpu_use_fusion_emitters": True, "xla_backend_optimization_level": 3}


@pytest.mark.slow
def test_default_codegen_gives_the_same_closed_loop():
    _, setup = reaching()
    ws = sample_disturbance(jax.random.key(7), "uniform_ball", 1e-3, STEPS, arm.NX, jnp.float64)
    args = (x0(), ws, setup.params)
    traj = loop("smooth", 3)(*args)
    lowered = loop("smooth", 3).lower(*args)
    reference = lowered.compile(compiler_options=XLA_DEFAULTS)(*args)
    np.testing.assert_array_equal(np.asarray(traj.info.status), reference.info.status)
    np.testing.assert_allclose(np.asarray(traj.us), reference.us, rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(traj.xs), reference.xs, rtol=0, atol=1e-6)
    # The loop is not trivial: the inputs move.
    assert np.max(np.abs(np.asarray(reference.us))) > 1e-2


def test_per_program_options_take_precedence_over_the_suite_flags():
    """What the closed-loop test relies on: a program compiled with `XLA_DEFAULTS` is another
    executable than under the suite's flags (XLA's fusion emitters wrap the cumulative sum's
    reduce-window), while the suite's values as options give the suite's executable."""
    lowered = jax.jit(lambda x: jnp.cumsum(jnp.sin(x)).reshape(4, 4) @ x.reshape(4, 4)).lower(
        jnp.ones(16)
    )
    suite = lowered.compile().as_text()
    assert CODEGEN_FLAGS in os.environ["XLA_FLAGS"]
    same = {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 0}
    assert lowered.compile(compiler_options=same).as_text() == suite
    assert lowered.compile(compiler_options=XLA_DEFAULTS).as_text() != suite


def test_modes_from_the_argument_or_the_environment(monkeypatch):
    monkeypatch.delenv("JAXMPC_CODEGEN", raising=False)
    assert codegen.mode_of() == "xla"
    monkeypatch.setenv("JAXMPC_CODEGEN", "fast")
    assert codegen.mode_of() == "fast" and codegen.mode_of("xla") == "xla"
    with pytest.raises(ValueError, match="mode: expected one of"):
        codegen.mode_of("quick")
    monkeypatch.setenv("JAXMPC_CODEGEN", "O3")
    with pytest.raises(ValueError, match="JAXMPC_CODEGEN: expected one of"):
        codegen.options()
    assert codegen.options("xla") is None
    assert codegen.options("legacy") == {"xla_cpu_use_fusion_emitters": False}
    assert codegen.options("fast")["xla_backend_optimization_level"] == 0


def test_a_jit_with_options_also_runs_inside_other_transformations():
    """JAX refuses compiler options on a nested jit: inside `jit`, `grad` and `vmap` the
    function runs as a plain jit, with the same values."""
    f = codegen.jit(lambda x: jnp.sin(x) * x, mode="fast")
    x = jnp.asarray(0.7)
    value = float(np.sin(0.7) * 0.7)
    assert float(f(x)) == pytest.approx(value, rel=1e-15)
    assert float(jax.jit(lambda y: f(y) + 1.0)(x)) == pytest.approx(value + 1.0, rel=1e-15)
    derivative = float(np.cos(0.7) * 0.7 + np.sin(0.7))
    assert float(jax.jit(jax.grad(f))(x)) == pytest.approx(derivative, rel=1e-14)
    np.testing.assert_allclose(jax.vmap(f)(jnp.stack([x, x])), [value, value], rtol=1e-15)
    assert "sin" in f.lower(x).as_text()  # the top-level jit's attributes


def test_an_option_xla_refuses_gives_a_warning_and_its_defaults(monkeypatch):
    monkeypatch.setitem(codegen._OPTIONS, "fast", {"xla_no_such_option_here": 1})
    codegen._accepted.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="XLA refused"):
            assert codegen.options("fast") is None
        assert float(codegen.jit(lambda x: 2 * x, mode="fast")(1.5)) == 3.0
    finally:
        codegen._accepted.cache_clear()
