"""The JAX DARE against scipy, across jit/vmap/float32, and the arm's reduced LQR."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jaxmpc.arm import model as arm
from jaxmpc.solvers import lqr
from jaxmpc.solvers.lqr import RiccatiStatus, reduced_lqr, solve_dare

DELTA = arm.PAPER_DELTA
PARAMS = arm.ArmParams(jnp.asarray(arm.PAPER_LENGTHS, jnp.float64))


def _system(seed, nx, nu, scale=1.0):
    rng = np.random.default_rng(seed)
    A = scale * rng.normal(size=(nx, nx)) / np.sqrt(nx)  # often unstable
    B = rng.normal(size=(nx, nu))
    M = rng.normal(size=(nx, nx))
    Q = M @ M.T / nx + 0.1 * np.eye(nx)
    N = rng.normal(size=(nu, nu))
    R = N @ N.T / nu + 0.5 * np.eye(nu)
    return A, B, Q, R


def _gain(A, B, R, P):
    return -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


SIZES = [(1, 1), (2, 1), (3, 2), (4, 3), (6, 2), (8, 3)]


@pytest.mark.parametrize(("nx", "nu"), SIZES)
def test_solve_dare_equals_scipy(nx, nu):
    solve = jax.jit(solve_dare)
    for seed in range(4):  # 24 systems in all
        A, B, Q, R = _system(100 * nx + 10 * nu + seed, nx, nu, scale=1.3)
        P_ref = scipy.linalg.solve_discrete_are(A, B, Q, R)
        sol = solve(A, B, Q, R)
        assert int(sol.status) == RiccatiStatus.SOLVED
        rel = np.linalg.norm(np.asarray(sol.P) - P_ref) / np.linalg.norm(P_ref)
        assert rel <= 1e-9
        K_ref = _gain(A, B, R, P_ref)
        np.testing.assert_allclose(sol.K, K_ref, rtol=1e-8, atol=1e-10 * np.abs(K_ref).max())
        rho = np.max(np.abs(np.linalg.eigvals(A + B @ np.asarray(sol.K))))
        assert rho < 1.0 and float(sol.closed_loop_norm) < 1.0
        assert float(sol.residual) <= 1e-11


def test_solve_dare_under_jit_and_vmap():
    systems = [_system(s, 4, 2, scale=1.2) for s in range(8)]
    A, B, Q, R = (jnp.asarray(np.stack(v)) for v in zip(*systems, strict=True))
    batched = jax.jit(jax.vmap(solve_dare))(A, B, Q, R)
    jitted = jax.jit(solve_dare)
    for i, (a, b, q, r) in enumerate(systems):
        single = jitted(a, b, q, r)
        P_ref = scipy.linalg.solve_discrete_are(a, b, q, r)
        np.testing.assert_allclose(batched.P[i], P_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(single.P, P_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(batched.K[i], single.K, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(batched.status, 0)


def test_solve_dare_float32():
    A, B, Q, R = (v.astype(np.float32) for v in _system(7, 3, 2))
    sol = solve_dare(A, B, Q, R)
    assert sol.P.dtype == jnp.float32 and sol.K.dtype == jnp.float32
    assert int(sol.status) == RiccatiStatus.SOLVED
    P_ref = scipy.linalg.solve_discrete_are(*(v.astype(np.float64) for v in (A, B, Q, R)))
    np.testing.assert_allclose(sol.P, P_ref, rtol=1e-4, atol=1e-5)


def test_arm_five_state_model_is_not_stabilizable():
    # At u = 0 the Euler/RK4 linearization is A = I5, B = delta [J; I]: the two position modes
    # (eigenvalue 1) are uncontrollable, so there is no stabilizing solution.
    theta = jnp.asarray([2.0, 1.0, 0.5])
    J = np.asarray(arm.position_jacobian(theta, PARAMS))
    A, B = np.eye(5), DELTA * np.concatenate([J, np.eye(3)])
    Q, R = arm.paper_weights()
    # Rank test: the controllability matrix [B, AB, ...] = [B, B, ...] has rank 3 < 5.
    assert np.linalg.matrix_rank(np.hstack([B] * 5)) == 3
    sol = solve_dare(A, B, Q, R)
    assert int(sol.status) == RiccatiStatus.NOT_STABILIZABLE
    np.testing.assert_array_equal(sol.P, 0.0)
    np.testing.assert_array_equal(sol.K, 0.0)
    # scipy either raises or returns something that is not a stabilizing DARE solution.
    try:
        X = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError):
        return
    K = _gain(A, B, R, X)
    residual = np.abs(A.T @ X @ A + A.T @ X @ B @ K + Q - X).max()
    rho = np.max(np.abs(np.linalg.eigvals(A + B @ K)))
    assert (
        residual > 1e-6 * max(1.0, np.abs(X).max())
        or rho >= 1.0 - 1e-9
        or not np.all(np.isfinite(X))
    )


def test_stabilizable_but_uncontrollable_and_unit_circle_cases():
    R = np.eye(1)
    # A stable uncontrollable mode (0.5): stabilizable, scipy's solution.
    A, B, Q = np.diag([0.5, 2.0]), np.array([[0.0], [1.0]]), np.eye(2)
    sol = solve_dare(A, B, Q, R)
    assert int(sol.status) == RiccatiStatus.SOLVED
    np.testing.assert_allclose(sol.P, scipy.linalg.solve_discrete_are(A, B, Q, R), atol=1e-12)
    # A controllable double integrator (eigenvalues on the unit circle).
    A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])
    sol = solve_dare(A, B, Q, R)
    assert int(sol.status) == RiccatiStatus.SOLVED
    np.testing.assert_allclose(sol.P, scipy.linalg.solve_discrete_are(A, B, Q, R), rtol=1e-10)
    # An uncontrollable mode on the unit circle: no stabilizing solution.
    A, B = np.diag([1.0, 0.5]), np.array([[0.0], [1.0]])
    sol = solve_dare(A, B, np.diag([0.0, 1.0]), R)
    assert int(sol.status) == RiccatiStatus.NOT_STABILIZABLE


def test_psd_q_with_undetectable_unstable_mode_is_reported_not_solved():
    # The doubling iteration needs (A, Q^1/2) detectable (documented). Here Q = 0 hides an
    # unstable mode: the iteration converges to the non-stabilizing P = 0, and the status must
    # say so rather than claim a solution. scipy finds the stabilizing P by a Schur method.
    A = np.array([[1.2, 1.0], [0.0, 0.5]])
    B = np.array([[1.0], [0.3]])
    assert np.linalg.matrix_rank(np.hstack([B, A @ B])) == 2  # controllable
    Q, R = np.zeros((2, 2)), np.eye(1)
    P_ref = scipy.linalg.solve_discrete_are(A, B, Q, R)
    assert np.max(np.abs(np.linalg.eigvals(A + B @ _gain(A, B, R, P_ref)))) < 1.0
    sol = solve_dare(A, B, Q, R)
    assert int(sol.status) == RiccatiStatus.NOT_STABILIZABLE
    assert float(sol.closed_loop_norm) >= 1.0
    # With the mode made visible (Q > 0) the same system is solved to scipy's accuracy.
    Q = 1e-3 * np.eye(2)
    sol = solve_dare(A, B, Q, R)
    assert int(sol.status) == RiccatiStatus.SOLVED
    np.testing.assert_allclose(sol.P, scipy.linalg.solve_discrete_are(A, B, Q, R), rtol=1e-9)


def test_joint_space_lqr():
    theta = jnp.asarray([2.0, 1.0, 0.5])
    Q, R = arm.paper_weights()
    sol = arm.joint_space_lqr(theta, PARAMS, jnp.asarray(Q), jnp.asarray(R), DELTA)
    assert int(sol.status) == RiccatiStatus.SOLVED
    P, K = np.asarray(sol.P), np.asarray(sol.K)
    assert P.shape == (5, 5) and K.shape == (3, 5)
    eig = np.linalg.eigvalsh(P)
    assert eig.min() >= -1e-12 and np.sum(eig > 1e-9) == 3  # PSD of rank 3
    np.testing.assert_array_equal(P[:2], 0.0)
    np.testing.assert_array_equal(K[:, :2], 0.0)  # acts on the angles only
    # Reduced problem th+ = th + delta u with weight T'QT: Riccati residual and scipy.
    T = np.concatenate([np.asarray(arm.position_jacobian(theta, PARAMS)), np.eye(3)])
    Ar, Br, Qr = np.eye(3), DELTA * np.eye(3), T.T @ Q @ T
    Pr, Kr = P[2:, 2:], K[:, 2:]
    residual = Ar.T @ Pr @ Ar - Ar.T @ Pr @ Br @ np.linalg.solve(R + Br.T @ Pr @ Br, Br.T @ Pr @ Ar)
    residual += Qr - Pr
    assert np.abs(residual).max() <= 1e-12 * np.abs(Pr).max()
    np.testing.assert_allclose(Pr, scipy.linalg.solve_discrete_are(Ar, Br, Qr, R), rtol=1e-10)
    np.testing.assert_allclose(Kr, _gain(Ar, Br, R, Pr), rtol=1e-10)
    assert np.max(np.abs(np.linalg.eigvals(np.eye(3) + DELTA * Kr))) < 1.0
    # Under jit and vmap over angles as well.
    thetas = jnp.asarray([[2.0, 1.0, 0.5], [2.5, 0.3, 1.2]])
    batch = jax.jit(jax.vmap(lambda t: arm.joint_space_lqr(t, PARAMS, Q, R, DELTA)))(thetas)
    np.testing.assert_allclose(batch.P[0], P, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(batch.status, 0)


def test_reduced_lqr_lift_identities():
    rng = np.random.default_rng(5)
    nx, nr, nu = 5, 3, 2
    T = rng.normal(size=(nx, nr))
    S = np.linalg.pinv(T)  # a left inverse: S T = I
    np.testing.assert_allclose(S @ T, np.eye(nr), atol=1e-12)
    A = rng.normal(size=(nx, nx))
    B = rng.normal(size=(nx, nu))
    Q, R = np.eye(nx), np.eye(nu)
    sol = reduced_lqr(A, B, Q, R, T, S)
    Ar, Br, Qr = S @ A @ T, S @ B, T.T @ Q @ T
    Pr = scipy.linalg.solve_discrete_are(Ar, Br, Qr, R)
    Kr = _gain(Ar, Br, R, Pr)
    assert int(sol.status) == RiccatiStatus.SOLVED
    np.testing.assert_allclose(sol.P, S.T @ Pr @ S, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(sol.K, Kr @ S, rtol=1e-9, atol=1e-11)
    # Lift identities: T' P T = P_r and K T = K_r.
    np.testing.assert_allclose(T.T @ np.asarray(sol.P) @ T, Pr, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(sol.K) @ T, Kr, rtol=1e-9, atol=1e-11)
    with pytest.raises(ValueError, match="T must be"):
        reduced_lqr(A, B, Q, R, T, S.T)


def test_solve_dare_rejects_bad_shapes():
    A, B, Q, R = _system(0, 3, 2)
    with pytest.raises(ValueError, match="A must be a square"):
        solve_dare(A[:2], B, Q, R)
    with pytest.raises(ValueError, match="B must have shape"):
        solve_dare(A, B[:2], Q, R)
    with pytest.raises(ValueError, match="Q must have shape"):
        solve_dare(A, B, Q[:2, :2], R)
    with pytest.raises(ValueError, match="R must have shape"):
        solve_dare(A, B, Q, np.eye(3))


def test_solve_dare_rejects_bad_settings_and_compiles_once():
    """The settings are static (one compiled program per shape and setting): bad ones are
    errors naming them before any tracing; a second eager call runs the first's program."""
    A, B, Q, R = _system(0, 3, 2)
    with pytest.raises(ValueError, match="max_iter: expected an int >= 1"):
        solve_dare(A, B, Q, R, max_iter=0)
    with pytest.raises(TypeError, match="max_iter: expected a static Python int"):
        solve_dare(A, B, Q, R, max_iter=60.0)
    with pytest.raises(ValueError, match="tol: expected a finite value > 0"):
        solve_dare(A, B, Q, R, tol=-1e-9)
    with pytest.raises(TypeError, match="tol: expected a Python float"):
        solve_dare(A, B, Q, R, tol=jnp.asarray(1e-9))
    first = solve_dare(A, B, Q, R, tol=np.float64(1e-12))
    compiled = lqr._solve_dare._cache_size()
    again = solve_dare(A, B, Q, R, tol=1e-12)
    assert lqr._solve_dare._cache_size() == compiled
    np.testing.assert_array_equal(again.P, first.P)
