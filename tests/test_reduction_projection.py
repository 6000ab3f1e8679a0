"""Projection to a reduced problem, fast callables, reduced box, projection errors."""
import casadi as ca
import numpy as np
import problems
import pytest

import reduction


@pytest.fixture(scope="module")
def linear():
    return problems.advection_diffusion()


@pytest.fixture(scope="module")
def burgers():
    return problems.burgers()


@pytest.fixture(scope="module")
def ricc_linear(linear):
    return reduction.riccati_basis(linear, 4)


def _points(rng, N, l, m, scale=0.3):
    return scale * rng.standard_normal((N, l)), rng.uniform(-2, 2, (N, m))


def test_linear_reduced_matrices(linear, ricc_linear):
    bt = reduction.balanced_truncation(linear, 3)
    for b in (ricc_linear, bt):
        model = reduction.project(linear, b)
        assert model.structure == "polynomial" and model.degrees == (1, 2, 1)
        lin, red = linear.linearize(), model.problem.linearize()
        V, W = b.V, b.W
        np.testing.assert_allclose(red.A, W.T @ lin.A @ V, atol=1e-12 * np.abs(lin.A).max())
        np.testing.assert_allclose(red.B, W.T @ lin.B, atol=1e-13)
        np.testing.assert_allclose(red.Q, V.T @ lin.Q @ V, atol=1e-12 * np.abs(lin.Q).max())
        np.testing.assert_allclose(red.R, lin.R)
        np.testing.assert_allclose(red.C, lin.C @ V, atol=1e-14)
        assert model.problem.discount == linear.discount
        np.testing.assert_array_equal(model.problem.control_bounds[0], linear.control_bounds[0])
        np.testing.assert_allclose(
            model.problem.initial_states["figure"], W.T @ linear.initial_states["figure"]
        )


@pytest.mark.parametrize("structure", ["auto", "casadi"])
def test_reduced_burgers_rhs_equals_projected_full_rhs(burgers, structure):
    b = reduction.pod(burgers, 4, dt=2e-3)
    model = reduction.project(burgers, b, structure=structure)
    assert model.structure == ("polynomial" if structure == "auto" else "casadi")
    if structure == "auto":
        assert model.degrees[0] == 2
    rng = np.random.default_rng(3)
    X, U = _points(rng, 200, 4, 1)
    ref = burgers.f(b.lift(X), U) @ b.W
    scale = np.abs(ref).max()
    for F in (model.f(X, U), model.problem.f(X, U)):
        assert np.abs(F - ref).max() < 1e-12 * scale
    np.testing.assert_allclose(model.g(X, U), burgers.g(b.lift(X), U), rtol=1e-12)
    np.testing.assert_allclose(model.h(X), burgers.h(b.lift(X)), rtol=1e-12, atol=1e-15)
    # one point and broadcasting of a single control row
    np.testing.assert_allclose(model.f(X[0], U[0]), ref[0], atol=1e-12 * scale)
    F1 = model.f(X[:5], U[:1])
    np.testing.assert_allclose(F1, burgers.f(b.lift(X[:5]), U[:1]) @ b.W, atol=1e-12 * scale)
    # Jacobians of the reduced problem work unchanged (AD): W' f_y(V y) V
    J = model.problem.f_y(X[0], U[0])
    np.testing.assert_allclose(J, b.W.T @ burgers.f_y(b.lift(X[0]), U[0]) @ b.V, atol=1e-10 * scale)


def test_allen_cahn_cubic_and_simulation_of_reduced_problem():
    p = problems.allen_cahn()
    b = reduction.riccati_basis(p, 3)
    model = reduction.project(p, b)
    assert model.degrees[0] == 3
    rng = np.random.default_rng(4)
    X, U = _points(rng, 100, 3, 1)
    ref = p.f(b.lift(X), U) @ b.W
    assert np.abs(model.f(X, U) - ref).max() < 1e-12 * np.abs(ref).max()
    traj = problems.simulate(model.problem, model.problem.initial_states["bump"], 0.5, dt=1e-3)
    assert traj.success and traj.y.shape == (501, 3)


def test_non_polynomial_problem_auto_deim_and_casadi_fallback():
    mesh = problems.Mesh1D.dirichlet(0.0, 1.0, 12)
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    rhs = 0.05 * (mesh.second_derivative() @ w) + ca.sin(w) + mesh.indicator(0.2, 0.5) * u
    p = problems.Problem(state=w, control=u, rhs=rhs, cost=ca.sumsqr(w) + u**2, output=ca.sum1(w))
    b = reduction.Basis.from_vectors(np.linalg.qr(np.random.default_rng(0).standard_normal((12, 3)))[0])
    X, U = _points(np.random.default_rng(1), 50, 3, 1)
    ref = p.f(b.lift(X), U) @ b.W
    exact = reduction.project(p, b, structure="casadi")
    assert exact.structure == "casadi" and exact.degrees == (None, None, None)
    assert exact.evaluation == ("casadi", "casadi", "casadi") and exact.deim is None
    np.testing.assert_allclose(exact.f(X, U), ref, rtol=1e-12, atol=1e-13)
    # auto: the affine part and g, h exact, sin(w) - w by DEIM; here every row is kept
    # (rank 12 = n), so DEIM interpolates exactly
    model = reduction.project(p, b)
    assert model.structure == "deim" and model.evaluation == ("deim", "polynomial", "polynomial")
    assert model.degrees == (1, 2, 1) and model.deim.rank == 12
    np.testing.assert_allclose(model.f(X, U), ref, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(model.problem.f(X, U), ref, rtol=1e-12, atol=1e-13)
    with pytest.raises(ValueError, match="not a polynomial of degree <= 3"):
        reduction.project(p, b, structure="polynomial")
    # a piecewise polynomial is not a polynomial: structurally (fmax) and, for floor, whose
    # derivatives vanish, by the check at random points
    for piece in (-ca.fmax(w, 0) ** 2, 0.1 * ca.floor(w)):
        p2 = problems.Problem(
            state=w, control=u, rhs=0.05 * (mesh.second_derivative() @ w) + piece + mesh.indicator(0.2, 0.5) * u,
            cost=ca.sumsqr(w) + u**2,
        )
        m2 = reduction.project(p2, b, deim_rank=6)
        assert m2.structure == "deim" and m2.deim.rows.size == 12
        with pytest.raises(ValueError, match="not a polynomial"):
            reduction.project(p2, b, structure="polynomial")


def test_compute_basis_dispatch(linear):
    b = reduction.compute_basis(linear, "BT", 2, options={"backend": "scipy"})
    assert b.method == "BT" and b.rank == 2
    with pytest.raises(ValueError, match=r"method must be one of \['POD', 'PODadj', 'BT', 'Ricc'\]"):
        reduction.compute_basis(linear, "Riccati", 2)
    with pytest.raises(TypeError, match="unexpected keyword"):
        reduction.compute_basis(linear, "Ricc", 2, options={"backends": "scipy"})


def test_mx_problem_is_expanded_and_detected():
    mesh = problems.Mesh1D.dirichlet(0.0, 1.0, 12)
    w, u = ca.MX.sym("w", mesh.n), ca.MX.sym("u")
    D2, b = ca.MX(mesh.second_derivative()), ca.MX(mesh.indicator(0.2, 0.5))
    p = problems.Problem(
        state=w, control=u, rhs=0.05 * (D2 @ w) - w**2 + b * u, cost=ca.sumsqr(w) + u**2,
        output=ca.sum1(w),
    )
    basis = reduction.riccati_basis(p, 3)
    X, U = _points(np.random.default_rng(2), 30, 3, 1)
    ref = p.f(basis.lift(X), U) @ basis.W
    for structure, expect in (("auto", "polynomial"), ("casadi", "casadi")):
        model = reduction.project(p, basis, structure=structure)
        assert model.structure == expect
        np.testing.assert_allclose(model.f(X, U), ref, rtol=1e-12, atol=1e-12)


def test_project_bad_input(linear, ricc_linear):
    small = problems.advection_diffusion(n=21)
    with pytest.raises(ValueError, match="basis has n=61 rows but problem 'advection_diffusion' has n=21"):
        reduction.project(small, ricc_linear)
    with pytest.raises(ValueError, match=r"structure must be one of \['auto', 'polynomial', 'deim', 'casadi'\]"):
        reduction.project(linear, ricc_linear, structure="poly")
    with pytest.raises(TypeError, match="basis must be a reduction.Basis"):
        reduction.project(linear, ricc_linear.V)
    model = reduction.project(linear, ricc_linear)
    with pytest.raises(ValueError, match=r"X must have shape \(4,\) or \(N, 4\)"):
        model.f(np.zeros((3, 5)), np.zeros((3, 1)))
    with pytest.raises(ValueError, match="same number of rows"):
        model.f(np.zeros((3, 4)), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="basis has n=61"):
        reduction.projection_errors(small, ricc_linear, np.zeros((2, 21)))


def test_reduced_ricc_value_converges_to_full_lqr_value(linear):
    X = reduction.cube_samples(linear.n, 0.2, 50, seed=0)
    b = reduction.riccati_basis(linear, linear.n)
    lin = linear.linearize()
    full = reduction.lqr(lin.A, lin.B, lin.Q, lin.R)
    errs = [reduction.projection_errors(linear, b.truncate(l), X, full=full).mean for l in (1, 4, 12, 61)]
    assert all(e1 > e2 for e1, e2 in zip(errs, errs[1:])), errs
    assert errs[-1] < 1e-8


def test_paper_box_contains_every_projected_state(ricc_linear):
    a = 0.2
    lo, hi = reduction.reduced_box(ricc_linear, a)
    np.testing.assert_allclose(hi, a * np.abs(ricc_linear.W).sum(axis=0))
    np.testing.assert_allclose(lo, -hi)
    # the worst case x = a sign(w_i) attains the bound
    W = ricc_linear.W
    Z = (a * np.sign(W.T)) @ W
    np.testing.assert_allclose(np.diag(Z), hi)
    X = reduction.cube_samples(ricc_linear.n, a, 2000, seed=1)
    Z = ricc_linear.reduce(X)
    assert np.all((Z >= lo) & (Z <= hi))
    slo, shi = reduction.reduced_box(ricc_linear, a, method="sampled", samples=2000, seed=2)
    assert np.all(slo >= lo) and np.all(shi <= hi) and np.all(shi - slo < 0.6 * (hi - lo))
    # seeded: the same box again
    again = reduction.reduced_box(ricc_linear, a, method="sampled", samples=2000, seed=2)
    np.testing.assert_array_equal(again[0], slo)
    inside = np.mean(np.all((Z >= slo) & (Z <= shi), axis=1))
    assert inside > 0.99


def test_box_bad_input(ricc_linear):
    with pytest.raises(ValueError, match=r"a=-0.2 must be positive"):
        reduction.reduced_box(ricc_linear, -0.2)
    with pytest.raises(ValueError, match=r"a=0.0 must be positive"):
        reduction.reduced_box(ricc_linear, 0)
    with pytest.raises(ValueError, match=r"method must be one of \['paper', 'sampled'\]"):
        reduction.reduced_box(ricc_linear, 0.2, method="data")
    with pytest.raises(ValueError, match="coverage"):
        reduction.box_from_states(ricc_linear, np.zeros((3, 61)), coverage=0)
    with pytest.raises(ValueError, match=r"states must have shape \(N, 61\)"):
        reduction.box_from_states(ricc_linear, np.zeros((3, 60)))


@pytest.mark.parametrize("name", ["advection_diffusion", "burgers", "allen_cahn", "heat_2d"])
def test_every_problem_through_all_methods(name):
    p = getattr(problems, name)()
    run = reduction.snapshot_trajectory(p, T=1.0, dt=1e-2 if name == "heat_2d" else 2e-3)
    bases = {
        "POD": reduction.pod(p, 3, trajectory=run),
        "PODadj": reduction.pod_adjoint(p, 3, trajectory=run),
        "Ricc": reduction.riccati_basis(p, 3),
    }
    if name == "allen_cahn":  # unstable origin: plain BT refuses, alpha-shifted BT works
        with pytest.raises(ValueError, match="not stable"):
            reduction.balanced_truncation(p, 3)
        bases["BT"] = reduction.balanced_truncation(p, 3, shift=1.0)
    else:
        bases["BT"] = reduction.balanced_truncation(p, 3)
    rng = np.random.default_rng(0)
    X, U = _points(rng, 20, 3, p.m, scale=0.1)
    for method, b in bases.items():
        assert b.method == method and b.biorthogonality_error() < 1e-10
        model = reduction.project(p, b)
        assert model.structure == "polynomial"
        ref = p.f(b.lift(X), U) @ b.W
        assert np.abs(model.f(X, U) - ref).max() < 1e-11 * np.abs(ref).max()
        lo, hi = reduction.reduced_box(b, 0.2)
        assert lo.shape == hi.shape == (3,) and np.all(lo < hi)


def test_split_degrees_agree_with_row_degrees_at_scale():
    # from SPLIT_MIN_N states project takes f's degrees and Taylor terms from the affine split
    import casadi as ca

    from problems.splitting import SPLIT_MIN_N
    from reduction.polynomial import row_degrees
    from reduction.projection import _split_degrees

    p = problems.reaction_diffusion_2d(n=45)
    assert p.n >= SPLIT_MIN_N
    fast = _split_degrees(p, max_degree=3, seed=0)
    xi = ca.SX.sym("xi", p.n + p.m)
    ref = row_degrees(p.functions.f(xi[:p.n], xi[p.n:]), xi, max_degree=3, seed=0)
    np.testing.assert_array_equal(fast.degrees, ref.degrees)
    dirs = np.random.default_rng(0).standard_normal((p.n + p.m, 3))
    for d in range(4):
        a, b = fast.taylor(dirs, d), ref.taylor(dirs, d)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(1.0, np.abs(b).max()))
    assert _split_degrees(problems.reaction_diffusion_2d(n=45, reaction="exp"), max_degree=3,
                          seed=0) is None  # exp is no polynomial: the general path
