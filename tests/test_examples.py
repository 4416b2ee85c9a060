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
import pytest

from jaxmpc.mpc import OCPStatus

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
