"""Edges a user can reach through the public API: no state constraint rows (every state bound
infinite), sizes below one, and, under `jit`, values the eager checks would have refused
(a negative or NaN `eta_w` for the paper's tube, inconsistent or non-finite input bounds).

Each runs on the native kernels and on the pure-JAX path (`native` fixture), against a
reference computed here independently (scipy's box-constrained L-BFGS-B for the QPs).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmpc

DELTA = 0.1
INF = float("inf")


def double_integrator(x, u, p):
    return jnp.array([x[0] + DELTA * x[1], x[1] + DELTA * u[0]])


A_DI = np.array([[1.0, DELTA], [0.0, 1.0]])
B_DI = np.array([[0.0], [DELTA]])


def _problem(x_bound=INF, horizon=6, **kwargs):
    b = jnp.full(2, x_bound)
    box = jaxmpc.Box(-jnp.full(2, 5.0), jnp.full(2, 5.0), -jnp.ones(1), jnp.ones(1))
    return jaxmpc.setup(
        double_integrator,
        x_ref=jnp.array([1.0, 0.0]),
        x_lower=-b,
        x_upper=b,
        u_lower=-0.5 * jnp.ones(1),
        u_upper=0.5 * jnp.ones(1),
        Q=jnp.eye(2),
        R=0.1 * jnp.eye(1),
        horizon=horizon,
        delta=DELTA,
        eta_1=1e-3,
        mismatch=0.0,
        eta_H=0.0,
        curvature=jnp.zeros(3),
        box=box,
        **kwargs,
    )


def _ocp(x0, P, N=6):
    A = jnp.broadcast_to(jnp.asarray(A_DI), (N, 2, 2))
    B = jnp.broadcast_to(jnp.asarray(B_DI), (N, 2, 1))
    model = jaxmpc.AffineModel(A, B, jnp.zeros((N, 2)))
    x_ref = jnp.broadcast_to(jnp.array([1.0, 0.0]), (N + 1, 2))
    return jaxmpc.LQOCP(
        model,
        Q=jnp.eye(2),
        R=0.1 * jnp.eye(1),
        P=jnp.asarray(P),
        x0=jnp.asarray(x0),
        x_ref=x_ref,
        u_ref=jnp.zeros((N, 1)),
        x_lower=jnp.full((N, 2), -INF),
        x_upper=jnp.full((N, 2), INF),
        u_lower=jnp.full((N, 1), -0.5),
        u_upper=jnp.full((N, 1), 0.5),
    )


def _box_qp_reference(x0, P, N=6):
    """The OCP's minimizer, independently: the cost written out in numpy over the inputs,
    minimized by scipy's L-BFGS-B within the input box."""
    optimize = pytest.importorskip("scipy.optimize")
    x_ref = np.array([1.0, 0.0])

    def cost(us):
        x, J = np.asarray(x0, float), 0.0
        for u in us:
            J += (x - x_ref) @ (x - x_ref) + 0.1 * u * u
            x = A_DI @ x + B_DI[:, 0] * u
        return J + (x - x_ref) @ P @ (x - x_ref)

    res = optimize.minimize(
        cost,
        np.zeros(N),
        method="L-BFGS-B",
        bounds=[(-0.5, 0.5)] * N,
        options=dict(ftol=1e-15, gtol=1e-12, maxiter=10_000),
    )
    return res.x


# No state rows ------------------------------------------------------------------------


def test_condense_without_state_rows(native):
    """`state_rows=()`: the condensed QP has no rows (`C: (0, N nu)`) and the cost of the
    full one; its solution is the input-box minimizer of the OCP."""
    P = np.eye(2)
    ocp = _ocp([0.0, 0.0], P)
    qp = jaxmpc.condense(ocp, ())
    far = jnp.full((6, 2), 10.0)
    full = jaxmpc.condense(ocp._replace(x_lower=-far, x_upper=far))
    assert qp.C.shape == (0, 6) and qp.l.shape == (0,) and qp.u.shape == (0,)
    np.testing.assert_allclose(qp.H, full.H, rtol=1e-12)
    np.testing.assert_allclose(qp.g, full.g, rtol=1e-12)
    sol = jax.jit(jaxmpc.solve_qp)(qp)
    assert int(sol.status) == int(jaxmpc.QPStatus.SOLVED)
    np.testing.assert_allclose(sol.z, _box_qp_reference([0.0, 0.0], P), atol=1e-6)


@pytest.fixture(scope="module")
def unbounded():
    """The double integrator with every state bound infinite (so `state_rows == ()`)."""
    return _problem()


def test_setup_without_state_rows(unbounded):
    assert unbounded.spec.state_rows == ()


@pytest.mark.slow
@pytest.mark.parametrize(
    "which, native",
    [("ideal", "native"), ("time-triggered", "native"), ("smooth", "native"),
     ("smooth", "pure-jax")],
    indirect=["native"],
)  # fmt: skip
def test_controllers_without_state_rows(native, unbounded, which):
    """Every controller's `init` and closed loop with only input bounds: SOLVED every solve,
    inputs in their bounds, the state moves to the goal; the ideal MPC's first input is the
    OCP's input-box minimizer (terminal weight `spec.lqr`'s `P`, as the controllers take it).
    The pure-JAX path once (the smooth MPC: its tightening and condensing; about 10 s a
    controller, so not every pair)."""
    spec, params = unbounded.spec, unbounded.params
    controller = {
        "ideal": lambda: jaxmpc.ideal_mpc(spec),
        "time-triggered": lambda: jaxmpc.time_triggered_mpc(spec, 2),
        "smooth": lambda: jaxmpc.smooth_mpc(spec, 2),
    }[which]()
    plant = jaxmpc.additive_plant(double_integrator, 2, 1)
    steps = 8
    w = jnp.zeros((steps, 2))
    traj = jax.jit(lambda p: jaxmpc.simulate(controller, plant, jnp.zeros(2), w, p))(params)
    solved = np.asarray(traj.info.solved)
    assert np.all(np.asarray(traj.info.status)[solved] == int(jaxmpc.OCPStatus.SOLVED))
    assert np.all(np.abs(np.asarray(traj.us)) <= 0.5 + 1e-12)
    assert float(traj.xs[-1, 0]) > 0.05
    if which == "ideal":
        P = np.asarray(spec.lqr(jnp.array([1.0, 0.0]), params.model, params.Q, params.R).P)
        np.testing.assert_allclose(traj.us[0, 0], _box_qp_reference([0.0, 0.0], P)[0], atol=1e-6)


# Sizes below one ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "sizes, name",
    [((0, 2, 1), "model.A"), ((3, 0, 1), "model.A")],
)
def test_condense_rejects_empty_sizes(native, sizes, name):
    """`N < 1` or `nx < 1` cannot be an OCP: a `ValueError` naming the argument before any
    tracing (`nu = 0` is an empty QP and is kept, see `test_native`)."""
    N, nx, nu = sizes
    A = jnp.zeros((N, nx, nx))
    ocp = jaxmpc.LQOCP(
        jaxmpc.AffineModel(A, jnp.zeros((N, nx, nu)), jnp.zeros((N, nx))),
        jnp.eye(nx), jnp.eye(nu), jnp.eye(nx), jnp.zeros(nx), jnp.zeros((N + 1, nx)),
        jnp.zeros((N, nu)), -jnp.ones((N, nx)), jnp.ones((N, nx)), -jnp.ones((N, nu)),
        jnp.ones((N, nu)),
    )  # fmt: skip
    with pytest.raises(ValueError, match=name):
        jaxmpc.condense(ocp)


@pytest.mark.parametrize(
    "nx, nu, horizon, name",
    [(0, 1, 3, "x_lower"), (2, 0, 3, "u_lower"), (2, 1, 0, "horizon")],
)
def test_setup_rejects_empty_sizes(nx, nu, horizon, name):
    with pytest.raises(ValueError, match=name):
        jaxmpc.setup(
            lambda x, u, p: x,
            x_ref=jnp.zeros(nx), x_lower=-jnp.ones(nx), x_upper=jnp.ones(nx),
            u_lower=-jnp.ones(nu), u_upper=jnp.ones(nu), Q=jnp.eye(nx), R=jnp.eye(nu),
            horizon=horizon, delta=0.1, mismatch=0.0, eta_H=0.0, curvature=jnp.zeros(3),
        )  # fmt: skip


# The native kernels' status at the command line ---------------------------------------


def test_version_prints_native_status(native, capsys):
    """`jaxmpc --version` says whether the kernels are in use, and why not."""
    from jaxmpc import cli

    with pytest.raises(SystemExit) as done:
        cli.main(["--version"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"jaxmpc {jaxmpc.__version__}\n")
    expected = "native kernels: loaded (" if native == "native" else "not in use: JAXMPC_NATIVE=0"
    assert expected in out, out


# Under jit: values the eager checks would refuse --------------------------------------

U_SAFE = 0.1
CASES = {  # name: (eta_w, u_lower, u_upper)
    "valid": (1e-3, -0.5, 0.5),
    "eta_w < 0": (-1e-3, -0.5, 0.5),
    "eta_w NaN": (float("nan"), -0.5, 0.5),
    "eta_w inf": (INF, -0.5, 0.5),
    "u_lower > u_upper": (1e-3, 0.5, -0.5),
    "u_upper NaN": (1e-3, -0.5, float("nan")),
}


@pytest.fixture(scope="module")
def bounded():
    return _problem(x_bound=5.0, horizon=4, u_safe=jnp.array([U_SAFE]))


@pytest.mark.slow
def test_paper_tube_and_input_guard_under_jit(native, bounded):
    """One jitted, vmapped closed loop of the smooth MPC with the paper's tube over the
    `CASES` (about 10 s a path). A negative or non-finite `eta_w` is TUBE_UNSETTLED at every
    solve and the plan is the fallback (it used to be SOLVED with loosened bounds); with
    inconsistent or NaN input bounds every applied input is exactly `u_safe`, flagged
    `bounds_invalid` (it used to be `clip(u, lo, hi) = hi`, outside the bounds); with valid
    values, or only a bad `eta_w`, every input is inside its bounds and every solve of the
    valid case SOLVED."""
    spec, params = bounded.spec, bounded.params
    controller = jaxmpc.smooth_mpc(spec, 2, tube="paper")
    plant = jaxmpc.additive_plant(double_integrator, 2, 1)
    eta, lo, hi = (jnp.asarray(v) for v in zip(*CASES.values(), strict=True))
    w = jnp.zeros((6, 2))

    def run(e, a, b):
        p = params._replace(eta_w=e, u_lower=a[None], u_upper=b[None])
        traj = jaxmpc.simulate(controller, plant, jnp.zeros(2), w, p)
        return traj.info, traj.us[:, 0]

    info, us = jax.tree.map(np.asarray, jax.jit(jax.vmap(run))(eta, lo, hi))
    names = list(CASES)
    solved = info.solved[0]
    status = {n: set(info.status[i][solved].tolist()) for i, n in enumerate(names)}
    SOLVED, UNSETTLED = int(jaxmpc.OCPStatus.SOLVED), int(jaxmpc.OCPStatus.TUBE_UNSETTLED)
    assert status["valid"] == {SOLVED}
    for i, n in enumerate(names):
        if n.startswith("eta_w "):
            assert status[n] == {UNSETTLED}, n
            assert np.all(info.fallback[i][solved]), n
            assert not np.any(info.bounds_invalid[i]), n
    assert not np.any(info.bounds_invalid[0])
    for i, n in enumerate(names):
        if n in ("u_lower > u_upper", "u_upper NaN"):
            assert np.all(info.bounds_invalid[i]), n
            np.testing.assert_array_equal(us[i], U_SAFE, err_msg=n)
        else:
            assert np.all(np.abs(us[i]) <= 0.5 + 1e-12), (n, us[i])


def test_safe_input_never_leaves_consistent_bounds():
    """`control.safe_input` on random inputs (huge, NaN, inf among them) and random bounds:
    inside them whenever they are consistent, `u_safe` (finite) where they are not."""
    from jaxmpc.control import safe_input

    rng = np.random.default_rng(0)
    axes = jaxmpc.MPCParams(*([None] * 11))._replace(u_lower=0, u_upper=0, u_safe=0)
    guard = jax.jit(jax.vmap(safe_input, in_axes=(0, axes)))
    n, nu = 400, 3
    u = rng.normal(size=(n, nu)) * 10.0 ** rng.integers(-2, 8, size=(n, 1))
    u[rng.random((n, nu)) < 0.1] = np.nan
    u[rng.random((n, nu)) < 0.05] = np.inf
    lo, hi = -np.abs(rng.normal(size=(n, nu))), np.abs(rng.normal(size=(n, nu)))
    swap = rng.random((n, nu)) < 0.1
    lo[swap], hi[swap] = hi[swap], lo[swap]
    lo[rng.random((n, nu)) < 0.05] = np.nan
    hi[rng.random((n, nu)) < 0.05] = -np.inf
    u_safe = rng.normal(size=(n, nu)) * 0.1
    u_safe[rng.random((n, nu)) < 0.05] = np.nan
    params = jaxmpc.MPCParams(*([None] * 11))._replace(
        u_lower=jnp.asarray(lo), u_upper=jnp.asarray(hi), u_safe=jnp.asarray(u_safe)
    )
    out, saturated, nonfinite, invalid = (np.asarray(v) for v in guard(jnp.asarray(u), params))
    consistent = np.all(np.isfinite(lo) & np.isfinite(hi) & (lo <= hi), axis=1)
    assert 50 < consistent.sum() < n - 50  # both kinds drawn
    np.testing.assert_array_equal(invalid, ~consistent)
    assert np.all(np.isfinite(out))
    inside = (out >= lo) & (out <= hi)
    assert np.all(inside[consistent])
    np.testing.assert_array_equal(out[~consistent], np.nan_to_num(u_safe[~consistent], nan=0.0))
    np.testing.assert_array_equal(nonfinite, ~np.all(np.isfinite(u), axis=1))
    assert not np.any(saturated[~consistent])
