"""jaxmpc: robust tube-based, delay-free model predictive control in JAX.

One MPC tick flows one way: dynamics -> linearize -> bounds -> tube -> ocp (condense, QP) ->
controllers -> simulate. The library never enables float64 itself: it computes in the dtype of
its inputs (float32 by default in JAX; call `jax.config.update("jax_enable_x64", True)` first
for float64) and every result carries that dtype.
"""

from .arm.tasks import arm_setup as arm_setup
from .arm.tasks import reaching_task as reaching_task
from .arm.tasks import tracking_task as tracking_task
from .bounds import Box as Box
from .bounds import hessian_block_bounds as hessian_block_bounds
from .bounds import hessian_bound as hessian_bound
from .bounds import lipschitz_constants as lipschitz_constants
from .bounds import mismatch_bound as mismatch_bound
from .bounds import paper_linearization_bound as paper_linearization_bound
from .bounds import taylor_remainder_bound as taylor_remainder_bound
from .bounds import total_disturbance as total_disturbance
from .control.controllers import Controller as Controller
from .control.controllers import StepInfo as StepInfo
from .control.controllers import ideal_mpc as ideal_mpc
from .control.controllers import smooth_mpc as smooth_mpc
from .control.controllers import time_triggered_mpc as time_triggered_mpc
from .dynamics import euler as euler
from .dynamics import rk4 as rk4
from .linearize import AffineModel as AffineModel
from .linearize import linearize as linearize
from .linearize import linearize_trajectory as linearize_trajectory
from .linearize import rollout as rollout
from .mpc import MPCParams as MPCParams
from .mpc import MPCSpec as MPCSpec
from .mpc import OCPSolution as OCPSolution
from .mpc import OCPStatus as OCPStatus
from .mpc import solve_linear_ocp as solve_linear_ocp
from .mpc import solve_nonlinear_ocp as solve_nonlinear_ocp
from .ocp import LQOCP as LQOCP
from .ocp import Prediction as Prediction
from .ocp import condense as condense
from .ocp import expand as expand
from .plant import Plant as Plant
from .plants.analytic import analytic_arm_plant as analytic_arm_plant
from .simulate import Trajectory as Trajectory
from .simulate import sample_disturbance as sample_disturbance
from .simulate import simulate as simulate
from .solvers.lqr import RiccatiSolution as RiccatiSolution
from .solvers.lqr import RiccatiStatus as RiccatiStatus
from .solvers.lqr import reduced_lqr as reduced_lqr
from .solvers.lqr import solve_dare as solve_dare
from .solvers.qp import QP as QP
from .solvers.qp import QPSolution as QPSolution
from .solvers.qp import QPStatus as QPStatus
from .solvers.qp import solve_qp as solve_qp
from .tube import Tube as Tube
from .tube import certified_tube as certified_tube
from .tube import closed_loop_curvature as closed_loop_curvature
from .tube import norm_radius as norm_radius
from .tube import paper_radius as paper_radius
from .tube import support_tightening as support_tightening

__version__ = "0.1.0"

__all__ = [
    "AffineModel",
    "Box",
    "Controller",
    "LQOCP",
    "MPCParams",
    "MPCSpec",
    "OCPSolution",
    "OCPStatus",
    "Plant",
    "Prediction",
    "QP",
    "QPSolution",
    "QPStatus",
    "RiccatiSolution",
    "RiccatiStatus",
    "StepInfo",
    "Trajectory",
    "Tube",
    "analytic_arm_plant",
    "arm_setup",
    "certified_tube",
    "closed_loop_curvature",
    "condense",
    "euler",
    "expand",
    "hessian_block_bounds",
    "hessian_bound",
    "ideal_mpc",
    "linearize",
    "linearize_trajectory",
    "lipschitz_constants",
    "mismatch_bound",
    "norm_radius",
    "paper_linearization_bound",
    "paper_radius",
    "reaching_task",
    "reduced_lqr",
    "rk4",
    "rollout",
    "sample_disturbance",
    "simulate",
    "smooth_mpc",
    "solve_dare",
    "solve_linear_ocp",
    "solve_nonlinear_ocp",
    "solve_qp",
    "support_tightening",
    "taylor_remainder_bound",
    "time_triggered_mpc",
    "total_disturbance",
    "tracking_task",
]
