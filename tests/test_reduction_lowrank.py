"""Low-rank Lyapunov / Riccati path (pyMOR ADI, RADI) against the dense solvers."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import problems
import pytest
import scipy.linalg
import scipy.sparse as sp

import reduction
from problems.problem import SPARSE_MIN_N, LowRankSymmetric
from reduction import lowrank as lr
from reduction.solvers import LowRankOptions, NotConvergedError


def _sines(U, V):
    """Sines of the principal angles between the column spans of U and V."""
    return np.sin(scipy.linalg.subspace_angles(U, V))


def _dense_are_residual(A, B, Q, R, P, discount):
    As = A - 0.5 * discount * np.eye(A.shape[0])
    PBK = P @ B @ np.linalg.solve(R, B.T @ P)
    res = As.T @ P + P @ As - PBK + Q
    return np.linalg.norm(res) / (2 * np.linalg.norm(As.T @ P) + np.linalg.norm(PBK) + np.linalg.norm(Q))


@pytest.fixture(scope="module")
def burgers():
    # linearizes to the heat equation; discount 1 (shift A - I/2), rank-one Q = 100 c'c
    return problems.burgers(n=200)


@pytest.fixture(scope="module")
def burgers_pair(burgers):
    return (reduction.riccati_basis(burgers, 4, solver="dense"),
            reduction.riccati_basis(burgers, 4, solver="lowrank"))


def test_riccati_lowrank_equals_dense(burgers, burgers_pair):
    dense, low = burgers_pair
    assert dense.info["solver"] == "dense" and low.info["solver"] == "lowrank"
    assert low.info["lqr"].P is None and low.info["backend"] == "pymor"
    assert np.all(_sines(dense.V, low.V) < 1e-6)
    for l in (1, 2, 3, 4):  # the same vectors up to sign: the truncations agree one by one
        assert np.all(_sines(dense.truncate(l).V, low.truncate(l).V) < 1e-6)
    np.testing.assert_allclose(np.abs(np.sum(dense.V * low.V, axis=0)), 1.0, atol=1e-9)
    np.testing.assert_allclose(low.values[:8], dense.values[:8], rtol=1e-6, atol=1e-10 * dense.values[0])
    np.testing.assert_allclose(low.V.T @ low.V, np.eye(4), atol=1e-12)
    assert low.info["residual"] < 1e-8 and low.info["lowrank"].rhs_residual < 1e-8
    lin = burgers.linearize(sparse=False)
    Z = low.info["lqr"].Z
    # the factor's residual computed densely (independent of lowrank.riccati_residuals)
    dense_res = _dense_are_residual(lin.A, lin.B, lin.Q, lin.R, Z @ Z.T, lin.discount)
    assert dense_res < 1e-8
    assert low.info["residual"] == pytest.approx(dense_res, rel=1e-2, abs=1e-14)


def test_lowrank_lqr_value_gain_and_closed_loop(burgers, burgers_pair):
    dense, low = (b.info["lqr"] for b in burgers_pair)
    X = np.random.default_rng(0).standard_normal((20, burgers.n))
    np.testing.assert_allclose(low.value(X), dense.value(X), rtol=1e-7)
    assert isinstance(low.value(X[0]), float)
    np.testing.assert_allclose(low.K, dense.K, rtol=1e-7, atol=1e-9 * np.abs(dense.K).max())
    np.testing.assert_allclose(low.feedback(X), dense.feedback(X), rtol=1e-6, atol=1e-9)
    # the six closed-loop eigenvalues nearest discount/2 are among the dense ones
    assert low.closed_loop_eigenvalues.size == 6
    assert np.max(low.closed_loop_eigenvalues.real) < 0.5 * low.discount
    for mu in low.closed_loop_eigenvalues:
        assert np.min(np.abs(dense.closed_loop_eigenvalues - mu)) < 1e-6 * abs(mu)


@pytest.mark.slow
def test_riccati_lowrank_equals_dense_mid_size():
    p = problems.advection_diffusion(n=600)
    dense = reduction.riccati_basis(p, 4, solver="dense")
    low = reduction.riccati_basis(p, 4)  # auto: n >= SPARSE_MIN_N
    assert low.info["solver"] == "lowrank"
    assert np.all(_sines(dense.V, low.V) < 1e-6)
    np.testing.assert_allclose(low.values[:6], dense.values[:6], rtol=1e-6)
    # SciPy's dense QZ-based ARE is the less accurate one here (about 1e-8)
    assert low.info["residual"] < 1e-8 and dense.info["residual"] < 1e-6


@pytest.fixture(scope="module")
def advdiff_600():
    return problems.advection_diffusion(n=600)


def test_bt_lowrank_equals_dense(advdiff_600):
    p = advdiff_600
    dense = reduction.balanced_truncation(p, 4, solver="dense")
    low = reduction.balanced_truncation(p, 4)  # auto
    assert low.info["solver"] == "lowrank" and dense.info["solver"] == "dense"
    g = low.info["gramians"]
    assert g.controllability is None and g.observability is None
    s, sd = low.values, dense.values
    k = 8
    np.testing.assert_allclose(s[:k], sd[:k], rtol=1e-6, atol=1e-9 * sd[0])
    assert np.all(_sines(dense.V, low.V) < 1e-6) and np.all(_sines(dense.W, low.W) < 1e-6)
    for l in range(1, low.available + 1):
        assert low.truncate(l).biorthogonality_error() < 1e-10
    assert max(low.info["lyapunov_residuals"]) < 1e-8
    assert max(sol.rhs_residual for sol in low.info["lowrank"]) < 1e-8
    # the factors solve the Lyapunov equations (checked densely)
    lin = p.linearize(sparse=False)
    for L, F, A in ((g.controllability_factor, lin.B, lin.A), (g.observability_factor, lin.C.T, lin.A.T)):
        X = L @ L.T
        assert np.linalg.norm(A @ X + X @ A.T + F @ F.T) / np.linalg.norm(F @ F.T) < 1e-8


def test_bt_lowrank_cost_observation_and_shift():
    p = problems.allen_cahn(n=SPARSE_MIN_N)
    with pytest.raises(ValueError, match=r"A is not stable: A has an eigenvalue with real part 0\.50"):
        reduction.balanced_truncation(p, 2)
    low = reduction.balanced_truncation(p, 3, shift=1.0)
    dense = reduction.balanced_truncation(p, 3, shift=1.0, solver="dense")
    np.testing.assert_allclose(low.values[:5], dense.values[:5], rtol=1e-6)
    assert low.info["shift"] == 1.0 and low.info["solver"] == "lowrank"
    # int w^2 dx is full rank: observation='cost' needs the dense path
    with pytest.raises(ValueError, match="not of small rank.*observation='cost'.*solver='dense'"):
        reduction.balanced_truncation(p, 2, observation="cost", shift=1.0)
    q = problems.advection_diffusion(n=SPARSE_MIN_N)
    cost = reduction.balanced_truncation(q, 3, observation="cost")  # Q = 20 c'c: C = sqrt(20) c
    out = reduction.balanced_truncation(q, 3)
    np.testing.assert_allclose(cost.values[:4], np.sqrt(20) * out.values[:4], rtol=1e-6)


def test_lowrank_riccati_with_a_full_rank_weight_is_refused():
    p = problems.allen_cahn(n=SPARSE_MIN_N)
    with pytest.raises(ValueError, match="Q is not of small rank.*low-rank Riccati solver.*solver='dense'"):
        reduction.riccati_basis(p, 2)
    lin = p.linearize()
    with pytest.raises(ValueError, match="not of small rank"):
        reduction.lqr(lin.A, lin.B, np.eye(p.n), lin.R, solver="lowrank")


def test_lowrank_solve_that_does_not_converge_raises(burgers):
    few = LowRankOptions(maxiter=2)
    with pytest.raises(NotConvergedError, match=r"Riccati solve \(RADI, pyMOR\) did not converge.*maxiter=2"):
        reduction.riccati_basis(burgers, 2, solver="lowrank", lowrank=few)
    with pytest.raises(NotConvergedError, match=r"Lyapunov solve \(ADI, pyMOR\) did not converge.*maxiter=2"):
        reduction.balanced_truncation(burgers, 2, solver="lowrank", lowrank=few)
    assert issubclass(NotConvergedError, RuntimeError)


def test_lowrank_bad_input(burgers):
    lin = burgers.linearize(sparse=True)
    with pytest.raises(ValueError, match=r"solver must be one of \['auto', 'dense', 'lowrank'\], got 'fast'"):
        reduction.riccati_basis(burgers, 2, solver="fast")
    with pytest.raises(ValueError, match=r"solver must be one of \['auto', 'dense', 'lowrank'\]"):
        reduction.balanced_truncation(burgers, 2, solver="sparse")
    with pytest.raises(ValueError, match="does not support a cross weight S.*solver='dense'"):
        reduction.lqr(lin.A, lin.B, lin.Q, lin.R, S=np.ones((burgers.n, 1)), solver="lowrank")
    with pytest.raises(ValueError, match="R must be positive definite"):
        reduction.lqr(lin.A, lin.B, lin.Q, -lin.R, solver="lowrank")
    with pytest.raises(ValueError, match="Q is zero"):
        reduction.lqr(lin.A, lin.B, sp.csc_array((burgers.n, burgers.n)), lin.R, solver="lowrank")
    with pytest.raises(ValueError, match=r"rank=90 exceeds the \d+ eigenvectors of the low-rank P"):
        reduction.riccati_basis(burgers, 90, solver="lowrank")
    with pytest.raises(ValueError, match=r"maxiter=0 must be a positive int"):
        LowRankOptions(maxiter=0)
    with pytest.raises(ValueError, match=r"tol=2.0 must be a float in \(0, 1\)"):
        LowRankOptions(tol=2.0)


def test_dense_path_accepts_sparse_input(burgers):
    lin_s, lin_d = burgers.linearize(sparse=True), burgers.linearize(sparse=False)
    a = reduction.lqr(lin_s.A, lin_s.B, lin_s.Q, lin_s.R, discount=1.0, solver="dense")
    b = reduction.lqr(lin_d.A, lin_d.B, lin_d.Q, lin_d.R, discount=1.0)
    np.testing.assert_allclose(a.P, b.P, rtol=1e-10, atol=1e-14 * np.abs(b.P).max())
    assert a.solver == "dense" and b.solver == "dense"


def test_auto_is_dense_for_the_papers_problems():
    p = problems.advection_diffusion()
    assert p.n < SPARSE_MIN_N
    b = reduction.riccati_basis(p, 3)
    assert b.info["solver"] == "dense" and b.info["lowrank"] is None and b.available == p.n
    forced = reduction.riccati_basis(p, 3, solver="lowrank")
    assert np.all(_sines(b.V, forced.V) < 1e-6)
    bt = reduction.balanced_truncation(p, 3, solver="lowrank")
    np.testing.assert_allclose(bt.values[:5], reduction.balanced_truncation(p, 3).values[:5], rtol=1e-6)


def test_projection_errors_on_the_lowrank_path(advdiff_600):
    p = advdiff_600
    X = reduction.cube_samples(p.n, 0.2, 20, seed=0)
    err = reduction.projection_errors(p, reduction.riccati_basis(p, 4), X)
    assert err.mean < 0.05 and np.all(np.isfinite(err.relative))


def test_residual_formulas_match_dense(rng):
    # the factored residuals against the n x n formulas, for a random factor (not a solution)
    n = 40
    A = sp.csc_array(sp.random(n, n, density=0.2, random_state=1) - 3 * sp.identity(n))
    B, Cq, R = rng.standard_normal((n, 2)), rng.standard_normal((3, n)), np.diag([1.0, 2.0])
    Z = rng.standard_normal((n, 5))
    X, Ad = Z @ Z.T, A.toarray()
    for trans in (False, True):
        Op = Ad.T if trans else Ad
        R_ = Op @ X + X @ Op.T + B @ B.T
        res, rhs, floor = lr.lyapunov_residuals(A, Z, B, trans=trans)
        assert res == pytest.approx(
            np.linalg.norm(R_) / (2 * np.linalg.norm(Ad) * np.linalg.norm(X) + np.linalg.norm(B @ B.T)), rel=1e-10)
        assert rhs == pytest.approx(np.linalg.norm(R_) / np.linalg.norm(B @ B.T), rel=1e-10)
        assert 0 < floor < 1e-10
    XB = X @ B @ np.linalg.solve(R, B.T @ X)
    Res = Ad.T @ X + X @ Ad - XB + Cq.T @ Cq
    res, rhs, _ = lr.riccati_residuals(A, B, Cq, R, Z)
    scale = 2 * np.linalg.norm(Ad.T @ X) + np.linalg.norm(XB) + np.linalg.norm(Cq.T @ Cq)
    assert res == pytest.approx(np.linalg.norm(Res) / scale, rel=1e-10)
    assert rhs == pytest.approx(np.linalg.norm(Res) / np.linalg.norm(Cq.T @ Cq), rel=1e-10)


def test_eigenvalues_near_with_a_low_rank_update(rng):
    n = 60
    A = sp.csc_array(sp.diags(-np.arange(1.0, n + 1)))
    np.testing.assert_allclose(np.sort(lr.eigenvalues_near(A, 0.0).real), -np.arange(6.0, 0, -1), rtol=1e-10)
    U, V = rng.standard_normal((n, 2)), rng.standard_normal((n, 2))
    exact = scipy.linalg.eigvals(A.toarray() - U @ V.T)
    for sigma in (-10.5, -10.0):  # -10 is an eigenvalue of A, not of A - UV'
        near = lr.eigenvalues_near(A, sigma, U=U, V=V)
        expected = exact[np.argsort(np.abs(exact - sigma))[:5]]
        for mu in expected:
            assert np.min(np.abs(near - mu)) < 1e-8 * abs(mu)
    assert lr.eigenvalues_near(A, -3.0)[0] == -3.0  # A + 3I singular: -3 is an eigenvalue


def test_weight_factor_of_each_representation():
    n = 50
    c = np.linspace(0.0, 1.0, n)
    Q = 3.0 * np.outer(c, c)
    for rep in (Q, sp.csc_array(Q), LowRankSymmetric.from_factor(np.sqrt(3.0) * c[None, :])):
        Cq = lr.weight_factor(rep, n)
        assert Cq.shape == (1, n)
        np.testing.assert_allclose(Cq.T @ Cq, Q, atol=1e-12 * Q.max())
    with pytest.raises(ValueError, match="Q must be positive semidefinite"):
        lr.weight_factor(-Q, n)


def test_import_reduction_does_not_import_pymor():
    root = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ, PYTHONPATH=root)
    code = "import sys, reduction; print('pymor' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=root, env=env)
    assert out.stdout.strip() == "False"


def test_amg_shifted_solves_match_the_lu():
    pytest.importorskip("pyamg")
    from problems.fem import FESpace, fem_problem

    space = FESpace("cube", 0, cells=6)  # n = 125, symmetric A = -nu K + c M, E = M
    p = fem_problem(space, nu=0.05, reaction=lambda w: 0.2 * w,
                    control_regions=(((0.2, 0.5), (0.2, 0.5), (0.2, 0.5)),),
                    output_region=((0.5, 0.8), (0.5, 0.8), (0.5, 0.8)))
    lin = p.linearize(sparse=True)
    Cq = lr.weight_factor(lin.Q, p.n)
    sols = {s: lr.solve_care_lr(lin.A, lin.B, Cq, lin.R, E=lin.E, options=LowRankOptions(shifted=s))
            for s in ("lu", "amg")}
    x = np.random.default_rng(0).standard_normal(p.n)
    v = {s: sol.factor @ (sol.factor.T @ x) for s, sol in sols.items()}
    assert max(sol.residual for sol in sols.values()) <= 1e-8
    assert np.linalg.norm(v["amg"] - v["lu"]) <= 1e-8 * np.linalg.norm(v["lu"])
    # shift-invert eigenvalues: A - 0 E is definite (AMG-CG), A - 5 E indefinite (the LU fallback)
    K = np.linalg.solve(lin.R, (lin.B.T @ sols["lu"].factor) @ (lin.E @ sols["lu"].factor).T)
    for sigma in (0.0, 5.0):
        mu = {s: np.sort_complex(lr.eigenvalues_near(lin.A, sigma, U=lin.B, V=K.T, E=lin.E, k=3,
                                                     options=LowRankOptions(shifted=s)))
              for s in ("lu", "amg")}
        assert np.allclose(mu["amg"], mu["lu"], rtol=1e-8)
    with pytest.raises(ValueError, match=r"shifted must be one of \['lu', 'amg'\], got 'ilu'"):
        LowRankOptions(shifted="ilu")
