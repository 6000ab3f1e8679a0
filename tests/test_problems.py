"""Problem construction, AD derivatives, linearization and bad input."""
import casadi as ca
import numpy as np
import pytest

import problems as pr

ALL = [pr.advection_diffusion, pr.burgers, pr.allen_cahn, lambda: pr.heat_2d(n=6),
       lambda: pr.reaction_diffusion_2d(n=6), lambda: pr.reaction_diffusion_2d(n=6, reaction="exp")]


@pytest.fixture(scope="module")
def burgers():
    return pr.burgers()


def test_paper_linearizations_are_numpy():
    for make in (pr.advection_diffusion, pr.burgers):
        lin = make().linearize()
        for name, shape in [("A", (61, 61)), ("B", (61, 1)), ("C", (1, 61))]:
            arr = getattr(lin, name)
            assert isinstance(arr, np.ndarray) and arr.shape == shape


def test_advection_diffusion_matrices():
    p = pr.advection_diffusion()
    lin = p.linearize()
    mesh = p.mesh
    h = mesh.h
    D2 = (np.eye(61, k=-1) - 2 * np.eye(61) + np.eye(61, k=1)) / h**2
    D1 = (np.eye(61) - np.eye(61, k=-1)) / h
    np.testing.assert_allclose(lin.A, 0.2 * D2 - 2.0 * D1, atol=1e-12 * np.abs(D2).max(), rtol=0)
    np.testing.assert_array_equal(lin.B[:, 0], ((mesh.x >= -0.5) & (mesh.x <= -0.1)).astype(float))
    np.testing.assert_allclose(lin.C[0], h * ((mesh.x >= 0.1) & (mesh.x <= 0.6)) / 0.5, atol=1e-15)
    np.testing.assert_allclose(lin.Q, 20 * lin.C.T @ lin.C, atol=1e-12)
    np.testing.assert_allclose(lin.R, [[0.1]], atol=1e-14)
    assert p.discount == 0.0


def test_burgers_linearization_at_zero_is_heat(burgers):
    lin = burgers.linearize()
    D2 = burgers.mesh.second_derivative().full()
    np.testing.assert_allclose(lin.A, 0.2 * D2, atol=1e-12 * np.abs(D2).max(), rtol=0)
    np.testing.assert_allclose(lin.Q, 100 * lin.C.T @ lin.C, atol=1e-12)
    np.testing.assert_allclose(lin.R, [[0.1]], atol=1e-14)
    np.testing.assert_allclose(lin.f0, 0.0)
    assert burgers.discount == 1.0


@pytest.mark.parametrize("stencil", pr.BURGERS_STENCILS)
def test_burgers_stencils_converge_to_w_wx(stencil):
    # Without control, f = 0.2 D2 w - 5 N(w) with N(w) ~ w w_x: fitted order 1 (upwind) or 2.
    errs, hs = [], []
    for n in [51, 101, 201, 401]:
        p = pr.burgers(n=n, nu=0.2, stencil=stencil)
        x = p.mesh.x
        w = np.sin(np.pi * x)
        N = -(p.f(w, 0.0) - 0.2 * (p.mesh.second_derivative().sparse() @ w)) / 5.0
        errs.append(np.abs(N - np.pi * np.sin(np.pi * x) * np.cos(np.pi * x)).max())
        hs.append(p.mesh.h)
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert slope == pytest.approx(1.0 if stencil == "upwind" else 2.0, abs=0.1)


def test_skew_stencil_conserves_energy():
    # The skew stencil's transport term does no work: w . N(w) = 0 (f minus diffusion).
    p = pr.burgers(nu=0.2, stencil="skew")
    w = np.random.default_rng(1).standard_normal(p.n)
    transport = p.f(w, 0.0) - 0.2 * (p.mesh.second_derivative().sparse() @ w)
    assert abs(w @ transport) < 1e-10 * np.abs(transport).max() * np.abs(w).sum()


@pytest.mark.parametrize("make", ALL)
def test_ad_jacobians_match_finite_differences(make):
    p = make()
    rng = np.random.default_rng(0)
    Y = 0.3 * rng.standard_normal((3, p.n))
    U = rng.standard_normal((3, p.m))
    eps = 1e-6
    Fy, Fu, Gy = p.f_y(Y, U), p.f_u(Y, U), p.g_y(Y, U)
    assert Fy.shape == (3, p.n, p.n) and Fu.shape == (3, p.n, p.m) and Gy.shape == (3, p.n)
    for k in range(3):
        E = np.eye(p.n)
        fd_fy = np.stack([(p.f(Y[k] + eps * e, U[k]) - p.f(Y[k] - eps * e, U[k])) / (2 * eps) for e in E], axis=1)
        scale = max(1.0, np.abs(Fy[k]).max())
        np.testing.assert_allclose(Fy[k], fd_fy, atol=1e-6 * scale, rtol=0)
        fd_gy = np.array([(p.g(Y[k] + eps * e, U[k]) - p.g(Y[k] - eps * e, U[k])) / (2 * eps) for e in E])
        np.testing.assert_allclose(Gy[k], fd_gy, atol=1e-6 * max(1.0, np.abs(Gy[k]).max()), rtol=0)
        fd_fu = (p.f(Y[k], U[k] + eps) - p.f(Y[k], U[k] - eps)) / (2 * eps)
        np.testing.assert_allclose(Fu[k][:, 0], fd_fu, atol=1e-6, rtol=0)


def test_vectorized_methods_match_pointwise(burgers):
    rng = np.random.default_rng(2)
    Y = 0.2 * rng.standard_normal((7, burgers.n))
    U = rng.standard_normal((7, 1))
    F, G, Z = burgers.f(Y, U), burgers.g(Y, U), burgers.h(Y)
    assert F.shape == (7, 61) and G.shape == (7,) and Z.shape == (7, 1)
    for k in range(7):
        np.testing.assert_allclose(F[k], burgers.f(Y[k], U[k]), rtol=1e-14, atol=1e-14)
        assert G[k] == pytest.approx(burgers.g(Y[k], U[k]), rel=1e-14)
    # inputs are not mutated and a single control broadcasts over many states
    Y0 = Y.copy()
    np.testing.assert_allclose(burgers.f(Y, U[0]), np.stack([burgers.f(y, U[0]) for y in Y]))
    np.testing.assert_array_equal(Y, Y0)


def test_allen_cahn_origin_unstable():
    lin = pr.allen_cahn().linearize()
    growth = np.linalg.eigvals(lin.A).real.max()
    assert growth == pytest.approx(1 - 0.2 * np.pi**2 / 4, abs=1e-3)


def test_heat_2d_is_stable_and_controlled():
    p = pr.heat_2d(n=8)
    lin = p.linearize()
    assert p.n == 64 and np.linalg.eigvals(lin.A).real.max() < 0
    assert lin.B.sum() > 0 and lin.C.shape == (1, 64)


@pytest.mark.parametrize("reaction", pr.REACTIONS)
def test_reaction_diffusion_2d_linearization(reaction):
    # A = nu * Laplacian + mu I for both reactions; the largest eigenvalue is
    # mu - nu (k1 + k1) with k1 = 2 (1 - cos(pi h)) / h^2 the first 1-D Dirichlet eigenvalue.
    n, nu, mu = 9, 0.05, 0.5
    p = pr.reaction_diffusion_2d(n=n, nu=nu, mu=mu, reaction=reaction)
    lin = p.linearize()
    h = 1.0 / (n + 1)
    k1 = 2 * (1 - np.cos(np.pi * h)) / h**2
    assert np.linalg.eigvalsh(0.5 * (lin.A + lin.A.T)).max() == pytest.approx(mu - 2 * nu * k1, rel=1e-10)
    assert lin.B.sum() > 0 and lin.C.shape == (1, n * n) and lin.C.min() >= 0
    with pytest.raises(ValueError, match=r"reaction must be one of \['cubic', 'exp'\]"):
        pr.reaction_diffusion_2d(n=4, reaction="quadratic")


def test_cost_hessian_gives_q_and_r():
    p = pr.advection_diffusion(n=11)
    gyy, guu, gyu = p.cost_hessian()
    lin = p.linearize()
    np.testing.assert_allclose(gyy, 2 * lin.Q)
    np.testing.assert_allclose(guu, 2 * lin.R)
    np.testing.assert_allclose(gyu, 0.0)


def test_problem_is_frozen():
    p = pr.advection_diffusion(n=5)
    with pytest.raises(AttributeError):
        p.discount = 1.0
    with pytest.raises((TypeError, ValueError)):
        p.control_bounds[0][0] = 3.0


def _parts(n=4):
    y, u = ca.SX.sym("y", n), ca.SX.sym("u")
    return y, u, -y + u, ca.sumsqr(y) + u**2


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        (dict(rhs=np.zeros(4)), TypeError, "rhs must be a CasADi"),
        (dict(cost=1.0), TypeError, "cost must be a scalar CasADi"),
        (dict(discount=-0.5), ValueError, "discount=-0.5"),
        (dict(control_bounds=(1.0, -1.0)), ValueError, "lo > hi"),
        (dict(set_point=(np.zeros(3), 0.0)), ValueError, r"set_point\[0\] must have shape \(4,\)"),
    ],
)
def test_problem_bad_input(kwargs, exc, match):
    y, u, rhs, cost = _parts()
    args = dict(state=y, control=u, rhs=rhs, cost=cost) | kwargs
    with pytest.raises(exc, match=match):
        pr.Problem(**args)


def test_problem_rejects_non_symbols_and_wrong_shapes():
    y, u, rhs, cost = _parts()
    with pytest.raises(TypeError, match="state must be a pure CasADi symbol"):
        pr.Problem(state=2 * y, control=u, rhs=rhs, cost=cost)
    with pytest.raises(ValueError, match=r"rhs must have the state's shape \(4, 1\)"):
        pr.Problem(state=y, control=u, rhs=rhs[:3], cost=cost)
    z = ca.SX.sym("z")
    with pytest.raises(ValueError, match="depends on symbols other than"):
        pr.Problem(state=y, control=u, rhs=rhs + z, cost=cost)
    with pytest.raises(ValueError, match="output must depend on the state only"):
        pr.Problem(state=y, control=u, rhs=rhs, cost=cost, output=y[0] + u)


def test_numpy_methods_reject_wrong_shapes(burgers):
    with pytest.raises(ValueError, match=r"Y must have shape \(61,\) or \(N, 61\), got shape \(60,\)"):
        burgers.f(np.zeros(60), 0.0)
    with pytest.raises(ValueError, match=r"U must have shape \(1,\) or \(N, 1\)"):
        burgers.f(np.zeros(61), np.zeros(2))
    with pytest.raises(ValueError, match="same number of rows"):
        burgers.f(np.zeros((3, 61)), np.zeros((2, 1)))
    with pytest.raises(ValueError, match=r"y0 must have shape \(61,\)"):
        burgers.linearize(np.zeros(5))


@pytest.mark.parametrize(
    "make", [pr.advection_diffusion, pr.burgers, pr.allen_cahn, pr.heat_2d, pr.reaction_diffusion_2d]
)
def test_shipped_problems_reject_bad_parameters(make):
    with pytest.raises(ValueError, match=r"(n|shape\[0\])=2 is too small"):
        make(n=2)
    with pytest.raises(ValueError, match="discount"):
        make(discount=-1.0)
    for nu in (-1.0, 0.0, float("nan")):
        with pytest.raises(ValueError, match=r"nu=.* must be positive and finite"):
            make(nu=nu)
    with pytest.raises(TypeError, match="nu must be a real number"):
        make(nu="0.2")


def test_burgers_rejects_unknown_stencil():
    with pytest.raises(ValueError, match=r"stencil must be one of \['conservative'"):
        pr.burgers(stencil="centered")


def test_replace_rebuilds_and_revalidates():
    import dataclasses

    p = pr.burgers(n=11)
    q = dataclasses.replace(p, discount=0.25)
    assert q.discount == 0.25 and p.discount == 1.0
    np.testing.assert_allclose(q.linearize().A, p.linearize().A)
    assert set(q.initial_states) == set(p.initial_states)
    with pytest.raises(ValueError, match="discount"):
        dataclasses.replace(p, discount=-1.0)


# -- sparse linearization (n >= SPARSE_MIN_N) ---------------------------------------------
import scipy.sparse as sp  # noqa: E402

from problems.problem import SPARSE_MIN_N, LowRankSymmetric  # noqa: E402


@pytest.mark.parametrize(
    "make, q_kind",
    [
        (lambda: pr.advection_diffusion(n=600), LowRankSymmetric),  # output cost: rank 1
        (lambda: pr.allen_cahn(n=600), sp.sparray),  # int w^2 dx: diagonal
        (lambda: pr.reaction_diffusion_2d(n=25), LowRankSymmetric),  # 625 states, 2-D
    ],
)
def test_sparse_linearization_equals_dense(make, q_kind):
    p = make()
    assert p.n >= SPARSE_MIN_N and p.functions.g_hess is None  # no dense Hessian compiled
    s, d = p.linearize(), p.linearize(sparse=False)
    assert s.sparse and not d.sparse
    assert isinstance(s.A, sp.csc_array) and isinstance(s.Q, q_kind)
    assert isinstance(s.B, np.ndarray) and isinstance(s.C, np.ndarray)
    np.testing.assert_array_equal(s.A.toarray(), d.A)
    scale = np.abs(d.Q).max()
    np.testing.assert_allclose(s.Q.toarray(), d.Q, atol=1e-12 * scale, rtol=0)
    for name in ("B", "C", "R", "S", "f0", "y0", "u0"):
        np.testing.assert_array_equal(getattr(s, name), getattr(d, name))
    # Q acts like the matrix from both sides
    X = np.random.default_rng(0).standard_normal((p.n, 3))
    np.testing.assert_allclose(s.Q @ X, d.Q @ X, atol=1e-12 * scale * np.abs(X).sum(0).max())
    np.testing.assert_allclose(X.T @ s.Q @ X, X.T @ d.Q @ X, rtol=1e-10, atol=1e-12 * scale)


def test_sparse_linearization_away_from_the_set_point():
    p = pr.reaction_diffusion_2d(n=25, reaction="exp")
    y0 = 0.3 * p.initial_states["bump"]
    s, d = p.linearize(y0, 0.5, sparse=True), p.linearize(y0, 0.5, sparse=False)
    np.testing.assert_allclose(s.A.toarray(), d.A, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(s.f0, d.f0)


def test_small_problems_stay_dense_unless_asked():
    p = pr.advection_diffusion()
    assert p.n < SPARSE_MIN_N and p.functions.g_hess is not None
    lin = p.linearize()
    assert not lin.sparse and isinstance(lin.A, np.ndarray) and isinstance(lin.Q, np.ndarray)
    s = p.linearize(sparse=True)
    assert isinstance(s.Q, LowRankSymmetric) and s.Q.rank == 1
    np.testing.assert_allclose(s.Q.toarray(), lin.Q, atol=1e-12 * np.abs(lin.Q).max())
    np.testing.assert_array_equal(pr.LinearSystem.from_problem(p, sparse=True).A.toarray(), lin.A)
    with pytest.raises(TypeError, match="sparse must be True, False or None, got 'yes'"):
        p.linearize(sparse="yes")


def test_cost_hessian_of_a_large_problem_is_compiled_on_request():
    p = pr.advection_diffusion(n=600)
    gyy, guu, gyu = p.cost_hessian()
    lin = p.linearize(sparse=True)
    np.testing.assert_allclose(gyy, 2 * lin.Q.toarray(), atol=1e-12 * np.abs(gyy).max())
    np.testing.assert_allclose(guu, 2 * lin.R)


def test_sparse_linearization_rejects_a_dense_full_rank_weight():
    # 70 dense outputs: the state Hessian has rank 70 >= 64 and no sparse structure
    n = SPARSE_MIN_N
    w, u = ca.SX.sym("w", n), ca.SX.sym("u")
    Cm = np.random.default_rng(0).standard_normal((70, n)) / n
    z = ca.DM(Cm) @ w
    p = pr.Problem(state=w, control=u, rhs=-w + u, cost=ca.sumsqr(z) + u**2)
    with pytest.raises(ValueError, match="neither of small rank.*pass sparse=False"):
        p.linearize(sparse=True)


def test_low_rank_symmetric_properties():
    rng = np.random.default_rng(0)
    n = 40
    F = rng.standard_normal((3, n))
    M = LowRankSymmetric.from_factor(F)
    dense = F.T @ F
    assert M.rank == 3 and M.shape == (n, n)
    np.testing.assert_allclose(M.toarray(), dense, atol=1e-12 * np.abs(dense).max())
    np.testing.assert_allclose(M.vectors.T @ M.vectors, np.eye(3), atol=1e-13)
    assert np.all(np.diff(M.eigenvalues) <= 0)
    X = rng.standard_normal((n, 2))
    np.testing.assert_allclose(M @ X, dense @ X, rtol=1e-12)
    np.testing.assert_allclose(X.T @ M, X.T @ dense, rtol=1e-12)
    np.testing.assert_allclose(M @ X[:, 0], dense @ X[:, 0], rtol=1e-12)
    np.testing.assert_allclose(M.factor().T @ M.factor(), dense, atol=1e-12 * np.abs(dense).max())
    # the range finder recovers a small-rank matrix from products and rejects a full-rank one
    found = LowRankSymmetric.from_matmat(lambda Y: dense @ Y, n)
    assert found is not None and found.rank == 3
    np.testing.assert_allclose(found.toarray(), dense, atol=1e-10 * np.abs(dense).max())
    assert LowRankSymmetric.from_matmat(lambda Y: Y, n, max_rank=16) is None
    indefinite = LowRankSymmetric(M.vectors, np.array([2.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="not positive semidefinite: it has the eigenvalue -1"):
        indefinite.factor()
    with pytest.raises(ValueError, match=r"vectors must have shape \(n, k\) with k = eigenvalues.size = 2"):
        LowRankSymmetric(M.vectors, np.ones(2))
