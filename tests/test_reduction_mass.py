"""Reduction of problems with a mass matrix: generalized Lyapunov/Riccati, W'MV = I."""

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

import problems
import reduction


@pytest.fixture(scope="module")
def pair():
    p = problems.advection_diffusion(n=31)
    n = p.n
    M = sp.diags([np.full(n - 1, 1 / 6), np.full(n, 2 / 3), np.full(n - 1, 1 / 6)], [-1, 0, 1],
                 format="csc")
    return p, dataclasses.replace(p, mass=M)


METHODS = {
    "Ricc": lambda q, **kw: reduction.riccati_basis(q, 4, **kw),
    "BT": lambda q, **kw: reduction.balanced_truncation(q, 4, **kw),
    "POD": lambda q, **kw: reduction.pod(q, 4),
    "PODadj": lambda q, **kw: reduction.pod_adjoint(q, 4),
}


@pytest.mark.parametrize("method", sorted(METHODS))
def test_identity_mass_gives_bitwise_todays_basis(pair, method):
    p, _ = pair
    pI = dataclasses.replace(p, mass=sp.identity(p.n, format="csc"))
    a, b = METHODS[method](p), METHODS[method](pI)
    assert np.array_equal(a.V, b.V) and np.array_equal(a.W, b.W) and b.rhs_test is None
    ra, rb = reduction.project(p, a), reduction.project(pI, b)
    z = np.full(4, 0.1)
    assert np.array_equal(ra.problem.f(z, [0.3]), rb.problem.f(z, [0.3]))


@pytest.mark.parametrize("method", sorted(METHODS))
def test_generalized_bases_are_biorthogonal_in_the_mass(pair, method):
    _, pM = pair
    b = METHODS[method](pM)
    M = pM.mass
    assert np.abs(b.W_rhs.T @ (M @ b.V) - np.eye(4)).max() <= 1e-12
    assert np.abs(b.W - M @ b.W_rhs).max() <= 1e-12 * np.abs(b.W).max()
    red = reduction.project(pM, b)
    assert red.problem.mass is None  # the reduced model is an ordinary ODE
    z, u = np.full(4, 0.05), np.array([0.2])
    want = b.W_rhs.T @ pM.f(b.V @ z, u)
    assert np.allclose(red.problem.f(z, u), want, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("method", ["Ricc", "BT"])
def test_lowrank_and_dense_generalized_bases_agree(pair, method):
    _, pM = pair
    d = METHODS[method](pM, solver="dense")
    lr = METHODS[method](pM, solver="lowrank")
    assert np.allclose(lr.values[:4], d.values[:4], rtol=1e-8)
    assert np.abs(np.abs(lr.V) - np.abs(d.V)).max() <= 1e-8
    assert np.abs(lr.W_rhs.T @ (pM.mass @ lr.V) - np.eye(4)).max() <= 1e-12


def test_generalized_riccati_and_lyapunov_residuals(pair):
    _, pM = pair
    lin = pM.linearize()
    dense = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, E=lin.E, discount=lin.discount)
    assert dense.residual <= 1e-8
    sl = pM.linearize(sparse=True)
    low = reduction.lqr(sl.A, sl.B, sl.Q, sl.R, E=sl.E, solver="lowrank", discount=sl.discount)
    assert low.residual <= 1e-8 and low.lowrank.rhs_residual <= 1e-8
    x = np.random.default_rng(0).standard_normal(pM.n)
    assert low.value(x) == pytest.approx(dense.value(x), rel=1e-8)
    # the value against the transformed standard ARE: x = L'y with M = LL'
    L = np.linalg.cholesky(lin.E)
    Li = np.linalg.inv(L)
    ref = reduction.lqr(Li @ lin.A @ Li.T, Li @ lin.B, Li @ lin.Q @ Li.T, lin.R,
                        discount=lin.discount)
    assert dense.value(x) == pytest.approx(ref.value(L.T @ x), rel=1e-9)
    bt = reduction.balanced_truncation(pM, 4)
    assert max(bt.info["lyapunov_residuals"]) <= 1e-8
    btl = reduction.balanced_truncation(pM, 4, solver="lowrank")
    assert max(s.rhs_residual for s in btl.info["lowrank"]) <= 1e-8


def test_reduced_riccati_value_approximates_the_full_one(pair):
    _, pM = pair
    b = reduction.riccati_basis(pM, 8)
    x = pM.initial_states[next(iter(pM.initial_states))]
    red = reduction.reduced_lqr(pM, b)
    full = b.info["lqr"]
    assert red.value(b.reduce(x)) == pytest.approx(full.value(x), rel=1e-3)


def test_basis_of_another_mass_is_refused(pair):
    p, pM = pair
    with pytest.raises(ValueError, match="mass matrix"):
        reduction.project(pM, reduction.pod(p, 3))
    with pytest.raises(ValueError, match="rhs_test"):
        reduction.project(p, reduction.pod(pM, 3))


def test_generalized_basis_round_trips(pair, tmp_path):
    _, pM = pair
    b = reduction.balanced_truncation(pM, 4)
    c = reduction.load(reduction.save(b, tmp_path / "b.npz"))
    assert np.array_equal(c.rhs_test, b.rhs_test) and np.array_equal(c.W, b.W)
    import pickle

    d = pickle.loads(pickle.dumps(b))
    assert np.array_equal(d.rhs_test, b.rhs_test)


def test_hjb_feedback_of_a_mass_problem_uses_the_rhs_test_vectors(pair):
    from workbench import HJBFeedback

    _, pM = pair
    b = reduction.riccati_basis(pM, 2)
    lqr_l = reduction.reduced_lqr(pM, b)
    grad = lambda Z: 2.0 * Z @ lqr_l.P  # noqa: E731 - the reduced LQR value's gradient
    fb = HJBFeedback(problem=pM, W=b.W, gradient=grad, controls=np.linspace(-2, 2, 5)[:, None],
                     W_rhs=b.W_rhs)
    x = 0.1 * np.ones(pM.n)
    assert np.allclose(fb.costate(x[None]), grad(b.reduce(x)[None]) @ b.W_rhs.T)
    with pytest.raises(ValueError, match="W_rhs must be a finite matrix"):
        HJBFeedback(problem=pM, W=b.W, gradient=grad, controls=np.zeros((1, 1)), W_rhs=b.W[:, :1])
