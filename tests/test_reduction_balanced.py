"""Balanced truncation: biorthogonality, Hankel singular values, Lyapunov residuals, errors."""
import numpy as np
import problems
import pytest
import scipy.linalg

import reduction
from reduction.solvers import has_slycot


@pytest.fixture(scope="module")
def linear():
    return problems.advection_diffusion()


@pytest.fixture(scope="module")
def bt(linear):
    return reduction.balanced_truncation(linear, 4)


def test_bt_biorthogonal_for_every_stored_rank(bt):
    assert bt.method == "BT" and bt.rank == 4
    for l in range(1, bt.available + 1):
        assert bt.truncate(l).biorthogonality_error() < 1e-10


def test_bt_lyapunov_residuals(linear, bt):
    lin = linear.linearize()
    g = bt.info["gramians"]
    A, B, C = lin.A, lin.B, lin.C
    for X, F, At in ((g.controllability, B @ B.T, A), (g.observability, C.T @ C, A.T)):
        res = np.linalg.norm(At @ X + X @ At.T + F)
        assert res / (2 * np.linalg.norm(A) * np.linalg.norm(X) + np.linalg.norm(F)) < 1e-8
    assert max(bt.info["lyapunov_residuals"]) < 1e-8


def _hsv_tolerance(g, s):
    # Rounding errors of size eps |P| |Q| in s_i^2 move s_i by about eps |P| |Q| / (2 s_i).
    eps = np.finfo(float).eps
    return 100 * eps * np.linalg.norm(g.controllability, 2) * np.linalg.norm(g.observability, 2) / s


def test_hsv_equal_sqrt_eig_of_gramian_product(bt):
    g = bt.info["gramians"]
    ev = np.sort(np.sqrt(np.abs(scipy.linalg.eigvals(g.controllability @ g.observability))))[::-1]
    s = bt.values[bt.values > 1e-6 * bt.values[0]]
    err = np.abs(s - ev[: s.size])
    assert np.all(err / (_hsv_tolerance(g, s) + 1e-10 * s) < 1), err / s


def test_bt_balances_the_reduced_gramians(linear, bt):
    # the balancing transformation makes both Gramians diag(s): W'PW = V'QV = diag(s_1..s_l)
    lin = linear.linearize()
    V, W = bt.V, bt.W
    g = bt.info["gramians"]
    np.testing.assert_allclose(W.T @ g.controllability @ W, np.diag(bt.values[:4]), atol=1e-10 * bt.values[0])
    np.testing.assert_allclose(V.T @ g.observability @ V, np.diag(bt.values[:4]), atol=1e-10 * bt.values[0])
    assert lin.C.shape == (1, linear.n)


@pytest.mark.skipif(not has_slycot(), reason="python-control's hsvd needs slycot")
def test_hsv_equal_python_control_hsvd(linear, bt):
    import control

    lin = linear.linearize()
    h = np.real(control.hsvd(control.ss(lin.A, lin.B, lin.C, 0)))
    s = bt.values[bt.values > 1e-6 * bt.values[0]]
    err = np.abs(s - h[: s.size])
    assert np.all(err / (_hsv_tolerance(bt.info["gramians"], s) + 1e-10 * s) < 1), err / s
    assert reduction.balanced_truncation(linear, 4, backend="slycot").biorthogonality_error() < 1e-10


def test_bt_semidefinite_gramians():
    # two uncontrollable, unobservable states: P and Q are singular, Cholesky would fail
    A = np.diag([-1.0, -2.0, -3.0, -4.0])
    B = np.array([[1.0], [1.0], [0.0], [0.0]])
    C = np.array([[1.0, 0.5, 0.0, 0.0]])
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(reduction.gramians(A, B, C).controllability)
    b = reduction.balanced_truncation_from_matrices(A, B, C, 2)
    assert b.available == 2 and b.biorthogonality_error() < 1e-12
    with pytest.raises(ValueError, match="rank=3 exceeds the 2 Hankel singular values"):
        reduction.balanced_truncation_from_matrices(A, B, C, 3)


def test_bt_unstable_raises_and_shift_option():
    p = problems.allen_cahn()
    with pytest.raises(ValueError, match=r"A is not stable: A has an eigenvalue with real part 0\.5"):
        reduction.balanced_truncation(p, 2)
    b = reduction.balanced_truncation(p, 3, shift=1.0)
    assert b.info["shift"] == 1.0 and b.biorthogonality_error() < 1e-10
    with pytest.raises(ValueError, match="not stable"):
        reduction.balanced_truncation(p, 2, shift=0.3)


def test_bt_bad_input(linear):
    lin = linear.linearize()
    with pytest.raises(ValueError, match="at least 1"):
        reduction.balanced_truncation(linear, 0)
    with pytest.raises(ValueError, match="exceeds"):
        reduction.balanced_truncation(linear, 62)
    with pytest.raises(ValueError, match=r"backend must be one of \['scipy', 'control', 'slycot'\]"):
        reduction.balanced_truncation(linear, 2, backend="matlab")
    with pytest.raises(ValueError, match=r"observation must be one of \['output', 'cost'\]"):
        reduction.balanced_truncation(linear, 2, observation="outputs")
    with pytest.raises(ValueError, match=r"C must have shape \(p, 61\)"):
        reduction.balanced_truncation_from_matrices(lin.A, lin.B, np.ones((1, 5)), 2)
    with pytest.raises(ValueError, match="C is empty"):
        reduction.balanced_truncation_from_matrices(lin.A, lin.B, np.zeros((0, 61)), 2)


def test_bt_without_output_clear_error_and_cost_fallback():
    import casadi as ca

    mesh = problems.Mesh1D.dirichlet(0.0, 1.0, 15)
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    p = problems.Problem(
        state=w, control=u, rhs=0.1 * (mesh.second_derivative() @ w) + mesh.indicator(0.2, 0.4) * u,
        cost=mesh.integral_weights() @ w**2 + 0.1 * u**2,
    )
    with pytest.raises(ValueError, match="has no output.*observation='cost'"):
        reduction.balanced_truncation(p, 2)
    b = reduction.balanced_truncation(p, 2, observation="cost")
    assert b.biorthogonality_error() < 1e-10


def test_bt_control_backend_matches_scipy(linear, bt):
    b = reduction.balanced_truncation(linear, 4, backend="control")
    np.testing.assert_allclose(b.values[:6], bt.values[:6], rtol=1e-8)
    np.testing.assert_allclose(np.abs(b.W.T @ bt.V), np.eye(4), atol=1e-6)


def test_gramians_carry_their_factors(bt):
    g = bt.info["gramians"]
    assert g.solver == "dense" and g.lowrank is None
    for X, L in ((g.controllability, g.controllability_factor), (g.observability, g.observability_factor)):
        np.testing.assert_allclose(L @ L.T, X, atol=1e-12 * np.abs(X).max())
        G = L.T @ L  # orthogonal columns: L'L is diagonal
        np.testing.assert_allclose(G - np.diag(np.diag(G)), 0.0, atol=1e-12 * np.abs(G).max())
    s = np.linalg.svd(g.observability_factor.T @ g.controllability_factor, compute_uv=False)
    np.testing.assert_allclose(g.hankel_singular_values, s, rtol=1e-12)
