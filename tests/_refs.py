"""Independent references for the tests (Clarabel, OSQP, DAQP, CasADi, IPython, ...).

`require(name)` imports one. Outside CI a missing reference skips the test; in CI (the
environment variable `CI=true`, as `.ci/run` runs) it fails, so an install that lost a
reference can never turn the tests that compare against it into silent skips.
"""

import importlib
import os

import pytest


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


def require(name: str):
    """The module `name`; in CI an ImportError fails the test, elsewhere it skips it."""
    if in_ci():
        try:
            return importlib.import_module(name)
        except ImportError as err:
            pytest.fail(f"test reference {name!r} is missing in CI: {err}", pytrace=False)
    return pytest.importorskip(name)


def ipm_ran(run, iterations=lambda out: out.iterations):
    """``(run(), whether an interior point method ran in it)``: on a CPU with the kernels the
    C++ one's counter (`jaxmpc.native.ipm_solves`, the fallback inside the kernel's call),
    elsewhere the JAX one's iterations (``iterations(out) > 0`` where it stepped; the
    active-set rounds report 0)."""
    import jax
    import numpy as np

    import jaxmpc

    before = jaxmpc.native.ipm_solves()
    out = jax.block_until_ready(run())
    if jaxmpc.native.available() and jax.default_backend() == "cpu":
        return out, jaxmpc.native.ipm_solves() > before
    return out, bool(np.any(np.asarray(iterations(out)) > 0))
