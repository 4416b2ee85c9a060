"""`jaxmpc.summary` and `jaxmpc.plot_run` on a small plant (a double integrator), from
trajectories written by hand so every number is known: no closed loop is compiled here (the
examples run them on real closed loops, `tests/test_examples.py`)."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxmpc
from jaxmpc.control import StepInfo

DELTA = 0.1


def double_integrator(x, u, p):
    return jnp.stack([x[0] + DELTA * x[1], x[1] + DELTA * u[0]])


@pytest.fixture(scope="module")
def problem():
    return jaxmpc.setup(
        double_integrator,
        x_ref=np.array([0.5, 0.0]),
        x_lower=np.array([-1.0, -np.inf]),
        x_upper=np.array([1.0, np.inf]),
        u_lower=-np.ones(1),
        u_upper=np.ones(1),
        Q=np.diag([2.0, 1.0]),
        R=0.5 * np.eye(1),
        horizon=3,
        delta=DELTA,
        mismatch=0.0,
        eta_H=0.0,
        curvature=np.zeros(3),
        box=jaxmpc.Box(-np.ones(2), np.ones(2), -np.ones(1), np.ones(1)),
    )


def _trajectory(xs, us, status, solved, radius=None):
    T = len(us)
    zeros = np.zeros(T, bool)
    info = StepInfo(
        solved=np.asarray(solved, bool),
        status=np.asarray(status, np.int32),
        fallback=zeros,
        nominal=np.asarray(xs[:-1], np.float64),
        tube_radius=np.zeros(T) if radius is None else np.asarray(radius, np.float64),
        saturated=zeros,
        nonfinite=zeros,
        iterations=np.ones(T, np.int32),
        qp_iterations=np.zeros(T, np.int32),
        overrun=zeros,
        measurement_missing=zeros,
        tube_violated=zeros,
        disturbance_exceeded=zeros,
        innovation=np.zeros(T),
        fallbacks=np.zeros(T, np.int32),
        tube_proven=zeros,
        bounds_invalid=zeros,
    )
    return jaxmpc.Trajectory(np.asarray(xs, np.float64), np.asarray(us, np.float64), None, info)


@pytest.fixture(scope="module")
def runs():
    # The ideal MPC on its way to x_ref = (0.5, 0); the smooth MPC overshoots x_upper[0] = 1
    # by 0.2 once, with a tube of radius 0.05, and reports TUBE_UNSETTLED (7) once.
    ideal = _trajectory(
        xs=[[0.0, 0.0], [0.0, 0.1], [0.01, 0.2], [0.03, 0.2]],
        us=[[1.0], [1.0], [0.0]],
        status=[0, 0, 0],
        solved=[True, True, True],
    )
    smooth = _trajectory(
        xs=[[0.0, 0.0], [1.2, 0.1], [0.5, 0.0], [0.5, 0.0]],
        us=[[1.0], [-1.5], [0.0]],
        status=[0, 0, 7],
        solved=[True, False, True],
        radius=[0.05, 0.05, 0.05],
    )
    return {"ideal": ideal, "smooth": smooth}


def _cost(xs, us):
    """By hand: sum over t < T of 2 (x0 - 0.5)^2 + x1^2 + 0.5 u^2."""
    xs, us = np.asarray(xs)[:-1], np.asarray(us)
    return float(np.sum(2 * (xs[:, 0] - 0.5) ** 2 + xs[:, 1] ** 2 + 0.5 * us[:, 0] ** 2))


def test_summary_numbers(problem, runs):
    table = jaxmpc.summary(runs, problem)
    ideal, smooth = table.rows
    cost_ideal = _cost(runs["ideal"].xs, runs["ideal"].us)  # 0.5 + 0.5 + 0.01 + ...
    cost_smooth = _cost(runs["smooth"].xs, runs["smooth"].us)
    assert cost_ideal == pytest.approx(2 * 0.25 + 0.5 + 2 * 0.25 + 0.01 + 0.5 + 2 * 0.2401 + 0.04)
    assert ideal["accumulated_cost"] == pytest.approx(cost_ideal, rel=1e-12)
    assert smooth["accumulated_cost"] == pytest.approx(cost_smooth, rel=1e-12)
    assert (ideal["cost_ratio"], table.reference) == (1.0, "ideal")
    assert smooth["cost_ratio"] == pytest.approx(cost_smooth / cost_ideal, rel=1e-12)
    assert smooth["max_state_violation"] == pytest.approx(0.2)  # 1.2 over x_upper[0] = 1
    assert smooth["max_input_violation"] == pytest.approx(0.5)  # -1.5 under u_lower = -1
    assert ideal["max_state_violation"] == 0.0 and ideal["max_input_violation"] == 0.0
    assert smooth["statuses"] == {0: 1, 7: 1}  # the unsolved sample is not counted
    assert (ideal["status_names"], smooth["status_names"]) == (
        "SOLVED: 3",
        "SOLVED: 1, TUBE_UNSETTLED: 1",
    )
    assert smooth["final_error"] == pytest.approx(0.0) and ideal["steps"] == 3
    lines = table.table.splitlines()
    assert lines[0].startswith("| controller | cost | cost / ideal | max state violation |")
    assert lines[3].startswith("| smooth |") and "TUBE_UNSETTLED: 1" in lines[3]
    # The ideal MPC's run is the reference wherever it comes; without one, the first run.
    swapped = jaxmpc.summary({"smooth": runs["smooth"], "ideal": runs["ideal"]}, problem)
    assert swapped.reference == "ideal"
    assert swapped.rows[0]["cost_ratio"] == pytest.approx(cost_smooth / cost_ideal, rel=1e-12)
    alone = jaxmpc.summary({"smooth": runs["smooth"], "other": runs["ideal"]}, problem)
    assert alone.reference == "smooth" and alone.rows[0]["cost_ratio"] == 1.0


def test_plot_run_draws_what_it_says(problem, runs, tmp_path):
    path = tmp_path / "run.png"
    fig = jaxmpc.plot_run(runs, problem, path=path, state_names=["position", "velocity"])
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    axes = [ax for ax in fig.axes if ax.get_visible()]
    titles = [ax.get_title() for ax in axes]
    assert titles[:3] == ["position", "velocity", "u[0]"]
    assert titles[3].startswith("tube radius")
    assert titles[4] == "solves (x: TUBE_UNSETTLED)"
    position, velocity, u, tube, status = axes
    # Bounds dotted where finite: x[0] in [-1, 1], none on x[1]; u in [-1, 1].
    dotted = lambda ax: sorted(  # noqa: E731
        line.get_ydata()[0] for line in ax.lines if line.get_linestyle() == ":"
    )
    assert dotted(position) == [-1.0, 1.0] and dotted(velocity) == [] and dotted(u) == [-1.0, 1.0]
    # The smooth run's tube: nominal +- 0.05 on both rows (nonlinear_rows default: all).
    band = position.collections[0].get_paths()[0].vertices
    assert band[:, 1].max() == pytest.approx(1.2 + 0.05) and band[:, 1].min() == pytest.approx(
        -0.05
    )
    np.testing.assert_allclose(tube.lines[1].get_ydata(), 0.05)
    assert [t.get_text() for t in status.get_yticklabels()] == ["ideal", "smooth"]
    # One "x" marker: the smooth run's TUBE_UNSETTLED solve at t = 0.2 s, on its row (1).
    crosses = [c.get_offsets() for c in status.collections if len(c.get_offsets())]
    assert any(np.allclose(o, [[0.2, 1.0]]) for o in crosses)
    alone = jaxmpc.plot_run({"ideal": runs["ideal"]}, problem, ncols=2)
    shown = [ax for ax in alone.axes if ax.get_visible()]
    assert len(alone.axes) == 6 and len(shown) == 5  # 2 columns: 2 + 1 + 2 panels, one empty
    assert shown[-1].get_title() == "solves (all SOLVED)"


def test_bad_arguments(problem, runs):
    with pytest.raises(TypeError, match="runs: expected a dict"):
        jaxmpc.summary([runs["ideal"]], problem)
    with pytest.raises(ValueError, match="runs: expected at least one"):
        jaxmpc.plot_run({}, problem)
    with pytest.raises(TypeError, match="problem: expected a jaxmpc.Problem"):
        jaxmpc.summary(runs, problem.params)
    short = runs["ideal"]._replace(us=runs["ideal"].us[:2])
    with pytest.raises(ValueError, match=r"runs\['ideal'\]: expected xs: \(T \+ 1, 2\)"):
        jaxmpc.summary({"ideal": short}, problem)
    with pytest.raises(ValueError, match="state_names, input_names: expected 2 and 1 names"):
        jaxmpc.plot_run(runs, problem, state_names=["x"])
