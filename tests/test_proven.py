""" "Proven" means checked: the declared linear rows are probed (`bounds.probe_linear_rows`,
run by `setup`), a hand-declared spec is not called proven, and a sample is downgraded where
the proof's assumptions did not hold (fallback or late plan, saturation, tube left, eta_w
exceeded). The Coulomb-friction model `x+ = x + delta (u - c sign x)` (zero derivative almost
everywhere, so a Jacobian check sees nothing) declared linear must not be called proven."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmpc
from jaxmpc.arm import model as arm
from jaxmpc.bounds import probe_linear_rows
from jaxmpc.experiments.seeds import PROVEN, tube_basis
from jaxmpc.simulate import Faults

DELTA, FRICTION = 0.1, 0.5


def coulomb(x, u, p):
    return x + DELTA * (u - FRICTION * jnp.sign(x))


def double_integrator(x, u, p):
    return jnp.array([x[0] + DELTA * x[1], x[1] + DELTA * u[0]])


def _kwargs(nx):
    return dict(
        x_ref=jnp.zeros(nx), x_lower=-jnp.ones(nx), x_upper=jnp.ones(nx),
        u_lower=-jnp.ones(1), u_upper=jnp.ones(1), Q=jnp.eye(nx), R=0.1 * jnp.eye(1),
        horizon=4, delta=DELTA, eta_1=1e-3, mismatch=0.0, eta_H=0.0, curvature=jnp.zeros(3),
    )  # fmt: skip


UNIT_BOX = jaxmpc.Box(-jnp.ones(1), jnp.ones(1), -jnp.ones(1), jnp.ones(1))


def test_probe_refutes_coulomb_friction():
    """The affine map at the box centre `x = 0` (where `sign 0 = 0`) is `x + delta u`; every
    other point is off by the friction step `delta c` exactly."""
    probe = probe_linear_rows(coulomb, (), UNIT_BOX, (0,), jax.random.key(0))
    assert not probe.ok
    np.testing.assert_allclose(probe.max_error, DELTA * FRICTION, rtol=1e-12)
    assert probe.tolerance < 1e-10


def test_setup_refuses_coulomb_friction_declared_linear():
    with pytest.raises(ValueError, match=r"linear_rows=\(0,\).*model differs .* by 0\.05"):
        jaxmpc.setup(coulomb, linear_rows=(0,), **_kwargs(1))


@pytest.mark.slow
def test_probe_accepts_exact_rows_and_refutes_a_plant_that_differs():
    """The double integrator's rows, the arm's angle rows in RK4 and in the exact plant
    (`th+ = th + delta u` in both): no counterexample. A plant whose input gain is 1% off in
    row 1: refuted, with the size of that difference (`0.01 delta |u|` at a vertex)."""
    box2 = jaxmpc.Box(-jnp.ones(2), jnp.ones(2), -jnp.ones(1), jnp.ones(1))
    key = jax.random.key(0)
    assert probe_linear_rows(double_integrator, (), box2, (0, 1), key).ok
    mp = arm.ArmParams(jnp.asarray(arm.PAPER_LENGTHS))
    F = jaxmpc.rk4(arm.vector_field, arm.PAPER_DELTA)
    box5 = jaxmpc.Box(-2 * jnp.ones(5), 2 * jnp.ones(5), -jnp.ones(3), jnp.ones(3))
    probe = probe_linear_rows(F, mp, box5, (2, 3, 4), key, plant=arm.exact_step(arm.PAPER_DELTA))
    assert probe.ok and probe.max_error <= probe.tolerance, probe
    assert not probe_linear_rows(F, mp, box5, (0, 2, 3, 4), key).ok  # positions: nonlinear

    def plant(x, u, p):
        return jnp.array([x[0] + DELTA * x[1], x[1] + 1.01 * DELTA * u[0]])

    probe = probe_linear_rows(double_integrator, (), box2, (0, 1), key, plant=plant)
    assert not probe.ok
    np.testing.assert_allclose(probe.max_error, 0.01 * DELTA, rtol=1e-9)
    with pytest.raises(ValueError, match="plant_model"):
        jaxmpc.setup(double_integrator, linear_rows=(0, 1), plant_model=plant, **_kwargs(2))
    checked = jaxmpc.setup(double_integrator, linear_rows=(0, 1), **_kwargs(2)).spec
    assert checked.linear_rows == (0, 1) and checked.linear_rows_checked


@pytest.mark.slow
def test_hand_declared_friction_rows_are_not_proven():
    """The Coulomb model's row declared by hand (`spec._replace`, no probe): the structural
    run-time check passes (its Jacobian is the same everywhere), so the tube is the linear one,
    but no sample and no episode is called proven."""
    spec = jaxmpc.setup(coulomb, **_kwargs(1)).spec._replace(linear_rows=(0,))
    params = jaxmpc.setup(coulomb, **_kwargs(1)).params
    controller = jaxmpc.smooth_mpc(spec, 2)
    plant = jaxmpc.additive_plant(coulomb, 1, 1)
    w = jaxmpc.sample_disturbance(jax.random.key(0), "uniform_ball", 1e-3, 12, 1)
    traj = jax.jit(lambda p: jaxmpc.simulate(controller, plant, jnp.array([0.5]), w, p))(params)
    assert np.all(np.asarray(traj.info.tube_radius)[1:] > 0)
    assert not np.any(np.asarray(traj.info.tube_proven))
    assert tube_basis(traj.info) == "estimated"


@pytest.mark.slow
def test_samples_downgraded_where_assumptions_fail():
    """The double integrator with probed rows, one vmapped loop over four fault schedules
    (16 samples, m = 2): clean, every sample proven and the episode `PROVEN`; a late plan at
    sample 4, samples 4 and 5 (the late plan advanced) not proven; a disturbance 3 eta_1 at
    sample 7, samples 8 (the prediction error exceeds eta_w, the state leaves the tube) and 9
    (still outside the tube of the plan made before the disturbance) not proven; a push out of
    the state box, a failed solve whose fallback plan is not proven while it is applied."""
    problem = jaxmpc.setup(double_integrator, linear_rows=(0, 1), **_kwargs(2))
    controller = jaxmpc.smooth_mpc(problem.spec, 2)
    plant = jaxmpc.additive_plant(double_integrator, 2, 1)
    T = 16
    w = jaxmpc.sample_disturbance(jax.random.key(1), "sphere", 1e-3, T, 2)
    false = np.zeros((4, T), bool)
    overrun, scale = false.copy(), np.ones((4, T))
    overrun[1, 4] = True
    scale[2, 7] = 3.0
    ws = jnp.stack([w] * 4).at[3, 5].set(jnp.array([0.0, 1.5]))  # v > 1: out of the box
    faults = Faults(
        jnp.asarray(overrun), jnp.asarray(false), jnp.asarray(false), jnp.asarray(scale)
    )

    def run(f, w):
        return jaxmpc.simulate(
            controller, plant, jnp.array([0.5, 0.0]), w, problem.params, faults=f
        )

    info = jax.jit(jax.vmap(run))(faults, ws).info
    proven = np.asarray(info.tube_proven)
    not_proven = [np.nonzero(~row)[0].tolist() for row in proven]
    assert not_proven[:3] == [[], [4, 5], [8, 9]], not_proven
    assert np.nonzero(np.asarray(info.disturbance_exceeded[2]))[0].tolist() == [8]
    assert np.nonzero(np.asarray(info.tube_violated[2]))[0].tolist() == [8, 9]
    assert not np.any(np.asarray(info.tube_violated[:2]))
    # A failed solve's fallback plan is never proven while it is applied (2 samples later).
    failed = np.nonzero(np.asarray(info.solved[3]) & np.asarray(info.fallback[3]))[0]
    applied = [k for k in failed if k + 2 < T]
    assert applied and all(not proven[3, k + 2 : k + 4].any() for k in applied), not_proven[3]
    labels = [tube_basis(jax.tree.map(lambda a, i=i: a[i], info)) for i in range(3)]
    assert labels == [PROVEN] + ["estimated (proven 14 of 16 samples)"] * 2, labels
