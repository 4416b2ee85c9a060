"""Reference rollout of an `MjxArm` with MuJoCo C (`mujoco.mj_step`), for testing the MJX plant.

It repeats `jaxmpc.plants.mjx` step for step in numpy: the same init (q from th, qdot = 0),
ctrl = gear * T u held for `substeps` calls of mj_step, th += w[2:] after each sample, the
per-world parameters written into a copy of the MjModel, and the same sensor-noise keys.
"""

import copy

import jax
import mujoco
import numpy as np

from .mjx_arm import MjxArm


def _world(arm: MjxArm, params) -> mujoco.MjModel:
    m = copy.copy(arm.mj_model)
    kv = np.asarray(params.kv, dtype=float)
    m.body_mass[arm.payload_id] = float(params.payload_mass)
    m.dof_damping[arm.dofadr] = np.asarray(params.damping, dtype=float)
    m.actuator_gainprm[arm.actuators, 0] = kv
    m.actuator_biasprm[arm.actuators, 2] = -kv
    return m


def mujoco_c_rollout(arm: MjxArm, params, x0, us, ws=None):
    """Roll `arm` out with MuJoCo C from x0 under inputs us.

    Args:
      arm: the planar arm (`load_arm`, `paper_arm`, `ur5_arm`).
      params: one world's `MjxParams` (no batch axis).
      x0: (nx,) initial controller state;  us: (N, nu) inputs;  ws: (N, nx) disturbances or None.

    Returns:
      (xs, qpos, qvel): measurements (N + 1, nx), joint positions (N + 1, nq) and
      velocities (N + 1, nv), the first row at x0.
    """
    m = _world(arm, params)
    d = mujoco.MjData(m)
    us = np.asarray(us, dtype=float)
    ws = np.zeros((len(us), arm.n + 2)) if ws is None else np.asarray(ws, dtype=float)
    d.qpos[:] = m.qpos0
    d.qpos[arm.qadr] = arm.q_from_th(np.asarray(x0, dtype=float)[2:])
    key = np.asarray(params.key)

    def measure():
        nonlocal key
        key, sub = jax.random.split(key)
        eps = np.asarray(params.sensor_noise) * np.asarray(jax.random.normal(sub, (arm.n + 2,)))
        mujoco.mj_kinematics(m, d)
        p = arm.E @ (d.site_xpos[arm.site_id] - arm.origin)
        th = np.cumsum(arm.sign * d.qpos[arm.qadr] + arm.offsets)
        return np.concatenate([p, th]) + eps

    xs, qpos, qvel = [measure()], [d.qpos.copy()], [d.qvel.copy()]
    for u, w in zip(us, ws, strict=True):
        d.ctrl[:] = 0.0
        d.ctrl[arm.actuators] = arm.gear * (arm.T @ u)
        for _ in range(arm.substeps):
            mujoco.mj_step(m, d)
        d.qpos[arm.qadr] += arm.T @ w[2:]
        xs.append(measure())
        qpos.append(d.qpos.copy())
        qvel.append(d.qvel.copy())
    return np.array(xs), np.array(qpos), np.array(qvel)
