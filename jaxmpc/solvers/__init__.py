"""Solvers of the pipeline: the dense convex QP (`solve_qp`, its methods, options, settings and
acceptance test) and the Riccati equation (`solve_dare`, `reduced_lqr`)."""

from ._acceptance import Verdict as Verdict
from ._acceptance import accept as accept
from ._acceptance import dual_certificate as dual_certificate
from ._acceptance import is_convex as is_convex
from ._acceptance import primal_certificate as primal_certificate
from .admm import ADMMOptions as ADMMOptions
from .lqr import RiccatiSolution as RiccatiSolution
from .lqr import RiccatiStatus as RiccatiStatus
from .lqr import reduced_lqr as reduced_lqr
from .lqr import solve_dare as solve_dare
from .qp import METHODS as METHODS
from .qp import QP as QP
from .qp import ActiveSetOptions as ActiveSetOptions
from .qp import QPSolution as QPSolution
from .qp import QPStatus as QPStatus
from .qp import select_method as select_method
from .qp import solve_qp as solve_qp
from .settings import Settings as Settings
from .settings import dtype_settings as dtype_settings
from .settings import floor_tol as floor_tol

__all__ = [
    "METHODS",
    "QP",
    "ADMMOptions",
    "ActiveSetOptions",
    "QPSolution",
    "QPStatus",
    "RiccatiSolution",
    "RiccatiStatus",
    "Settings",
    "Verdict",
    "accept",
    "dual_certificate",
    "floor_tol",
    "is_convex",
    "primal_certificate",
    "reduced_lqr",
    "select_method",
    "dtype_settings",
    "solve_dare",
    "solve_qp",
]
