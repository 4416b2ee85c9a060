"""An MJCF arm written as published (position servos, a keyframe, a tool site, six joints)
through the three controllers.

    python examples/mjcf_arm.py                   # horizon 10, 40 samples of 0.05 s
    python examples/mjcf_arm.py --plot figures    # also jaxmpc.plot_run's figure
    python examples/mjcf_arm.py --quick           # horizon 6, 24 samples (the tests' size)

`assets/ur_like_arm.xml` is our stand-in for a published arm (a UR5e-style chain written in
this project; the Menagerie UR5e itself is not in the repository): every joint has a position
servo (`<general biastype="affine">`), the tool point is a site (`attachment_site`), a `home`
keyframe is sized for all six joints and the file keeps MuJoCo's default Euler integrator.
`plants.mjcf.load_joint_arm` loads it unchanged: three joints active (shoulder_lift, elbow,
wrist_1), the other three locked at their reference pose (the keyframe trimmed to the three
that remain; the run starts at its `home`), the servos driven through ramped targets, the end
effector the file's site, and `integrator="implicitfast"` in place of Euler (loading it as it
is warns). The controller state is the three joint angles, the input their velocities, the
nominal model `x+ = x + delta u` (linear: its curvature is exactly zero, given, not sampled).
The model mismatch is `plants.mjcf_plant.calibrate`'s bound from a run that starts at rest
(the first step from rest is the largest error) and stops: an estimate.
"""

import argparse
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _common import compare, loops, plot_path, print_rows, print_table  # noqa: E402

from jaxmpc.bounds import EstimatedBound  # noqa: E402
from jaxmpc.plants.mjcf import keyframe, load_joint_arm  # noqa: E402
from jaxmpc.plants.mjcf_plant import calibrate, joint_integrator, joint_plant, tip  # noqa: E402
from jaxmpc.problem import setup  # noqa: E402

XML = Path(__file__).parent / "assets" / "ur_like_arm.xml"
JOINTS = ("shoulder_lift_joint", "elbow_joint", "wrist_1_joint")
DELTA, SPEED = 0.05, 0.5
GOAL = np.array([-0.8, 0.6, -0.9])


def load():
    """The arm (implicitfast), its plant and its start: the file's `home` keyframe, trimmed
    to the active joints."""
    arm = load_joint_arm(
        XML,
        JOINTS,
        site="attachment_site",
        delta=DELTA,
        substeps=25,
        integrator="implicitfast",
    )
    return arm, joint_plant(arm), keyframe(arm, "home")


def calibration_inputs(steps: int = 20) -> np.ndarray:
    """From rest: full speed (`SPEED` on every joint), then a stop: input steps of `SPEED`,
    as in a reach. A full reversal (a step of `2 SPEED`) gives a larger error (0.0093 against
    0.0020 here); the controllers' monitor flags any sample whose prediction error exceeds
    the bound (`disturbance_exceeded`, counted in the printed metrics)."""
    us = np.tile(SPEED * np.array([1.0, -1.0, 1.0]), (steps, 1))
    us[steps // 2 :] = 0.0
    return us


def make_problem(plant, x0, horizon: int, eta_1: float = 0.0):
    """The `Problem`; the mismatch is the calibration's bound (labelled estimated)."""
    model = joint_integrator(DELTA)
    cal = calibrate(plant, model, x0, calibration_inputs())
    mismatch = EstimatedBound(np.float64(cal.bound), np.float64(max(cal.errors)), 0.1, 20)
    return setup(
        model,
        x_ref=GOAL,
        x_lower=np.full(3, -3.0),
        x_upper=np.full(3, 3.0),
        u_lower=np.full(3, -SPEED),
        u_upper=np.full(3, SPEED),
        Q=np.eye(3),
        R=0.1 * np.eye(3),
        horizon=horizon,
        delta=DELTA,
        eta_1=eta_1,
        mismatch=mismatch,
        eta_H=0.0,
        curvature=np.zeros(3),
    ), cal


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--plot", metavar="DIR", help="write jaxmpc.plot_run's figure there")
    args = parser.parse_args(argv)
    horizon, steps = (6, 24) if args.quick else (10, 40)
    arm, plant, x0 = load()
    problem, cal = make_problem(plant, x0, horizon)
    print(
        f"terminal: {problem.terminal}; locked {arm.locked}; start (keyframe home) "
        f"{x0.tolist()}; calibration: first step from rest {cal.first_step:.3g}, later steps "
        f"up to {cal.steady:.3g}, bound {cal.bound:.3g}"
    )
    compiled = loops(problem, plant, x0, delay=2)
    eta_1 = 1e-3
    results, bound = compare(
        problem,
        plant,
        x0,
        steps,
        2,
        eta_1,
        compiled=compiled,
        plot=plot_path(args.plot, "mjcf_arm", 0),
        state_names=list(JOINTS),
        input_names=[f"d {j} / dt" for j in JOINTS],
    )
    print_rows("mjcf_arm", eta_1, results, bound)
    print_table(results)
    goal_tip = tip(arm, GOAL)
    final_tip = tip(arm, results["smooth"]["final_state"])
    print(
        f"tip goal {np.round(goal_tip, 4).tolist()} (m); smooth MPC's final tip error "
        f"{1000 * np.linalg.norm(final_tip - goal_tip):.3g} mm"
    )
    return problem, compiled


if __name__ == "__main__":
    main()
