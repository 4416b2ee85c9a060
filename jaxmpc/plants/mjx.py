"""MuJoCo/MJX plant: a planar arm driven by velocity servos, as pure init/step/measure.

The controller sees the paper's kinematic state and input (see `mjx_arm` for the full map)

    x = (px, py, th_1, ..., th_n)    end-effector position in the plane, absolute link angles
    u = (w_1, ..., w_n)              absolute angular velocities, held for one sample delta

and the plant integrates the full rigid-body dynamics underneath:

    state = init(x0, params)         q = T th - s o (px, py ignored), qdot = 0
    state = step(state, u, w, params)
        ctrl = gear * T u  -> `substeps` mjx.step calls of delta / substeps each (servo force
        kv (ctrl - qdot), clipped to ctrlrange / forcerange), then th += w[2:]
        (an additive absolute-angle disturbance mapped to q by T); w[:2] is ignored, since the
        position follows from the angles.
    x = measure(state, params)       (E (site_xpos - origin), th) + sensor noise

Sensor noise: `params.sensor_noise * N(0, 1)` drawn from the key carried in the state (seeded
by `params.key` in `init`, split once per step), stored in `state.noise`; zero by default.

`params` (`MjxParams`) are per-world physics, written into the mjx.Model by field replacement
inside `step`, so `jax.vmap` over a batch of params simulates a batch of different worlds:
payload mass (body_mass of the payload body), joint damping (dof_damping), servo gain kv
(actuator_gainprm[:, 0] = kv, actuator_biasprm[:, 2] = -kv).

Nothing here jits: wrap `plant.step` (or a `lax.scan` of it) in `jax.jit` at the call site.
"""

import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
from mujoco import mjx

from ..plant import Plant
from .mjx_arm import PAPER_ARM_XML as PAPER_ARM_XML
from .mjx_arm import UR5_XML as UR5_XML
from .mjx_arm import MjxArm as MjxArm
from .mjx_arm import forward_kinematics as forward_kinematics
from .mjx_arm import load_arm as load_arm
from .mjx_arm import paper_arm as paper_arm
from .mjx_arm import ur5_arm as ur5_arm


class MjxParams(NamedTuple):
    """Per-world parameters; every leaf may carry a leading batch axis under vmap.

    payload_mass: () kg;  damping: (n,) N m s/rad;  kv: (n,) servo gain (N m s/rad at gear 1);
    sensor_noise: () or (nx,) standard deviation of the measurement noise;
    key: (2,) uint32 raw PRNG key seeding the sensor noise.
    """

    payload_mass: jax.Array
    damping: jax.Array
    kv: jax.Array
    sensor_noise: jax.Array
    key: jax.Array


class MjxPlantState(NamedTuple):
    """Plant state: the MuJoCo state that carries over between samples, plus noise.

    qpos: (nq,);  qvel: (nv,);  qacc_warmstart: (nv,) constraint-solver warm start;
    time: () s;  key: (2,) uint32;  noise: (nx,) sensor noise of the current measurement.
    """

    qpos: jax.Array
    qvel: jax.Array
    qacc_warmstart: jax.Array
    time: jax.Array
    key: jax.Array
    noise: jax.Array


def default_params(arm: MjxArm, *, sensor_noise: float = 0.0, seed: int = 0) -> MjxParams:
    """The parameters written in the MJCF file (payload mass, damping, kv)."""
    m = arm.mj_model
    return MjxParams(
        payload_mass=jnp.asarray(m.body_mass[arm.payload_id]),
        damping=jnp.asarray(m.dof_damping[arm.dofadr]),
        kv=jnp.asarray(m.actuator_gainprm[arm.actuators, 0]),
        sensor_noise=jnp.asarray(sensor_noise, dtype=jnp.asarray(1.0).dtype),
        key=jax.random.PRNGKey(seed),
    )


def randomize_params(key: jax.Array, params: MjxParams, n: int, spread: float = 0.2) -> MjxParams:
    """n worlds (leading axis n) with payload, damping and kv scaled by U(1 - spread, 1 + spread).

    Each world also gets its own noise key, in the form of `params.key` (a typed key or raw
    `uint32` key data, whatever form `key` has): one world's leaves then have the types of
    `params`', and a function compiled for `params` runs on them without a recompile;
    sensor_noise is copied.
    """
    k1, k2, k3, k4 = jax.random.split(key, 4)
    keys = jax.random.split(k4, n)
    typed = jnp.issubdtype(params.key.dtype, jax.dtypes.prng_key)
    if typed != jnp.issubdtype(keys.dtype, jax.dtypes.prng_key):
        keys = jax.random.wrap_key_data(keys) if typed else jax.random.key_data(keys)

    def scale(k, x):
        return x * jax.random.uniform(k, (n, *jnp.shape(x)), minval=1 - spread, maxval=1 + spread)

    return MjxParams(
        payload_mass=scale(k1, params.payload_mass),
        damping=scale(k2, params.damping),
        kv=scale(k3, params.kv),
        sensor_noise=jnp.broadcast_to(params.sensor_noise, (n, *jnp.shape(params.sensor_noise))),
        key=keys,
    )


def apply_params(arm: MjxArm, model: mjx.Model, params: MjxParams) -> mjx.Model:
    """The mjx.Model of one world: `params` written into its fields (traceable)."""
    act, dof = arm.actuators, arm.dofadr
    return model.replace(
        body_mass=model.body_mass.at[arm.payload_id].set(params.payload_mass),
        dof_damping=model.dof_damping.at[dof].set(params.damping),
        actuator_gainprm=model.actuator_gainprm.at[act, 0].set(params.kv),
        actuator_biasprm=model.actuator_biasprm.at[act, 2].set(-params.kv),
    )


def make_plant(arm: MjxArm, params: MjxParams | None = None) -> Plant:
    """The MJX `Plant` of `arm`; `params` defaults to `default_params(arm)`."""
    m = arm.mj_model
    model = mjx.put_model(m, impl="jax")
    data0 = mjx.make_data(model, impl="jax")
    n, nx = arm.n, arm.n + 2
    T, qadr = jnp.asarray(arm.T), jnp.asarray(arm.qadr)
    sign, offsets = jnp.asarray(arm.sign), jnp.asarray(arm.offsets)
    E, origin = jnp.asarray(arm.E), jnp.asarray(arm.origin)
    gear, act = jnp.asarray(arm.gear), jnp.asarray(arm.actuators)
    ctrl0 = jnp.zeros(m.nu)

    def noise(key, params):
        key, sub = jax.random.split(key)
        return key, params.sensor_noise * jax.random.normal(sub, (nx,))

    def init(x0, params):
        x0 = jnp.asarray(x0)
        if x0.shape != (nx,):
            raise ValueError(f"x0 must have shape ({nx},), got {x0.shape}")
        qpos = jnp.asarray(m.qpos0, dtype=x0.dtype).at[qadr].set(arm.q_from_th(x0[2:]))
        zeros = jnp.zeros(m.nv, dtype=x0.dtype)
        key, eps = noise(params.key, params)
        return MjxPlantState(qpos, zeros, zeros, jnp.zeros((), x0.dtype), key, eps.astype(x0.dtype))

    def step(state, u, w, params):
        u, w = jnp.asarray(u), jnp.asarray(w)
        if u.shape != (n,) or w.shape != (nx,):
            raise ValueError(f"u must have shape ({n},) and w ({nx},), got {u.shape}, {w.shape}")
        world = apply_params(arm, model, params)
        d = data0.replace(
            qpos=state.qpos,
            qvel=state.qvel,
            qacc_warmstart=state.qacc_warmstart,
            time=state.time,
            ctrl=ctrl0.at[act].set(gear * (T @ u)),
        )
        d = jax.lax.fori_loop(0, arm.substeps, lambda _, d: mjx.step(world, d), d)
        qpos = d.qpos.at[qadr].add(T @ w[2:])
        key, eps = noise(state.key, params)
        dtype = state.qpos.dtype
        return MjxPlantState(
            qpos.astype(dtype),
            d.qvel.astype(dtype),
            d.qacc_warmstart.astype(dtype),
            d.time.astype(dtype),
            key,
            eps.astype(dtype),
        )

    def measure(state, params):
        del params  # kinematics do not depend on the per-world physics
        d = mjx.kinematics(model, data0.replace(qpos=state.qpos))
        p = E @ (d.site_xpos[arm.site_id] - origin)
        th = jnp.cumsum(sign * state.qpos[qadr] + offsets)
        return jnp.concatenate([p, th]) + state.noise

    return Plant(init, step, measure, default_params(arm) if params is None else params, nx, n)


def load_plant(
    mjcf_path: str | os.PathLike,
    joints: list[str],
    site: str,
    *,
    delta: float = 0.1,
    substeps: int | None = None,
    payload_body: str | None = None,
) -> Plant:
    """Load any MJCF with velocity servos on planar hinge `joints` as a `Plant`.

    See `load_arm` for the arguments and the errors it raises.
    """
    arm = load_arm(
        mjcf_path, joints, site, delta=delta, substeps=substeps, payload_body=payload_body
    )
    return make_plant(arm)


def paper_arm_plant(**kwargs) -> Plant:
    """The paper's scaled arm (l = sqrt5, sqrt5, sqrt10, delta = 0.1 s, 20 substeps)."""
    return make_plant(paper_arm(**kwargs))


def ur5_plant(**kwargs) -> Plant:
    """The UR5 with joints 1, 5, 6 locked (delta = 0.1 s, 50 substeps of 2 ms)."""
    return make_plant(ur5_arm(**kwargs))


from .mjx_linearize import Linearization as Linearization  # noqa: E402
from .mjx_linearize import linearize_plant as linearize_plant  # noqa: E402
from .mjx_reference import mujoco_c_rollout as mujoco_c_rollout  # noqa: E402
