"""DEIM hyper-reduction of non-polynomial terms, row-wise polynomial analysis, NumPy-compiled SX."""
import casadi as ca
import numpy as np
import problems
import pytest

import reduction
from reduction.deim import deim_indices
from reduction.polynomial import row_degrees
from reduction.sxeval import call_points, numpy_function


@pytest.fixture(scope="module")
def exp_problem():
    return problems.reaction_diffusion_2d(n=20, reaction="exp")


@pytest.fixture(scope="module")
def exp_run(exp_problem):
    return problems.simulate(
        exp_problem, exp_problem.initial_states["patch"], 2.0,
        control=lambda t: np.array([3.0 * np.sin(3 * t)]), dt=5e-3,
    )


@pytest.fixture(scope="module")
def exp_basis(exp_run):
    return reduction.pod_from_snapshots(exp_run.y, 4)


@pytest.fixture(scope="module")
def exp_exact(exp_problem, exp_basis):
    return reduction.project(exp_problem, exp_basis, structure="casadi")


def _rel_error(model, exact, seed=5, N=300):
    lo, hi = model.deim.box
    rng = np.random.default_rng(seed)
    X, U = rng.uniform(lo, hi, (N, model.rank)), rng.uniform(-5, 5, (N, 1))
    ref = exact.f(X, U)
    return np.linalg.norm(model.f(X, U) - ref, axis=1).max() / np.linalg.norm(ref, axis=1).max()


# -- DEIM on arrays -------------------------------------------------------------------


@pytest.mark.parametrize("method", ["qdeim", "deim"])
def test_deim_interpolates_its_span_and_obeys_the_error_bound(method):
    rng = np.random.default_rng(0)
    x = np.linspace(0, 1, 300)
    mu = rng.uniform(0.5, 3.0, 80)
    S = np.exp(-mu[:, None] * x) * np.sin(mu[:, None] * 4 * x)  # 80 snapshots, fast decay
    d = reduction.deim_basis(S, 12, method=method)
    U, P = d.basis, d.indices
    assert d.rank == 12 and np.unique(P).size == 12
    np.testing.assert_allclose(U.T @ U, np.eye(12), atol=1e-12)
    # interpolatory: exact at the selected rows; a projector onto span U
    c = rng.standard_normal((5, 12))
    np.testing.assert_allclose(d.approximate(c @ U.T), c @ U.T, atol=1e-11)
    approx = d.approximate(S)
    np.testing.assert_allclose(approx[:, P], S[:, P], atol=1e-12)
    # |N - N~| <= |(P'U)^-1| |(I - UU')N| <= |(P'U)^-1| s_{m+1} for every snapshot
    err = np.linalg.norm(S - approx, axis=1)
    residual = np.linalg.norm(S - (S @ U) @ U.T, axis=1)
    assert np.all(err <= d.bound_factor * residual * (1 + 1e-8))
    assert np.all(residual <= d.tail * (1 + 1e-8)) and d.bound_factor >= 1.0
    # default rank from the singular values: s_{m+1} <= tol s_1
    auto = reduction.deim_basis(S, tol=1e-8, method=method)
    assert auto.values[auto.rank] <= 1e-8 * auto.values[0] < auto.values[auto.rank - 1]


def test_greedy_deim_matches_the_textbook_selection():
    U = np.linalg.qr(np.array([[1.0, 0.1], [0.2, 1.0], [0.1, 0.3], [0.05, 0.2]]))[0]
    first = int(np.argmax(np.abs(U[:, 0])))
    res = U[:, 1] - U[:, :1] @ (U[[first], 1] / U[first, 0])
    np.testing.assert_array_equal(deim_indices(U, method="deim"), [first, int(np.argmax(np.abs(res)))])


def test_deim_basis_bad_input():
    S = np.random.default_rng(0).standard_normal((5, 40))
    with pytest.raises(ValueError, match=r"rank=6 exceeds the 5 numerically nonzero singular values of the 5 snapshots"):
        reduction.deim_basis(S, 6)
    with pytest.raises(ValueError, match="all 5 snapshots of the nonlinear term are zero"):
        reduction.deim_basis(np.zeros((5, 40)), 2)
    with pytest.raises(ValueError, match=r"method must be one of \['qdeim', 'deim'\], got 'qr'"):
        reduction.deim_basis(S, 2, method="qr")
    with pytest.raises(TypeError, match="rank must be an int or None"):
        reduction.deim_basis(S, 2.0)
    with pytest.raises(ValueError, match=r"snapshots must have shape \(K, r\)"):
        reduction.deim_basis(S[0], 1)


# -- DEIM in project -------------------------------------------------------------------


def test_exp_reaction_deim_converges_to_the_exact_projection(exp_problem, exp_basis, exp_exact):
    errors, reported = [], []
    for rank in (2, 5, 10, 20, 40):
        model = reduction.project(exp_problem, exp_basis, deim_rank=rank)
        assert model.structure == "deim" and model.evaluation == ("deim", "polynomial", "polynomial")
        assert model.deim.rank == rank and model.deim.source == "box"
        # componentwise exp: each selected row needs only its own state
        np.testing.assert_array_equal(model.deim.inputs, np.sort(model.deim.indices))
        errors.append(_rel_error(model, exact=exp_exact))
        reported.append(model.deim.reduced_error)
    assert all(e1 > e2 for e1, e2 in zip(errors, errors[1:])), errors
    assert errors[-1] < 1e-5
    # the error measured by project on its own test points is the same quantity
    assert all(0.1 < r / e < 10 for r, e in zip(reported, errors)), (reported, errors)
    default = reduction.project(exp_problem, exp_basis)
    assert default.deim.reduced_error < 1e-6 and _rel_error(default, exp_exact) < 1e-6
    # the reduced CasADi problem is the same function (simulation, Jacobians work on it)
    X = exp_basis.reduce(exp_problem.initial_states["bump"])[None]
    np.testing.assert_allclose(default.problem.f(X, [[1.0]]), default.f(X, [[1.0]]), rtol=1e-12)
    J = default.problem.f_y(X[0], [1.0])
    Jex = exp_exact.problem.f_y(X[0], [1.0])
    assert np.abs(J - Jex).max() < 1e-5 * np.abs(Jex).max()


def test_cubic_term_by_deim_is_exact_at_full_rank():
    p = problems.reaction_diffusion_2d(n=12)
    b = reduction.Basis.from_vectors(np.linalg.qr(np.random.default_rng(0).standard_normal((p.n, 3)))[0])
    exact = reduction.project(p, b)
    assert exact.structure == "polynomial" and exact.degrees[0] == 3
    # -w^3 at V z lies in the span of the 10 products v_i v_j v_k: rank 10 is exact
    model = reduction.project(p, b, structure="deim")
    assert model.structure == "deim" and model.degrees[0] == 1
    assert model.deim.deim.available == 10 and model.deim.rank == 10
    rng = np.random.default_rng(1)
    X, U = rng.uniform(-2, 2, (200, 3)), rng.uniform(-5, 5, (200, 1))
    ref = exact.f(X, U)
    assert np.abs(model.f(X, U) - ref).max() < 1e-10 * np.abs(ref).max()
    assert model.deim.term_error < 1e-10 and model.deim.error_bound < 1e-10
    with pytest.raises(ValueError, match=r"deim_rank=11 exceeds the 10 numerically nonzero singular values"):
        reduction.project(p, b, structure="deim", deim_rank=11)


def test_deim_snapshots_from_a_trajectory_and_a_control_dependent_term(exp_problem, exp_basis, exp_run, exp_exact):
    model = reduction.project(exp_problem, exp_basis, deim_snapshots=exp_run, deim_rank=20)
    assert model.deim.source == "snapshots" and model.deim.samples == exp_run.y.shape[0]
    Z = exp_basis.reduce(exp_run.y)
    np.testing.assert_allclose(model.deim.box[0], Z.min(axis=0))
    # states only (controls u* = 0), the same N: the same rows
    again = reduction.project(exp_problem, exp_basis, deim_snapshots=exp_run.y, deim_rank=20)
    np.testing.assert_array_equal(again.deim.indices, model.deim.indices)
    assert _rel_error(model, exp_exact) < 1e-2
    # a nonlinearity in (y, u): exp(w) u on the actuator patch needs the control too
    mesh = problems.Mesh1D.dirichlet(0.0, 1.0, 30)
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    b = mesh.indicator(0.2, 0.6)
    p = problems.Problem(
        state=w, control=u, rhs=0.05 * (mesh.second_derivative() @ w) + b * ca.exp(w) * u,
        cost=mesh.integral_weights() @ w**2 + u**2, control_bounds=(-1, 1),
        initial_states={"one": np.ones(mesh.n)},
    )
    basis = reduction.pod_from_snapshots(
        np.array([np.sin(k * np.pi * mesh.x) for k in (1, 2, 3)]) + 0.0, 3
    )
    model = reduction.project(p, basis, deim_rank=12)
    assert model.structure == "deim" and model.deim.rows.size == int(np.sum(b > 0))
    exact = reduction.project(p, basis, structure="casadi")
    rng = np.random.default_rng(2)
    lo, hi = model.deim.box
    X, U = rng.uniform(lo, hi, (100, 3)), rng.uniform(-1, 1, (100, 1))
    ref = exact.f(X, U)
    assert np.abs(model.f(X, U) - ref).max() < 1e-6 * np.abs(ref).max()


def test_non_polynomial_cost_is_evaluated_exactly_by_casadi():
    mesh = problems.Mesh1D.dirichlet(0.0, 1.0, 20)
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    p = problems.Problem(
        state=w, control=u, rhs=0.05 * (mesh.second_derivative() @ w) + mesh.indicator(0.2, 0.5) * u,
        cost=mesh.integral_weights() @ (ca.exp(w) - 1 - w) + u**2, output=ca.log(1 + ca.sumsqr(w)),
    )
    b = reduction.pod_from_snapshots(np.array([np.sin(k * np.pi * mesh.x) for k in (1, 2, 3)]), 3)
    model = reduction.project(p, b)
    assert model.evaluation == ("polynomial", "casadi", "casadi") and model.structure == "casadi"
    assert model.degrees == (1, None, None) and model.deim is None
    rng = np.random.default_rng(0)
    X, U = rng.standard_normal((40, 3)), rng.standard_normal((40, 1))
    np.testing.assert_allclose(model.g(X, U), p.g(b.lift(X), U), rtol=1e-12)
    np.testing.assert_allclose(model.h(X), p.h(b.lift(X)), rtol=1e-12)
    np.testing.assert_allclose(model.f(X, U), p.f(b.lift(X), U) @ b.W, rtol=1e-12, atol=1e-13)


def test_project_deim_bad_input(exp_problem, exp_basis):
    p, b = exp_problem, exp_basis
    with pytest.raises(ValueError, match=r"deim_method must be one of \['qdeim', 'deim'\], got 'greedy'"):
        reduction.project(p, b, deim_method="greedy")
    with pytest.raises(ValueError, match=r"deim_snapshots must hold states of shape \(K, 400\)"):
        reduction.project(p, b, deim_snapshots=np.zeros((5, 399)))
    with pytest.raises(ValueError, match=r"controls of deim_snapshots must have shape \(5, 1\)"):
        reduction.project(p, b, deim_snapshots=(np.ones((5, 400)), np.zeros((4, 1))))
    with pytest.raises(ValueError, match="deim_rank=6 exceeds the 5 numerically nonzero singular values"):
        reduction.project(p, b, deim_snapshots=np.random.default_rng(0).uniform(0, 1, (5, 400)), deim_rank=6)
    with pytest.raises(ValueError, match="all 3 snapshots of the nonlinear term are zero"):
        reduction.project(p, b, deim_snapshots=np.zeros((3, 400)))
    with pytest.raises(ValueError, match="deim_box must have finite lo < hi"):
        reduction.project(p, b, deim_box=(np.ones(4), np.zeros(4)))
    with pytest.raises(ValueError, match=r"deim_box must be a pair \(lo, hi\)"):
        reduction.project(p, b, deim_box=3.0)
    with pytest.raises(ValueError, match="deim_samples=0 must be an int >= 1"):
        reduction.project(p, b, deim_samples=0)
    with pytest.raises(ValueError, match=r"deim_tol=1.5 must lie in \(0, 1\)"):
        reduction.project(p, b, deim_tol=1.5)
    with pytest.warns(UserWarning, match=r"the 8 snapshots of the nonlinear term do not reach"):
        few = reduction.project(p, b, deim_samples=8)
    assert few.deim.rank == 8
    with pytest.raises(ValueError, match="max_degree=0 must be an int >= 1"):
        reduction.project(p, b, max_degree=0)


@pytest.mark.slow
def test_showcase_at_ten_thousand_states_meets_the_deim_accuracy_target():
    p = problems.reaction_diffusion_2d(n=100, reaction="exp")
    xy = p.mesh.points
    S = np.array([np.sin(i * np.pi * xy[:, 0]) * np.sin(j * np.pi * xy[:, 1]) for i in (1, 2, 3) for j in (1, 2, 3)])
    b = reduction.pod_from_snapshots(S + 0.2 * S[::-1] ** 2, 4)
    model = reduction.project(p, b)
    assert model.structure == "deim" and model.deim.rows.size == 10_000
    assert model.deim.inputs.size == model.deim.rank  # independent of n
    rng = np.random.default_rng(3)
    lo, hi = model.deim.box
    X, U = rng.uniform(lo, hi, (50, 4)), rng.uniform(-5, 5, (50, 1))
    ref = p.f(b.lift(X), U) @ b.W
    err = np.linalg.norm(model.f(X, U) - ref, axis=1).max() / np.linalg.norm(ref, axis=1).max()
    assert err < 1e-3 and model.deim.reduced_error < 1e-3


# -- row-wise polynomial analysis ------------------------------------------------------


def test_row_degrees_per_row_and_taylor_coefficients():
    xi = ca.SX.sym("x", 3)
    x, y, z = xi[0], xi[1], xi[2]
    expr = ca.vertcat(2.0, 3 * x - y, x * y + z**2, x**3 - 2 * y * z, ca.exp(x), x**4, ca.floor(x), ca.fmax(x, 0) ** 2)
    rd = row_degrees(expr, xi, max_degree=3)
    np.testing.assert_array_equal(rd.degrees, [0, 1, 2, 3, -1, -1, -1, -1])
    # second derivatives at 0 along e_i, e_j: row x y + z^2 has d2/dxdy = 1, d2/dz2 = 2
    T2 = rd.taylor(np.eye(3), 2)  # index tuples (0,0), (0,1), (0,2), (1,1), (1,2), (2,2)
    np.testing.assert_allclose(T2[2], [0, 1, 0, 0, 0, 2])
    np.testing.assert_allclose(T2[3], [0, 0, 0, 0, -2, 0])
    T3 = rd.taylor(np.eye(3), 3)
    assert T3[3, 0] == 6.0 and np.all(T3[3, 1:] == 0)
    poly = reduction.PolynomialMap.from_taylor([rd.taylor(np.eye(3), d)[:4] for d in range(4)], 3)
    P = np.random.default_rng(0).standard_normal((20, 3))
    F = ca.Function("F", [xi], [expr[:4]])
    np.testing.assert_allclose(poly(P), call_points(F, P), rtol=1e-13, atol=1e-13)


# -- NumPy compilation of SX functions -------------------------------------------------


def test_numpy_function_matches_casadi_on_every_operation():
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u")
    e = ca.vertcat(
        ca.exp(x[0]) * x[1] - u, ca.sin(x[2]) ** 2, ca.if_else(x[0] > 0, x[1], 2 * x[2]),
        ca.fmax(x[0], x[1]) / (1 + x[2] ** 2), ca.sqrt(ca.fabs(x[0])) + ca.tanh(u) + 3.0,
        ca.log1p(x[1] ** 2), ca.logic_and(x[0] > 0, u < 0), ca.erf(x[1]), ca.atan2(x[0], x[1]),
        5.0, ca.constpow(ca.fabs(x[0]), 3.5), ca.logic_not(x[0] < x[1]), ca.sign(x[2]),
        ca.floor(3 * x[1]), ca.fmin(x[0], u) ** x[1] ** 2, ca.cosh(x[0]) - ca.arcsinh(x[2]),
        x[0] / x[1], ca.fmod(x[0], 0.3), ca.logic_or(x[0] > 1, x[1] <= -1), 1 / x[2],
    )
    F = ca.Function("F", [x, u], [e, x[0] * u])
    nf = numpy_function(F)
    assert nf is not None and nf.instructions > 20
    rng = np.random.default_rng(0)
    N = 20_001  # more than two blocks
    X, U = rng.standard_normal((3, N)), rng.standard_normal((1, N))
    with np.errstate(all="ignore"):
        got = nf(X, U)
        ref = [np.asarray(r.full()) for r in F.map(N)(X, U)]
    for a, r in zip(got, ref):
        ok = np.isfinite(r)
        np.testing.assert_array_equal(np.isfinite(a), ok)
        assert np.all(np.abs(a[ok] - r[ok]) <= 1e-13 * (1 + np.abs(r[ok])))
    mx = ca.MX.sym("a", 2)
    assert numpy_function(ca.Function("M", [mx], [ca.sin(mx)])) is None
    with pytest.raises(ValueError, match=r"input 0 of F must have shape \(3, 4\)"):
        nf(np.zeros((2, 4)), np.zeros((1, 4)))
