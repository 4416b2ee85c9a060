"""Test configuration: every test runs in float64 (the library itself never flips this).

Compiled programs are cached on disk, so tests that build the same controller again (and later
runs) skip XLA compilation.
"""

import os
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
_cache = os.environ.get(
    "JAXMPC_COMPILE_CACHE", str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax")
)
jax.config.update("jax_compilation_cache_dir", _cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
