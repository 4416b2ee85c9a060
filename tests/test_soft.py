"""Soft state constraints (`MPCSpec.soft_state_weight`, `ocp.soften`): the exact L1 penalty
against Clarabel on the penalized problem written out here, its exactness where the hard QP is
feasible, and the soft time-triggered and ideal MPC staying SOLVED where the hard ones are
INFEASIBLE."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _refs import require

import jaxmpc
from jaxmpc.ocp import SOFT_QUADRATIC, harden_solution, soften

DELTA, N = 0.1, 5
WEIGHT = 100.0


def _condensed(v0):
    """The double integrator's condensed OCP from `(0, v0)` towards position 2 with
    `|v| <= 0.5`, `|u| <= 1` (`N = 5`): infeasible for `v0 > 0.6` (one sample of braking at
    `u = -1` takes off 0.1)."""
    A = jnp.broadcast_to(jnp.array([[1.0, DELTA], [0.0, 1.0]]), (N, 2, 2))
    B = jnp.broadcast_to(jnp.array([[0.0], [DELTA]]), (N, 2, 1))
    ocp = jaxmpc.LQOCP(
        jaxmpc.AffineModel(A, B, jnp.zeros((N, 2))),
        Q=jnp.diag(jnp.array([10.0, 0.1])), R=0.1 * jnp.eye(1), P=jnp.eye(2),
        x0=jnp.array([0.0, v0]), x_ref=jnp.broadcast_to(jnp.array([2.0, 0.0]), (N + 1, 2)),
        u_ref=jnp.zeros((N, 1)), x_lower=jnp.broadcast_to(jnp.array([-5.0, -0.5]), (N, 2)),
        x_upper=jnp.broadcast_to(jnp.array([5.0, 0.5]), (N, 2)), u_lower=-jnp.ones((N, 1)),
        u_upper=jnp.ones((N, 1)),
    )  # fmt: skip
    return jaxmpc.condense(ocp)


def _clarabel_penalized(qp, weight):
    """`min 1/2 z'Hz + g'z + weight sum(v) + mu/2 ||v||^2` over `(z, v)`, `v >= 0`,
    `v >= C z - u`, `v >= l - C z`, `lb <= z <= ub`, by Clarabel: `(z, v, status)`."""
    clarabel = require("clarabel")
    sp = require("scipy.sparse")
    H, g, C, l, u, lb, ub = (np.asarray(a) for a in qp)
    n, m = g.size, l.size
    P = np.zeros((n + m, n + m))
    P[:n, :n], P[n:, n:] = H, SOFT_QUADRATIC * weight * np.eye(m)
    q = np.concatenate([g, np.full(m, weight)])
    I, Z = np.eye(m), np.zeros((n, m))
    rows = [np.hstack([C, -I]), np.hstack([-C, -I]), np.hstack([np.zeros((m, n)), -I])]
    rows += [np.hstack([np.eye(n), Z]), np.hstack([-np.eye(n), Z])]
    A = np.vstack(rows)
    b = np.concatenate([u, -l, np.zeros(m), ub, -lb])
    keep = np.isfinite(b)
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-12
    solver = clarabel.DefaultSolver(
        sp.csc_matrix(np.triu(P)), q, sp.csc_matrix(A[keep]), b[keep],
        [clarabel.NonnegativeConeT(int(keep.sum()))], settings,
    )  # fmt: skip
    sol = solver.solve()
    return np.asarray(sol.x[:n]), np.asarray(sol.x[n:]), str(sol.status)


def _assert_multipliers(qp, z, y, y_box, tol=1e-7):
    """`(y, y_box)` are KKT multipliers of `qp` at `z`: stationarity, a positive multiplier
    only on an active upper side, a negative one only on an active lower side."""
    H, g, C, l, u, lb, ub = (np.asarray(a) for a in qp)
    z, y, y_box = (np.asarray(a) for a in (z, y, y_box))
    np.testing.assert_allclose(H @ z + g + C.T @ y + y_box, 0.0, atol=tol)
    for value, lower, upper, mult in ((C @ z, l, u, y), (z, lb, ub, y_box)):
        assert np.all((mult <= tol) | (np.abs(value - upper) <= tol))
        assert np.all((mult >= -tol) | (np.abs(value - lower) <= tol))


@pytest.mark.parametrize("v0", [0.3, 1.2, -1.2])
def test_soft_qp_is_the_penalized_problem(native, v0):
    """From `v = 0.3` the hard QP is feasible with active velocity rows; from `v = 1.2` it is
    PRIMAL_INFEASIBLE (no braking brings `v` under 0.5 at once), from `v = -1.2` the same on the
    lower rows. The soft QP is SOLVED in each,
    its `z` and slacks Clarabel's of the penalized problem; where the hard one is feasible and
    `WEIGHT` exceeds its multipliers it is the hard solution (exactness)."""
    qp = _condensed(v0)
    solve = jax.jit(jaxmpc.solve_qp)
    hard = solve(qp)
    soft = solve(soften(qp, WEIGHT))
    assert int(soft.status) == int(jaxmpc.QPStatus.SOLVED)
    z, v, status = _clarabel_penalized(qp, WEIGHT)
    assert status == "Solved"
    n = qp.g.size
    np.testing.assert_allclose(soft.z[:n], z, atol=1e-7)
    np.testing.assert_allclose(soft.z[n:], v, atol=1e-7)
    back = harden_solution(soft, n)
    assert back.z.shape == (n,) and back.y.shape == qp.l.shape and back.y_box.shape == (n,)
    if abs(v0) < 0.5:
        assert int(hard.status) == int(jaxmpc.QPStatus.SOLVED)
        assert 0 < float(jnp.max(jnp.abs(hard.y))) < WEIGHT  # active rows, exact weight
        np.testing.assert_allclose(back.z, hard.z, atol=1e-7)
        # rows 1, 3, 5 and the first inputs are active together (no LICQ): the multipliers
        # are not unique, so each set is checked to be multipliers of the hard QP
        for sol in (hard, back):
            _assert_multipliers(qp, back.z, sol.y, sol.y_box)
        np.testing.assert_allclose(soft.z[n:], 0.0, atol=1e-9)
    else:
        assert int(hard.status) == int(jaxmpc.QPStatus.PRIMAL_INFEASIBLE)
        assert float(np.max(v)) > 0.1  # the penalty is paid


def double_integrator(x, u, p):
    return jnp.array([x[0] + DELTA * x[1], x[1] + DELTA * u[0]])


@pytest.mark.slow
def test_soft_baselines_stay_solved():
    """A double integrator driven to the edge of its velocity bound (`|v| <= 0.5`): the hard
    time-triggered MPC (delay 4) lets the late plans push `v` to 0.9 and its OCPs become
    PRIMAL_INFEASIBLE; the soft one solves every OCP. A push of the velocity out of its bound
    (a fault at sample 3): the soft ideal MPC solves every OCP and brings it back inside."""
    problem = jaxmpc.setup(
        double_integrator, x_ref=jnp.array([1.0, 0.0]), x_lower=jnp.array([-2.0, -0.5]),
        x_upper=jnp.array([1.05, 0.5]), u_lower=-jnp.ones(1), u_upper=jnp.ones(1),
        Q=jnp.diag(jnp.array([10.0, 0.1])), R=0.01 * jnp.eye(1), horizon=8, delta=DELTA,
        eta_1=1e-3, mismatch=0.0, eta_H=0.0, curvature=jnp.zeros(3),
    )  # fmt: skip
    plant = jaxmpc.additive_plant(double_integrator, 2, 1)
    x0, T = jnp.array([-1.0, 0.0]), 24
    SOLVED, INFEASIBLE = int(jaxmpc.OCPStatus.SOLVED), int(jaxmpc.OCPStatus.PRIMAL_INFEASIBLE)

    def statuses(controller, w, faults=None):
        def run(p):
            return jaxmpc.simulate(controller, plant, x0, w, p, faults=faults)

        traj = jax.jit(run)(problem.params)
        info = traj.info
        return set(np.asarray(info.status)[np.asarray(info.solved)].tolist()), traj

    soft_spec = problem.spec._replace(soft_state_weight=1e3)
    w = jnp.zeros((T, 2))
    hard, _ = statuses(jaxmpc.time_triggered_mpc(problem.spec, 4), w)
    soft, traj = statuses(jaxmpc.time_triggered_mpc(soft_spec, 4), w)
    assert INFEASIBLE in hard
    assert soft == {SOLVED}
    assert float(jnp.max(traj.xs[:, 1])) > 0.5  # the soft one too leaves the bound
    push = w.at[3, 1].set(0.3)  # after three samples at v ~ 0.3..0.5: v ~ 0.8
    soft, traj = statuses(jaxmpc.ideal_mpc(soft_spec), push)
    assert soft == {SOLVED}
    assert float(jnp.max(traj.xs[:, 1])) > 0.5 and float(jnp.abs(traj.xs[-1, 1])) <= 0.5
