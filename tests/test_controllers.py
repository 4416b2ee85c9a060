"""Controllers, delay model, tasks and closed loops against known answers."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _arm import (
    BATCH,
    GROUP,
    HORIZON,
    STEPS,
    batched,
    controller,
    first_solve,
    init,
    loop,
    plant,
    reaching,
    x0,
)
from _refs import ipm_ran

import jaxmpc
from jaxmpc.arm import model as arm
from jaxmpc.arm import tasks
from jaxmpc.control import smooth_mpc, time_triggered_mpc
from jaxmpc.experiments import metrics
from jaxmpc.experiments.montecarlo import disturbance_batch
from jaxmpc.simulate import sample_disturbance, simulate

# Shares the compiled closed loops of `_arm`: one worker runs the group.
pytestmark = pytest.mark.xdist_group(GROUP)


def _zero_w(steps=STEPS):
    return jnp.zeros((steps, arm.NX))


def test_smooth_without_disturbance_and_unit_delay_equals_ideal():
    # With w = 0 the prediction x*(t+1|t) is exact (up to the RK4-vs-exact mismatch, ~1e-11),
    # so solving OCP 1 for t+1 ahead of time gives the plan the ideal MPC finds at t+1.
    _, setup = reaching()
    ideal = loop("ideal")(x0(), _zero_w(), setup.params)
    smooth = loop("smooth-converged", 1, "none")(x0(), _zero_w(), setup.params)
    np.testing.assert_allclose(smooth.us, ideal.us, atol=1e-6)
    np.testing.assert_allclose(smooth.xs, ideal.xs, atol=1e-6)
    assert not np.any(np.asarray(ideal.info.fallback))
    assert not np.any(np.asarray(ideal.info.tube_proven))  # no tube, no claim
    assert not np.any(np.asarray(smooth.info.tube_proven))


def test_time_triggered_applies_each_plan_m_samples_late():
    _, setup = reaching()
    m = 4
    traj = loop("time-triggered", m)(x0(), _zero_w(), setup.params)
    us = np.asarray(traj.us)
    np.testing.assert_array_equal(us[:m], 0.0)  # safe default until the first plan arrives
    first = first_solve()(x0(), setup.params)
    np.testing.assert_allclose(us[m : 2 * m], np.asarray(first.plan.us[:m]), atol=1e-7)
    solved = np.asarray(traj.info.solved)
    np.testing.assert_array_equal(np.nonzero(solved)[0], np.arange(0, STEPS, m))


def _same_types(a, b, name):
    assert jax.tree.structure(a) == jax.tree.structure(b), name
    for u, v in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        assert u.dtype == v.dtype and u.shape == v.shape, name
        assert getattr(u, "weak_type", False) == getattr(v, "weak_type", False), name


def test_step_keeps_state_types_and_the_second_tick_does_not_recompile():
    # Every controller carries its plan's QP solution as the next warm start: the state keeps
    # one tree structure and dtype, so the jitted step is traced once.
    _, setup = reaching()
    for name, delay in (("ideal", None), ("time-triggered", 2), ("smooth", 2)):
        made = controller(name, delay)
        traces = []

        def step(state, x, params, made=made, traces=traces):
            traces.append(1)
            return made.step(state, x, params)

        jitted = jax.jit(step)
        state = init(name, delay)(x0(), setup.params)
        (u0, first, info), ran = ipm_ran(
            lambda jitted=jitted, state=state: jitted(state, x0(), setup.params),
            lambda out: out[2].qp_iterations,
        )
        _same_types(state, first, name)
        u, second, _ = jitted(first, x0() + 1e-3, setup.params)
        jax.block_until_ready(u)
        _same_types(first, second, name)
        assert len(traces) == 1, name
        if name == "ideal":
            # init solves nothing (one SQP in the loop's program): the first tick solves OCP 1
            # from the cold guess, as `first_solve` does.
            np.testing.assert_array_equal(state.plan.us, 0.0)
            np.testing.assert_allclose(
                first.plan.us, first_solve()(x0(), setup.params).plan.us, atol=1e-9
            )
            if jaxmpc.native.available(first.qp.z.dtype):
                # The kernel's count reaches StepInfo (it was dropped, always 0): a dual
                # active-set method adds every side active at the solution at least once.
                active = np.count_nonzero(np.asarray(first.qp.y)) + np.count_nonzero(
                    np.asarray(first.qp.y_box)
                )
                assert active > 0 and int(info.qp_iterations) >= active
            np.testing.assert_allclose(first.qp.z, first.plan.us.reshape(-1), atol=1e-12)
            # The same problem again (t = 0: no shift), warm-started from its exact solution:
            # the active set answers it (on a CPU the kernel), no interior point method runs.
            (_, again, again_info), ran = ipm_ran(
                lambda jitted=jitted, first=first: jitted(
                    first._replace(t=jnp.int32(0)), x0(), setup.params
                ),
                lambda out: out[2].qp_iterations,
            )
            assert not ran and int(again_info.iterations) <= 2
            np.testing.assert_allclose(again.plan.us, first.plan.us, atol=1e-7)
            assert len(traces) == 1
        if name == "smooth":
            # The first period applies the offline plan: at x = x*(t_0) the feedback term
            # vanishes and u = v_0.
            np.testing.assert_allclose(u0, state.next.nominal.us[0], atol=1e-12)
            assert bool(info.solved) and int(info.status) == 0
            assert int(first.t) == 1
            # The carried QP solution is the stored plan's.
            assert not bool(info.fallback)
            plan = first.next
            np.testing.assert_allclose(plan.qp.z, plan.nominal.us.reshape(-1), atol=1e-12)


@pytest.mark.slow
def test_robust_tube_holds_and_inputs_stay_in_bounds_under_disturbance():
    _, setup = reaching()
    eta_1 = 0.003
    # eta_w of the params' own dtype (a weak-typed scalar would compile the loop again)
    params = setup.params._replace(
        eta_w=jnp.asarray(eta_1 + setup.mismatch, setup.params.eta_w.dtype)
    )
    ws = disturbance_batch(jax.random.key(1), "bang_bang", eta_1, BATCH, STEPS)
    traj = batched("smooth", 3)(x0(), ws, params)
    thetas = np.asarray(traj.xs)[:, :, 2:]
    lower, upper = np.asarray(params.x_lower)[2:], np.asarray(params.x_upper)[2:]
    assert np.all(thetas >= lower - 1e-12) and np.all(thetas <= upper + 1e-12)
    assert not np.any(np.asarray(traj.info.saturated))
    assert not np.any(np.asarray(traj.info.fallback))
    deviation = np.linalg.norm(thetas[:, :-1] - np.asarray(traj.info.nominal)[:, :, 2:], axis=2)
    radius = np.asarray(traj.info.tube_radius)
    assert np.all(deviation <= radius + 1e-12)
    assert np.max(deviation) > 0.1 * np.max(radius)  # the tube is not vacuous
    assert np.all(np.asarray(traj.info.tube_proven))  # the arm's angle rows: the proven tube


def test_vmap_over_disturbances_equals_loop():
    _, setup = reaching()
    ws = disturbance_batch(jax.random.key(2), "sphere", 0.001, BATCH, STEPS)
    batch = batched("smooth", 3)(x0(), ws, setup.params)
    single = loop("smooth", 3)
    for i in range(3):
        np.testing.assert_allclose(batch.xs[i], single(x0(), ws[i], setup.params).xs, atol=1e-10)


def test_float32_closed_loop_runs_in_float32():
    task = tasks.reaching_task(12, HORIZON)
    setup = tasks.arm_setup(task.reference, horizon=HORIZON, dtype=jnp.float32, bound_samples=500)
    x0 = jnp.asarray(task.x0, jnp.float32)
    traj = jax.jit(lambda w: simulate(smooth_mpc(setup.spec, 3), plant(), x0, w, setup.params))(
        jnp.zeros((12, arm.NX), jnp.float32)
    )
    assert traj.us.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(traj.us)))
    assert np.all(np.asarray(traj.info.tube_proven))  # the exact-zero checks hold in float32
    assert float(np.linalg.norm(np.asarray(traj.xs[-1, :2]) - task.reference[0, :2])) < float(
        np.linalg.norm(task.x0[:2] - task.reference[0, :2])
    )


@pytest.mark.parametrize(
    ("seconds", "delta", "expected"),
    [(2.8, 0.1, 28), (0.3, 0.1, 3), (0.31, 0.1, 4), (0.0, 0.1, 1), (0.0021, 0.001, 3)],
)
def test_delay_samples(seconds, delta, expected):
    assert metrics.delay_samples(seconds, delta) == expected


def test_delay_validation():
    _, setup = reaching()
    with pytest.raises(ValueError, match="delay"):
        smooth_mpc(setup.spec, 0)
    with pytest.raises(ValueError, match="delay"):
        time_triggered_mpc(setup.spec, HORIZON + 1)
    with pytest.raises(ValueError, match="tube"):
        smooth_mpc(setup.spec, 2, "ball")


def test_tracking_path_is_continuous_and_uniform():
    s = np.linspace(0.0, 1.0, 2001)
    points = tasks.tracking_path(s)
    np.testing.assert_allclose(points[0], [0.0, 4.0], atol=1e-12)
    np.testing.assert_allclose(points[-1], [2.0, 6.0], atol=1e-12)
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    total = math.pi / 2 + math.sqrt(2.0)
    # Constant speed: every chord equals the arc length but the one across the corner (the
    # tangent turns by 45 degrees there, so that chord is a little shorter); no jump.
    off = np.abs(steps - total / 2000) > 1e-6 * total / 2000
    assert np.sum(off) <= 1 and np.min(steps) > 0.9 * total / 2000
    corner = tasks.tracking_path(np.array([(math.pi / 2) / total]))[0]
    np.testing.assert_allclose(corner, [1.0, 5.0], atol=1e-12)
    on_arc = s * total <= math.pi / 2
    np.testing.assert_allclose(np.linalg.norm(points[on_arc] - [1.0, 4.0], axis=1), 1.0)


def test_tracking_reference_angles_reach_the_path_inside_bounds():
    task = tasks.tracking_task(100, HORIZON, duration=8.0)
    params, limits = arm.paper_params(), arm.paper_limits()
    theta = task.reference[:, 2:]
    fk = np.asarray(jax.vmap(lambda th: arm.forward_kinematics(th, params))(jnp.asarray(theta)))
    np.testing.assert_allclose(fk, task.reference[:, :2], atol=1e-9)
    times = np.arange(task.reference.shape[0]) * arm.PAPER_DELTA
    np.testing.assert_allclose(
        task.reference[:, :2], tasks.tracking_path(np.clip(times / 8.0, 0, 1)), atol=1e-9
    )
    assert np.all(theta >= limits.x_lower[2:] - 1e-9) and np.all(theta <= limits.x_upper[2:] + 1e-9)
    assert np.max(np.abs(np.diff(theta, axis=0))) < 0.2  # a continuous branch


def test_reaching_task_is_the_papers():
    task = tasks.reaching_task(10, HORIZON)
    np.testing.assert_allclose(task.x0[:2], arm.PAPER_START, atol=1e-12)
    np.testing.assert_allclose(task.reference[-1, :2], arm.PAPER_GOAL, atol=1e-12)


def test_disturbance_samplers_respect_the_bound():
    for kind in ("uniform_ball", "sphere", "constant", "bang_bang"):
        w = np.asarray(sample_disturbance(jax.random.key(0), kind, 0.01, 500, 5))
        norms = np.linalg.norm(w, axis=1)
        assert np.all(norms <= 0.01 * (1 + 1e-12)), kind
        if kind in ("sphere", "constant", "bang_bang"):
            np.testing.assert_allclose(norms, 0.01, rtol=1e-12)
    w = np.asarray(sample_disturbance(jax.random.key(0), "constant", 0.01, 50, 5))
    np.testing.assert_allclose(w, np.broadcast_to(w[0], w.shape))
    with pytest.raises(ValueError, match="disturbance kind"):
        sample_disturbance(jax.random.key(0), "gauss", 0.01, 5, 5)


def test_terminal_memo_reuses_its_solution_only_for_the_same_inputs():
    # A memo whose solution was doctored (2 P) shows which branch ran: reused where the
    # reference state and (model, Q, R) are unchanged, recomputed (equal to terminal_weight)
    # where any of them changed.
    from jaxmpc.mpc import terminal_memo, terminal_weight

    _, setup = reaching()
    spec, params = setup.spec, setup.params
    memo = terminal_memo(spec, params, 0)
    np.testing.assert_array_equal(memo.solution.P, terminal_weight(spec, params, 0).P)
    doctored = memo._replace(solution=memo.solution._replace(P=2.0 * memo.solution.P))
    again = jax.jit(lambda p, m: terminal_memo(spec, p, 0, m))
    np.testing.assert_array_equal(again(params, doctored).solution.P, doctored.solution.P)
    heavier = params._replace(Q=2.0 * params.Q)
    np.testing.assert_allclose(
        again(heavier, doctored).solution.P, terminal_weight(spec, heavier, 0).P, rtol=1e-12
    )
    moved = doctored._replace(x_ref=doctored.x_ref + 1e-3)
    np.testing.assert_allclose(again(params, moved).solution.P, memo.solution.P, rtol=1e-12)
