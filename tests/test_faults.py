"""Faults in closed loop: every injected fault is flagged, no NaN or out-of-bound input is
emitted, failing samples of a vmapped batch do not affect the others."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import mpc
from jaxmpc.arm import model as arm
from jaxmpc.arm import tasks
from jaxmpc.control import (
    StepFault,
    ideal_mpc,
    safe_input,
    stop_shift,
    time_triggered_mpc,
)
from jaxmpc.experiments import faults
from jaxmpc.plants.analytic import analytic_arm_plant
from jaxmpc.simulate import no_faults, sample_disturbance, simulate

# One worker runs this module: its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("test_faults")

STEPS, HORIZON, BATCH = 20, 10, 64


@pytest.fixture(scope="module")
def campaign():
    return faults.make_campaign(STEPS, HORIZON)


def _batch(campaign, seed=0):
    return faults.episode_batch(campaign, jax.random.key(seed), BATCH)


def _set(f, episode, **fields):
    return f._replace(**{k: getattr(f, k).at[episode].set(v) for k, v in fields.items()})


def _handmade(campaign, seed=0):
    """Episodes 0-5 without random faults; 1-5 get one fault each; the rest are random."""
    x0s, ws, f = _batch(campaign, seed)
    clean = no_faults(STEPS)
    for e in range(6):
        f = jax.tree.map(lambda a, c, e=e: a.at[e].set(c), f, clean)
    f = _set(f, 1, overrun=clean.overrun.at[3].set(True))
    f = _set(f, 2, measurement_missing=clean.measurement_missing.at[4].set(True))
    f = _set(f, 3, measurement_nan=clean.measurement_nan.at[5:].set(True))
    f = _set(f, 4, disturbance_scale=clean.disturbance_scale.at[10].set(30.0))
    # Episode 5: a disturbance far beyond any tube throws the arm out of its joint box: the
    # following QPs are infeasible.
    f = _set(f, 5, disturbance_scale=clean.disturbance_scale.at[2].set(2000.0))
    return x0s, ws, f


@pytest.mark.slow
def test_small_campaign_flags_every_fault_and_emits_safe_inputs(campaign):
    counts = faults.fault_campaign(BATCH, batch=BATCH, campaign=campaign, seed=3)
    assert counts["episodes"] == BATCH
    assert counts["nonfinite_inputs"] == 0
    assert counts["out_of_bound_inputs"] == 0
    for kind in ("overruns", "measurements", "large_disturbances"):
        assert counts[f"{kind}_missed"] == 0, kind
    assert counts["overrun_flags_spurious"] == counts["measurement_flags_spurious"] == 0
    assert counts["disturbance_false_alarms"] == 0
    assert counts["tube_flag_disagreements"] == 0
    assert counts["episodes_tube_violated_without_fault"] == 0
    assert counts["overruns_injected"] > 0 and counts["large_disturbances_detectable"] > 0
    assert counts["measurements_nan_injected"] > 0 and counts["fallbacks"] > 0


@pytest.mark.slow
def test_each_fault_is_flagged_where_injected_and_batch_members_are_isolated(campaign):
    params = campaign.setup.params
    x0s, ws, f = _handmade(campaign)
    traj = campaign.loop(x0s, ws, f, params)
    info = jax.tree.map(np.asarray, traj.info)
    us = np.asarray(traj.us)
    assert np.all(np.isfinite(us))
    assert np.all(us >= np.asarray(params.u_lower) - 1e-12)
    assert np.all(us <= np.asarray(params.u_upper) + 1e-12)
    # 0: no fault, no flag.
    for name in ("overrun", "measurement_missing", "tube_violated", "disturbance_exceeded"):
        assert not getattr(info, name)[0].any(), name
    assert not info.fallback[0].any()
    # 1: overrun at t = 3 (a period start for m = 3): flagged, counted, the shifted plan used.
    assert np.nonzero(info.overrun[1])[0].tolist() == [3]
    assert info.fallback[1, 3] and info.fallbacks[1, -1] == 1
    # 2 and 3: missing / NaN measurements are flagged; the prediction is used.
    assert np.nonzero(info.measurement_missing[2])[0].tolist() == [4]
    assert np.nonzero(info.measurement_missing[3])[0].tolist() == list(range(5, STEPS))
    # 4: the oversized disturbance after sample 10 is seen at 11, and it leaves the tube.
    assert np.nonzero(info.disturbance_exceeded[4])[0].tolist() == [11]
    assert info.innovation[4, 11] > 10 * float(params.eta_w)
    assert info.tube_violated[4, 11]
    # 5: thrown out of the box -> infeasible QPs -> fallback, still safe inputs.
    solved = info.solved[5]
    assert np.any(info.status[5][solved] != 0) and info.fallbacks[5, -1] > 0
    assert info.disturbance_exceeded[5, 3]
    # Isolation: remove the faults of 1-5; episode 0 and the random ones are unchanged.
    clean = jax.tree.map(lambda a: a.at[1:6].set(a[0]), f)
    other = campaign.loop(x0s, ws, clean, params)
    keep = np.r_[0, 6:BATCH]
    np.testing.assert_array_equal(np.asarray(other.us)[keep], us[keep])
    np.testing.assert_array_equal(np.asarray(other.xs)[keep], np.asarray(traj.xs)[keep])


@pytest.mark.slow
def test_disturbances_just_above_the_bound(campaign):
    # The detection rule is `innovation = ||x - F(x_prev, u_prev)|| > eta_w`: a disturbance
    # larger than eta_1 is certain to be seen only when ||w|| > eta_w + ||plant - F|| there
    # (triangle inequality); between eta_1 and that it may pass unseen. One disturbance per
    # episode, just above eta_1 (scales 1 + 1e-9 to 1.3), after sample 8, no other fault.
    params, spec = campaign.setup.params, campaign.setup.spec
    x0s, ws, f = _batch(campaign, 2)
    f = jax.tree.map(lambda a, c: jnp.broadcast_to(c, a.shape), f, no_faults(STEPS))
    scales = np.linspace(1.0 + 1e-9, 1.3, BATCH)
    f = f._replace(disturbance_scale=f.disturbance_scale.at[:, 8].set(jnp.asarray(scales)))
    traj = campaign.loop(x0s, ws, f, params)
    xs, us = np.asarray(traj.xs), np.asarray(traj.us)
    flagged = np.asarray(traj.info.disturbance_exceeded)[:, 9]
    F = jax.vmap(lambda x, u: spec.model(x, u, params.model))
    exact = jax.vmap(lambda x, u: arm.exact_step(spec.delta)(x, u, params.model))
    x8, u8 = jnp.asarray(xs[:, 8]), jnp.asarray(us[:, 8])
    innovation = np.linalg.norm(xs[:, 9] - np.asarray(F(x8, u8)), axis=1)  # recomputed
    mismatch = np.linalg.norm(np.asarray(exact(x8, u8) - F(x8, u8)), axis=1)
    eta_w = float(params.eta_w)
    clear = np.abs(innovation - eta_w) > 1e-5 * eta_w  # outside the rule's rounding slack
    np.testing.assert_array_equal(flagged[clear], (innovation > eta_w)[clear])
    np.testing.assert_allclose(np.asarray(traj.info.innovation)[:, 9], innovation, rtol=1e-9)
    certain = scales * campaign.eta_1 > eta_w + mismatch
    assert certain.any() and np.all(flagged[certain])
    # Not a detection guarantee for every ||w|| > eta_1: some of these go unseen.
    assert not flagged.all()


@pytest.mark.slow
def test_nan_model_gives_failure_status_and_safe_inputs(campaign):
    params = campaign.setup.params
    # Same dtype and (not weak) type as the finite lengths: the compiled loop is reused.
    nan_lengths = jnp.full_like(params.model.lengths, jnp.nan)
    bad = params._replace(model=params.model._replace(lengths=nan_lengths))
    x0s, ws, f = _batch(campaign, 1)
    traj = campaign.loop(x0s, ws, f, bad)  # the plant keeps its own (finite) parameters
    us = np.asarray(traj.us)
    assert np.all(np.isfinite(us)) and np.all(np.abs(us) <= np.pi / 16 + 1e-12)
    info = traj.info
    assert np.all(np.asarray(info.status)[np.asarray(info.solved)] != 0)
    assert np.all(np.asarray(info.fallback))


@pytest.mark.slow
def test_ideal_and_time_triggered_flag_faults():
    task = tasks.reaching_task(12, 6)
    setup = tasks.arm_setup(task.reference, horizon=6, bound_samples=200)
    plant = analytic_arm_plant(arm.PAPER_DELTA)
    w = sample_disturbance(jax.random.key(0), "sphere", 0.001, 12, arm.NX)
    f = no_faults(12)._replace(
        overrun=jnp.zeros(12, bool).at[4].set(True),
        measurement_nan=jnp.zeros(12, bool).at[6].set(True),
        disturbance_scale=jnp.ones(12).at[8].set(20.0),
    )
    for controller, overrun_at in (
        (ideal_mpc(setup.spec), [4]),
        (time_triggered_mpc(setup.spec, 2), [4]),
    ):
        traj = jax.jit(lambda x0, w, p, f, c=controller: simulate(c, plant, x0, w, p, faults=f))(
            jnp.asarray(task.x0), w, setup.params, f
        )
        info = traj.info
        assert np.all(np.isfinite(np.asarray(traj.us))), controller.name
        assert np.all(np.abs(np.asarray(traj.us)) <= np.pi / 16 + 1e-12), controller.name
        assert np.nonzero(np.asarray(info.overrun))[0].tolist() == overrun_at, controller.name
        assert np.nonzero(np.asarray(info.measurement_missing))[0].tolist() == [6]
        assert np.nonzero(np.asarray(info.disturbance_exceeded))[0].tolist() == [9]
        assert int(info.fallbacks[-1]) >= 1


def test_safe_input_zeroes_nonfinite_and_clips():
    params = mpc.MPCParams(*([None] * 11))._replace(u_lower=-jnp.ones(3), u_upper=jnp.ones(3))
    u, saturated, nonfinite, _ = safe_input(jnp.array([jnp.nan, 0.5, 0.0]), params)
    np.testing.assert_array_equal(u, 0.0)
    assert bool(nonfinite) and not bool(saturated)
    u, saturated, nonfinite, _ = safe_input(jnp.array([3.0, -0.5, -7.0]), params)
    np.testing.assert_array_equal(u, [1.0, -0.5, -1.0])
    assert bool(saturated) and not bool(nonfinite)
    nan_bounds = params._replace(u_lower=jnp.full(3, jnp.nan))
    u, _, _, invalid = safe_input(jnp.array([0.2, 0.2, 0.2]), nan_bounds)
    assert np.all(np.isfinite(np.asarray(u))) and bool(invalid)


def test_stop_shift_pads_with_zero_velocity():
    us = jnp.arange(12.0).reshape(4, 3) + 1.0
    np.testing.assert_array_equal(stop_shift(us, 1), jnp.concatenate([us[1:], jnp.zeros((1, 3))]))
    np.testing.assert_array_equal(stop_shift(us, 4), jnp.zeros((4, 3)))


def test_random_faults_respect_delay_and_rates():
    f = faults.random_faults(jax.random.key(0), 3000, delay=3, p_overrun=0.5, p_large=0.2)
    overrun = np.asarray(f.overrun)
    assert not overrun[np.arange(3000) % 3 != 0].any()
    assert 0.4 < overrun[::3].mean() < 0.6
    scale = np.asarray(f.disturbance_scale)
    assert np.all((scale == 1.0) | ((scale >= 2.0) & (scale <= 50.0)))
    with pytest.raises(ValueError, match="p_missing"):
        faults.random_faults(jax.random.key(0), 10, p_missing=1.5)


def test_step_fault_default_is_no_fault():
    assert StepFault() == StepFault(False, False)
