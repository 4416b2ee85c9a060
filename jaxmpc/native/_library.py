"""Loading the compiled kernels (`_kernels*.so`) and registering them with XLA, once."""

import ctypes
import functools
import importlib.util
import os

import jax
import numpy as np

_KERNELS = ("condense", "dual_active_set")
_DTYPES = {np.dtype(np.float32): "f32", np.dtype(np.float64): "f64"}


@functools.cache
def _registered() -> bool:
    if os.environ.get("JAXMPC_NATIVE", "1") == "0":
        return False
    spec = importlib.util.find_spec("jaxmpc.native._kernels")
    if spec is None or spec.origin is None:
        return False
    library = ctypes.CDLL(spec.origin)
    for kernel in _KERNELS:
        for suffix in _DTYPES.values():
            name = f"jaxmpc_{kernel}_{suffix}"
            jax.ffi.register_ffi_target(
                name, jax.ffi.pycapsule(getattr(library, name)), platform="cpu"
            )
    return True


def available(dtype=np.float64) -> bool:
    """Whether the native kernels are built, loaded and on (``JAXMPC_NATIVE`` not ``0``) for
    arrays of `dtype` (float32 or float64)."""
    return np.dtype(dtype) in _DTYPES and _registered()


def target(kernel: str, dtype) -> str:
    """The registered FFI target of `kernel` for `dtype`."""
    return f"jaxmpc_{kernel}_{_DTYPES[np.dtype(dtype)]}"
