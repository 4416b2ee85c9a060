"""The bring-your-own-model examples run at their quick sizes and their printed metrics are
asserted: smooth MPC within 5% of the ideal MPC's cost with no constraint violation at a
disturbance the tube covers; above the largest coverable disturbance the smooth MPC reports
`TUBE_UNSETTLED`; bad values through the same compiled loops give statuses, not a frozen
silent run. One compiled closed loop per controller and example (module-scoped)."""

import contextlib
import importlib
import io
import json
import re
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc.disturbance import DisturbanceWarning, largest_disturbance
from jaxmpc.mpc import OCPStatus
from jaxmpc.problem import with_disturbance

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
pytestmark = pytest.mark.slow
EXAMPLES_RUN = ("torque_arm", "unicycle")


def _run(name, *args):
    sys.path.insert(0, str(EXAMPLES))
    try:
        module = importlib.import_module(name)
    finally:
        sys.path.remove(str(EXAMPLES))
    out = io.StringIO()
    with contextlib.redirect_stdout(out), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem, compiled = module.main(["--quick", *args])
    lines = [json.loads(s) for s in out.getvalue().splitlines() if s.startswith("{")]
    return module, problem, compiled, lines, out.getvalue()


def _rows(lines, eta_1):
    return {r["controller"]: r for r in lines if r.get("eta_1") == eta_1 and "controller" in r}


def _levels(lines):
    return sorted({r["eta_1"] for r in lines if "controller" in r})


# One worker per example: its fixture (the example's run, most of the cost) is then built once.
@pytest.fixture(
    scope="module",
    params=[pytest.param(n, marks=pytest.mark.xdist_group(f"example-{n}")) for n in EXAMPLES_RUN],
)
def nonlinear(request):
    return _run(request.param)


@pytest.fixture(scope="module")
def mjcf(tmp_path_factory):
    pytest.importorskip("mujoco")
    figures = tmp_path_factory.mktemp("figures")
    return (*_run("mjcf_arm", "--plot", str(figures)), figures)


def _assert_covered(rows):
    smooth, ideal = rows["smooth"], rows["ideal"]
    assert smooth["accumulated_cost"] <= 1.05 * ideal["accumulated_cost"]
    assert smooth["max_state_violation"] == 0.0 and smooth["max_input_violation"] == 0.0
    assert smooth["statuses"] == {str(OCPStatus.SOLVED.value): smooth["solves"]}
    for row in rows.values():
        assert row["nonfinite_inputs"] == 0


def test_covered_disturbance(nonlinear):
    _, _, _, lines, _ = nonlinear
    bound = next(r for r in lines if "eta_w_max" in r and "controller" not in r)
    low, high = _levels(lines)
    assert 0 < low < bound["eta_1_max"] <= bound["eta_w_max"] < high
    _assert_covered(_rows(lines, low))


def test_above_the_bound_is_tube_unsettled(nonlinear):
    _, _, _, lines, _ = nonlinear
    high = _levels(lines)[-1]
    smooth = _rows(lines, high)["smooth"]
    assert smooth["statuses"] == {str(OCPStatus.TUBE_UNSETTLED.value): smooth["solves"]}


def test_bad_values_under_jit_are_statuses(nonlinear):
    module, problem, compiled, lines, _ = nonlinear
    p = problem.params
    # The loops' own disturbance shape, so the compiled loops are reused, not recompiled.
    steps = _rows(lines, _levels(lines)[0])["smooth"]["steps"]
    ws = jnp.zeros((steps, module.plant().nx), p.Q.dtype)
    negative = compiled["smooth"](p._replace(eta_w=jnp.asarray(-1e-3, p.eta_w.dtype)), ws)
    assert set(negative.info.status[negative.info.solved].tolist()) == {OCPStatus.TUBE_UNSETTLED}
    crossed = p._replace(u_lower=p.u_upper + 0.1)
    for name in ("ideal", "smooth"):
        traj = compiled[name](crossed, ws)
        assert set(traj.info.status[traj.info.solved].tolist()) == {OCPStatus.INFEASIBLE}


def test_integer_and_mismatched_x0_raise(nonlinear):
    module, problem, compiled, _, _ = nonlinear
    from jaxmpc.control import smooth_mpc

    controller = smooth_mpc(problem.spec, 2)
    x0 = jnp.asarray(module.X0)
    with pytest.raises(TypeError, match="x0"):
        jax.jit(controller.init)(x0.astype(jnp.int32), problem.params)
    with pytest.raises(TypeError, match="x0"):
        jax.jit(controller.init)(x0.astype(jnp.float32), problem.params)


@pytest.mark.xdist_group("example-mjcf_arm")
def test_mjcf_arm(mjcf):
    _, problem, _, lines, text, figures = mjcf
    assert "locked ('shoulder_pan_joint', 'wrist_2_joint', 'wrist_3_joint')" in text
    assert problem.terminal == "dare" and problem.label == "estimated"
    rows = _rows(lines, _levels(lines)[0])
    _assert_covered(rows)
    assert rows["smooth"]["disturbance_exceeded_samples"] == 0
    assert rows["smooth"]["final_error"] < 0.05
    # Our stand-in (examples/assets/ur_like_arm.xml): joints 1, 5, 6 locked, its `home`
    # keyframe trimmed to the three active joints (the start), its site the tool point.
    assert "start (keyframe home) [-1.2, 1.0, -0.5]" in text
    assert re.search(r"final tip error [0-9.]+ mm", text)
    # The example's report: jaxmpc.summary's table and jaxmpc.plot_run's figure.
    assert "| smooth | " in text and "SOLVED: 12" in text
    assert (figures / "mjcf_arm_0.png").read_bytes()[:4] == b"\x89PNG"


# The cart-pole and the quadrotor: the smooth MPC's closed loop alone (the acceptance is about
# its tube), at 0.5 and 0.9 times the bound estimated from the start, over 20 seeds.
OWN_PLANTS = ("cart_pole", "quadrotor")
SEEDS = 20


@pytest.fixture(
    scope="module",
    params=[pytest.param(n, marks=pytest.mark.xdist_group(f"example-{n}")) for n in OWN_PLANTS],
)
def own_plant(request):
    sys.path.insert(0, str(EXAMPLES))
    try:
        module = importlib.import_module(request.param)
        common = importlib.import_module("_common")
    finally:
        sys.path.remove(str(EXAMPLES))
    horizon, steps, samples = module.QUICK
    # setup's own bound (`delay=`, `x0=`): `Problem.bound`, no warning at eta_1 = 0.
    with warnings.catch_warnings():
        warnings.simplefilter("error", DisturbanceWarning)
        problem = module.make_problem(horizon, samples, delay=module.DELAY, x0=module.X0)
    compiled = common.loops(problem, module.plant(), module.X0, module.DELAY, ("smooth",))
    return module, common, problem, compiled, steps


@pytest.mark.parametrize("factor", [0.5, 0.9])
def test_below_the_bound_every_solve_settles(own_plant, factor):
    module, common, problem, compiled, steps = own_plant
    bound = problem.bound
    assert 0 < bound.eta_1_max < np.inf and bound.states.shape[1] == problem.spec.nx
    np.testing.assert_array_equal(bound.states[0], module.X0)
    assert "x0's first tube" in bound.covered
    # The same bound as `largest_disturbance` from x0 on its own (compiled once: no recompile).
    alone = largest_disturbance(problem, module.DELAY, x0=module.X0)
    np.testing.assert_array_equal(alone.per_state, bound.per_state)
    sweep = common.seed_sweep(problem, compiled, factor * bound.eta_1_max, steps, SEEDS)
    solves = SEEDS * (steps // module.DELAY)
    assert sweep["statuses"] == {int(OCPStatus.SOLVED): solves}
    assert sweep["unsettled_seeds"] == 0
    assert sweep["max_state_violation"] == 0.0 and sweep["max_input_violation"] == 0.0


def test_above_the_bound_warns_and_strict_raises(own_plant):
    _, _, problem, _, _ = own_plant
    eta_1_max = problem.bound.eta_1_max
    with pytest.warns(DisturbanceWarning, match="TUBE_UNSETTLED"):
        with_disturbance(problem, 2.0 * eta_1_max)
    with pytest.raises(ValueError, match="eta_1_max"):
        with_disturbance(problem, 2.0 * eta_1_max, strict=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with_disturbance(problem, 0.9 * eta_1_max, strict=True)


@pytest.mark.xdist_group("example-cart_pole")
def test_float32_sqp_converges_where_float64_does():
    """OCP 1 of the cart-pole from its start and four other states, in float32 and float64:
    the same status in both, SOLVED from the four the pole can be caught from (the SQP's step
    tolerance floored at float32's resolution, `sqp.step_tolerance`), PRIMAL_INFEASIBLE from
    the fifth (0.25 rad); the float32 plans within 1e-2 N of the float64 ones."""
    from jaxmpc.mpc import cold_guess
    from jaxmpc.sqp import solve_nonlinear_ocp

    sys.path.insert(0, str(EXAMPLES))
    try:
        module = importlib.import_module("cart_pole")
    finally:
        sys.path.remove(str(EXAMPLES))
    starts = np.array(
        [module.X0, [0, 0.15, 0, 0], [0.1, 0.2, 0, 0], [0.05, 0.1, -0.2, 0.3], [0, 0.25, 0, 0]]
    )
    expected = [int(OCPStatus.SOLVED)] * 4 + [int(OCPStatus.PRIMAL_INFEASIBLE)]
    plans = {}
    for dtype in (jnp.float32, jnp.float64):
        problem = module.make_problem(module.QUICK[0], 500, dtype=dtype)
        spec = problem.spec
        solve = jax.jit(lambda p, x, s=spec: solve_nonlinear_ocp(s, p, x, cold_guess(s, p, x), 0))
        sols = [solve(problem.params, jnp.asarray(x, dtype)) for x in starts]
        assert [int(s.status) for s in sols] == expected, dtype
        plans[dtype] = np.array([np.asarray(s.plan.us, np.float64) for s in sols[:4]])
    np.testing.assert_allclose(plans[jnp.float32], plans[jnp.float64], atol=1e-2)


def test_summary_and_plot_run_on_own_plant(own_plant, tmp_path):
    """`jaxmpc.summary` and `jaxmpc.plot_run` on the cart-pole's and the quadrotor's smooth
    closed loop (at 0.5 times the bound, seed 0): the row's statuses and violations are the
    trajectory's own (counted here from `StepInfo`), the figure has a panel per state and
    input, the tube radius and the solves, with the tube's band drawn."""
    import jaxmpc

    module, common, problem, compiled, steps = own_plant
    eta_1 = 0.5 * problem.bound.eta_1_max
    p = with_disturbance(problem, eta_1)
    ws = jaxmpc.sample_disturbance(jax.random.key(0), "sphere", eta_1, steps, p.spec.nx)
    traj = compiled["smooth"](p.params, ws)
    row = jaxmpc.summary({"smooth": traj}, p).rows[0]
    solved = np.asarray(traj.info.solved)
    codes, counts = np.unique(np.asarray(traj.info.status)[solved], return_counts=True)
    assert row["statuses"] == dict(zip(codes.tolist(), counts.tolist(), strict=True))
    assert row["status_names"] == f"SOLVED: {steps // module.DELAY}"
    xs, us = np.asarray(traj.xs), np.asarray(traj.us)
    over = np.maximum(xs - np.asarray(p.params.x_upper), np.asarray(p.params.x_lower) - xs)
    assert row["max_state_violation"] == max(0.0, over.max())
    assert np.all(np.abs(us) <= np.maximum(np.abs(p.params.u_lower), np.abs(p.params.u_upper)))
    path = tmp_path / "run.png"
    fig = jaxmpc.plot_run({"smooth": traj}, p, path=path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    titles = [ax.get_title() for ax in fig.axes if ax.get_visible()]
    assert len(titles) == p.spec.nx + p.spec.nu + 2
    assert titles[-2].startswith("tube radius") and titles[-1] == "solves (all SOLVED)"
    assert fig.axes[0].collections, "the tube's band on the first state"
