"""Discounted LQR and the Riccati basis."""
import numpy as np
import problems
import pytest

import reduction
from reduction.solvers import has_slycot


@pytest.fixture(scope="module")
def linear():
    return problems.advection_diffusion()


@pytest.fixture(scope="module")
def burgers_lin():
    return problems.burgers().linearize()


def _are_residual(A, B, Q, R, P, discount):
    As = A - 0.5 * discount * np.eye(A.shape[0])
    K = np.linalg.solve(R, B.T @ P)
    res = As.T @ P + P @ As - P @ B @ K + Q
    return np.linalg.norm(res) / (2 * np.linalg.norm(As.T @ P) + np.linalg.norm(P @ B @ K) + np.linalg.norm(Q))


@pytest.mark.parametrize("name", ["linear", "burgers"])
def test_are_residual_and_gain(name, linear, burgers_lin):
    lin = linear.linearize() if name == "linear" else burgers_lin
    res = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, discount=lin.discount)
    assert _are_residual(lin.A, lin.B, lin.Q, lin.R, res.P, lin.discount) < 1e-10
    assert res.residual < 1e-10
    np.testing.assert_allclose(res.K, np.linalg.solve(lin.R, lin.B.T @ res.P))
    assert np.max(res.closed_loop_eigenvalues.real) < 0.5 * lin.discount
    np.testing.assert_allclose(res.P, res.P.T)
    if name == "linear":  # the paper's u = -10 B'P x
        np.testing.assert_allclose(res.K, 10 * lin.B.T @ res.P, rtol=1e-12)


def test_discount_shift_satisfies_hjb_identity(burgers_lin):
    lin = burgers_lin
    lam = lin.discount
    assert lam == 1.0
    P = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, discount=lam).P
    # lambda P = A'P + PA - P B R^{-1} B'P + Q  (the HJB for v = x'Px with exp(-lambda t))
    rhs = lin.A.T @ P + P @ lin.A - P @ lin.B @ np.linalg.solve(lin.R, lin.B.T @ P) + lin.Q
    assert np.linalg.norm(lam * P - rhs) / np.linalg.norm(lam * P) < 1e-10
    # the paper's shift A - lambda I solves a different equation
    Pw = reduction.lqr(lin.A - 0.5 * lam * np.eye(lin.n), lin.B, lin.Q, lin.R, discount=lam).P
    assert np.linalg.norm(Pw - P) / np.linalg.norm(P) > 1e-2


def test_scalar_discounted_lqr_closed_form():
    # 2P = -P^2/r + q with a = 0: P = r (sqrt(1 + q/r) - 1) for discount 2
    res = reduction.lqr([[0.0]], [[1.0]], [[3.0]], [[2.0]], discount=2.0)
    assert res.P[0, 0] == pytest.approx(2.0 * (np.sqrt(1 + 3.0 / 2.0) - 1), rel=1e-13)


def test_lqr_equals_python_control(linear):
    import control

    lin = linear.linearize()
    ours = reduction.lqr(lin.A, lin.B, lin.Q, lin.R)
    K, S, _ = control.lqr(lin.A, lin.B, lin.Q, lin.R, method="scipy")
    np.testing.assert_allclose(ours.P, S, rtol=1e-8, atol=1e-12 * np.abs(S).max())
    np.testing.assert_allclose(ours.K, K, rtol=1e-8)
    X, _, G = control.care(lin.A, lin.B, lin.Q, lin.R, method="scipy")
    np.testing.assert_allclose(ours.P, X, rtol=1e-8, atol=1e-12 * np.abs(X).max())
    via = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, backend="control")
    np.testing.assert_allclose(via.P, ours.P, rtol=1e-8, atol=1e-12 * np.abs(X).max())


@pytest.mark.skipif(not has_slycot(), reason="slycot not installed")
def test_lqr_slycot_backend(burgers_lin):
    lin = burgers_lin
    a = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, discount=1.0)
    b = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, discount=1.0, backend="slycot")
    assert b.residual < 1e-10
    np.testing.assert_allclose(b.P, a.P, rtol=1e-7, atol=1e-10 * np.abs(a.P).max())


def test_riccati_basis_eckart_young_bound(linear):
    b = reduction.riccati_basis(linear, 3)
    P = b.info["lqr"].P
    s = b.values
    assert np.all(np.diff(s) <= 1e-15 * s[0]) and b.available == linear.n
    np.testing.assert_allclose(b.V.T @ b.V, np.eye(3), atol=1e-12)
    X = np.random.default_rng(0).standard_normal((1000, linear.n))
    for l in (1, 2, 3, 4, 8):
        bl = b.truncate(l)
        Pl = bl.V @ np.diag(s[:l]) @ bl.V.T
        gap = np.abs(np.einsum("ni,ij,nj->n", X, P - Pl, X))
        bound = s[l] * np.sum(X**2, axis=1)
        assert np.all(gap <= bound * (1 + 1e-10) + 1e-14 * s[0])


def test_riccati_basis_of_discounted_problem_uses_half_shift(burgers_lin):
    p = problems.burgers()
    b = reduction.riccati_basis(p, 2)
    lin = burgers_lin
    P = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, discount=1.0).P
    np.testing.assert_allclose(b.info["lqr"].P, P)
    assert b.info["discount"] == 1.0


def test_non_stabilizable_pair_raises():
    A = np.diag([1.0, -1.0])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(ValueError, match="not stabilizable.*eigenvalue 1 of A"):
        reduction.lqr(A, B, np.eye(2), np.eye(1))
    # a discount above twice the growth rate makes the shifted pair stable
    res = reduction.lqr(A, B, np.eye(2), np.eye(1), discount=2.5)
    assert res.residual < 1e-10
    with pytest.raises(ValueError, match="not stabilizable"):
        reduction.riccati_basis_from_matrices(A, B, np.eye(2), np.eye(1), 1)


def test_lqr_bad_input():
    A, B = -np.eye(2), np.ones((2, 1))
    with pytest.raises(ValueError, match=r"B must have shape \(2, k\)"):
        reduction.lqr(A, np.ones((3, 1)), np.eye(2), np.eye(1))
    with pytest.raises(ValueError, match="R must be positive definite"):
        reduction.lqr(A, B, np.eye(2), np.zeros((1, 1)))
    with pytest.raises(ValueError, match="Q must be positive semidefinite"):
        reduction.lqr(A, B, -np.eye(2), np.eye(1))
    with pytest.raises(ValueError, match="Q must be symmetric"):
        reduction.lqr(A, B, np.array([[1.0, 1.0], [0.0, 1.0]]), np.eye(1))
    with pytest.raises(ValueError, match="discount=-1.0"):
        reduction.lqr(A, B, np.eye(2), np.eye(1), discount=-1)
    with pytest.raises(ValueError, match="backend must be one of"):
        reduction.lqr(A, B, np.eye(2), np.eye(1), backend="slycott")
    with pytest.raises(ValueError, match="rank=3 exceeds the 2"):
        reduction.riccati_basis_from_matrices(A, B, np.eye(2), np.eye(1), 3)
    with pytest.raises(ValueError, match="at least 1"):
        reduction.riccati_basis_from_matrices(A, B, np.eye(2), np.eye(1), 0)
