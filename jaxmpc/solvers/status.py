"""The one status vocabulary of the QP and of the OCPs built on it.

Every code is an ``int32`` scalar in a result (``QPSolution.status``, ``OCPSolution.status``),
so a vmapped batch reports one per sample. Codes 0-4 are the QP's ([`QPStatus`][jaxmpc.QPStatus]),
5-7 the OCP's own ([`OCPStatus`][jaxmpc.OCPStatus], which keeps its names for 1-3). Each code
carries a one-line remedy: ``QPStatus(s).remedy`` (the model is lineax's ``RESULTS``).
"""

from __future__ import annotations

import enum

__all__ = ["CODES", "StatusCode", "QPStatus", "remedy"]

# code: (name, remedy). The single table; the enums below are views of it.
CODES: dict[int, tuple[str, str]] = {
    0: ("SOLVED", ""),
    1: (
        "MAX_ITER",
        "The iteration limit was reached before the tolerance: raise `max_iter`, loosen `tol`, "
        "or warm-start from a nearby solution.",
    ),
    2: (
        "PRIMAL_INFEASIBLE",
        "No point satisfies the constraints (the multipliers are a Farkas certificate): check "
        "the bounds, the tightening and the initial state.",
    ),
    3: (
        "DUAL_INFEASIBLE",
        "The objective is unbounded below on the feasible set: bound the free directions (a "
        "positive definite weight or finite bounds on every input).",
    ),
    4: (
        "NUMERICAL_ERROR",
        "The data held NaN or inf, or an iterate became non-finite: check the problem data "
        "for non-finite entries.",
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
}


class StatusCode(enum.IntEnum):
    """Base of the status enums: an ``IntEnum`` whose members know their remedy."""

    @property
    def remedy(self) -> str:
        """What to try when this status comes back (empty for SOLVED)."""
        return CODES[int(self)][1]


def remedy(code) -> str:
    """The remedy of an integer status code (for a concrete ``status`` array element)."""
    return CODES[int(code)][1]


QPStatus = StatusCode("QPStatus", [(CODES[k][0], k) for k in range(5)], module=__name__)
"""The QP's status codes 0-4 (an `IntEnum` over `CODES`; `QPStatus(s).remedy`)."""
QPStatus.__doc__ = """Outcome of [`solve_qp`][jaxmpc.solve_qp] (an int32 scalar in `QPSolution`):
SOLVED 0, MAX_ITER 1, PRIMAL_INFEASIBLE 2, DUAL_INFEASIBLE 3, NUMERICAL_ERROR 4."""
