"""The one status vocabulary of the QP and of the OCPs built on it.

Every code is an ``int32`` scalar in a result (``QPSolution.status``, ``OCPSolution.status``),
so a vmapped batch reports one per sample. `CODES` is the single table: the QP's codes
([`QPStatus`][jaxmpc.QPStatus]: 0-4 and 8) and the OCP's own (5-7, 9); `OCPStatus` (in
`jaxmpc.mpc`) keeps the QP's names. Every method of `solve_qp` and the C++ kernel
(``native/src/qp_status.h``) report in these codes; ``RUNNING`` is the loops' internal
not-yet-stopped marker, never returned. Each code carries a one-line remedy:
``QPStatus(s).remedy`` (the model is lineax's ``RESULTS``).
"""

from __future__ import annotations

import enum

__all__ = ["CODES", "QP_CODES", "RUNNING", "StatusCode", "QPStatus", "remedy"]

# code: (name, remedy). The single table; the enums below are views of it.
CODES: dict[int, tuple[str, str]] = {
    0: ("SOLVED", ""),
    1: (
        "MAX_ITER",
        "No answer passed the acceptance test within the iteration limit (or, for a `tol` near "
        "1e-11 or below in float64, within the precision of the JAX methods' answers): raise "
        "`max_iter`, loosen `tol`, warm-start from a nearby solution, or try another `method`.",
    ),
    2: (
        "PRIMAL_INFEASIBLE",
        "No point satisfies the constraints (the returned `y, y_box` are a checked Farkas "
        "certificate): check the bounds, the tightening and the initial state.",
    ),
    3: (
        "DUAL_INFEASIBLE",
        "The objective is unbounded below on the feasible set (the returned `z` is a checked "
        "ray): bound the free directions (a positive definite weight or finite bounds).",
    ),
    4: (
        "NUMERICAL_ERROR",
        "The data held NaN or inf, an iterate became non-finite, or the native method's "
        "factorization of H failed (it needs H positive definite): check the data for "
        "non-finite entries, or use method='ipm' for a semidefinite H.",
    ),
    5: (
        "SQP_NOT_CONVERGED",
        "The SQP stopped at its iteration limit with a usable plan: raise `sqp_iterations` or "
        "loosen `sqp_tol`.",
    ),
    6: (
        "TERMINAL_FAILED",
        "The terminal Riccati equation (DARE) did not converge: check that the linearization "
        "at the reference is stabilizable and that Q and R are positive definite.",
    ),
    7: (
        "TUBE_UNSETTLED",
        "The tube's remainder fixed point does not exist (eta_w above eta_w_max): reduce the "
        "disturbance bound eta_w, the delay or the curvature bound.",
    ),
    8: (
        "NOT_CONVEX",
        "H is not positive semidefinite (its Cholesky factorization, shifted by a tolerance, "
        "failed): the QP is not convex; check the weights (Q, P >= 0, R > 0).",
    ),
    9: (
        "TIGHTENING_EMPTY",
        "The tube's tightening leaves an empty range (lower + tightening > upper - "
        "tightening) for an input or a state row: reduce the disturbance bound eta_w, the "
        "delay or the horizon, or widen that bound.",
    ),
}
QP_CODES = (0, 1, 2, 3, 4, 8)
RUNNING = -1


class StatusCode(enum.IntEnum):
    """Base of the status enums: an ``IntEnum`` whose members know their remedy."""

    @property
    def remedy(self) -> str:
        """What to try when this status comes back (empty for SOLVED)."""
        return CODES[int(self)][1]


def remedy(code) -> str:
    """The remedy of an integer status code (for a concrete ``status`` array element)."""
    return CODES[int(code)][1]


QPStatus = StatusCode("QPStatus", [(CODES[k][0], k) for k in QP_CODES], module=__name__)
"""The QP's status codes (an `IntEnum` over `CODES`; `QPStatus(s).remedy`)."""
QPStatus.__doc__ = """Outcome of [`solve_qp`][jaxmpc.solve_qp] (an int32 scalar in `QPSolution`):
SOLVED 0, MAX_ITER 1, PRIMAL_INFEASIBLE 2, DUAL_INFEASIBLE 3, NUMERICAL_ERROR 4, NOT_CONVEX 8."""
