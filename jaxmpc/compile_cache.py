"""JAX's persistent compilation cache for the applications (the CLI, the demo, the notebook):
a second run loads its compiled programs from disk instead of compiling them again.

The library itself never turns it on at import; applications call `enable`. The directory is
``$JAXMPC_COMPILE_CACHE`` if set (``0``, ``off`` or an empty value: no cache), else
``$XDG_CACHE_HOME/jaxmpc/jax`` (``~/.cache/jaxmpc/jax``). Entries are keyed by JAX on the
program, the backend, the XLA flags and the versions, so a stale entry is never used; the
directory may be deleted at any time.
"""

from __future__ import annotations

import os
from pathlib import Path

OFF = ("", "0", "off", "false", "no")


def default_dir() -> str | None:
    """The cache directory the environment asks for, or ``None`` where it turns it off."""
    chosen = os.environ.get("JAXMPC_COMPILE_CACHE")
    if chosen is not None:
        return None if chosen.strip().lower() in OFF else chosen
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return str(Path(base) / "jaxmpc" / "jax")


def enable(directory: str | None = None, min_compile_s: float = 0.0) -> str | None:
    """Turn JAX's persistent compilation cache on (programs that took at least
    ``min_compile_s`` to compile are stored; by default every one: with a 0.5 s floor a warm
    `jaxmpc demo` still compiled its many small programs, `benchmarks/demo_compile.py`) in
    ``directory`` (default `default_dir`).
    Where the process already set a cache directory (``jax_compilation_cache_dir``), that
    one is kept. Returns the directory in use, or ``None`` (turned off)."""
    import jax

    if not isinstance(min_compile_s, float | int) or not min_compile_s >= 0:
        raise ValueError(f"min_compile_s: expected a number >= 0, got {min_compile_s!r}")
    current = jax.config.jax_compilation_cache_dir
    if current:
        return current
    directory = default_dir() if directory is None else directory
    if directory is None:
        return None
    Path(directory).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", directory)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_s))
    return directory
