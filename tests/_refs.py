"""Independent references for the tests (Clarabel, OSQP, DAQP, CasADi, nbclient, ...).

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
