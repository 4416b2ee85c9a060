"""jaxmpc: robust tube-based, delay-free model predictive control in JAX.

Quick start (the paper's arm, its reaching task, the smooth MPC, one closed loop)::

    import jax, jaxmpc
    task = jaxmpc.reaching_task(steps=300)
    setup = jaxmpc.arm_setup(task.reference, eta_1=1e-3)
    controller = jaxmpc.smooth_mpc(setup.spec, delay=3, tube="robust")
    plant = jaxmpc.analytic_arm_plant(setup.spec.delta)
    traj = jaxmpc.simulate(controller, plant, task.x0, jax.numpy.zeros((300, 5)), setup.params)
    print(jaxmpc.summary({"smooth": traj}, setup).table)  # jaxmpc.plot_run: the figure

One MPC tick flows one way, and this face lists the stages in that order: dynamics ->
linearize -> bounds -> tube -> ocp (condense, QP) -> mpc -> controllers -> simulate. The
paper's arm and its tasks (`jaxmpc.arm`), the plants (`jaxmpc.plants`), the experiments
(`jaxmpc.experiments`) and the tube validation (`jaxmpc.validation`) sit at the edge.

The library never enables float64 itself: it computes in the dtype of its inputs (float32 by
default in JAX; call `jax.config.update("jax_enable_x64", True)` first for float64) and every
result carries that dtype.
"""

from importlib.metadata import PackageNotFoundError, version

# dynamics
from .dynamics import euler as euler
from .dynamics import rk4 as rk4

# linearize
from .linearize import AffineModel as AffineModel
from .linearize import linearize as linearize
from .linearize import linearize_trajectory as linearize_trajectory
from .linearize import rollout as rollout

# bounds
from .bounds import Box as Box
from .bounds import EstimatedBound as EstimatedBound
from .bounds import hessian_block_bounds as hessian_block_bounds
from .bounds import hessian_bound as hessian_bound
from .bounds import lipschitz_constants as lipschitz_constants
from .bounds import mismatch_bound as mismatch_bound
from .bounds import paper_linearization_bound as paper_linearization_bound
from .bounds import taylor_remainder_bound as taylor_remainder_bound
from .bounds import total_disturbance as total_disturbance

# tube
from .disturbance import DisturbanceBound as DisturbanceBound
from .disturbance import largest_disturbance as largest_disturbance
from .disturbance import DisturbanceWarning as DisturbanceWarning
from .tube import Tube as Tube
from .tube import robust_tube as robust_tube
from .tube import closed_loop_curvature as closed_loop_curvature
from .tube import norm_radius as norm_radius
from .tube import paper_radius as paper_radius
from .tube import support_tightening as support_tightening

# ocp and its solvers
from .ocp import LQOCP as LQOCP
from .ocp import Prediction as Prediction
from .ocp import condense as condense
from .ocp import expand as expand
from .solvers.lqr import RiccatiSolution as RiccatiSolution
from .solvers.lqr import RiccatiStatus as RiccatiStatus
from .solvers.lqr import reduced_lqr as reduced_lqr
from .solvers.lqr import solve_dare as solve_dare
from .solvers.qp import QP as QP
from .solvers.qp import QPSolution as QPSolution
from .solvers.qp import QPStatus as QPStatus
from .solvers.qp import solve_qp as solve_qp

# mpc
from .spec import MPCParams as MPCParams
from .spec import MPCSpec as MPCSpec
from .mpc import OCPSolution as OCPSolution
from .mpc import OCPStatus as OCPStatus
from .mpc import solve_linear_ocp as solve_linear_ocp
from .sqp import solve_nonlinear_ocp as solve_nonlinear_ocp
from .terminal import TERMINALS as TERMINALS
from .terminal import choose_terminal as choose_terminal

# your own problem, set up in one call; value checks that act under jit
from .checked import checked as checked
from .checked import value_checks as value_checks
from .problem import Problem as Problem
from .problem import setup as setup
from .problem import with_disturbance as with_disturbance

# controllers
from .control import Controller as Controller
from .control import StepInfo as StepInfo
from .control import ideal_mpc as ideal_mpc
from .control import smooth_mpc as smooth_mpc
from .control import time_triggered_mpc as time_triggered_mpc

# simulate
from .plant import Plant as Plant
from .plant import additive_plant as additive_plant
from .simulate import Trajectory as Trajectory
from .simulate import sample_disturbance as sample_disturbance
from .simulate import simulate as simulate
from .progress import compile_progress as compile_progress

# the paper's arm and its tasks (the edge)
from .arm import arm_setup as arm_setup
from .arm import reaching_task as reaching_task
from .arm import tracking_task as tracking_task
from .plants.analytic import analytic_arm_plant as analytic_arm_plant

# a table and a figure of closed loops on any plant (the edge)
from .experiments.report_run import plot_run as plot_run
from .experiments.report_run import summary as summary

try:
    __version__ = version("jaxmpc")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

__all__ = [
    # dynamics, linearize
    "euler",
    "rk4",
    "AffineModel",
    "linearize",
    "linearize_trajectory",
    "rollout",
    # bounds
    "Box",
    "EstimatedBound",
    "hessian_block_bounds",
    "hessian_bound",
    "lipschitz_constants",
    "mismatch_bound",
    "paper_linearization_bound",
    "taylor_remainder_bound",
    "total_disturbance",
    # tube
    "DisturbanceBound",
    "largest_disturbance",
    "DisturbanceWarning",
    "Tube",
    "robust_tube",
    "closed_loop_curvature",
    "norm_radius",
    "paper_radius",
    "support_tightening",
    # ocp and solvers
    "LQOCP",
    "Prediction",
    "condense",
    "expand",
    "RiccatiSolution",
    "RiccatiStatus",
    "reduced_lqr",
    "solve_dare",
    "QP",
    "QPSolution",
    "QPStatus",
    "solve_qp",
    # mpc
    "MPCParams",
    "MPCSpec",
    "OCPSolution",
    "OCPStatus",
    "solve_linear_ocp",
    "solve_nonlinear_ocp",
    "TERMINALS",
    "choose_terminal",
    # your own problem
    "checked",
    "value_checks",
    "Problem",
    "setup",
    "with_disturbance",
    # controllers
    "Controller",
    "StepInfo",
    "ideal_mpc",
    "smooth_mpc",
    "time_triggered_mpc",
    # simulate
    "Plant",
    "additive_plant",
    "Trajectory",
    "sample_disturbance",
    "simulate",
    "compile_progress",
    # the paper's arm
    "arm_setup",
    "reaching_task",
    "tracking_task",
    "analytic_arm_plant",
    # reports
    "plot_run",
    "summary",
]
