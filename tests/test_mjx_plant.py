"""MJX plant: against MuJoCo C, forward kinematics, finite differences, vmap and the loader."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc.plants import mjx as P

# One worker runs this module: its module-scoped fixtures are built once.
pytestmark = [pytest.mark.mjx, pytest.mark.xdist_group("test_mjx_plant")]


DELTA = 0.1
# Inside the paper's bounds pi/2 <= th1 <= pi, 0 <= th2 <= pi, 0 <= th3 <= pi/2, away from limits.
X0 = np.array([0.0, 0.0, 2.2, 1.2, 0.6])
# MJX and MuJoCo C run the same float64 algorithms; measured differences are ~1e-15 over
# 20 samples, so 1e-8 leaves room for rounding amplified by the constraint solver.
C_TOL = 1e-8


@functools.cache
def arm(name):
    return {"paper": P.paper_arm, "ur5": P.ur5_arm}[name]()


@functools.cache
def plant(name):
    return P.make_plant(arm(name))


TRACES = {"paper": 0, "ur5": 0}


@functools.cache
def jit_rollout(name):
    """Jitted (x0, us, ws, params) -> (xs, qpos, qvel), each with N rows after x0."""
    pl = plant(name)

    def rollout(x0, us, ws, params):
        TRACES[name] += 1

        def body(s, uw):
            s = pl.step(s, uw[0], uw[1], params)
            return s, (pl.measure(s, params), s.qpos, s.qvel)

        return jax.lax.scan(body, pl.init(x0, params), (us, ws))[1]

    return jax.jit(rollout)


def inputs(n, seed=0):
    return np.random.default_rng(seed).uniform(-np.pi / 16, np.pi / 16, (n, 3))


@pytest.mark.parametrize("name", ["paper", "ur5"])
def test_mjx_matches_mujoco_c(name):
    us, ws = inputs(20), np.zeros((20, 5))
    params = plant(name).params
    xs, qpos, qvel = jit_rollout(name)(X0, us, ws, params)
    cx, cq, cv = P.mujoco_c_rollout(arm(name), params, X0, us, ws)
    np.testing.assert_allclose(xs, cx[1:], rtol=0, atol=C_TOL)
    np.testing.assert_allclose(qpos, cq[1:], rtol=0, atol=C_TOL)
    np.testing.assert_allclose(qvel, cv[1:], rtol=0, atol=C_TOL)
    # The servo follows the command: angles move by about delta * u per sample; the lag
    # (servo time constant x change of u, payload sag) measured <= 20% of delta * pi / 16.
    moves = np.diff(np.concatenate([X0[None, 2:], xs[:, 2:]]), axis=0)
    np.testing.assert_allclose(moves, DELTA * us, atol=0.25 * DELTA * np.pi / 16)


@pytest.mark.parametrize("name", ["paper", "ur5"])
def test_measure_init_is_forward_kinematics(name):
    pl, a = plant(name), arm(name)
    observe = jax.jit(lambda x0: pl.measure(pl.init(x0, pl.params), pl.params))
    rng = np.random.default_rng(1)
    for th in rng.uniform([np.pi / 2, 0, 0], [np.pi, np.pi, np.pi / 2], (3, 3)):
        x0 = np.concatenate([[9.0, 9.0], th])  # px, py are ignored by init
        x = observe(jnp.asarray(x0))
        np.testing.assert_allclose(x[2:], th, atol=1e-12)
        np.testing.assert_allclose(x[:2], P.forward_kinematics(a.lengths, th), atol=1e-12)


def test_paper_arm_geometry():
    a = arm("paper")
    np.testing.assert_allclose(a.lengths, [np.sqrt(5), np.sqrt(5), np.sqrt(10)], atol=1e-12)
    np.testing.assert_allclose(a.offsets, 0.0, atol=1e-12)  # th1 = q1, th2 = th1 + q2, ...
    np.testing.assert_allclose(a.mj_model.jnt_range[0], [np.pi / 2, np.pi])


def _ur5_dh_tool(q):
    """Tool flange position from Universal Robots' published UR5 DH table."""
    d = [0.089159, 0, 0, 0.10915, 0.09465, 0.0823]
    a_ = [0, -0.425, -0.39225, 0, 0, 0]
    alpha = [np.pi / 2, 0, 0, np.pi / 2, -np.pi / 2, 0]
    T = np.eye(4)
    for t, di, ai, al in zip(q, d, a_, alpha, strict=True):
        ct, st, ca, sa = np.cos(t), np.sin(t), np.cos(al), np.sin(al)
        T = T @ np.array(
            [[ct, -st * ca, st * sa, ai * ct], [st, ct * ca, -ct * sa, ai * st],
             [0, sa, ca, di], [0, 0, 0, 1]]
        )  # fmt: skip
    return T[:3, 3]


def test_ur5_matches_dh_table():
    import mujoco

    a = arm("ur5")
    m = a.mj_model
    d = mujoco.MjData(m)
    for q in np.random.default_rng(2).uniform(-np.pi, np.pi, (5, 3)):
        d.qpos[a.qadr] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(d.site_xpos[a.site_id], _ur5_dh_tool([0, *q, 0, 0]), atol=1e-12)
    np.testing.assert_allclose(a.lengths, [0.425, 0.39225, 0.09465], atol=1e-12)
    np.testing.assert_allclose(a.offsets, [np.pi, 0, np.pi / 2], atol=1e-12)


@pytest.mark.slow
def test_linearization_matches_central_differences():
    pl, a = plant("paper"), arm("paper")
    x, u = np.array([2.1, 5.7, 2.2, 1.2, 0.6]), np.array([0.1, -0.15, 0.05])
    lin = jax.jit(lambda x, u: P.linearize_plant(pl, x, u, pl.params))(x, u)

    def F(x, u):  # the same sampled map, run by MuJoCo C (agrees with MJX to ~1e-15)
        return P.mujoco_c_rollout(a, pl.params, x, u[None])[0][1]

    eps = 1e-6
    Afd = np.stack([(F(x + eps * e, u) - F(x - eps * e, u)) / (2 * eps) for e in np.eye(5)], 1)
    Bfd = np.stack([(F(x, u + eps * e) - F(x, u - eps * e)) / (2 * eps) for e in np.eye(3)], 1)
    # Central differences: O(eps^2) truncation + O(1e-16 / eps) rounding; measured ~3e-9.
    np.testing.assert_allclose(lin.A, Afd, rtol=0, atol=1e-7)
    np.testing.assert_allclose(lin.B, Bfd, rtol=0, atol=1e-7)
    np.testing.assert_allclose(lin.A @ x + lin.B @ u + lin.c, F(x, u), rtol=0, atol=1e-12)
    np.testing.assert_allclose(lin.A[:, :2], 0.0)  # init ignores px, py
    np.testing.assert_allclose(lin.B[2:], DELTA * np.eye(3), atol=1e-2)  # near-kinematic servo


def test_vmap_over_random_worlds_equals_loop_and_c():
    pl, a = plant("paper"), arm("paper")
    base = pl.params._replace(sensor_noise=jnp.asarray(1e-3))
    batch = P.randomize_params(jax.random.PRNGKey(3), base, 3, spread=0.5)
    us = inputs(20, seed=4)
    ws = np.random.default_rng(5).normal(0, 1e-3, (20, 5))
    f = jit_rollout("paper")
    xs_b, q_b, v_b = jax.jit(jax.vmap(f, in_axes=(None, None, None, 0)))(X0, us, ws, batch)
    worlds = [jax.tree.map(lambda leaf, i=i: leaf[i], batch) for i in range(3)]
    for i, world in enumerate(worlds):
        xs, q, v = f(X0, us, ws, world)
        np.testing.assert_allclose(xs_b[i], xs, atol=1e-12)
        np.testing.assert_allclose(v_b[i], v, atol=1e-12)
        cx, cq, cv = P.mujoco_c_rollout(a, world, X0, us, ws)  # params, noise and w agree
        np.testing.assert_allclose(xs, cx[1:], atol=C_TOL)
        np.testing.assert_allclose(q, cq[1:], atol=C_TOL)
    # The worlds differ (params reach the physics); noise is at the requested scale.
    assert np.abs(v_b[0] - v_b[1]).max() > 1e-6
    clean = np.stack(
        [P.mujoco_c_rollout(a, w._replace(sensor_noise=0.0), X0, us, ws)[0] for w in worlds]
    )
    noise = xs_b - clean[:, 1:]
    assert 5e-4 < np.std(noise) < 2e-3


@pytest.mark.parametrize("typed_key", [False, True])
def test_one_random_world_has_the_types_of_the_params(typed_key):
    """Whatever form of key draws them, the worlds' keys take the form of `params.key`: a
    function compiled for the plant's own params then runs on one world without a recompile."""
    base = plant("paper").params
    base = base._replace(key=jax.random.key(0)) if typed_key else base
    for key in (jax.random.key(1), jax.random.PRNGKey(1)):
        one = jax.tree.map(lambda a: a[1], P.randomize_params(key, base, 2))
        assert [jax.typeof(a) for a in jax.tree.leaves(one)] == [
            jax.typeof(a) for a in jax.tree.leaves(base)
        ]


def test_high_gain_servo_moves_delta_u_and_rollout_does_not_recompile():
    pl = plant("paper")
    f = jit_rollout("paper")
    us, ws = inputs(20, seed=6), np.zeros((20, 5))
    f(X0, us, ws, pl.params)
    traces = TRACES["paper"]
    s0 = pl.init(jnp.asarray(X0), pl.params)
    s1 = jax.eval_shape(lambda s: pl.step(s, us[0], ws[0], pl.params), s0)
    assert jax.tree.structure(s1) == jax.tree.structure(s0)
    assert [(v.shape, v.dtype, v.weak_type) for v in jax.tree.leaves(s1)] == [
        (v.shape, v.dtype, v.weak_type) for v in jax.tree.leaves(s0)
    ]
    for gain in [100.0, 1000.0]:
        params = pl.params._replace(kv=pl.params.kv * gain)
        xs = f(X0, us, ws, params)[0]
        # Servo lag tau |u| with tau = I / kv <= 177 / (2e4 gain) s: measured 2e-5 at 100x.
        tol = 2e-2 / gain
        np.testing.assert_allclose(xs[0, 2:], X0[2:] + DELTA * us[0], rtol=0, atol=tol)
        moves = np.diff(np.concatenate([X0[None, 2:], xs[:, 2:]]), axis=0)
        np.testing.assert_allclose(moves, DELTA * us, rtol=0, atol=10 * tol)
    assert TRACES["paper"] == traces  # new params, same compiled rollout


def _write(tmp_path, body):
    path = tmp_path / "arm.xml"
    path.write_text(
        f"""<mujoco><worldbody><body name="b1"><joint name="j1" axis="0 -1 0"/>
        <geom size="0.1" mass="1"/><body name="b2" pos="1 0 0">{body}
        <geom size="0.1" mass="1"/><site name="tip" pos="1 0 0"/></body></body></worldbody>
        <actuator>{{act}}</actuator></mujoco>"""
    )
    return path


def test_loader_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no MJCF file"):
        P.load_plant(tmp_path / "missing.xml", ["j1"], "tip")
    with pytest.raises(ValueError, match=r"unknown joint 'nope'.*joint1"):
        P.load_plant(P.PAPER_ARM_XML, ["joint1", "nope"], "ee")
    with pytest.raises(ValueError, match=r"unknown site 'hand'.*\['ee'\]"):
        P.load_plant(P.PAPER_ARM_XML, ["joint1", "joint2", "joint3"], "hand")
    with pytest.raises(ValueError, match="whole number of timesteps"):
        P.load_arm(P.PAPER_ARM_XML, ["joint1", "joint2", "joint3"], "ee", delta=0.1234)

    path = _write(tmp_path, '<joint name="j2" axis="0 -1 0"/>')
    text = path.read_text()
    path.write_text(text.format(act='<position joint="j1" kp="10"/><velocity joint="j2" kv="5"/>'))
    with pytest.raises(ValueError, match="'j1' is a position servo"):
        P.load_plant(path, ["j1", "j2"], "tip")
    path.write_text(text.format(act='<motor joint="j1"/><velocity joint="j2" kv="5"/>'))
    with pytest.raises(ValueError, match="not a velocity servo"):
        P.load_plant(path, ["j1", "j2"], "tip")
    path.write_text(text.format(act='<velocity joint="j2" kv="5"/>'))
    with pytest.raises(ValueError, match="exactly one joint actuator"):
        P.load_plant(path, ["j1", "j2"], "tip")

    path = _write(tmp_path, '<joint name="j2" axis="0 0 1"/>')
    path.write_text(
        path.read_text().format(act='<velocity joint="j1" kv="5"/><velocity joint="j2" kv="5"/>')
    )
    with pytest.raises(ValueError, match="not parallel"):
        P.load_plant(path, ["j1", "j2"], "tip")


def test_generic_loader_on_a_two_link_arm(tmp_path):
    path = _write(tmp_path, '<joint name="j2" axis="0 1 0"/>')  # second axis flipped
    path.write_text(
        path.read_text().format(act='<velocity joint="j1" kv="5"/><velocity joint="j2" kv="5"/>')
    )
    a = P.load_arm(path, ["j1", "j2"], "tip")
    np.testing.assert_allclose(a.sign, [1, -1])
    np.testing.assert_allclose(a.lengths, [1, 1])
    assert a.substeps == 50  # default timestep 2 ms
