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
