"""Test configuration: every test runs in float64 (the library itself never flips this).

Compilation is most of the suite's time. Two things cut it:

* Compiled programs are cached on disk, so tests that build the same controller again (and later
  runs, and the processes the tests start) skip XLA compilation.
* The CPU backend compiles with the legacy fusion emitters and without LLVM's optimization
  passes (`CODEGEN_FLAGS`): about a third of the compile time for the same programs. These flags
  change how XLA turns the (unchanged) HLO into machine code, not what it computes: results
  differ at rounding level, which moves solver iterates within their tolerances.
  `tests/test_codegen.py` compiles a closed loop once more with XLA's default code
  generation (per-program options) and compares the two. Set
  `JAXMPC_TEST_DEFAULT_CODEGEN=1` to run the whole suite with the defaults instead.
"""

import os
import sys
from pathlib import Path

# An environment that turns bytecode off (`PYTHONDONTWRITEBYTECODE`, as this project's CI image
# does) after an install that wrote none (`pip install --no-compile`) would have every process
# of the suite (the two workers, the CLI, launcher and build processes the tests start) compile
# jax and its dependencies from source: `import jax, jaxmpc, scipy.optimize, matplotlib.pyplot`
# took 8.3 s there against 4.1 s with bytecode. Written once by the first process to import a
# module, read by the others.
sys.dont_write_bytecode = False
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)

CODEGEN_FLAGS = "--xla_cpu_use_fusion_emitters=false --xla_backend_optimization_level=0"
if os.environ.get("JAXMPC_TEST_DEFAULT_CODEGEN") != "1":
    # Read when the backend starts (first computation), so setting it here, before any test
    # runs, is enough; user flags are kept.
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {CODEGEN_FLAGS}".strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
# One cache for the tests and the processes they start (the notebook's kernel, the CLI in a
# subprocess: `jaxmpc.compile_cache` reads the same variable); `JAXMPC_COMPILE_CACHE=0`: none.
os.environ.setdefault(
    "JAXMPC_COMPILE_CACHE", str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax")
)
if os.environ["JAXMPC_COMPILE_CACHE"].strip().lower() not in ("", "0", "off", "false", "no"):
    jax.config.update("jax_compilation_cache_dir", os.environ["JAXMPC_COMPILE_CACHE"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

import pytest  # noqa: E402


@pytest.fixture(params=["native", "pure-jax"])
def native(request):
    """The kernels as built (skipped where they are not), or turned off for the test as
    `JAXMPC_NATIVE=0` would (`jaxmpc.native.available()` false at trace time)."""
    import jaxmpc
    from jaxmpc.native import library

    state = library._state
    if request.param == "native":
        if not jaxmpc.native.available():
            pytest.skip(f"jaxmpc.native: {jaxmpc.native.status().reason}")
    else:
        library._state = library.NativeStatus(False, False, False, None, "JAXMPC_NATIVE=0")
    assert jaxmpc.native.available() == (request.param == "native")
    yield request.param
    library._state = state


# The modules whose xdist groups take longest (compiled closed loops, the notebook), first:
# `--dist loadgroup` hands out groups in collection order, and a long group handed out last
# keeps one worker busy after the other has finished.
LONGEST_FIRST = (
    "test_controllers.py",
    "test_codegen.py",
    "test_sqp.py",
    "test_proven_tube.py",
    "test_qp.py",
    "test_native.py",
    "test_validation.py",
    "test_examples.py",
    "test_tuning.py",
    "test_qp_contract.py",
    "test_mjx_closed_loop.py",
    "test_faults.py",
    "test_gradients.py",
    "test_multiprocess.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
