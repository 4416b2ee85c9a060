"""Planar-arm description of an MJCF model: which joints, which site, and the coordinate map.

Notation (n = number of planar joints, nx = n + 2, nu = n):

    q_i      MuJoCo hinge angle of planar joint i (relative angle), i = 1..n
    th_i     absolute angle of link i in the plane, measured from the plane's first axis e1
    th_i   = th_{i-1} + s_i q_i + o_i          (th_0 = 0, s_i = +-1 axis sign, o_i offset)
    p      = E (site_xpos - origin) = sum_i l_i (cos th_i, sin th_i)
    x      = (px, py, th_1, ..., th_n),   u = (w_1, ..., w_n) = d/dt th
    qdot   = T u,   T[i, i] = s_i, T[i, i-1] = -s_i   (joint velocity from absolute velocity)

The plane is spanned by E = (e1, e2) with e1 the world x axis projected off the common hinge
axis a (world y where a is parallel to x) and e2 = a x e1, so positive th turns e1 towards e2.
The origin is the first joint's anchor. Offsets o_i and lengths l_i are read off the model at
qpos0 and then checked against the site position at random q (`load_arm` raises if the joints
do not form a planar serial chain ending at the site).
"""

import dataclasses
import os
from pathlib import Path

import mujoco
import numpy as np

from ..arm.model import planar_tip

ASSETS = Path(__file__).parent / "assets"
PAPER_ARM_XML = ASSETS / "paper_arm.xml"
UR5_XML = ASSETS / "ur5_planar.xml"
PAPER_ARM_JOINTS = ("joint1", "joint2", "joint3")
UR5_JOINTS = ("shoulder_lift_joint", "elbow_joint", "wrist_1_joint")


@dataclasses.dataclass(frozen=True, eq=False)
class MjxArm:
    """Static description of a planar arm inside an MJCF model (numpy, never traced).

    Attributes:
      mj_model: the compiled MjModel (timestep set to delta / substeps).
      joints, site, payload_body: names as in the MJCF.
      qadr, dofadr, actuators: (n,) indices of the planar joints' qpos, dofs and servos.
      gear: (n,) servo gear, so ctrl = gear * qdot_desired.
      sign: (n,) +-1, hinge axis along or against the common axis.
      offsets: (n,) o_i;  lengths: (n,) l_i.
      origin: (3,) world origin of the plane;  E: (2, 3) plane basis (rows e1, e2).
      T: (n, n) absolute-to-joint velocity map;  payload_id: body id of the payload.
      delta: control sample (s);  substeps: physics steps per sample.
    """

    mj_model: mujoco.MjModel
    joints: tuple[str, ...]
    site: str
    payload_body: str
    qadr: np.ndarray
    dofadr: np.ndarray
    actuators: np.ndarray
    gear: np.ndarray
    sign: np.ndarray
    offsets: np.ndarray
    lengths: np.ndarray
    origin: np.ndarray
    E: np.ndarray
    T: np.ndarray
    site_id: int
    payload_id: int
    delta: float
    substeps: int

    @property
    def n(self) -> int:
        return len(self.joints)

    def q_from_th(self, th):
        """Relative joint angles (n,) from absolute angles th (n,); numpy or jax."""
        return self.T @ th - self.sign * self.offsets


def _names(m: mujoco.MjModel, obj: mujoco.mjtObj, count: int) -> list[str]:
    return [mujoco.mj_id2name(m, obj, i) or f"<unnamed {i}>" for i in range(count)]


def _check_velocity_servo(m: mujoco.MjModel, jid: int, jname: str) -> tuple[int, float]:
    acts = [
        a
        for a in range(m.nu)
        if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and m.actuator_trnid[a, 0] == jid
    ]
    all_acts = _names(m, mujoco.mjtObj.mjOBJ_ACTUATOR, m.nu)
    if len(acts) != 1:
        raise ValueError(
            f"joint {jname!r} must be driven by exactly one joint actuator, found "
            f"{len(acts)}; actuators in the model: {all_acts}"
        )
    a = acts[0]
    aname = all_acts[a]
    kv, bias = m.actuator_gainprm[a, 0], m.actuator_biasprm[a, :3]
    ok = (
        m.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_NONE
        and m.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
        and m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
        and kv > 0
        and bias[0] == 0
        and bias[1] == 0
        and np.isclose(bias[2], -kv)
    )
    if not ok:
        kind = "a position servo" if bias[1] < 0 else "not a velocity servo"
        raise ValueError(
            f"actuator {aname!r} on joint {jname!r} is {kind} (gainprm[0]={kv}, "
            f"biasprm[:3]={bias.tolist()}); load_plant needs <velocity kv=...> servos "
            "(force = kv (ctrl - qdot)) on the planar joints"
        )
    return a, float(m.actuator_gear[a, 0])


def _is_descendant(m: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0 and body != ancestor:
        body = m.body_parentid[body]
    return body == ancestor


def load_arm(
    mjcf_path: str | os.PathLike,
    joints: list[str] | tuple[str, ...],
    site: str,
    *,
    delta: float = 0.1,
    substeps: int | None = None,
    payload_body: str | None = None,
) -> MjxArm:
    """Read an MJCF model and describe its planar arm; see the module docstring for the map.

    Args:
      mjcf_path: MJCF file.
      joints: names of the n planar hinge joints, base to tip.
      site: end-effector site name.
      delta: control sample (s).
      substeps: physics steps per sample; default delta / opt.timestep (must be an integer),
        otherwise opt.timestep is set to delta / substeps.
      payload_body: body whose mass is the `payload_mass` parameter (default: the site's body).

    Raises:
      FileNotFoundError: no file at mjcf_path.
      ValueError: unknown joint/site/body (the message lists the names), joints that are not
        parallel hinges of one serial chain, actuators that are not velocity servos, or a
        delta that is not a whole number of timesteps.
    """
    path = Path(mjcf_path)
    if not path.is_file():
        raise FileNotFoundError(f"no MJCF file at {str(path)!r}")
    m = mujoco.MjModel.from_xml_path(str(path))
    jids, site_id, payload_id, payload_body = _resolve_names(m, path, joints, site, payload_body)
    joints = tuple(joints)
    servos = [_check_velocity_servo(m, j, n) for j, n in zip(jids, joints, strict=True)]
    acts, gear = [s[0] for s in servos], [s[1] for s in servos]
    substeps = _set_substeps(m, delta, substeps)
    geo = _planar_geometry(m, jids, joints, site, site_id)
    n = len(joints)
    arm = MjxArm(
        mj_model=m,
        joints=joints,
        site=site,
        payload_body=payload_body,
        qadr=np.array([m.jnt_qposadr[j] for j in jids]),
        dofadr=np.array([m.jnt_dofadr[j] for j in jids]),
        actuators=np.array(acts),
        gear=np.array(gear),
        sign=geo["sign"],
        offsets=geo["offsets"],
        lengths=geo["lengths"],
        origin=geo["origin"],
        E=geo["E"],
        T=geo["T"],
        site_id=site_id,
        payload_id=payload_id,
        delta=float(delta),
        substeps=int(substeps),
    )
    _check_planar(arm, np.random.default_rng(0).uniform(-np.pi, np.pi, (4, n)))
    return arm


def _resolve_names(m, path, joints, site, payload_body):
    """Joint, site and payload-body ids of `m`; raises naming what exists."""
    joints = tuple(joints)
    if not joints:
        raise ValueError("joints must name at least one hinge joint")
    if len(set(joints)) != len(joints):
        raise ValueError(f"joints must be distinct, got {list(joints)}")
    jnames = _names(m, mujoco.mjtObj.mjOBJ_JOINT, m.njnt)
    jids = []
    for name in joints:
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid < 0:
            raise ValueError(f"unknown joint {name!r}; joints in {path.name}: {jnames}")
        if m.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ValueError(f"joint {name!r} is not a hinge joint")
        jids.append(jid)
    site_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)
    if site_id < 0:
        sites = _names(m, mujoco.mjtObj.mjOBJ_SITE, m.nsite)
        raise ValueError(f"unknown site {site!r}; sites in {path.name}: {sites}")
    if payload_body is None:
        payload_id = int(m.site_bodyid[site_id])
        payload_body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, payload_id)
    else:
        payload_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, payload_body)
        if payload_id < 0:
            bodies = _names(m, mujoco.mjtObj.mjOBJ_BODY, m.nbody)
            raise ValueError(f"unknown body {payload_body!r}; bodies in {path.name}: {bodies}")

    return jids, site_id, payload_id, payload_body


def _set_substeps(m, delta, substeps) -> int:
    """Physics steps per sample; sets `m.opt.timestep = delta / substeps`."""
    if substeps is None:
        ratio = delta / m.opt.timestep
        substeps = round(ratio)
        if substeps < 1 or abs(ratio - substeps) > 1e-9 * max(1.0, ratio):
            raise ValueError(
                f"delta={delta} is not a whole number of timesteps ({m.opt.timestep}); "
                "pass substeps= to set the timestep to delta / substeps"
            )
    elif substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    m.opt.timestep = delta / substeps

    return substeps


def _planar_geometry(m, jids, joints, site, site_id) -> dict:
    """The chain's plane, link lengths, joint signs and offsets at `qpos0`."""
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    axes = d.xaxis[jids]
    a = axes[0] / np.linalg.norm(axes[0])
    dots = axes @ a
    if not np.allclose(np.abs(dots), 1.0, atol=1e-9):
        raise ValueError(f"the hinge axes of {list(joints)} are not parallel: {axes.tolist()}")
    bodies = [int(m.jnt_bodyid[j]) for j in jids]
    chain = [*bodies, int(m.site_bodyid[site_id])]
    for parent, child in zip(chain[:-1], chain[1:], strict=True):
        if not _is_descendant(m, child, parent):
            raise ValueError(
                f"{list(joints)} and site {site!r} are not one serial chain, base to tip"
            )
    e1 = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = e1 - (e1 @ a) * a
    e1 /= np.linalg.norm(e1)
    E = np.stack([e1, np.cross(a, e1)])
    points = np.concatenate([d.xanchor[jids], d.site_xpos[site_id][None]])
    links = (points[1:] - points[:-1]) @ E.T
    lengths = np.linalg.norm(links, axis=1)
    if np.any(lengths < 1e-9):
        raise ValueError(f"a link of {list(joints)} has zero length in the plane")
    th0 = np.arctan2(links[:, 1], links[:, 0])
    sign = np.sign(dots)
    q0 = m.qpos0[[m.jnt_qposadr[j] for j in jids]]
    # th_i = th_{i-1} + s_i q_i + o_i at qpos0; wrap offsets to (-pi, pi].
    offsets = th0 - np.concatenate([[0.0], th0[:-1]]) - sign * q0
    offsets = np.pi - np.mod(np.pi - offsets, 2 * np.pi)
    T = np.diag(sign) - np.diag(sign[1:], -1)
    return dict(sign=sign, offsets=offsets, lengths=lengths, origin=points[0].copy(), E=E, T=T)


def forward_kinematics(lengths, th):
    """Planar tip position (2,) of links `lengths` (n,) at absolute angles th (n,)."""
    return planar_tip(np.asarray(th, dtype=float), np.asarray(lengths, dtype=float))


def _check_planar(arm: MjxArm, ths: np.ndarray) -> None:
    m = arm.mj_model
    d = mujoco.MjData(m)
    for th in ths:
        d.qpos[:] = m.qpos0
        d.qpos[arm.qadr] = arm.q_from_th(th)
        mujoco.mj_kinematics(m, d)
        p = arm.E @ (d.site_xpos[arm.site_id] - arm.origin)
        if not np.allclose(p, forward_kinematics(arm.lengths, th), atol=1e-9):
            raise ValueError(
                f"joints {list(arm.joints)} with site {arm.site!r} are not a planar chain: "
                "the site does not follow sum_i l_i (cos th_i, sin th_i)"
            )


def paper_arm(**kwargs) -> MjxArm:
    """The paper's scaled arm (l = sqrt5, sqrt5, sqrt10); kwargs go to `load_arm`."""
    return load_arm(PAPER_ARM_XML, PAPER_ARM_JOINTS, "ee", **kwargs)


def ur5_arm(**kwargs) -> MjxArm:
    """The UR5 with joints 1, 5, 6 locked (l = 0.425, 0.39225, 0.09465); see `load_arm`."""
    return load_arm(UR5_XML, UR5_JOINTS, "ee", **kwargs)
