"""The `Plant` of a `mjcf.JointArm`, its nominal model and its calibration (see `mjcf`).

    arm = load_joint_arm(path, joints, site="attachment_site")  # or body, offset
    plant = joint_plant(arm)                    # x = q: (n,), u = qdot command: (n,)
    model = joint_integrator(arm.delta)         # x+ = x + delta u
    cal = calibrate(plant, model, x0, us)       # one-step errors from rest: first, rest, bound

Nothing here jits: wrap the closed loop at the call site.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from ..plant import Plant
from .mjcf import JointArm, JointPlantState


def joint_integrator(delta: float):
    """The nominal model `F(x, u, p) = x + delta u` of a velocity-commanded joint state."""

    def F(x, u, params):
        del params
        return x + delta * u

    return F


def servo_command(arm: JointArm, xp=jnp):
    """`command(target: (n,), u: (n,)) -> ctrl: (n,)` of the active joints' servos (`mjcf`'s
    module docstring): position servos `target + (kv + b) u / kp`, velocity servos
    `u + b u / kv`, with the joints' damping `b`. `xp`: the array module (`jax.numpy`, or
    `numpy` to drive MuJoCo directly)."""
    position = np.asarray(arm.position)
    gain = np.where(position, arm.kp, arm.velocity_gain)
    slope = np.where(position, arm.kv + arm.damping, arm.damping) / np.where(gain > 0, gain, 1.0)

    def command(target, u):
        return xp.where(position, target, u) + slope * u

    return command


def joint_plant(arm: JointArm) -> Plant:
    """The MJX plant of `arm`: `init(x0: (n,), p)`, `step(state, u: (n,), w: (n,), p)`,
    `measure(state, p) -> q: (n,)`; `params` is `()` (the physics are the file's)."""
    m = arm.mj_model
    model = mjx.put_model(m, impl="jax")
    data0 = mjx.make_data(model, impl="jax")
    n = arm.n
    qadr, dofadr, act = (jnp.asarray(v) for v in (arm.qadr, arm.dofadr, arm.actuators))
    position = jnp.asarray(arm.position)
    kp = jnp.asarray(np.where(arm.position, arm.kp, 1.0))
    command = servo_command(arm)
    S, h = arm.substeps, arm.delta / arm.substeps

    def init(x0, params):
        del params
        x0 = jnp.asarray(x0)
        if x0.shape != (n,):
            raise ValueError(f"x0 must have shape ({n},), got {x0.shape}")
        qpos = jnp.asarray(m.qpos0, x0.dtype).at[qadr].set(x0)
        zeros = jnp.zeros(m.nv, x0.dtype)
        rest = mjx.forward(model, data0.replace(qpos=qpos, qvel=zeros))
        sag = jnp.where(position, rest.qfrc_bias[dofadr] / kp, 0.0)
        return JointPlantState(
            qpos, zeros, zeros, (x0 + sag).astype(x0.dtype), jnp.zeros((), x0.dtype)
        )

    def step(state, u, w, params):
        del params
        u, w = jnp.asarray(u), jnp.asarray(w)
        if u.shape != (n,) or w.shape != (n,):
            raise ValueError(f"u and w must have shape ({n},), got {u.shape}, {w.shape}")
        d = data0.replace(
            qpos=state.qpos, qvel=state.qvel, qacc_warmstart=state.qacc_warmstart, time=state.time
        )

        def substep(k, carry):
            d, target = carry
            target = target + h * u
            ctrl = jnp.zeros(m.nu, d.qpos.dtype).at[act].set(command(target, u))
            return mjx.step(model, d.replace(ctrl=ctrl)), target

        d, target = jax.lax.fori_loop(0, S, substep, (d, state.target))
        dtype = state.qpos.dtype
        qpos = d.qpos.at[qadr].add(w)
        return JointPlantState(
            qpos.astype(dtype),
            d.qvel.astype(dtype),
            d.qacc_warmstart.astype(dtype),
            target.astype(dtype),
            d.time.astype(dtype),
        )

    def measure(state, params):
        del params
        return state.qpos[qadr]

    return Plant(init, step, measure, (), n, n)


def tip(arm: JointArm, q) -> np.ndarray:
    """World position `(3,)` of `arm.body`'s point `arm.offset` at active joint positions
    `q: (n,)` (MuJoCo C, numpy)."""
    import mujoco

    d = mujoco.MjData(arm.mj_model)
    d.qpos[:] = arm.mj_model.qpos0
    d.qpos[arm.qadr] = np.asarray(q, np.float64)
    mujoco.mj_kinematics(arm.mj_model, d)
    return d.xpos[arm.body_id] + d.xmat[arm.body_id].reshape(3, 3) @ arm.offset


class Calibration(NamedTuple):
    """One-step prediction errors `||x_{t+1} - F(x_t, u_t)||` along a run from rest:
    `errors: (T,)`, `first_step` (`t = 0`, from rest), `steady` (largest over `t >= 1`),
    `bound = (1 + margin) max(errors)`; `label = "estimated"` (a run, not a proof)."""

    errors: np.ndarray
    first_step: float
    steady: float
    bound: float
    label: str = "estimated"


def calibrate(plant: Plant, model, x0, us, margin: float = 0.1, model_params=()) -> Calibration:
    """Run `plant` from rest at `x0: (n,)` under `us: (T, n)` (no disturbance) and measure the
    nominal `model`'s one-step errors, the first step from rest included."""
    us = jnp.asarray(us)
    x0 = jnp.asarray(x0, us.dtype)
    if us.ndim != 2 or us.shape[1] != plant.nu or us.shape[0] < 2:
        raise ValueError(f"us: expected shape (T >= 2, {plant.nu}), got {us.shape}")
    if not margin >= 0:
        raise ValueError(f"margin: expected >= 0, got {margin!r}")

    def run(x0, us):
        def body(state, u):
            x = plant.measure(state, plant.params)
            state = plant.step(state, u, jnp.zeros_like(x), plant.params)
            x_next = plant.measure(state, plant.params)
            return state, jnp.linalg.norm(x_next - model(x, u, model_params))

        _, errors = jax.lax.scan(body, plant.init(x0, plant.params), us)
        return errors

    errors = np.asarray(jax.jit(run)(x0, us), np.float64)
    return Calibration(
        errors, float(errors[0]), float(np.max(errors[1:])), float((1 + margin) * np.max(errors))
    )
