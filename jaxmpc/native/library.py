"""Loading the compiled kernels (`_kernels*.so`) and registering them with XLA, once.

On x86-64 two builds may exist (`setup.py`): ``_kernels`` (portable, x86-64-v2) and
``_kernels_v3`` (AVX2/FMA); the v3 one is loaded only where the CPU reports every feature of
that level (`cpu_supports_v3`), else the portable one.

A library that is missing, truncated, built for another architecture or lacking a symbol is
not an error: a broken v3 build gives way to the portable one (a warning names what failed);
where none loads, `available()` is False (one warning names the reason) and jaxmpc runs on its
pure-JAX path. `status()` says which case holds. ``JAXMPC_NATIVE=0`` turns the kernels off;
``JAXMPC_NATIVE_LIBRARY=path`` loads that file instead of the built one (for tests).

`threads()` and `set_threads()` read and set the size of the kernels' thread pool (through the
library's ``jaxmpc_native_get_threads`` / ``jaxmpc_native_set_threads``, ``src/thread_pool.h``).
"""

from __future__ import annotations

import ctypes
import importlib.util
import os
import threading
import warnings
from typing import NamedTuple

import jax
import numpy as np

_KERNELS = ("condense", "qp_check", "qp_solve", "qp_certificate")
# The thread pool's C functions (src/thread_pool.h): not FFI targets, never registered.
_POOL_SYMBOLS = ("jaxmpc_native_get_threads", "jaxmpc_native_set_threads")
# The interior point solves the library ran (src/qp_solve_ffi.cc): a diagnostic counter.
_COUNTER_SYMBOL = "jaxmpc_native_ipm_solves"
_DTYPES = {np.dtype(np.float32): "f32", np.dtype(np.float64): "f64"}

_lock = threading.Lock()
_state: NativeStatus | None = None
# The loaded library's thread-pool functions (get, set), where it loaded.
_pool: tuple | None = None
# How many times each FFI target was registered with XLA (tests: once each, whatever the
# number of threads asking).
registrations: dict[str, int] = {}


class NativeStatus(NamedTuple):
    """Where the native kernels stand (`jaxmpc.native.status()`).

    Attributes:
      built: a compiled library exists (the built one, or ``JAXMPC_NATIVE_LIBRARY``'s file).
      loaded: it was loaded and every kernel registered with XLA.
      enabled: ``JAXMPC_NATIVE`` is not ``0``.
      path: the library's file (None where none was found).
      reason: why the kernels are not in use (empty where they are).
    """

    built: bool
    loaded: bool
    enabled: bool
    path: str | None
    reason: str


# The CPU flags (Linux /proc/cpuinfo names) of x86-64-v3 beyond v2: what its code may use.
V3_FLAGS = frozenset({"avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"})


def cpu_supports_v3(cpuinfo: str | None = None) -> bool:
    """Whether this CPU has every feature of x86-64-v3 (`V3_FLAGS`), from the ``flags`` line of
    ``/proc/cpuinfo`` (or the text `cpuinfo`); False where that cannot be read (other systems:
    the portable build is used)."""
    if cpuinfo is None:
        try:
            with open("/proc/cpuinfo") as f:
                cpuinfo = f.read()
        except OSError:
            return False
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            return V3_FLAGS <= set(line.partition(":")[2].split())
    return False


def _module_file(name: str) -> str | None:
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    return None if spec is None or spec.origin is None else spec.origin


def _library_paths() -> list[str]:
    """The libraries to try, best first: ``JAXMPC_NATIVE_LIBRARY``'s file alone where it is
    set, else the v3 build (where the CPU has its features), then the portable one."""
    override = os.environ.get("JAXMPC_NATIVE_LIBRARY")
    if override:
        return [override] if os.path.isfile(override) else []
    fast = _module_file("jaxmpc.native._kernels_v3")
    portable = _module_file("jaxmpc.native._kernels")
    paths = [fast] if fast is not None and cpu_supports_v3() else []
    return paths + ([portable] if portable is not None else [])


def _open(path: str):
    """The library at `path` and its symbols: (kernels by name, pool get, pool set, counter).
    Raises OSError or AttributeError where it cannot be loaded or lacks a symbol."""
    library = ctypes.CDLL(path)
    symbols = {
        f"jaxmpc_{k}_{s}": getattr(library, f"jaxmpc_{k}_{s}")
        for k in _KERNELS
        for s in _DTYPES.values()
    }
    get, set_ = (getattr(library, name) for name in _POOL_SYMBOLS)
    return symbols, get, set_, getattr(library, _COUNTER_SYMBOL)


def _load() -> NativeStatus:
    global _pool
    enabled = os.environ.get("JAXMPC_NATIVE", "1") != "0"
    paths = _library_paths()
    if not enabled:
        return NativeStatus(
            bool(paths), False, False, paths[0] if paths else None, "JAXMPC_NATIVE=0"
        )
    if not paths:
        where = os.environ.get("JAXMPC_NATIVE_LIBRARY")
        reason = f"{where} does not exist" if where else "not built (no _kernels library)"
        return NativeStatus(False, False, True, None, reason)
    failures = []
    for path in paths:  # a broken v3 build falls back to the portable one
        try:
            symbols, get, set_, counter = _open(path)
        except (OSError, AttributeError) as error:
            failures.append(f"could not load {path}: {type(error).__name__}: {error}")
            continue
        if failures:
            warnings.warn(
                f"jaxmpc.native: {failures[0]}; loaded {path} instead", RuntimeWarning, stacklevel=3
            )
        for name, symbol in symbols.items():
            jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(symbol), platform="cpu")
            registrations[name] = registrations.get(name, 0) + 1
        get.argtypes, get.restype = [], ctypes.c_int
        set_.argtypes, set_.restype = [ctypes.c_int], ctypes.c_int
        counter.argtypes, counter.restype = [], ctypes.c_int64
        _pool = (get, set_, counter)
        return NativeStatus(True, True, True, path, "")
    reason = "; ".join(failures)
    warnings.warn(f"jaxmpc.native: {reason}; using the pure-JAX path", RuntimeWarning, stacklevel=3)
    return NativeStatus(True, False, True, paths[0], reason)


def status() -> NativeStatus:
    """Whether the kernels are built, loaded and on, their file, and why not (loads them on
    the first call; thread-safe, each kernel is registered once)."""
    global _state
    state = _state
    if state is None:
        with _lock:
            if _state is None:
                _state = _load()
            state = _state
    return state


def _registered() -> bool:
    return status().loaded


def available(dtype=np.float64) -> bool:
    """Whether the native kernels are built, loaded and on (``JAXMPC_NATIVE`` not ``0``) for
    arrays of `dtype` (float32 or float64)."""
    return np.dtype(dtype) in _DTYPES and _registered()


def target(kernel: str, dtype) -> str:
    """The registered FFI target of `kernel` for `dtype`."""
    return f"jaxmpc_{kernel}_{_DTYPES[np.dtype(dtype)]}"


def threads() -> int:
    """The number of threads that share a batch of the native kernels (the calling thread
    included; under `jax.vmap` each problem of the batch is solved independently, so results
    do not depend on it). By default the CPUs of the process's affinity mask
    (``len(os.sched_getaffinity(0))`` on Linux), or ``JAXMPC_NATIVE_THREADS`` where that is an
    integer >= 1 (read once, at the first use); `set_threads` changes it. 0 where the kernels
    are not available."""
    if not _registered() or _pool is None:
        return 0
    return int(_pool[0]())


def ipm_solves() -> int:
    """How many interior point solves the kernels' ``qp_solve`` ran in this process (every
    thread; the fallback behind the active-set kernel, `jaxmpc.solvers.qp`): a diagnostic
    counter, e.g. for a test that the fallback did not run. 0 where the kernels are not
    available."""
    if not _registered() or _pool is None:
        return 0
    return int(_pool[2]())


def set_threads(n: int | None) -> None:
    """Sets the number of threads of the native kernels' pool (`threads`) to ``n >= 1``, or
    back to the default for ``None``. Takes effect for the next kernel call, also in programs
    already compiled; 1 runs every batch on the calling thread.

    Raises:
      ValueError: ``n`` is not None and below 1 (or beyond a C int).
      TypeError: ``n`` is not an integer.
      RuntimeError: the kernels are not available (`status().reason` says why).
    """
    if n is not None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
            raise TypeError(f"set_threads: n must be an int or None, not {type(n).__name__}")
        n = int(n)
        if not 1 <= n <= 2**31 - 1:
            raise ValueError(f"set_threads: n must be >= 1 (or None for the default), got {n}")
    if not _registered() or _pool is None:
        raise RuntimeError(f"jaxmpc.native is not available: {status().reason}")
    _pool[1](0 if n is None else n)


def _reset_for_tests() -> None:
    """Forget the loaded state (the next `status()` loads again; XLA keeps what it has)."""
    global _state
    with _lock:
        _state = None
        registrations.clear()
