"""Solvers of the pipeline: the dense convex QP (`solve_qp`) and the Riccati equation
(`solve_dare`, `reduced_lqr`)."""

from .lqr import RiccatiSolution as RiccatiSolution
from .lqr import RiccatiStatus as RiccatiStatus
from .lqr import reduced_lqr as reduced_lqr
from .lqr import solve_dare as solve_dare
from .qp import QP as QP
from .qp import QPSolution as QPSolution
from .qp import QPStatus as QPStatus
from .qp import solve_qp as solve_qp

__all__ = [
    "QP",
    "QPSolution",
    "QPStatus",
    "RiccatiSolution",
    "RiccatiStatus",
    "reduced_lqr",
    "solve_dare",
    "solve_qp",
]
