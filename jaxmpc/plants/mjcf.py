"""An MJCF model as it is published, as a joint-space `Plant` (MJX underneath).

Published models (e.g. MuJoCo Menagerie arms) drive every joint by a position servo, mark the
tool point with a site (or not at all), carry keyframes sized for all their joints and have
more joints than a task needs. `load_joint_arm` reads them as
they are and `mjcf_plant.joint_plant` makes the `Plant`:

* Active joints: the hinge or slide joints named in `joints`; every other joint is LOCKED at
  its reference pose `qpos0` by removing it from the model (`mujoco.MjSpec`; its body becomes
  rigidly attached to its parent, exactly), together with the actuators that drive it.
* Controller state and input: `x = q: (n,)` the active joints' positions, `u: (n,)` their
  velocity commands, held for one sample `delta`; the nominal model is `x+ = x + delta u`
  (`joint_integrator`).
* Servos. A position servo (`<position>`, or `<general>` with `biasprm = (0, -kp, -kv)`) is
  driven through its target: the plant state carries a target `r: (n,)` and each of the
  `substeps` physics steps of a sample moves it by `delta u / substeps` (a ramp); the servo
  is sent `ctrl = r + (kv + b) u / kp` (feed-forward of the damping torque that opposes a
  joint moving at `u`: the servo's `kv` and the joint's own `b`; without it the joint lags
  the ramp by that torque over `kp`, with the older Menagerie UR5e's `b = 200` a lag ten
  times the model's other errors). `init` starts the target at `q0 + g(q0) / kp` (`g` the
  bias forces at rest: gravity), so the arm rests at `q0` instead of sagging. A velocity
  servo (`biasprm = (0, 0, -kv)`) gets `ctrl = u + b u / kv`, for the same reason
  (`mjcf_plant.servo_command`). Not fed forward, error sources `calibrate` measures: the
  joints' armature (inertia, which no static feed-forward cancels: a longer transient after
  each input change) and friction loss (a force of `sign(qdot)`, discontinuous where the
  joint stops, which MuJoCo applies through a soft constraint). The gear must be 1 on
  position servos.
* Disturbance: `w: (n,)` is added to `q` after each sample.
* End effector: a `site` (what published files offer as the tool point, e.g. the
  Menagerie's `attachment_site`) or a `body`, each with an `offset: (3,)` in its frame (the
  site's offset is turned into one in its body's frame); `mjcf_plant.tip(arm, q)` gives its
  world position `(3,)`.
* Keyframes (`<key qpos=... ctrl=...>`, sized for every joint and actuator of the file) are
  trimmed to the active joints and the actuators that remain, so the reduced model compiles;
  the locked joints stay at `qpos0`, not at a keyframe's values. `keyframe(arm, name)` gives a
  keyframe's active joint positions `(n,)`.
* Errors. The loader's own checks (file, joint, body and site names, joint types, options)
  run on the parsed file before MuJoCo compiles anything; a MuJoCo error while compiling the
  reduced model is re-raised naming the locked joints.
* Integrators. MuJoCo's default Euler integrator treats joint damping and servo velocity gains
  explicitly; with stiff servos the plant drifts or rings. `load_joint_arm` warns when the
  model uses Euler with damping or velocity gains, and `integrator="implicitfast"` overrides it.

The mismatch between the plant and the nominal model is largest on the first step from rest
(the servo must first accelerate): `calibrate` measures the one-step prediction error along an
input sequence that starts from rest and reports the first step apart from the rest; its
`bound` covers both (an estimate: label `"estimated"`).
"""

import dataclasses
import os
import warnings
from pathlib import Path
from typing import NamedTuple

import jax
import mujoco
import numpy as np

INTEGRATORS = {"euler": 0, "rk4": 1, "implicit": 2, "implicitfast": 3}


@dataclasses.dataclass(frozen=True, eq=False)
class JointArm:
    """The reduced model: `mj_model` (locked joints removed, timestep `delta / substeps`),
    `joints` (active, in order), `qadr`, `dofadr`, `actuators`: `(n,)` indices, `position`:
    `(n,)` bool (position servo, else velocity servo), `kp, kv: (n,)` the position servos'
    gains (0 for velocity servos), `velocity_gain: (n,)` the velocity servos' (0 for position
    servos), `damping, frictionloss, armature: (n,)` the active joints' (`dof_*`),
    `body`, `body_id`, `offset: (3,)` the end effector in the body's frame, `locked`: names
    removed, `delta`, `substeps`, `site`: the end effector's site (`None`: a body and offset)."""

    mj_model: mujoco.MjModel
    joints: tuple[str, ...]
    qadr: np.ndarray
    dofadr: np.ndarray
    actuators: np.ndarray
    position: np.ndarray
    kp: np.ndarray
    kv: np.ndarray
    velocity_gain: np.ndarray
    damping: np.ndarray
    frictionloss: np.ndarray
    armature: np.ndarray
    body: str
    body_id: int
    offset: np.ndarray
    locked: tuple[str, ...]
    delta: float
    substeps: int
    site: str | None = None

    @property
    def n(self) -> int:
        return len(self.joints)


class JointPlantState(NamedTuple):
    """`qpos: (nq,)`, `qvel: (nv,)`, `qacc_warmstart: (nv,)`, `target: (n,)` the position
    servos' targets, `time: ()`."""

    qpos: jax.Array
    qvel: jax.Array
    qacc_warmstart: jax.Array
    target: jax.Array
    time: jax.Array


def _check_names(spec: mujoco.MjSpec, joints, body, site, path) -> None:
    """The joints, the body or site named exist in the parsed file, the joints are hinges or
    slides: the loader's errors, before MuJoCo compiles anything."""
    names = [j.name for j in spec.joints]
    for name in joints:
        if name not in names:
            raise ValueError(f"unknown joint {name!r}; joints in {Path(path).name}: {names}")
    hinge_or_slide = (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
    for joint in spec.joints:
        if joint.name in joints and joint.type not in hinge_or_slide:
            raise ValueError(f"joint {joint.name!r} is not a hinge or slide joint")
    if (body is None) == (site is None):
        raise ValueError(
            f"expected the end effector as exactly one of body= or site=, got body={body!r}, "
            f"site={site!r}"
        )
    kind, name, listed = (
        ("body", body, [b.name for b in spec.bodies])
        if site is None
        else ("site", site, [s.name for s in spec.sites])
    )
    if name not in listed:
        plural = "bodies" if kind == "body" else "sites"
        raise ValueError(f"unknown {kind} {name!r}; {plural} in {Path(path).name}: {listed}")


def _ranges(starts, sizes, ids) -> np.ndarray:
    """The indices `starts[i] .. starts[i] + sizes[i] - 1` of each `i` in `ids`, in order."""
    parts = [np.arange(starts[i], starts[i] + sizes[i]) for i in ids]
    return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)


def _lock(spec: mujoco.MjSpec, joints, path) -> tuple[str, ...]:
    """Remove every joint not in `joints`, the actuators on them, and trim the keyframes to
    what remains (index maps from the file compiled as it is; `spec` itself stays
    uncompiled, so the trimmed keyframes are what MuJoCo compiles)."""
    published = mujoco.MjModel.from_xml_path(str(path))
    locked = tuple(j.name for j in spec.joints if j.name not in joints)
    kept = [i for i, j in enumerate(spec.joints) if j.name in joints]
    kept_acts = [i for i, a in enumerate(spec.actuators) if a.target not in locked]
    sizes = {"qpos": {0: 7, 1: 4, 2: 1, 3: 1}, "qvel": {0: 6, 1: 3, 2: 1, 3: 1}}
    qpos_size = [sizes["qpos"][int(t)] for t in published.jnt_type]
    dof_size = [sizes["qvel"][int(t)] for t in published.jnt_type]
    index = {
        "qpos": (_ranges(published.jnt_qposadr, qpos_size, kept), published.nq),
        "qvel": (_ranges(published.jnt_dofadr, dof_size, kept), published.nv),
        "ctrl": (np.asarray(kept_acts, np.int64), published.nu),
        "act": (
            _ranges(published.actuator_actadr, published.actuator_actnum, kept_acts),
            published.na,
        ),
    }
    for key in spec.keys:
        for field, (keep, full) in index.items():
            values = np.asarray(getattr(key, field), np.float64)
            if full and values.size == full:
                setattr(key, field, values[keep].tolist())
    for actuator in list(spec.actuators):
        if actuator.target in locked:
            spec.delete(actuator)
    for joint in list(spec.joints):
        if joint.name in locked:
            spec.delete(joint)
    return locked


def _compile_reduced(spec: mujoco.MjSpec, locked, path) -> mujoco.MjModel:
    try:
        return spec.compile()
    except ValueError as err:
        raise ValueError(
            f"{Path(path).name} with joints {list(locked)} locked (removed) does not compile: "
            f"{err} (an element that refers to a locked joint must go with it)"
        ) from err


def _end_effector(m: mujoco.MjModel, body, site, offset) -> tuple[str, int, np.ndarray]:
    """`(body name, body id, offset in the body's frame)`; a site's offset is in the site's
    frame."""
    if site is None:
        return body, mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body), offset
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)
    body_id = int(m.site_bodyid[sid])
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, m.site_quat[sid])
    offset = m.site_pos[sid] + rotation.reshape(3, 3) @ offset
    return mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, body_id), body_id, offset


def keyframe(arm: "JointArm", name: str) -> np.ndarray:
    """The active joints' positions `(n,)` of the keyframe `name` (trimmed from the file's)."""
    kid = mujoco.mj_name2id(arm.mj_model, mujoco.mjtObj.mjOBJ_KEY, name)
    if kid < 0:
        keys = [
            mujoco.mj_id2name(arm.mj_model, mujoco.mjtObj.mjOBJ_KEY, i)
            for i in range(arm.mj_model.nkey)
        ]
        raise ValueError(f"unknown keyframe {name!r}; keyframes: {keys}")
    return np.asarray(arm.mj_model.key_qpos[kid][arm.qadr], np.float64)


def _servo(m: mujoco.MjModel, jid: int, name: str) -> tuple[int, bool, float, float, float]:
    """`(actuator, is_position, kp, kv, velocity_gain)` of the one joint actuator on joint
    `jid` (`kp, kv` 0 for a velocity servo, `velocity_gain` 0 for a position servo)."""
    acts = [
        a
        for a in range(m.nu)
        if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and m.actuator_trnid[a, 0] == jid
    ]
    if len(acts) != 1:
        raise ValueError(
            f"joint {name!r} must be driven by exactly one actuator, found {len(acts)}"
        )
    a = acts[0]
    gain, bias = m.actuator_gainprm[a, 0], m.actuator_biasprm[a, :3]
    affine = (
        m.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_NONE
        and m.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
        and m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
        and gain > 0
        and bias[0] == 0
    )
    position = affine and np.isclose(bias[1], -gain)
    velocity = affine and bias[1] == 0 and np.isclose(bias[2], -gain)
    if not (position or velocity):
        raise ValueError(
            f"actuator on joint {name!r} is neither a position servo (biasprm = (0, -kp, -kv)) "
            f"nor a velocity servo (biasprm = (0, 0, -kv)): gainprm[0] = {gain}, biasprm[:3] = "
            f"{bias.tolist()}"
        )
    if position and not np.isclose(m.actuator_gear[a, 0], 1.0):
        raise ValueError(
            f"position servo on joint {name!r} needs gear 1, got {m.actuator_gear[a, 0]}"
        )
    if not position:
        return a, False, 0.0, 0.0, float(gain)
    return a, True, float(gain), float(-bias[2]), 0.0


def _check_integrator(m: mujoco.MjModel, integrator) -> None:
    if integrator is not None:
        m.opt.integrator = INTEGRATORS[integrator]
        return
    explicit = m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    velocity_gain = np.any(m.actuator_biasprm[:, 2] < 0) or np.any(m.dof_damping > 0)
    if explicit and velocity_gain:
        warnings.warn(
            "the model uses MuJoCo's Euler integrator with joint damping or servo velocity "
            "gains, which it integrates explicitly: the plant may drift (a spinning wrist) or "
            "ring; pass integrator='implicitfast'",
            stacklevel=3,
        )


def load_joint_arm(
    mjcf_path: str | os.PathLike,
    joints,
    body: str | None = None,
    offset=(0.0, 0.0, 0.0),
    *,
    site: str | None = None,
    delta: float = 0.05,
    substeps: int = 10,
    integrator: str | None = None,
) -> JointArm:
    """Read an MJCF file as published (module docstring): `joints` the active joints' names,
    the end effector a `body` or a `site` (exactly one) and an `offset: (3,)` in its frame.
    Raises `FileNotFoundError`, or a `ValueError` naming the unknown joint, body or site, the
    joint that is not a hinge or slide, or the actuator that is not a servo."""
    path = Path(mjcf_path)
    if not path.is_file():
        raise FileNotFoundError(f"no MJCF file at {str(path)!r}")
    joints = tuple(joints)
    if not joints or len(set(joints)) != len(joints):
        raise ValueError(f"joints: expected distinct joint names, got {list(joints)}")
    if not (isinstance(substeps, int) and substeps >= 1) or not delta > 0:
        raise ValueError(f"expected delta > 0 and an int substeps >= 1, got {delta}, {substeps}")
    if integrator is not None and integrator not in INTEGRATORS:
        raise ValueError(f"integrator: expected one of {tuple(INTEGRATORS)}, got {integrator!r}")
    offset = np.asarray(offset, np.float64)
    if offset.shape != (3,) or not np.all(np.isfinite(offset)):
        raise ValueError(f"offset: expected 3 finite numbers, got {offset!r}")
    spec = mujoco.MjSpec.from_file(str(path))
    _check_names(spec, joints, body, site, path)
    locked = _lock(spec, joints, path)
    m = _compile_reduced(spec, locked, path)
    body, body_id, offset = _end_effector(m, body, site, offset)
    jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in joints]
    servos = [_servo(m, j, n) for j, n in zip(jids, joints, strict=True)]
    _check_integrator(m, integrator)
    m.opt.timestep = delta / substeps
    return JointArm(
        mj_model=m,
        joints=joints,
        qadr=np.array([m.jnt_qposadr[j] for j in jids]),
        dofadr=np.array([m.jnt_dofadr[j] for j in jids]),
        actuators=np.array([s[0] for s in servos]),
        position=np.array([s[1] for s in servos]),
        kp=np.array([s[2] for s in servos]),
        kv=np.array([s[3] for s in servos]),
        velocity_gain=np.array([s[4] for s in servos]),
        damping=np.array([m.dof_damping[m.jnt_dofadr[j]] for j in jids]),
        frictionloss=np.array([m.dof_frictionloss[m.jnt_dofadr[j]] for j in jids]),
        armature=np.array([m.dof_armature[m.jnt_dofadr[j]] for j in jids]),
        body=body,
        body_id=int(body_id),
        offset=offset,
        locked=locked,
        delta=float(delta),
        substeps=int(substeps),
        site=site,
    )
