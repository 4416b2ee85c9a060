"""MJCF models as published (`plants.mjcf.load_joint_arm`), on our stand-in
`examples/assets/ur_like_arm.xml` (a UR5e-style chain written in this project: position
servos, a `home` keyframe sized for all six joints, the tool point the site
`attachment_site`): joints locked, the keyframe trimmed, the site as the tool point, and the
loader's errors before MuJoCo's. Loading only, MuJoCo C, no JAX compile: the closed-loop reach
of this file is `tests/test_examples.py::test_mjcf_arm`. The published Menagerie UR5e itself
is not in the repository, so loading it is not tested here."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from jaxmpc.plants import mjcf  # noqa: E402
from jaxmpc.plants.mjcf_plant import tip  # noqa: E402

pytestmark = pytest.mark.mjx
UR_LIKE = Path(__file__).resolve().parents[1] / "examples" / "assets" / "ur_like_arm.xml"
JOINTS = ("shoulder_lift_joint", "elbow_joint", "wrist_1_joint")
LOCKED = ("shoulder_pan_joint", "wrist_2_joint", "wrist_3_joint")
HOME = np.array([0.4, -1.2, 1.0, -0.5, 0.7, -0.3])  # the file's `home`, all six joints
SITE = "attachment_site"


def load(*args, **kwargs):
    """The stand-in with `JOINTS` active (implicitfast: its Euler warning is tested below)."""
    return mjcf.load_joint_arm(UR_LIKE, JOINTS, *args, integrator="implicitfast", **kwargs)


def test_file_is_what_the_checks_need():
    m = mujoco.MjModel.from_xml_path(str(UR_LIKE))
    assert (m.nq, m.nu, m.nkey, m.nsite) == (6, 6, 1, 1)
    np.testing.assert_array_equal(m.key_qpos[0], HOME)
    np.testing.assert_array_equal(m.key_ctrl[0], HOME)
    assert not np.any(m.qpos0), "the locked joints' reference pose is 0, not the keyframe's"


def test_loads_with_joints_1_5_6_locked_and_the_keyframe_trimmed():
    with pytest.raises(ValueError, match="keyframe 'home': invalid qpos size"):
        spec = mujoco.MjSpec.from_file(str(UR_LIKE))  # what the loader does, untrimmed
        for actuator in [a for a in spec.actuators if a.target not in JOINTS]:
            spec.delete(actuator)
        for joint in [j for j in spec.joints if j.name not in JOINTS]:
            spec.delete(joint)
        spec.compile()
    arm = load(site=SITE)
    assert arm.locked == LOCKED
    m = arm.mj_model
    assert (m.nq, m.nv, m.nu, m.nkey) == (3, 3, 3, 1)
    # Joints 2, 3, 4 of the six, not the first three: the locked ones' values are dropped.
    np.testing.assert_array_equal(mjcf.keyframe(arm, "home"), HOME[1:4])
    np.testing.assert_array_equal(m.key_qpos[0], [-1.2, 1.0, -0.5])
    np.testing.assert_array_equal(m.key_ctrl[0], HOME[1:4])  # ctrl trimmed with the actuators
    np.testing.assert_array_equal(m.key_qvel[0], np.zeros(3))
    # The file's servos: <general> position servos, kp 2000 / 2000 / 500, kv 400 / 400 / 100.
    assert arm.position.all()
    np.testing.assert_array_equal(arm.kp, [2000.0, 2000.0, 500.0])
    np.testing.assert_array_equal(arm.kv, [400.0, 400.0, 100.0])
    with pytest.raises(ValueError, match=r"unknown keyframe 'rest'; keyframes: \['home'\]"):
        mjcf.keyframe(arm, "rest")


def test_locked_joints_stay_at_qpos0_not_at_the_keyframe():
    """The reduced model at its trimmed `home` puts the tool where the full file does with the
    locked joints at 0 and the active ones at `home`."""
    arm = load(site=SITE)
    data = mujoco.MjData(arm.mj_model)
    mujoco.mj_resetDataKeyframe(arm.mj_model, data, 0)
    mujoco.mj_kinematics(arm.mj_model, data)
    full = mujoco.MjModel.from_xml_path(str(UR_LIKE))
    full_data = mujoco.MjData(full)
    full_data.qpos[:] = np.where(np.isin(np.arange(6), [1, 2, 3]), HOME, 0.0)
    mujoco.mj_kinematics(full, full_data)
    np.testing.assert_allclose(data.site_xpos[0], full_data.site_xpos[0], atol=1e-12)
    np.testing.assert_allclose(tip(arm, HOME[1:4]), full_data.site_xpos[0], atol=1e-12)


def test_site_is_the_tool_point():
    arm = load(site=SITE)
    body = load("wrist_3_link", (0.0, 0.1, 0.0))
    assert (arm.site, arm.body, body.site) == (SITE, "wrist_3_link", None)
    np.testing.assert_allclose(arm.offset, [0.0, 0.1, 0.0], atol=1e-15)
    shifted = load(offset=(0.0, 0.0, 0.05), site=SITE)
    data = mujoco.MjData(arm.mj_model)
    for q in np.random.default_rng(0).uniform(-3.0, 3.0, (5, 3)):
        data.qpos[:] = q
        mujoco.mj_kinematics(arm.mj_model, data)
        site = data.site_xpos[0]
        np.testing.assert_allclose(tip(arm, q), site, atol=1e-12)  # MuJoCo's own site position
        np.testing.assert_allclose(tip(body, q), site, atol=1e-12)
        # An offset with a site is in the site's frame: 5 cm along its z axis (out of the
        # flange: wrist_3_link's y axis), not along the body's z axis.
        z = data.site_xmat[0].reshape(3, 3)[:, 2]
        np.testing.assert_allclose(z, data.xmat[arm.body_id].reshape(3, 3)[:, 1], atol=1e-12)
        np.testing.assert_allclose(tip(shifted, q), site + 0.05 * z, atol=1e-12)


def test_loader_errors_come_before_mujocos():
    """The file's keyframe is sized for all six joints: an unknown name must be the loader's
    error, not MuJoCo's keyframe error from compiling a model with joints removed."""
    names = r"\['world', 'base', 'shoulder_link', .*'wrist_3_link'\]"
    with pytest.raises(
        ValueError, match=rf"^unknown body '{SITE}'; bodies in ur_like_arm.xml: {names}"
    ):
        load(SITE)
    with pytest.raises(
        ValueError, match=rf"^unknown site 'tool0'; sites in ur_like_arm.xml: \['{SITE}'\]"
    ):
        load(site="tool0")
    with pytest.raises(ValueError, match="^unknown joint 'elbow'; joints in ur_like_arm.xml"):
        mjcf.load_joint_arm(UR_LIKE, ("shoulder_lift_joint", "elbow"), site=SITE)
    with pytest.raises(ValueError, match="exactly one of body= or site="):
        load("wrist_3_link", site=SITE)
    with pytest.raises(ValueError, match="exactly one of body= or site="):
        load()
    with pytest.raises(ValueError, match="^integrator: expected one of"):
        mjcf.load_joint_arm(UR_LIKE, JOINTS, site=SITE, integrator="rk5")


def test_a_locked_joint_still_referenced_is_named(tmp_path):
    xml = UR_LIKE.read_text().replace(
        "</actuator>", '</actuator>\n  <sensor><jointpos joint="wrist_3_joint"/></sensor>'
    )
    path = tmp_path / "ur_like_arm_sensor.xml"
    path.write_text(xml)
    message = (
        r"^ur_like_arm_sensor.xml with joints \['shoulder_pan_joint', 'wrist_2_joint', "
        r"'wrist_3_joint'\] locked \(removed\) does not compile: .*wrist_3_joint"
    )
    with pytest.raises(ValueError, match=message):
        mjcf.load_joint_arm(path, JOINTS, site=SITE, integrator="implicitfast")


def test_euler_file_warns_and_integrator_overrides():
    with pytest.warns(UserWarning, match="Euler integrator"):
        arm = mjcf.load_joint_arm(UR_LIKE, JOINTS, site=SITE)
    assert arm.mj_model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    with pytest.warns(UserWarning, match="Euler integrator"):
        mjcf.load_joint_arm(UR_LIKE, JOINTS, "wrist_3_link", (0.0, 0.1, 0.0))
    fast = load(site=SITE)
    assert fast.mj_model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def _ramp_error(arm, command, u, samples: int) -> np.ndarray:
    """`q - (q0 + samples delta u)` after `samples` samples of the constant command `u: (n,)`
    from rest at `q0 = 0`, driven in MuJoCo C (no gravity): the servo targets ramp by
    `delta u / substeps` per physics step, as `joint_plant` moves them."""
    m = arm.mj_model
    m.opt.gravity[:] = 0.0
    d = mujoco.MjData(m)
    target = np.zeros(arm.n)
    h = arm.delta / arm.substeps
    for _ in range(samples * arm.substeps):
        target = target + h * u
        d.ctrl[arm.actuators] = command(target, u)
        mujoco.mj_step(m, d)
    return d.qpos[arm.qadr] - samples * arm.delta * u


def test_joint_damping_is_fed_forward(tmp_path):
    """The older Menagerie UR5e's servo joints carry damping 200 (the stand-in: 0.5): on a
    constant ramp a position servo then lags by `b u / kp`, the torque that holds the joint at
    speed over the stiffness. The feed-forward of `mjcf_plant.servo_command` removes it. Closed
    forms (MuJoCo C the physics), after the transient: the error is `h u - b u / kp` without
    the feed-forward and `h u` with it (`h` one physics step: the ramped target leads the
    joint by one step's motion, damping or not)."""
    from jaxmpc.plants.mjcf_plant import servo_command

    text = UR_LIKE.read_text().replace(
        'armature="0.1" damping="0.5"', 'armature="0.1" damping="200"'
    )
    damped = tmp_path / "damped.xml"
    damped.write_text(text)
    arm = mjcf.load_joint_arm(damped, JOINTS, site=SITE, integrator="implicitfast")
    np.testing.assert_array_equal(arm.damping, [200.0] * 3)
    u = np.array([0.2, -0.2, 0.05])  # within the servos' force ranges (150, 150, 28 N m)
    lag, lead = 200.0 * u / arm.kp, arm.delta / arm.substeps * u
    servo_only = dataclasses.replace(arm, damping=np.zeros(3))
    unfolded = _ramp_error(servo_only, servo_command(servo_only, np), u, 80)
    np.testing.assert_allclose(unfolded, lead - lag, rtol=0.01)
    folded = _ramp_error(arm, servo_command(arm, np), u, 80)
    np.testing.assert_allclose(folded, lead, rtol=0.05)
