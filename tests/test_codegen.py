"""The suite's code-generation flags (`conftest.CODEGEN_FLAGS`) change rounding, not results:
the smooth MPC's closed loop (offline OCP 1, OCP 2 every period, the robust tube), compiled with
XLA's default code generation in a fresh process, makes the same solves with the same statuses
as the one compiled in this process. Rounding moves the iterates, so the plans agree to the
solvers' tolerances (measured: 1.2e-8 on the inputs), not bit for bit; 1e-6 is the demo's
criterion for the same plans."""

import os
import subprocess
import sys
from pathlib import Path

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

HERE = Path(__file__).resolve().parent
SCRIPT = """
import sys
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, numpy as np
from _arm import STEPS, loop, reaching, x0
from jaxmpc.arm import model as arm
from jaxmpc.simulate import sample_disturbance
_, setup = reaching()
ws = sample_disturbance(jax.random.key(7), "uniform_ball", 1e-3, STEPS, arm.NX, jnp.float64)
traj = loop("smooth", 3)(x0(), ws, setup.params)
np.savez(sys.argv[1], xs=traj.xs, us=traj.us, status=traj.info.status)
"""


@pytest.mark.slow
def test_default_codegen_gives_the_same_closed_loop(tmp_path):
    flags = os.environ.get("XLA_FLAGS", "").replace(CODEGEN_FLAGS, "").strip()
    assert CODEGEN_FLAGS not in flags
    env = {**os.environ, "XLA_FLAGS": flags, "PYTHONPATH": str(HERE), "JAX_PLATFORMS": "cpu"}
    env["JAXMPC_CODEGEN"] = "xla"  # no per-program options either: XLA's defaults throughout
    out = tmp_path / "default.npz"
    subprocess.run([sys.executable, "-c", SCRIPT, str(out)], env=env, check=True, cwd=HERE)
    reference = np.load(out)
    _, setup = reaching()
    ws = sample_disturbance(jax.random.key(7), "uniform_ball", 1e-3, STEPS, arm.NX, jnp.float64)
    traj = loop("smooth", 3)(x0(), ws, setup.params)
    np.testing.assert_array_equal(np.asarray(traj.info.status), reference["status"])
    np.testing.assert_allclose(np.asarray(traj.us), reference["us"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(traj.xs), reference["xs"], rtol=0, atol=1e-6)
    # The loop is not trivial: the inputs move.
    assert np.max(np.abs(reference["us"])) > 1e-2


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
