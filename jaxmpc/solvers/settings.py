"""Every tolerance and weight of the QP methods, named once, per dtype (the model is DAQP's
``constants.h``).

`dtype_settings(dtype)` returns the block for a floating dtype; `floor_tol(tol, dtype)` is the one
place a user's ``tol`` is floored to what the precision can resolve. The C++ kernel
(``native/src/qp_status.h``) repeats the three numbers it needs (``NO_BOUND``, the floor and
the roundoff factor) and `tests/test_native.py` compares them with these.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

# A bound at or beyond this magnitude means none (the OSQP/Clarabel convention); every finite
# bound below it is a constraint and is honoured.
NO_BOUND = 1e20
# The smallest tolerance a dtype gets, in units of its machine epsilon (1.2e-5 in float32).
TOL_FLOOR_EPS = 100.0
# Roundoff allowance of a row or column test, in units of eps times the magnitude of the
# products summed in it (|C_i| |z|): a dot product of n terms errs by about sqrt(n) eps of it.
ROUNDOFF_EPS = 100.0


class Settings(NamedTuple):
    """The numbers of one precision (Python floats: static under ``jit``).

    Attributes:
      eps: machine epsilon.
      tol_floor: smallest admissible ``tol`` (``TOL_FLOOR_EPS eps``).
      roundoff: ``ROUNDOFF_EPS eps``, the acceptance test's allowance per unit magnitude.
      eps_inf: tolerance of the infeasibility certificates (relative, componentwise).
      convex_shift: ``H + convex_shift (1 + max|H|) I`` must factor for ``H`` to count as
        positive semidefinite (a slightly indefinite ``H`` from roundoff passes).
      ipm_tol_loose: the interior point method's first polish is tried at this residual.
      ipm_reg: static regularization of its matrix, relative to ``max |H|``.
      ipm_d_max: cap of its barrier weights ``lam / s``.
      ipm_delta_dyn: its dynamic regularization where a factorization broke down.
      ipm_d_fallback: cap of the weights (times ``max |H|``) for that redone iteration.
      ipm_rho: its polish penalty, ``ipm_prox`` the polish's proximal weight, ``ipm_d_eq``
        the proximal weight of equality rows (all relative to ``max |H|``).
      as_rho: the active-set rounds' augmented Lagrangian weight (relative), ``as_steps`` its
        multiplier steps on one factorization.
    """

    eps: float
    tol_floor: float
    roundoff: float
    eps_inf: float
    convex_shift: float
    ipm_tol_loose: float
    ipm_reg: float
    ipm_d_max: float
    ipm_delta_dyn: float
    ipm_d_fallback: float
    ipm_rho: float
    ipm_prox: float
    ipm_d_eq: float
    as_rho: float
    as_steps: int


def _make(dtype) -> Settings:
    f64 = jnp.dtype(dtype) == jnp.float64
    eps = float(jnp.finfo(dtype).eps)
    return Settings(
        eps=eps,
        tol_floor=TOL_FLOOR_EPS * eps,
        roundoff=ROUNDOFF_EPS * eps,
        eps_inf=1e-7 if f64 else 1e-4,
        convex_shift=1e-9 if f64 else 1e-4,
        ipm_tol_loose=1e-6 if f64 else 1e-3,
        ipm_reg=1e-10 if f64 else 1e-7,
        ipm_d_max=1.0 / eps**1.5 if f64 else 1.0 / eps,
        ipm_delta_dyn=1e-12 if f64 else 1e-5,
        ipm_d_fallback=1e8 if f64 else 1e4,
        ipm_rho=1e4 if f64 else 1e2,
        ipm_prox=1e-9 if f64 else 1e-6,
        ipm_d_eq=1e8 if f64 else 1e4,
        # A larger weight contracts faster, but its roundoff (eps rho |C_a|^2 |z|) enters the
        # dual residual (measured on the OCP-shaped tests: at 1e7 accepted optima were 7e-8
        # off in z, at 1e5 7e-9, accepting as many).
        as_rho=1e5 if f64 else 1e2,
        as_steps=5 if f64 else 8,
    )


_BLOCKS = {jnp.dtype(d): _make(d) for d in (jnp.float32, jnp.float64)}


def dtype_settings(dtype) -> Settings:
    """The `Settings` of a floating dtype (float32 or float64; float16/bfloat16 use float32's)."""
    return _BLOCKS.get(jnp.dtype(dtype), _BLOCKS[jnp.dtype(jnp.float32)])


def floor_tol(tol: float, dtype) -> float:
    """``tol`` floored at ``TOL_FLOOR_EPS`` machine epsilons of ``dtype`` (static)."""
    return max(float(tol), dtype_settings(dtype).tol_floor)
