"""Bad inputs across the public API: each raises a clear TypeError/ValueError naming the argument.

Every case is checked for the exception type and for the argument's name in the message.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmpc
from jaxmpc.arm import model as arm
from jaxmpc.arm import tasks
from jaxmpc.control import StepFault
from jaxmpc.plants.analytic import analytic_arm_plant
from jaxmpc.simulate import no_faults

# One worker runs this module: its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("test_bad_inputs")

HORIZON = 5


@pytest.fixture(scope="module")
def ctx():
    task = tasks.reaching_task(8, HORIZON)
    setup = tasks.arm_setup(task.reference, horizon=HORIZON, bound_samples=100)
    plant = analytic_arm_plant(arm.PAPER_DELTA)
    controller = jaxmpc.smooth_mpc(setup.spec, 2)
    guess_us = jnp.zeros((HORIZON, arm.NU))
    x0 = jnp.asarray(task.x0)
    guess = jaxmpc.Prediction(
        jaxmpc.rollout(setup.spec.model, x0, guess_us, setup.params.model), guess_us
    )
    return dict(task=task, setup=setup, plant=plant, controller=controller, x0=x0, guess=guess)


def _ocp(**changes):
    N, nx, nu = 3, 2, 1
    A = jnp.broadcast_to(jnp.array([[1.0, 0.1], [0.0, 1.0]]), (N, nx, nx))
    B = jnp.broadcast_to(jnp.array([[0.0], [0.1]]), (N, nx, nu))
    ocp = jaxmpc.LQOCP(
        model=jaxmpc.AffineModel(A, B, jnp.zeros((N, nx))),
        Q=jnp.eye(nx),
        R=jnp.eye(nu),
        P=jnp.eye(nx),
        x0=jnp.ones(nx),
        x_ref=jnp.zeros((N + 1, nx)),
        u_ref=jnp.zeros((N, nu)),
        x_lower=-jnp.ones((N, nx)) * 10,
        x_upper=jnp.ones((N, nx)) * 10,
        u_lower=-jnp.ones((N, nu)),
        u_upper=jnp.ones((N, nu)),
    )
    model = changes.pop("model", None)
    if model is not None:
        ocp = ocp._replace(model=ocp.model._replace(**model))
    return ocp._replace(**changes)


def _params(c, **changes):
    return c["setup"].params._replace(**changes)


def _init(c, x0=None, **changes):
    x0 = c["x0"] if x0 is None else x0
    return c["controller"].init(x0, _params(c, **changes))


def _spec(c, **changes):
    return c["setup"].spec._replace(**changes)


def _ref(c):
    return np.asarray(c["task"].reference)


def _bad_reference_far(c):
    ref = _ref(c).copy()
    ref[3, :2] = (100.0, 100.0)
    return ref


def _bad_reference_angles(c):
    ref = _ref(c).copy()
    ref[2, 2] += 0.3
    return ref


def _sim(c, x0=None, w=None, faults=None, controller=None):
    w = jnp.zeros((4, arm.NX)) if w is None else w
    controller = c["controller"] if controller is None else controller
    x0 = c["x0"] if x0 is None else x0
    return jaxmpc.simulate(controller, c["plant"], x0, w, c["setup"].params, faults=faults)


def _outside(c):
    return c["x0"].at[2].set(3.5)  # th1 above pi


def _step(c, x, fault=None):
    state = c["controller"].init(c["x0"], c["setup"].params)
    return c["controller"].step(state, x, c["setup"].params, fault)


def _qp(**changes):
    n = 3
    qp = jaxmpc.QP(
        jnp.eye(n),
        jnp.ones(n),
        jnp.ones((1, n)),
        -jnp.ones(1),
        jnp.ones(1),
        -jnp.ones(n),
        jnp.ones(n),
    )
    return qp._replace(**changes)


def _box(**changes):
    box = jaxmpc.Box(-jnp.ones(2), jnp.ones(2), -jnp.ones(1), jnp.ones(1))
    return box._replace(**changes)


def _F(x, u, p):
    return x + 0.1 * jnp.concatenate([u, u])


KEY = jax.random.key(0)
ACL = jnp.broadcast_to(jnp.eye(2), (4, 2, 2))

# (id, call(ctx), exception, substrings that the message must contain)
CASES = [
    # tasks.arm_setup
    (
        "setup-reference-shape",
        lambda c: tasks.arm_setup(np.zeros((4, 3))),
        ValueError,
        ["reference"],
    ),
    ("setup-reference-nan", lambda c: tasks.arm_setup(_ref(c) * np.nan), ValueError, ["reference"]),
    (
        "setup-reference-unreachable",
        lambda c: tasks.arm_setup(_bad_reference_far(c)),
        ValueError,
        ["reference[3]", "reach"],
    ),
    (
        "setup-reference-inconsistent",
        lambda c: tasks.arm_setup(_bad_reference_angles(c)),
        ValueError,
        ["reference[2]", "inconsistent"],
    ),
    ("setup-eta1-negative", lambda c: tasks.arm_setup(_ref(c), eta_1=-1.0), ValueError, ["eta_1"]),
    ("setup-horizon-zero", lambda c: tasks.arm_setup(_ref(c), horizon=0), ValueError, ["horizon"]),
    ("setup-delta-negative", lambda c: tasks.arm_setup(_ref(c), delta=-0.1), ValueError, ["delta"]),
    ("setup-dtype-int", lambda c: tasks.arm_setup(_ref(c), dtype=jnp.int32), TypeError, ["dtype"]),
    (
        "setup-samples-zero",
        lambda c: tasks.arm_setup(_ref(c), bound_samples=0),
        ValueError,
        ["bound_samples"],
    ),
    (
        "setup-lengths-negative",
        lambda c: tasks.arm_setup(_ref(c), lengths=(1.0, -1.0, 1.0)),
        ValueError,
        ["lengths"],
    ),
    ("reaching-steps-zero", lambda c: jaxmpc.reaching_task(0), ValueError, ["steps"]),
    (
        "tracking-duration-negative",
        lambda c: jaxmpc.tracking_task(10, 5, duration=-1.0),
        ValueError,
        ["duration"],
    ),
    # controllers
    ("smooth-delay-zero", lambda c: jaxmpc.smooth_mpc(c["setup"].spec, 0), ValueError, ["delay"]),
    (
        "smooth-delay-above-horizon",
        lambda c: jaxmpc.smooth_mpc(c["setup"].spec, HORIZON + 1),
        ValueError,
        ["delay"],
    ),
    (
        "time-triggered-delay-float",
        lambda c: jaxmpc.time_triggered_mpc(c["setup"].spec, 2.5),
        TypeError,
        ["delay"],
    ),
    (
        "smooth-tube-unknown",
        lambda c: jaxmpc.smooth_mpc(c["setup"].spec, 2, "ball"),
        ValueError,
        ["tube"],
    ),
    ("ideal-spec-type", lambda c: jaxmpc.ideal_mpc({"horizon": 5}), TypeError, ["spec"]),
    (
        "spec-horizon-zero",
        lambda c: jaxmpc.ideal_mpc(_spec(c, horizon=0)),
        ValueError,
        ["spec.horizon"],
    ),
    (
        "spec-state-rows",
        lambda c: jaxmpc.ideal_mpc(_spec(c, state_rows=(2, 7))),
        ValueError,
        ["spec.state_rows"],
    ),
    ("init-x0-shape", lambda c: _init(c, jnp.zeros(3)), ValueError, ["x0"]),
    (
        "init-x0-outside-bounds",
        lambda c: _init(c, _outside(c)),
        ValueError,
        ["x0[2]", "x_upper[2]"],
    ),
    ("init-x0-nan", lambda c: _init(c, c["x0"].at[0].set(jnp.nan)), ValueError, ["x0"]),
    (
        "init-Q-indefinite",
        lambda c: _init(c, Q=-jnp.eye(5)),
        ValueError,
        ["params.Q", "semidefinite"],
    ),
    (
        "init-R-singular",
        lambda c: _init(c, R=jnp.zeros((3, 3))),
        ValueError,
        ["params.R", "definite"],
    ),
    (
        "init-x-bounds-crossed",
        lambda c: _init(c, x_lower=c["setup"].params.x_upper + 1.0),
        ValueError,
        ["params.x_lower"],
    ),
    (
        "init-u-lower-nan",
        lambda c: _init(c, u_lower=jnp.full(3, jnp.nan)),
        ValueError,
        ["params.u_lower"],
    ),
    (
        "init-reference-width",
        lambda c: _init(c, reference=jnp.zeros((4, 3))),
        ValueError,
        ["params.reference"],
    ),
    (
        "init-eta-w-negative",
        lambda c: _init(c, eta_w=jnp.asarray(-1.0)),
        ValueError,
        ["params.eta_w"],
    ),
    ("init-params-type", lambda c: c["controller"].init(c["x0"], dict(Q=1)), TypeError, ["params"]),
    ("step-x-shape", lambda c: _step(c, jnp.zeros(4)), ValueError, ["x"]),
    ("step-fault-type", lambda c: _step(c, c["x0"], fault=(True, False)), TypeError, ["fault"]),
    (
        "step-fault-shape",
        lambda c: _step(c, c["x0"], StepFault(jnp.zeros(2, bool), False)),
        ValueError,
        ["fault.overrun"],
    ),
    # simulate
    (
        "simulate-controller-type",
        lambda c: _sim(c, controller=lambda s: s),
        TypeError,
        ["controller"],
    ),
    (
        "simulate-disturbances-shape",
        lambda c: _sim(c, w=jnp.zeros((4, 3))),
        ValueError,
        ["disturbances"],
    ),
    (
        "simulate-disturbances-nan",
        lambda c: _sim(c, w=jnp.full((4, 5), jnp.nan)),
        ValueError,
        ["disturbances"],
    ),
    (
        "simulate-x0-outside-bounds",
        lambda c: _sim(c, x0=_outside(c)),
        ValueError,
        ["x0[2]", "x_upper[2]"],
    ),
    (
        "simulate-faults-length",
        lambda c: _sim(c, faults=no_faults(3)),
        ValueError,
        ["faults.overrun"],
    ),
    ("simulate-faults-type", lambda c: _sim(c, faults={"overrun": 1}), TypeError, ["faults"]),
    (
        "simulate-faults-scale-negative",
        lambda c: _sim(c, faults=no_faults(4)._replace(disturbance_scale=-jnp.ones(4))),
        ValueError,
        ["faults.disturbance_scale"],
    ),
    (
        "disturbance-eta-negative",
        lambda c: jaxmpc.sample_disturbance(KEY, "sphere", -1.0, 4, 5),
        ValueError,
        ["eta_1"],
    ),
    (
        "disturbance-kind",
        lambda c: jaxmpc.sample_disturbance(KEY, "gauss", 0.1, 4, 5),
        ValueError,
        ["kind"],
    ),
    # mpc
    (
        "ocp-guess-shape",
        lambda c: jaxmpc.solve_linear_ocp(
            c["setup"].spec,
            c["setup"].params,
            c["x0"],
            c["guess"]._replace(xs=jnp.zeros((3, 5))),
            0,
            jnp.zeros((5, 5)),
            jnp.zeros((5, 3)),
        ),
        ValueError,
        ["guess.xs"],
    ),
    (
        "ocp-tightening-negative",
        lambda c: jaxmpc.solve_nonlinear_ocp(
            c["setup"].spec, c["setup"].params, c["x0"], c["guess"], 0, -jnp.ones((5, 5))
        ),
        ValueError,
        ["x_tight"],
    ),
    (
        "ocp-x0-nan",
        lambda c: jaxmpc.solve_nonlinear_ocp(
            c["setup"].spec, c["setup"].params, c["x0"] * jnp.nan, c["guess"], 0
        ),
        ValueError,
        ["x0"],
    ),
    # ocp
    (
        "condense-Q-indefinite",
        lambda c: jaxmpc.condense(_ocp(Q=-jnp.eye(2))),
        ValueError,
        ["ocp.Q"],
    ),
    (
        "condense-R-zero",
        lambda c: jaxmpc.condense(_ocp(R=jnp.zeros((1, 1)))),
        ValueError,
        ["ocp.R"],
    ),
    (
        "condense-P-indefinite",
        lambda c: jaxmpc.condense(_ocp(P=jnp.diag(jnp.array([1.0, -1.0])))),
        ValueError,
        ["ocp.P"],
    ),
    (
        "condense-u-bounds-crossed",
        lambda c: jaxmpc.condense(_ocp(u_lower=jnp.ones((3, 1)) * 2)),
        ValueError,
        ["ocp.u_lower"],
    ),
    ("condense-state-rows", lambda c: jaxmpc.condense(_ocp(), (0, 5)), ValueError, ["state_rows"]),
    (
        "condense-A-nan",
        lambda c: jaxmpc.condense(_ocp(model=dict(A=jnp.full((3, 2, 2), jnp.nan)))),
        ValueError,
        ["ocp.model.A"],
    ),
    ("condense-x0-shape", lambda c: jaxmpc.condense(_ocp(x0=jnp.ones(3))), ValueError, ["x0"]),
    ("expand-z-shape", lambda c: jaxmpc.expand(_ocp(), jnp.zeros(4)), ValueError, ["z"]),
    # linearize / dynamics
    (
        "linearize-F",
        lambda c: jaxmpc.linearize("F", jnp.zeros(2), jnp.zeros(1), None),
        TypeError,
        ["F"],
    ),
    (
        "linearize-x-2d",
        lambda c: jaxmpc.linearize(_F, jnp.zeros((2, 2)), jnp.zeros(1), None),
        ValueError,
        ["x"],
    ),
    (
        "linearize-trajectory-stages",
        lambda c: jaxmpc.linearize_trajectory(_F, jnp.zeros((3, 2)), jnp.zeros((4, 1)), None),
        ValueError,
        ["xs", "us"],
    ),
    (
        "rollout-us-1d",
        lambda c: jaxmpc.rollout(_F, jnp.zeros(2), jnp.zeros(3), None),
        ValueError,
        ["us"],
    ),
    ("euler-f", lambda c: jaxmpc.euler(None, 0.1), TypeError, ["f"]),
    ("rk4-delta", lambda c: jaxmpc.rk4(lambda x, u, p: x, 0.0), ValueError, ["delta"]),
    (
        "rk4-substeps",
        lambda c: jaxmpc.rk4(lambda x, u, p: x, 0.1, substeps=0),
        ValueError,
        ["substeps"],
    ),
    # bounds
    (
        "hessian-box-crossed",
        lambda c: jaxmpc.hessian_bound(_F, None, _box(x_lower=jnp.ones(2) * 2), KEY, 10),
        ValueError,
        ["box.x_lower"],
    ),
    ("hessian-key", lambda c: jaxmpc.hessian_bound(_F, None, _box(), 3, 10), TypeError, ["key"]),
    (
        "lipschitz-samples",
        lambda c: jaxmpc.lipschitz_constants(_F, None, _box(), KEY, 0),
        ValueError,
        ["samples"],
    ),
    (
        "mismatch-model",
        lambda c: jaxmpc.mismatch_bound(_F, 1.0, None, _box(), KEY, 10),
        TypeError,
        ["F_model"],
    ),
    (
        "taylor-negative",
        lambda c: jaxmpc.taylor_remainder_bound(-1.0, 0.1, 0.1),
        ValueError,
        ["eta_H"],
    ),
    (
        "total-disturbance-nan",
        lambda c: jaxmpc.total_disturbance(0.1, float("nan")),
        ValueError,
        ["eta_2"],
    ),
    (
        "paper-bound-negative",
        lambda c: jaxmpc.paper_linearization_bound(0.0, 1.0, -1.0, 1.0, 0.1, 0.1),
        ValueError,
        ["l1"],
    ),
    # tube
    (
        "robust-Acl-2d",
        lambda c: jaxmpc.robust_tube(jnp.eye(2), 0.1, 1.0, 1.0),
        ValueError,
        ["Acl"],
    ),
    (
        "robust-eta-negative",
        lambda c: jaxmpc.robust_tube(ACL, -0.1, 1.0, 1.0),
        ValueError,
        ["eta_w"],
    ),
    (
        "robust-K-norm-negative",
        lambda c: jaxmpc.robust_tube(ACL, 0.1, 1.0, -1.0),
        ValueError,
        ["K_norm"],
    ),
    (
        "norm-radius-projection",
        lambda c: jaxmpc.norm_radius(ACL, 0.1, jnp.ones((1, 3))),
        ValueError,
        ["projection"],
    ),
    (
        "support-directions",
        lambda c: jaxmpc.support_tightening(ACL, 0.1, jnp.ones(2)),
        ValueError,
        ["directions"],
    ),
    ("paper-radius-eta", lambda c: jaxmpc.paper_radius(0.9, -0.1, 3), ValueError, ["eta"]),
    (
        "curvature-blocks",
        lambda c: jaxmpc.closed_loop_curvature(jnp.ones(2), 1.0),
        ValueError,
        ["blocks"],
    ),
    # qp (its own validation)
    (
        "qp-bounds-crossed",
        lambda c: jaxmpc.solve_qp(_qp(lb=jnp.ones(3) * 2)),
        ValueError,
        ["qp.lb"],
    ),
    ("qp-H-shape", lambda c: jaxmpc.solve_qp(_qp(H=jnp.eye(2))), ValueError, ["qp.H"]),
]


def test_enough_cases_over_the_public_api():
    assert len(CASES) >= 30
    assert len({case[0] for case in CASES}) == len(CASES)


@pytest.mark.parametrize(("name", "call", "error", "names"), CASES, ids=[c[0] for c in CASES])
def test_bad_input_raises_naming_the_argument(ctx, name, call, error, names):
    with pytest.raises(error) as info:
        call(ctx)
    message = str(info.value)
    for part in names:
        assert part in message, f"{name}: {part!r} not in {message!r}"


def test_checks_do_not_break_jit_or_vmap(ctx):
    # Value checks are skipped on tracers: the same calls trace under jit and vmap.
    lam = jnp.array([0.5, 0.9, 1.0])
    r = jax.jit(jax.vmap(lambda l: jaxmpc.paper_radius(l, 0.1, 3)))(lam)
    assert np.all(np.isfinite(np.asarray(r)))
    tube = jax.jit(lambda eta: jaxmpc.robust_tube(ACL, eta, 1.0, 1.0))(0.01)
    assert tube.radius.shape == (5,) and bool(tube.settled)
    # Under jit a value check cannot raise: an invalid bound is reported, never a radius.
    for eta_w in (-0.1, jnp.nan, jnp.inf):
        bad = jax.jit(lambda eta: jaxmpc.robust_tube(ACL, eta, 1.0, 1.0))(eta_w)
        assert not bool(bad.settled) and not np.any(np.isnan(np.asarray(bad.radius)))
    qp = jax.jit(lambda ocp: jaxmpc.condense(ocp))(_ocp())
    assert qp.H.shape == (3, 3)
