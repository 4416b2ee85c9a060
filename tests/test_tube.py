"""Tube radii and tightenings against closed forms, explicit products and brute force."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jaxmpc.arm import model as arm
from jaxmpc.dynamics import euler
from jaxmpc.jacobi import max_eigenvalue
from jaxmpc.linearize import linearize
from jaxmpc.solvers.lqr import solve_dare
from jaxmpc.tube import (
    linear_support,
    norm_radius,
    paper_radius,
    remainder_fixed_point,
    robust_support,
    robust_tube,
    spectral_radius,
    support_tightening,
    terminal_radius,
    transition_stack,
    tube_is_consistent,
    two_phase_support,
)

JORDAN = np.array([[1.0, 1.0], [0.0, 1.0]])


def _geometric(lam, m):
    return sum(lam**i for i in range(m))


@pytest.mark.parametrize("lam", [0.5, 2.0, 0.9, 1.0])
def test_paper_radius_closed_form(lam):
    m = np.arange(0, 16)
    eta = 0.3
    lam = np.float64(lam)  # a strongly typed float64 (Python floats: see the dtype test)
    expected = np.array([_geometric(lam, k) for k in m]) * eta
    np.testing.assert_allclose(paper_radius(lam, eta, m), expected, rtol=1e-13, atol=1e-15)
    if lam == 1.0:
        np.testing.assert_allclose(paper_radius(lam, eta, m), m * eta, rtol=1e-15)


@pytest.mark.parametrize("d", [1e-9, 1e-6, 5e-5, 9.9e-5, 1.01e-4, 1e-3])
def test_paper_radius_continuous_near_one(d):
    # Close to lam = 1 on both sides, against the direct sum 1 + lam + ... + lam^(m-1): the
    # `expm1(m log1p(d)) / d` form keeps full precision where `(lam^m - 1) / (lam - 1)` cancels.
    m = np.arange(0, 61)
    for lam in (np.float64(1.0 - d), np.float64(1.0 + d)):
        expected = np.array([_geometric(lam, k) for k in m])
        np.testing.assert_allclose(paper_radius(lam, 1.0, m), expected, rtol=1e-12)


def test_paper_radius_python_floats_keep_float64():
    r = paper_radius(0.9, 0.3, 30)
    assert r.dtype == jnp.float64
    np.testing.assert_allclose(r, 0.3 * _geometric(0.9, 30), rtol=1e-13)


def _explicit_phi(Acl):
    L, n, _ = Acl.shape
    Phi = np.zeros((L + 1, L, n, n))
    for k in range(L + 1):
        for s in range(k):
            M = np.eye(n)
            for j in range(s + 1, k):  # Phi(k, s+1) = Acl_{k-1} ... Acl_{s+1}
                M = Acl[j] @ M
            Phi[k, s] = M
    return Phi


def test_transition_stack_equals_explicit_products():
    rng = np.random.default_rng(0)
    Acl = rng.normal(size=(6, 3, 3))
    Phi = np.asarray(jax.jit(transition_stack)(jnp.asarray(Acl)))
    assert Phi.shape == (7, 6, 3, 3)
    np.testing.assert_allclose(Phi, _explicit_phi(Acl), rtol=1e-12, atol=1e-12)
    # Simulated errors agree with e_k = sum_s Phi(k, s+1) d_s (Acl_0 never acts on e_0 = 0).
    d = rng.normal(size=(6, 3))
    e = np.zeros(3)
    for k in range(6):
        e = Acl[k] @ e + d[k]
        np.testing.assert_allclose(np.einsum("sij,sj->i", Phi[k + 1], d), e, rtol=1e-12)


def test_norm_radius_diagonal_equals_geometric_sum():
    a = np.array([0.9, -0.5, 0.3])
    L, eta = 10, 0.2
    Acl = jnp.broadcast_to(jnp.diag(a), (L, 3, 3))
    expected = eta * np.array([_geometric(0.9, k) for k in range(L + 1)])
    r = norm_radius(Acl, eta)
    np.testing.assert_allclose(r, expected, rtol=1e-13)
    # For normal A the paper's radius is the same number.
    lam = spectral_radius(jnp.diag(a))
    np.testing.assert_allclose(paper_radius(lam, eta, np.arange(L + 1)), r, rtol=1e-12)
    # A projection onto the second coordinate only sees |-0.5|^i.
    r2 = norm_radius(Acl, eta, projection=jnp.asarray([[0.0, 1.0, 0.0]]))
    np.testing.assert_allclose(r2, eta * np.array([_geometric(0.5, k) for k in range(L + 1)]))


def test_jordan_block_exceeds_paper_radius_but_not_norm_radius():
    # A = [[1, 1], [0, 1]]: all eigenvalues 1, so the paper's radius is m eta. But
    # ||A^i||_2 = (i + sqrt(i^2 + 4)) / 2 grows, and a real disturbance sequence beats m eta.
    L, eta = 10, 0.1
    Acl = jnp.broadcast_to(jnp.asarray(JORDAN), (L, 2, 2))
    i = np.arange(L)
    expected = eta * np.concatenate([[0.0], np.cumsum((i + np.sqrt(i**2 + 4)) / 2)])
    r = np.asarray(norm_radius(Acl, eta))
    np.testing.assert_allclose(r, expected, rtol=1e-13)
    assert float(spectral_radius(jnp.asarray(JORDAN))) == pytest.approx(1.0, abs=1e-7)
    paper = np.asarray(paper_radius(1.0, eta, np.arange(L + 1)))

    # The worst case in the direction v of the top left singular vector of A^(L-1):
    # d_s = eta (A^(L-1-s))' v / ||.||.
    v = np.linalg.svd(np.linalg.matrix_power(JORDAN, L - 1))[0][:, 0]
    e = np.zeros(2)
    for s in range(L):
        w = np.linalg.matrix_power(JORDAN, L - 1 - s).T @ v
        d = eta * w / np.linalg.norm(w)
        assert np.linalg.norm(d) <= eta * (1 + 1e-15)
        e = JORDAN @ e + d
    norm_e = np.linalg.norm(e)
    assert norm_e > 2.5 * paper[L]  # FINDING: the paper's radius is not a bound here
    assert norm_e <= r[L]


def test_arm_euler_linearization_is_non_normal():
    # The arm's own A (Euler, u != 0): eigenvalues all 1, yet ||A^i|| > 1 grows linearly.
    params = arm.ArmParams(jnp.asarray(arm.PAPER_LENGTHS))
    F = euler(arm.vector_field, arm.PAPER_DELTA)
    x = arm.state_from_angles(jnp.asarray([2.0, 1.0, 0.5]), params)
    A = np.asarray(linearize(F, x, jnp.full(3, np.pi / 16), params).A)
    np.testing.assert_allclose(np.abs(np.linalg.eigvals(A)), 1.0, atol=1e-12)
    norms = [np.linalg.norm(np.linalg.matrix_power(A, i), 2) for i in (1, 10, 100)]
    assert norms[0] > 1.0 and norms[2] - 1 > 5 * (norms[1] - 1)
    r = norm_radius(jnp.broadcast_to(jnp.asarray(A), (30, 5, 5)), 1.0)
    assert float(r[30]) > float(paper_radius(1.0, 1.0, 30))


def _simulate(Acl, ds):
    """Errors `e_L` for a batch of disturbance sequences `ds: (batch, L, n)`."""
    e = np.zeros(ds.shape[::2])
    for k in range(Acl.shape[0]):
        e = e @ Acl[k].T + ds[:, k]
    return e


def test_support_tightening_scalar_is_exact_by_enumeration():
    a = np.array([0.3, -1.4, 0.8, 1.1, -0.6, 0.9, 1.2, -0.7, 0.5, 1.3])
    L, eta = a.size, 0.25
    Acl = a.reshape(L, 1, 1)
    h = np.asarray(support_tightening(jnp.asarray(Acl), eta, jnp.asarray([[1.0], [-1.0]])))
    for k in range(L + 1):
        closed = eta * sum(abs(np.prod(a[s + 1 : k])) for s in range(k))
        np.testing.assert_allclose(h[k], [closed, closed], rtol=1e-13)
    # Every extreme sequence (d_s = +-eta): the best one attains h exactly.
    signs = np.array(list(itertools.product([-1.0, 1.0], repeat=L)))
    e = _simulate(Acl, eta * signs[:, :, None])[:, 0]
    np.testing.assert_allclose(e.max(), h[L, 0], rtol=1e-13)
    np.testing.assert_allclose(-e.min(), h[L, 1], rtol=1e-13)


def test_support_tightening_is_the_sup_over_disturbances():
    rng = np.random.default_rng(1)
    L, n, eta = 4, 2, 0.1
    Acl = rng.normal(size=(L, n, n)) * 0.8
    directions = np.array([[1.0, 0.0], [0.0, -1.0], [0.6, 0.8], [2.0, 1.0]])
    h = np.asarray(support_tightening(jnp.asarray(Acl), eta, jnp.asarray(directions)))
    assert h.shape == (L + 1, 4)
    np.testing.assert_allclose(h[0], 0.0)
    # Brute force: random sequences on the sphere ||d_s|| = eta (extreme) and inside the ball.
    angles = rng.uniform(0, 2 * np.pi, (200_000, L))
    ds = eta * np.stack([np.cos(angles), np.sin(angles)], -1)
    ds[100_000:] *= rng.uniform(0, 1, (100_000, L, 1))
    brute = (_simulate(Acl, ds) @ directions.T).max(axis=0)
    assert np.all(brute <= h[L] * (1 + 1e-12))
    assert np.all(brute >= 0.99 * h[L])
    # The maximizer d_s = eta Phi(k, s+1)' d / ||.|| attains it exactly.
    Phi = _explicit_phi(Acl)
    for j, dj in enumerate(directions):
        rows = np.einsum("sij,i->sj", Phi[L], dj)
        best = eta * rows / np.linalg.norm(rows, axis=1, keepdims=True)
        np.testing.assert_allclose(_simulate(Acl, best[None]) @ dj, h[L, j], rtol=1e-12)
    # Never above ||d|| times the norm radius.
    r = np.asarray(norm_radius(jnp.asarray(Acl), eta))
    assert np.all(h <= np.linalg.norm(directions, axis=1) * r[:, None] * (1 + 1e-12))


def _iterate_fixed_point(eta_w, a, steps=20_000):
    """`eta <- eta_w + a eta^2` from 0: increases to the smaller root, or past any bound."""
    eta = 0.0
    for _ in range(steps):
        eta = eta_w + a * eta**2
        if eta > 1e6:
            return np.inf
    return eta


def test_robust_tube_fixed_point_against_iteration():
    rng = np.random.default_rng(2)
    Acl = jnp.asarray(rng.normal(size=(8, 3, 3)) * 0.4)
    eta_H, K_norm = 0.5, 1.5
    unit = np.asarray(norm_radius(Acl, 1.0))
    a = 0.5 * eta_H * (1 + K_norm**2) * unit.max() ** 2
    eta_w_max = 1.0 / (4.0 * a)
    for eta_w in (1e-6, 0.01, 0.5 * eta_w_max, 0.99 * eta_w_max):
        tube = robust_tube(Acl, eta_w, eta_H, K_norm)
        np.testing.assert_allclose(float(tube.eta_w_max), eta_w_max, rtol=1e-12)
        assert bool(tube.settled)
        # The iteration from below converges (slowly near the boundary) to the closed form.
        np.testing.assert_allclose(float(tube.eta), _iterate_fixed_point(eta_w, a), rtol=1e-6)
        np.testing.assert_allclose(tube.radius, float(tube.eta) * unit, rtol=1e-12)
        # A fixed point: eta = eta_w + a eta^2, to rounding.
        np.testing.assert_allclose(float(tube.eta), eta_w + a * float(tube.eta) ** 2, rtol=1e-12)
        assert bool(tube_is_consistent(tube, eta_w, eta_H, K_norm))
    # Just above the largest disturbance the tube settles for the iteration diverges: not settled.
    for eta_w in (1.01 * eta_w_max, 10.0):
        tube = robust_tube(Acl, eta_w, eta_H, K_norm)
        assert _iterate_fixed_point(eta_w, a) == np.inf
        assert not bool(tube.settled) and not bool(tube_is_consistent(tube, eta_w, eta_H, K_norm))
        assert float(tube.radius[0]) == 0.0 and np.all(np.isinf(np.asarray(tube.radius[1:])))
    # No curvature: the tube is the norm radius of eta_w, settled for every disturbance.
    flat = robust_tube(Acl, 3.0, 0.0, K_norm)
    assert bool(flat.settled) and float(flat.eta_w_max) == np.inf
    np.testing.assert_allclose(flat.radius, 3.0 * unit, rtol=1e-12)


def test_remainder_fixed_point_is_differentiable_where_settled():
    eta_w, a = 0.01, 5.0
    grad = jax.grad(lambda w: remainder_fixed_point(w, a)[0])(eta_w)
    # d eta / d eta_w = 1 / (1 - 2 a eta) from implicit differentiation of eta = eta_w + a eta^2.
    eta = float(remainder_fixed_point(eta_w, a)[0])
    np.testing.assert_allclose(float(grad), 1.0 / (1.0 - 2.0 * a * eta), rtol=1e-10)


def test_terminal_radius_keeps_inputs_in_box_and_is_tight():
    delta = arm.PAPER_DELTA
    params = arm.ArmParams(jnp.asarray(arm.PAPER_LENGTHS))
    theta = jnp.asarray([2.0, 1.0, 0.5])
    T = np.concatenate([np.asarray(arm.position_jacobian(theta, params)), np.eye(3)])
    Q, R = arm.paper_weights()
    sol = solve_dare(np.eye(3), delta * np.eye(3), T.T @ Q @ T, R)
    assert int(sol.status) == 0
    P_r, K_r = np.asarray(sol.P), np.asarray(sol.K)
    u_bound = np.array([np.pi / 16, np.pi / 16, np.pi / 32])
    eps = float(terminal_radius(jnp.asarray(P_r), jnp.asarray(K_r), jnp.asarray(u_bound)))
    # Boundary points r = eps L^{-T} v, P = L L', v on the unit sphere.
    rng = np.random.default_rng(3)
    v = rng.normal(size=(100_000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    Lc = np.linalg.cholesky(P_r)
    r = eps * scipy.linalg.solve_triangular(Lc.T, v.T, lower=False).T
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", r, P_r, r), eps**2, rtol=1e-10)
    usage = np.abs(r @ K_r.T) / u_bound
    assert usage.max() <= 1 + 1e-12
    assert usage.max() >= 0.99
    # The maximizer of the binding row hits the bound exactly.
    ratios = [u_bound[j] / np.sqrt(K_r[j] @ np.linalg.solve(P_r, K_r[j])) for j in range(3)]
    i = int(np.argmin(ratios))
    r_star = eps * np.linalg.solve(P_r, K_r[i]) / np.sqrt(K_r[i] @ np.linalg.solve(P_r, K_r[i]))
    np.testing.assert_allclose(r_star @ P_r @ r_star, eps**2, rtol=1e-12)
    np.testing.assert_allclose(abs(K_r[i] @ r_star), u_bound[i], rtol=1e-12)


@pytest.mark.parametrize("p", [1, 2, 3, 5, 6])
def test_jacobi_max_eigenvalue_against_scipy_and_its_derivative(p):
    rng = np.random.default_rng(p)
    M = np.concatenate(
        [
            rng.normal(size=(50, p, p + 2)),  # generic
            np.eye(p, p + 2) + 1e-4 * rng.normal(size=(50, p, p + 2)),  # near-degenerate
            1e-9 * rng.normal(size=(50, p, p + 2)),  # tiny
            np.zeros((1, p, p + 2)),
        ]
    )
    G = M @ np.swapaxes(M, -1, -2)
    expected = np.array([scipy.linalg.eigvalsh(g)[-1] for g in G])
    got = np.asarray(max_eigenvalue(jnp.asarray(G)))
    np.testing.assert_allclose(got, expected, rtol=1e-13, atol=1e-300)
    # d lambda = v' dG v: against central differences on generic matrices.
    dG = rng.normal(size=(50, p, p))
    dG = dG + np.swapaxes(dG, -1, -2)
    _, jvp = jax.jvp(max_eigenvalue, (jnp.asarray(G[:50]),), (jnp.asarray(dG),))
    h = 1e-6
    fd = (
        np.array([scipy.linalg.eigvalsh(g)[-1] for g in G[:50] + h * dG])
        - np.array([scipy.linalg.eigvalsh(g)[-1] for g in G[:50] - h * dG])
    ) / (2 * h)
    np.testing.assert_allclose(np.asarray(jvp), fd, rtol=1e-6, atol=1e-8)


def test_shared_stack_functions_equal_the_separate_ones():
    rng = np.random.default_rng(7)
    L, n = 9, 4
    Acl = jnp.asarray(np.eye(n) + 0.3 * rng.normal(size=(L, n, n)))
    directions = jnp.asarray(rng.normal(size=(5, n)))
    projection = jnp.eye(n)[1:3]
    args = (1e-3, 0.4, 2.0)
    tube, h = robust_support(Acl, *args, directions, projection)
    expected = robust_tube(Acl, *args, projection)
    for a, b in zip(tube, expected, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-14)
    np.testing.assert_allclose(h, support_tightening(Acl, tube.eta, directions), rtol=1e-14)
    lin, h_lin = linear_support(Acl, 2e-3, directions, projection)
    assert bool(lin.settled) and float(lin.eta) == 2e-3 and np.isinf(float(lin.eta_w_max))
    np.testing.assert_allclose(lin.radius, norm_radius(Acl, 2e-3, projection), rtol=1e-14)
    np.testing.assert_allclose(h_lin, support_tightening(Acl, 2e-3, directions), rtol=1e-14)
    # The norms against explicit products and numpy's 2-norm.
    Phi = _explicit_phi(np.asarray(Acl))
    for k in range(L + 1):
        expected_r = 2e-3 * sum(np.linalg.norm(Phi[k][s][1:3], 2) for s in range(k))
        np.testing.assert_allclose(lin.radius[k], expected_r, rtol=1e-13)


@pytest.mark.parametrize("m, N", [(3, 8), (0, 5), (1, 4), (4, 2)])
def test_two_phase_support_against_explicit_products(m, N):
    # One matrix over the first m stages, another over the next N: the radii and support
    # tightenings from explicit products and numpy's 2-norm, and equal to linear_support's.
    rng = np.random.default_rng(m + 10 * N)
    n = 3
    G, F = (jnp.asarray(np.eye(n) + 0.3 * rng.normal(size=(n, n))) for _ in range(2))
    Acl = np.concatenate([np.broadcast_to(G, (m, n, n)), np.broadcast_to(F, (N, n, n))])
    directions = jnp.asarray(rng.normal(size=(4, n)))
    projection = jnp.eye(n)[:2]
    eta = 2e-3
    tube, h = two_phase_support(G, F, m, N, eta, directions, projection)
    Phi = _explicit_phi(Acl)
    for k in range(m + N + 1):
        expected_r = eta * sum(np.linalg.norm(Phi[k][s][:2], 2) for s in range(k))
        np.testing.assert_allclose(tube.radius[k], expected_r, rtol=1e-13, atol=1e-300)
        for j, d in enumerate(np.asarray(directions)):
            expected_h = eta * sum(np.linalg.norm(Phi[k][s].T @ d) for s in range(k))
            np.testing.assert_allclose(h[k, j], expected_h, rtol=1e-13, atol=1e-300)
    lin, h_lin = linear_support(jnp.asarray(Acl), eta, directions, projection)
    np.testing.assert_allclose(tube.radius, lin.radius, rtol=1e-13)
    np.testing.assert_allclose(h, h_lin, rtol=1e-13)
    assert bool(tube.settled) and float(tube.eta) == eta
