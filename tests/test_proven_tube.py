"""The proven tube of exactly linear rows (`MPCSpec.linear_rows`): the arm's structural facts,
the tightening against an independent computation, a closed loop at a disturbance where the
estimated tube does not settle, and the fallback to "estimated" when the structure fails."""

import _arm
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import mpc
from jaxmpc.arm import model as arm
from jaxmpc.control.smooth import ancillary_gain
from jaxmpc.control.tightening import rollout_with_feedback, tightening
from jaxmpc.experiments.montecarlo import disturbance_batch

# Shares the compiled closed loops of `_arm`: one worker runs the group.
pytestmark = pytest.mark.xdist_group(_arm.GROUP)

STEPS, M = _arm.STEPS, 3
ANGLES, POSITIONS = (2, 3, 4), (0, 1)
# The estimated tube of this setup does not settle here (eta_w_max is below it).
UNSETTLED_ETA = 0.01


@pytest.fixture(scope="module")
def reaching():
    return _arm.reaching()


@pytest.fixture(scope="module")
def period(reaching):
    """A solved first plan, the gap under it and the next plan's linearization."""
    task, setup = reaching
    spec, params = setup.spec, setup.params
    x0 = jnp.asarray(task.x0) + jnp.asarray([0.0, 0.0, 0.01, -0.02, 0.015])
    sol = _arm.first_solve()(x0, params)
    K_gap = ancillary_gain(spec, params, x0)
    gap = rollout_with_feedback(spec, params, x0, sol.plan, K_gap, M)
    guess = mpc.shift_guess(spec, params, gap[0][M], sol.plan.us, M)
    K = ancillary_gain(spec, params, gap[0][M])
    return gap, mpc.linearize_guess(spec, params, guess), K_gap, K


def _tighten(spec, params, period, **replace):
    gap, model, K_gap, K = period
    values = {"model": model, "K_gap": K_gap, "K": K, **replace}
    return jax.jit(tightening, static_argnums=(0, 6))(
        spec, params, gap, values["model"], values["K_gap"], values["K"], "robust"
    )


def test_arm_angle_rows_are_exactly_affine_and_match_the_plant(reaching):
    _, setup = reaching
    spec, mp = setup.spec, setup.params.model
    plant = arm.exact_step(spec.delta)
    rng = np.random.default_rng(0)
    theta = rng.uniform(-3.0, 3.0, (20, 3))
    points = [
        (jnp.asarray(np.concatenate([rng.uniform(-2, 2, 2), th])), jnp.asarray(u))
        for th, u in zip(theta, rng.uniform(-0.2, 0.2, (20, 3)), strict=True)
    ]
    for x, u in points:
        model_th = np.asarray(spec.model(x, u, mp))[2:]
        expected = np.asarray(x[2:] + spec.delta * u)
        np.testing.assert_allclose(model_th, expected, rtol=0, atol=1e-15)
        np.testing.assert_allclose(np.asarray(plant(x, u, mp))[2:], model_th, rtol=0, atol=1e-15)
        angles = lambda x, u: spec.model(x, u, mp)[2:]  # noqa: E731
        hx, hu = jax.hessian(angles, argnums=(0, 1))(x, u)
        for block in (*hx, *hu):
            assert np.all(np.asarray(block) == 0.0)
        A, B = jax.jacobian(angles, argnums=(0, 1))(x, u)
        assert np.all(np.asarray(A)[:, list(POSITIONS)] == 0.0)
        np.testing.assert_array_equal(np.asarray(A)[:, 2:], np.eye(3))
        np.testing.assert_allclose(np.asarray(B), spec.delta * np.eye(3), rtol=0, atol=1e-16)
        K = ancillary_gain(spec, setup.params, x)
        assert np.all(np.asarray(K)[:, list(POSITIONS)] == 0.0)


def _numpy_tightening(K_gap, K, eta, delta, N, m):
    """The proven tightening by explicit products on the angle block: `Acl = I + delta K_r`
    (`K_gap` for the `m` gap steps, `K` for the plan's `N`)."""
    Kg, Kp = np.asarray(K_gap)[:, 2:], np.asarray(K)[:, 2:]
    Acl = [np.eye(3) + delta * Kg] * m + [np.eye(3) + delta * Kp] * N
    L = m + N
    hx, hu, radius = np.zeros((L + 1, 3)), np.zeros((L + 1, 3)), np.zeros(L + 1)
    for k in range(L + 1):
        for s in range(k):
            Phi = np.eye(3)
            for i in range(s + 1, k):
                Phi = Acl[i] @ Phi
            hx[k] += eta * np.linalg.norm(Phi, axis=1)  # ||Phi' e_i||: row i
            hu[k] += eta * np.linalg.norm(Kp @ Phi, axis=1)
            radius[k] += eta * np.linalg.norm(Phi, 2)
    return hx[m + 1 : m + N + 1], hu[m : m + N], radius[m : m + N + 1]


def test_proven_tightening_equals_explicit_products_and_is_smaller(reaching, period):
    _, setup = reaching
    spec, params = setup.spec, setup.params
    _, _, K_gap, K = period
    proven = _tighten(spec, params, period)
    assert bool(proven.proven) and bool(proven.settled)
    eta = float(params.eta_w)
    hx, hu, radius = _numpy_tightening(K_gap, K, eta, spec.delta, spec.horizon, M)
    np.testing.assert_allclose(np.asarray(proven.x_tight)[:, list(ANGLES)], hx, rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(proven.x_tight)[:, list(POSITIONS)], 0.0)
    np.testing.assert_allclose(np.asarray(proven.u_tight), hu, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(proven.radius), radius, rtol=1e-12)
    estimated = _tighten(spec._replace(linear_rows=None), params, period)
    assert not bool(estimated.proven) and bool(estimated.settled)
    slack = 1.0 + 1e-12
    assert np.all(np.asarray(proven.x_tight) <= np.asarray(estimated.x_tight) * slack)
    assert np.all(np.asarray(proven.u_tight) <= np.asarray(estimated.u_tight) * slack)
    assert np.all(np.asarray(proven.radius) <= np.asarray(estimated.radius) * slack)
    assert float(np.max(estimated.x_tight)) > float(np.max(proven.x_tight))


def test_proven_tube_settles_where_the_estimated_one_does_not(reaching, period):
    _, setup = reaching
    params = setup.params._replace(eta_w=jnp.asarray(UNSETTLED_ETA, setup.params.eta_w.dtype))
    estimated = _tighten(setup.spec._replace(linear_rows=None), params, period)
    assert not bool(estimated.settled) and not bool(estimated.proven)
    proven = _tighten(setup.spec, params, period)
    assert bool(proven.settled) and bool(proven.proven)
    assert np.all(np.isfinite(np.asarray(proven.radius)))


def test_closed_loop_stays_inside_the_proven_tube(reaching):
    # At eta_1 = 0.01 the estimated tube is unsettled (previous test); the proven one holds.
    task, setup = reaching
    params = setup.params._replace(
        eta_w=jnp.asarray(UNSETTLED_ETA + setup.mismatch, setup.params.eta_w.dtype)
    )  # the params' own dtype: the batched loop of test_controllers, not a recompile
    ws = disturbance_batch(jax.random.key(3), "sphere", UNSETTLED_ETA, _arm.BATCH, STEPS)
    traj = _arm.batched("smooth", M)(jnp.asarray(task.x0), ws, params)
    info = traj.info
    assert np.all(np.asarray(info.tube_proven))
    assert not np.any(np.asarray(info.status) == mpc.OCPStatus.TUBE_UNSETTLED)
    assert not np.any(np.asarray(info.fallback))
    assert not np.any(np.asarray(info.tube_violated))
    assert not np.any(np.asarray(info.saturated))
    # The measured angle deviation from the plan is inside the radius, and not trivially.
    deviation = np.linalg.norm(np.asarray(traj.xs[:, :-1] - info.nominal)[..., 2:], axis=-1)
    radius = np.asarray(info.tube_radius)
    assert np.all(deviation <= radius * (1 + 1e-9) + 1e-12)
    assert np.max(deviation / np.where(radius > 0, radius, np.inf)) > 0.2


def test_broken_structure_falls_back_to_estimated(reaching, period):
    _, setup = reaching
    spec, params = setup.spec, setup.params
    gap, model, K_gap, K = period
    # A K that reads a position.
    bad_K = K.at[0, 0].set(1e-3)
    assert not bool(_tighten(spec, params, period, K=bad_K).proven)
    assert not bool(_tighten(spec, params, period, K_gap=K_gap.at[1, 1].set(1e-3)).proven)
    # A model whose angle row is coupled to a position.
    coupled = model._replace(A=model.A.at[:, 3, 0].set(1e-6))
    assert not bool(_tighten(spec, params, period, model=coupled).proven)
    # A model whose angle rows are not the same at every stage (not affine).
    bent = model._replace(B=model.B.at[-1, 2, 0].add(1e-9))
    assert not bool(_tighten(spec, params, period, model=bent).proven)
    # The same model with the declaration not covering the bounded rows: no claim.
    partial = spec._replace(linear_rows=(2, 3))
    assert not bool(_tighten(partial, params, period).proven)
    assert bool(_tighten(spec, params, period).proven)


def test_linear_rows_checked(reaching):
    _, setup = reaching
    for bad, error in (((2, 2), ValueError), ((5,), ValueError), ([2, 3], TypeError)):
        with pytest.raises(error, match="spec.linear_rows"):
            mpc.check_spec(setup.spec._replace(linear_rows=bad))
