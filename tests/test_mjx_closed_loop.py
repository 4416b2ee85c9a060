"""Smooth MPC (m = 3, robust tube) closing the loop on the MJX paper arm.

Small on purpose (horizon 10, 20 samples = 2 s): one compile of the single-world loop and one
of its vmap over two randomized worlds.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc.arm.tasks import reaching_task
from jaxmpc.experiments.mjx import mjx_arm_setup, mjx_plant
from jaxmpc.experiments.paper import make_controller
from jaxmpc.plants.mjx import randomize_params
from jaxmpc.simulate import sample_disturbance, simulate

pytestmark = [pytest.mark.mjx, pytest.mark.slow, pytest.mark.xdist_group("test_mjx_closed_loop")]

STEPS, HORIZON = 20, 10
# eta_1 = 2e-3 keeps the robust tube's fixed point settled on this arm (docs/mjx_results.md:
# the measured one-step MJX-vs-kinematic innovation is 2e-3 median, 6e-3 max).
ETA_1 = 2e-3


@functools.cache
def problem():
    plant = mjx_plant("paper")
    task = reaching_task(STEPS, HORIZON)
    setup = mjx_arm_setup(task.reference, eta_1=ETA_1, horizon=HORIZON, bound_samples=2000)
    controller = make_controller("smooth", setup.spec, 3)
    w = sample_disturbance(jax.random.key(0), "uniform_ball", 1e-3, STEPS, 5, jnp.float64)

    def episode(plant_params):
        return simulate(controller, plant, jnp.asarray(task.x0), w, setup.params, plant_params)

    return plant, task, setup, jax.jit(episode), jax.jit(jax.vmap(episode))


def errors(traj, task):
    return np.linalg.norm(np.asarray(traj.xs)[:, :2] - task.reference[: STEPS + 1, :2], axis=1)


def test_smooth_mpc_closes_the_loop_on_mjx():
    plant, task, setup, episode, _ = problem()
    traj = episode(plant.params)
    e = errors(traj, task)
    us = np.asarray(traj.us)
    assert np.all(np.isfinite(np.asarray(traj.xs))) and np.all(np.isfinite(us))
    # Inputs: the applied input is clipped to |w_i| <= pi/16 (actuator bound of the MPC).
    assert np.all(np.abs(us) <= np.asarray(setup.params.u_upper) * (1 + 1e-9))
    # 2 s at |w_i| <= pi/16 closes only part of the 2.83 m gap (th2 must turn 2.2 rad): the
    # same controller on the kinematic (analytic) plant ends at 1.187 m, on MJX at 1.184 m
    # (measured), decreasing by 0.07-0.11 m every sample; servo lag and payload sag are
    # millimetres, the 1e-3 disturbance ~3 mm. So: below half the initial error, and strictly
    # decreasing at every sample.
    assert e[0] == pytest.approx(2.828, abs=1e-3)
    assert e[-1] < 0.5 * e[0]
    # The plant is MuJoCo, not the probed kinematic model: never called proven.
    assert not np.any(np.asarray(traj.info.tube_proven))
    assert np.all(np.diff(e) < 0)
    # The plant's measured position is the forward kinematics of its angles.
    lengths = np.asarray(setup.params.model.lengths)
    xs = np.asarray(traj.xs)
    fk = np.stack([np.cos(xs[:, 2:]) @ lengths, np.sin(xs[:, 2:]) @ lengths], axis=1)
    np.testing.assert_allclose(xs[:, :2], fk, atol=1e-9)
    solved = np.asarray(traj.info.solved)
    assert np.all(np.asarray(traj.info.status)[solved] == 0)


def test_vmap_over_randomized_worlds_equals_loop():
    plant, task, setup, episode, batched = problem()
    worlds = randomize_params(jax.random.key(1), plant.params, 2)
    batch = batched(worlds)
    for i in range(2):
        one = episode(jax.tree.map(lambda a, i=i: a[i], worlds))
        np.testing.assert_allclose(batch.xs[i], one.xs, atol=1e-8)
        np.testing.assert_allclose(batch.us[i], one.us, atol=1e-8)
    # The worlds differ (payload, damping, kv), so the trajectories do too.
    assert np.max(np.abs(np.asarray(batch.xs[0] - batch.xs[1]))) > 1e-8
