"""The public face of the package."""

import jax

import jaxmpc

PUBLIC = {
    "AffineModel",
    "DisturbanceBound",
    "EstimatedBound",
    "Problem",
    "TERMINALS",
    "checked",
    "choose_terminal",
    "largest_disturbance",
    "DisturbanceWarning",
    "setup",
    "value_checks",
    "with_disturbance",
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
    "additive_plant",
    "analytic_arm_plant",
    "arm_setup",
    "robust_tube",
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
    "compile_progress",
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
    "plot_run",
    "summary",
}


def test_public_names():
    assert set(jaxmpc.__all__) == PUBLIC
    for name in PUBLIC:
        assert getattr(jaxmpc, name) is not None


def test_import_does_not_enable_x64():
    # conftest enables x64 for the tests; the package must not touch the flag on import.
    import importlib
    import subprocess
    import sys

    code = "import jax, jaxmpc; print(jax.config.jax_enable_x64)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
    assert importlib.import_module("jaxmpc").__version__
    assert jax.config.jax_enable_x64


FACES = {
    "jaxmpc.arm": {"arm_setup", "reaching_task", "tracking_task", "forward_kinematics", "Task"},
    "jaxmpc.control": {"Controller", "StepInfo", "ideal_mpc", "smooth_mpc", "tightening"},
    "jaxmpc.experiments": {"run_task", "seed_statistics", "summary", "plot_run", "RunSummary"},
    "jaxmpc.report": {"markdown_table", "time_call", "time_calls", "jsonable"},
    "jaxmpc.solvers": {"QP", "QPSolution", "QPStatus", "solve_qp", "solve_dare"},
    "jaxmpc.validation": {"run_validation", "verdict_table", "verdict_summary", "Sizes"},
}


def test_subpackage_faces():
    import importlib

    for module_name, names in FACES.items():
        module = importlib.import_module(module_name)
        assert names <= set(module.__all__), (module_name, names - set(module.__all__))
        for name in module.__all__:
            assert getattr(module, name) is not None, (module_name, name)
