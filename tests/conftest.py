"""Test configuration: every test runs in float64 (the library itself never flips this).

Compiled programs are cached on disk, so tests that build the same controller again (and later
runs) skip XLA compilation; XLA's backend optimizations are off (compile time, not run time,
bounds this suite).
"""

import os
from pathlib import Path

# The tests time nothing: XLA's backend optimizations cost compile time (most of this suite's
# time) and buy run time the tests do not need. Set before JAX starts its CPU backend.
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
_cache = os.environ.get(
    "JAXMPC_COMPILE_CACHE", str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax")
)
jax.config.update("jax_compilation_cache_dir", _cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
