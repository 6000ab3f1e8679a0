"""workbench.HJBFeedback: the exact minimizer (against the clipped formula and brute force),
the control-affine structure check on the CasADi side, and the guards on its inputs."""
import casadi as ca
import numpy as np
import pytest

import hjb
import problems
import reduction
from workbench.feedback import HJBFeedback


@pytest.fixture(scope="module")
def linear():
    p = problems.advection_diffusion(n=21)
    basis = reduction.riccati_basis(p, 3)
    red = reduction.reduced_lqr(p, basis)
    lo, hi = reduction.reduced_box(basis, 0.2)
    return p, basis, red, lo, hi


@pytest.fixture(scope="module")
def burgers():
    return problems.burgers(n=21)


def _feedback(p, basis, gradient, controls, **kw):
    return HJBFeedback(problem=p, W=basis.W, gradient=gradient, controls=controls,
                       **kw)


def test_exact_minimizer_is_the_clipped_formula(linear, rng):
    """f = Ax + Bu, g = x'Qx + R u^2 and Dv_l = 2 P_l z: u = clip(-B'W Dv_l / (2R), -2, 2)."""
    p, basis, red, lo, hi = linear
    lin = p.linearize()
    controls = np.linspace(-2, 2, 41)[:, None]
    grad = lambda Z: 2 * Z @ red.P  # noqa: E731
    exact = _feedback(p, basis, grad, controls, minimizer="exact")
    coarse = _feedback(p, basis, grad, controls)
    X = rng.uniform(-0.4, 0.4, (30, p.n)) * np.linspace(0.2, 3.0, 30)[:, None]
    U, H = exact.values(X)
    costate = 2 * (X @ basis.W) @ red.P @ basis.W.T
    u_star = np.clip(-(costate @ lin.B[:, 0]) / (2 * lin.R[0, 0]), -2, 2)
    np.testing.assert_allclose(U[:, 0], u_star, rtol=1e-10, atol=1e-12)
    assert np.any(np.abs(u_star) == 2) and np.any(np.abs(u_star) < 2)  # both regimes tested
    np.testing.assert_allclose(H, np.einsum("nj,nj->n", p.f(X, U), costate) + p.g(X, U),
                               rtol=1e-12, atol=1e-14)
    assert np.all(H <= coarse.values(X)[1] + 1e-14)  # the set's minimum is never lower
    assert exact(X[0]).shape == (1,)


def test_exact_minimizer_against_a_fine_control_set_on_burgers(burgers, rng):
    """Nonlinear in the state, affine in u: the exact Hamiltonian minimum is below the
    minimum over 4001 controls, and within the set's resolution of it."""
    p = burgers
    basis = reduction.pod_from_snapshots(rng.standard_normal((30, p.n)), 3)
    grad = lambda Z: np.stack([Z[:, 0] ** 2 + Z[:, 1], np.sin(Z[:, 2]), Z[:, 0] * Z[:, 1]],  # noqa: E731
                              axis=1) * 40.0
    fine = np.linspace(-5, 5, 4001)[:, None]
    X = 0.3 * rng.standard_normal((12, p.n))
    U, H = _feedback(p, basis, grad, fine, minimizer="exact").values(X)
    Uf, Hf = _feedback(p, basis, grad, fine).values(X)
    assert np.all(H <= Hf + 1e-12)
    assert np.all(Hf - H < 1e-4 * (1 + np.abs(H)))
    np.testing.assert_allclose(U, Uf, atol=2.5e-3 + 1e-9)


def test_exact_feedback_of_a_reduced_polynomial_solution(linear):
    """The reduced model's control_cost is the full R; the feedback of a polynomial solution
    through HJBFeedback equals the reduced LQR law (clipped) at states inside the box."""
    p, basis, red, lo, hi = linear
    model = reduction.project(p, basis)
    np.testing.assert_allclose(model.control_cost, [[0.1]])
    lo_s, hi_s = reduction.reduced_box(basis, 0.2, method="sampled")  # the bound never binds
    sol = hjb.solve_polynomial(model.f, model.g, (lo_s, hi_s), np.linspace(-2, 2, 3)[:, None],
                               discount=0.0,
                               settings=hjb.PolynomialSettings(degree=2, minimizer="exact", progress=False))
    assert sol.converged
    X = reduction.cube_samples(p.n, 0.05, 20, seed=3)
    U = _feedback(p, basis, sol.gradient, np.linspace(-2, 2, 3)[:, None], minimizer="exact").values(X)[0]
    K = np.linalg.solve(0.1 * np.eye(1), (basis.W.T @ p.linearize().B).T @ red.P)
    np.testing.assert_allclose(U, -(X @ basis.W) @ K.T, rtol=1e-7, atol=1e-10)


def test_structure_check_on_the_casadi_side():
    w, u = ca.SX.sym("w", 2), ca.SX.sym("u")
    affine = problems.Problem(state=w, control=u, rhs=ca.vertcat(w[1], w[0] * u),
                              cost=w[0] ** 2 + 0.5 * u**2 + w[1] * u)
    np.testing.assert_allclose(affine.control_affine_cost(), [[0.5]])
    cases = [
        (ca.vertcat(w[1], ca.sin(u)), w[0] ** 2 + u**2, "not control-affine"),
        (ca.vertcat(w[1], u), w[0] ** 2 + u**4, "not quadratic in u"),
        (ca.vertcat(w[1], u), w[0] ** 2 + (1 + w[0] ** 2) * u**2, "not quadratic in u"),
        (ca.vertcat(w[1], u), w[0] ** 2 - u**2, "not positive definite"),
    ]
    for rhs, cost, match in cases:
        q = problems.Problem(state=w, control=u, rhs=rhs, cost=cost, name="q")
        with pytest.raises(ValueError, match=match):
            q.control_affine_cost()
        with pytest.raises(ValueError, match=match):
            HJBFeedback(problem=q, W=np.eye(2), gradient=lambda Z: Z,
                        controls=np.linspace(-1, 1, 5)[:, None],
                        minimizer="exact")
    # a reduced model hands the same check over
    p = problems.allen_cahn(n=15)
    model = reduction.project(p, reduction.riccati_basis(p, 2))
    np.testing.assert_allclose(model.control_cost, [[0.1]])


def test_unknown_minimizer(linear):
    p, basis, red, lo, hi = linear
    with pytest.raises(ValueError, match=r"minimizer must be one of \['set', 'exact'\], got 'qp'"):
        _feedback(p, basis, lambda Z: Z, np.zeros((1, 1)), minimizer="qp")


# ----- guards ------------------------------------------------------------------------------
def test_nan_inputs_raise(linear):
    p, basis, red, lo, hi = linear
    grad = lambda Z: 2 * Z @ red.P  # noqa: E731
    controls = np.linspace(-2, 2, 41)[:, None]
    for minimizer in ("set", "exact"):
        fb = _feedback(p, basis, grad, controls, minimizer=minimizer)
        y = np.full(p.n, 0.1)
        y[4] = np.nan
        with pytest.raises(ValueError, match="Y contains NaN or inf"):
            fb(y)
        bad = _feedback(p, basis, lambda Z: np.full_like(Z, np.nan), controls, minimizer=minimizer)
        with pytest.raises(ValueError, match=r"gradient\(W'y\) returned .*non-finite"):
            bad(np.zeros(p.n))
    W = basis.W.copy()
    W[0, 0] = np.nan
    with pytest.raises(ValueError, match="W contains NaN or inf"):
        HJBFeedback(problem=p, W=W, gradient=grad, controls=controls)


def test_shapes_are_named(linear):
    p, basis, red, lo, hi = linear
    grad = lambda Z: 2 * Z @ red.P  # noqa: E731
    controls = np.linspace(-2, 2, 41)[:, None]
    fb = _feedback(p, basis, grad, controls)
    with pytest.raises(ValueError, match=rf"y must have shape \({p.n},\) .*got shape \({p.n - 1},\)"):
        fb(np.zeros(p.n - 1))
    with pytest.raises(ValueError, match=rf"Y must have shape \(N, {p.n}\)"):
        fb.values(np.zeros((3, p.n + 1)))
    with pytest.raises(ValueError, match=r"controls must have shape \(K, 1\).*got shape \(41,\); pass controls\[:, None\]"):
        HJBFeedback(problem=p, W=basis.W, gradient=grad, controls=controls[:, 0])
    with pytest.raises(ValueError, match=rf"W must have shape \({p.n}, l\)"):
        HJBFeedback(problem=p, W=basis.W[:-1], gradient=grad, controls=controls)
    # W of the wrong width for the value function: the gradient's own error, with W's shape
    sol = hjb.solve(lambda X, U: -X + U, lambda X, U: (X**2).sum(1) + (U**2).sum(1),
                    hjb.Grid.uniform([-1, -1], [1, 1], [9, 9]), np.linspace(-1, 1, 5),
                    discount=1.0, settings=hjb.GridSettings(progress=False))
    wrong = HJBFeedback(problem=p, W=basis.W, gradient=sol.gradient, controls=controls)
    with pytest.raises(ValueError, match=rf"W has shape \({p.n}, 3\).*one column per coordinate"):
        wrong(np.zeros(p.n))
    short = HJBFeedback(problem=p, W=basis.W, gradient=lambda Z: Z[:, :2], controls=controls)
    with pytest.raises(ValueError, match=r"returned shape \(1, 2\) for reduced coordinates of shape \(1, 3\)"):
        short(np.zeros(p.n))


@pytest.mark.slow
def test_exact_minimizer_closes_the_control_set_gap_on_burgers():
    """Burgers (n = 61), Riccati basis l = 4, polynomial value function of degree 4: from x01
    the exact feedback costs less than the 41-value set feedback from the same V (whose gap
    to the open-loop optimum, about 4 %, is the control set's)."""
    p = problems.burgers()
    basis = reduction.riccati_basis(p, 4)
    model = reduction.project(p, basis)
    x0 = p.initial_states["x01"]
    lq = reduction.lqr(*(getattr(p.linearize(), k) for k in "ABQR"), discount=p.discount)
    Y = problems.simulate(p, x0, 5.0, feedback=lambda y: -(lq.K @ y), method="radau", dt=0.05).y
    lo, hi = reduction.box_from_states(basis, Y, margin=0.2)
    controls = np.linspace(-5, 5, 41)[:, None]
    sol = hjb.solve_polynomial(model.f, model.g, (lo, hi), controls, discount=p.discount,
                               settings=hjb.PolynomialSettings(degree=4, minimizer="exact", progress=False))
    assert sol.converged
    cost = {}
    for minimizer in ("set", "exact"):
        fb = _feedback(p, basis, sol.gradient, controls, minimizer=minimizer)
        cost[minimizer] = problems.simulate(p, x0, 5.0, feedback=fb, method="radau", dt=1e-3,
                                            hold=1e-2).cost
    assert cost["exact"] < 0.99 * cost["set"], cost
    # within 2 % of x'Px of the linearization (0.01997; the open-loop optimum of the
    # nonlinear model with this hold is 0.02030, measured)
    assert cost["exact"] < 1.02 * lq.value(x0), cost


def test_set_feedback_matches_the_hamiltonian_formula_and_pickles(burgers):
    """The buffered evaluation gives the argmin of f(y,u).W Dv(W'y) + g(y,u) over the set,
    the same as Problem.f / Problem.g on the repeated rows, and survives pickling."""
    import pickle

    p = burgers
    rng = np.random.default_rng(3)
    W = np.linalg.qr(rng.standard_normal((p.n, 2)))[0]
    controls = np.linspace(-5, 5, 41)[:, None]
    fb = HJBFeedback(problem=p, W=W, gradient=lambda Z: np.tanh(3 * Z), controls=controls)
    Y = 0.3 * rng.standard_normal((6, p.n))
    U, H = fb.values(Y)
    for y, u, h in zip(Y, U, H):
        dv = W @ np.tanh(3 * (y @ W))
        ham = p.f(np.repeat(y[None], 41, 0), controls) @ dv + p.g(np.repeat(y[None], 41, 0), controls)
        assert u[0] == controls[np.argmin(ham), 0]
        assert h == pytest.approx(ham.min(), rel=1e-12, abs=1e-14)
    q = pickle.loads(pickle.dumps(HJBFeedback(problem=p, W=W, gradient=np.negative, controls=controls)))
    np.testing.assert_array_equal(q.values(Y)[0], HJBFeedback(problem=p, W=W, gradient=np.negative,
                                                               controls=controls).values(Y)[0])
