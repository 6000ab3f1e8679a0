"""hjb.solve_polynomial: exact solutions, convergence in the degree, the exact minimizer,
and the failures it must report (non-convergence, singular and ill-conditioned least squares)."""
import math
import warnings

import numpy as np
import pytest

import hjb
from hjb.affine import box_qp, check_control_cost, split
from hjb.manufactured import smooth_manufactured
from hjb.polynomial import ConditioningWarning
from hjb.polyspace import PolynomialSpace, multi_indices
from hjb.testing import linear_quadratic, manufactured


# ----- the polynomial space ------------------------------------------------------------------
@pytest.mark.parametrize("d,p", [(1, 5), (3, 4), (6, 3)])
def test_total_degree_set_has_binomial_size(d, p):
    idx = multi_indices(d, p, "total")
    assert idx.shape == (math.comb(d + p, d), d)
    assert np.all(idx.sum(axis=1) <= p) and np.all(idx[0] == 0)
    assert len({tuple(a) for a in idx}) == idx.shape[0]


def test_hyperbolic_cross_is_the_product_rule():
    idx = multi_indices(3, 5, "hyperbolic")
    assert np.all(np.prod(idx + 1, axis=1) <= 6)
    everything = multi_indices(3, 5, "total")
    expected = everything[np.prod(everything + 1, axis=1) <= 6]
    assert {tuple(a) for a in idx} == {tuple(a) for a in expected}


@pytest.mark.parametrize("family", ["legendre", "chebyshev"])
def test_gradient_and_transport_against_finite_differences(family, rng):
    lo, hi = np.array([-1.0, -2.0, 0.0]), np.array([1.0, 1.0, 3.0])
    space = PolynomialSpace.create(lo, hi, 5, family=family, anchor=[0.1, 0.2, 0.3])
    c = rng.standard_normal(space.size)
    X = rng.uniform(lo, hi, (20, 3))
    h = 1e-6
    fd = np.stack([(space.evaluate(c, X + h * e) - space.evaluate(c, X - h * e)) / (2 * h)
                   for e in np.eye(3)], axis=1)
    G = space.gradient(c, X)
    np.testing.assert_allclose(G, fd, atol=1e-6 * np.abs(G).max())
    F = rng.standard_normal((20, 3))
    np.testing.assert_allclose(space.transport(X, F, 0.7) @ c,
                               0.7 * space.evaluate(c, X) - (G * F).sum(axis=1), atol=1e-11)
    assert abs(space.evaluate(c, np.array([[0.1, 0.2, 0.3]]))[0]) < 1e-13  # anchored


# ----- the exact minimizer -------------------------------------------------------------------
@pytest.mark.parametrize("R", [
    [[0.7]],
    [[1.0, 0.0], [0.0, 0.3]],
    [[1.0, 0.6], [0.6, 0.8]],
    [[1.0, 0.3, -0.2], [0.3, 0.9, 0.4], [-0.2, 0.4, 0.7]],
])
def test_box_qp_against_brute_force(R, rng):
    R = np.array(R)
    m = R.shape[0]
    lo, hi = -np.ones(m), np.linspace(1.0, 2.0, m)
    C = 3.0 * rng.standard_normal((25, m))
    U = box_qp(R, C, lo, hi)
    n = {1: 20001, 2: 401, 3: 61}[m]
    axes = [np.linspace(a, b, n) for a, b in zip(lo, hi)]
    grid = np.array(np.meshgrid(*axes, indexing="ij")).reshape(m, -1).T
    brute = ((grid @ R) * grid).sum(axis=1)[None, :] + C @ grid.T  # (25, n**m)
    obj = ((U @ R) * U).sum(axis=1) + (C * U).sum(axis=1)
    assert np.all(U >= lo) and np.all(U <= hi)
    assert np.all(obj <= brute.min(axis=1) + 1e-12)  # nothing in the box does better
    spacing = max((b - a) / (n - 1) for a, b in zip(lo, hi))
    # ... and the brute-force minimum is within its grid resolution of it
    assert np.all(brute.min(axis=1) - obj <= 4 * m * spacing * (np.abs(C).max() + 4 * np.abs(R).sum()))
    np.testing.assert_allclose(U, grid[np.argmin(brute, axis=1)], atol=2 * spacing + 1e-3)


def test_box_qp_unconstrained_and_clipped_formula(rng):
    R = np.diag([0.5, 2.0])
    C = rng.standard_normal((10, 2))
    np.testing.assert_allclose(box_qp(R, C, -np.inf, np.inf), -C / (2 * np.diag(R)))
    np.testing.assert_allclose(box_qp(R, C, -0.1, 0.1), np.clip(-C / (2 * np.diag(R)), -0.1, 0.1))


def test_exact_minimizer_of_the_hamiltonian_against_a_fine_control_set(rng):
    """f affine in u with a state-dependent B(x), g with a linear term s(x)'u: the split and
    its minimizer against the brute-force minimum of f.p + g over 40401 controls."""
    R = np.array([[1.0, 0.4], [0.4, 0.5]])

    def f(X, U):
        return np.stack([X[:, 1] + (1 + X[:, 0] ** 2) * U[:, 0],
                         -np.sin(X[:, 0]) + X[:, 1] * U[:, 0] + U[:, 1]], axis=1)

    def g(X, U):
        return (X**2).sum(axis=1) + (X[:, :1] * U).sum(axis=1) + ((U @ R) * U).sum(axis=1)

    X = rng.uniform(-1, 1, (15, 2))
    P = 2.0 * rng.standard_normal((15, 2))
    parts = split(f, g, X, R, check=True)
    U = parts.minimize(P, np.array([-1.0, -0.5]), np.array([1.0, 0.5]))
    fine = hjb.control_grid((-1.0, 1.0, 201), (-0.5, 0.5, 201))
    for x, p, u in zip(X, P, U):
        XX = np.repeat(x[None], len(fine), axis=0)
        H = f(XX, fine) @ p + g(XX, fine)
        h_exact = f(x[None], u[None]) @ p + g(x[None], u[None])
        assert h_exact[0] <= H.min() + 1e-12
        assert H.min() - h_exact[0] < 1e-3


def test_split_refuses_a_problem_without_the_structure():
    X = np.random.default_rng(0).uniform(-1, 1, (8, 2))
    R = np.eye(1)
    with pytest.raises(ValueError, match="f is not affine in u"):
        split(lambda X, U: X + np.sin(U), lambda X, U: (U**2).sum(axis=1), X, R)
    with pytest.raises(ValueError, match="g is not g0"):
        split(lambda X, U: X + U, lambda X, U: (U**4).sum(axis=1), X, R)


def test_control_cost_validation():
    with pytest.raises(ValueError, match="not positive definite"):
        check_control_cost([[1.0, 2.0], [2.0, 1.0]], 2)
    with pytest.raises(ValueError, match=r"shape \(2, 2\)"):
        check_control_cost([[1.0]], 2)
    with pytest.raises(ValueError, match="symmetric"):
        check_control_cost([[1.0, 0.1], [0.0, 1.0]], 2)


# ----- exact solutions -----------------------------------------------------------------------
def test_polynomial_value_in_the_span_is_reproduced():
    """V = z'Pz + c|z|^4 (degree 4) with cubic damping: degree 4 must reproduce it."""
    p = manufactured(3)
    sol = hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls, discount=p.discount,
                               settings=hjb.PolynomialSettings(degree=4, minimizer="exact", progress=False))
    assert sol.converged and sol.condition < 1e6
    Z = p.test_points(100, fraction=1.0)
    rel = np.abs(sol.value(Z) - p.value(Z)) / p.value(Z)
    assert rel.max() < 1e-8
    np.testing.assert_allclose(sol.gradient(Z), p.gradient(Z), atol=1e-8)
    np.testing.assert_allclose(sol.feedback(Z), p.optimal_control(Z), atol=1e-8)
    assert sol.equation_residual < 1e-9


@pytest.mark.parametrize("family,index_set,degree,sampling", [
    ("chebyshev", "total", 4, "halton"),
    ("legendre", "total", 4, "sobol"),
    ("legendre", "hyperbolic", 8, "halton"),  # prod(a_i + 1) <= 9 holds z1^2 z2^2
])
def test_every_space_and_sampling_reproduces_a_polynomial_value(family, index_set, degree, sampling):
    p = manufactured(2)
    sol = hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls, discount=p.discount,
                               settings=hjb.PolynomialSettings(degree=degree, index_set=index_set, family=family, sampling=sampling, minimizer="exact", progress=False))
    assert sol.converged and (sol.family, sol.index_set, sol.sampling) == (family, index_set, sampling)
    Z = p.test_points(50, fraction=1.0)
    np.testing.assert_allclose(sol.value(Z), p.value(Z), rtol=1e-8)


@pytest.mark.parametrize("discount,R", [
    (0.5, np.diag([1.0, 0.5])),
    (0.0, np.diag([1.0, 0.5])),
    (0.5, np.array([[1.0, 0.3], [0.3, 0.5]])),  # the box QP (bounds inactive)
])
def test_linear_quadratic_against_the_are(discount, R, rng):
    d = 5
    A = 0.3 * rng.standard_normal((d, d)) - 0.2 * np.eye(d)
    B = rng.standard_normal((d, 2))
    lq = linear_quadratic(A, B, np.eye(d), R, discount=discount)
    lo, hi = -np.ones(d), np.ones(d)
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * d, indexing="ij")).reshape(d, -1).T
    c = 1.5 * np.abs(lq.optimal_control(corners)).sum(axis=0)  # the bounds never bind
    controls = np.array([-c, c])
    sol = hjb.solve_polynomial(lq.f, lq.g, (lo, hi), controls, discount=discount,
                               settings=hjb.PolynomialSettings(degree=2, minimizer="exact", progress=False))
    assert sol.converged, sol.message
    X = rng.uniform(-1, 1, (50, d))
    np.testing.assert_allclose(sol.value(X), lq.value(X), rtol=1e-8)
    np.testing.assert_allclose(sol.feedback(X), lq.optimal_control(X), rtol=1e-7, atol=1e-9)
    assert isinstance(sol, hjb.HJBResult)


def test_error_decreases_with_the_degree():
    """Non-polynomial V = z'Pz + log(1 + b|z|^2): geometric convergence in the degree."""
    p = smooth_manufactured(3)
    Z = p.test_points(200)
    degrees = [2, 4, 6, 8]
    errors = []
    for k in degrees:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", hjb.ConvergenceWarning)  # degree 2: inaccurate
            sol = hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls(3), discount=p.discount,
                                       settings=hjb.PolynomialSettings(degree=k, minimizer="exact",
                                                                       progress=False))
        # degree 2 (error > 10 %): the policy iteration converges, the indicator (0.13 > the
        # default indicator_tol 0.1) says the space is too small
        assert sol.status == ("inaccurate" if k == 2 else "converged"), sol.message
        errors.append(float(np.mean(np.abs(sol.value(Z) - p.value(Z)) / p.value(Z))))
    assert all(b < 0.6 * a for a, b in zip(errors, errors[1:])), errors
    slope = np.polyfit(degrees, np.log10(errors), 1)[0]
    assert -0.5 < slope < -0.2, (slope, errors)  # measured -0.24 per degree
    assert errors[0] > 0.1  # the quadratic part alone is far off: V is not polynomial


def test_set_minimizer_returns_controls_of_the_set_and_matches_exact_closely():
    p = manufactured(2)
    kw = dict(degree=4, progress=False)
    exact = hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls, discount=p.discount,
                                 settings=hjb.PolynomialSettings(minimizer="exact", **kw))
    coarse = hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls, discount=p.discount,
                                  settings=hjb.PolynomialSettings(**kw))
    assert coarse.converged and coarse.minimizer == "set"
    Z = p.test_points(50)
    U = coarse.feedback(Z)
    assert np.all(np.isin(U[:, 0], p.controls[:, 0]))
    # the set has spacing 0.05: the value of the discrete policy is close to the exact one
    rel = np.abs(coarse.value(Z) - exact.value(Z)) / exact.value(Z)
    assert rel.mean() < 5e-3


def test_both_solvers_share_the_interface():
    p = manufactured(2)
    grid_sol = hjb.solve(p.f, p.g, p.grid(11), p.controls, discount=p.discount,
                         settings=hjb.GridSettings(progress=False))
    poly_sol = hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls, discount=p.discount,
                                    settings=hjb.PolynomialSettings(degree=4, progress=False))
    Z = p.test_points(5)
    for sol in (grid_sol, poly_sol):
        assert isinstance(sol, hjb.HJBResult)
        assert sol.value(Z).shape == (5,) and sol.gradient(Z).shape == (5, 2)
        assert sol.feedback(Z).shape == (5, 1) and sol.iterations == len(sol.residuals)
        assert sol.timings.total >= sol.timings.evaluate


# ----- failures are reported -----------------------------------------------------------------
def test_non_convergence_is_reported():
    p = smooth_manufactured(2)
    with pytest.warns(hjb.ConvergenceWarning, match="not converged"):
        sol = hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls(3), discount=p.discount,
                                   settings=hjb.PolynomialSettings(degree=4, minimizer="exact", max_iterations=1, progress=False))
    assert not sol.converged and sol.iterations == 1 and sol.residual > sol.tol
    assert "not converged" in sol.message


def test_singular_least_squares_raise():
    lq = linear_quadratic(-np.eye(2), np.eye(2), np.eye(2), np.eye(2), discount=0.0)
    zero_f = lambda X, U: np.zeros_like(X)  # noqa: E731
    with pytest.raises(ValueError, match="singular: .* vanish"):
        hjb.solve_polynomial(zero_f, lq.g, (-np.ones(2), np.ones(2)),
                             np.linspace(-1, 1, 5)[:, None]
                             @ np.ones((1, 2)),
                             discount=0.0,
                             settings=hjb.PolynomialSettings(degree=2, initial_policy=lambda X: np.zeros_like(X), progress=False))
    same = np.tile([[0.3, -0.2]], (40, 1))  # every collocation point the same
    with pytest.raises(ValueError, match=r"singular \(condition estimate"):
        hjb.solve_polynomial(lq.f, lq.g, (-np.ones(2), np.ones(2)), np.array([[-2.0, -2], [2, 2]]),
                             discount=0.0,
                             settings=hjb.PolynomialSettings(degree=2, minimizer="exact", points=same, progress=False))


def test_ill_conditioned_least_squares_warn(rng):
    """Points within 1e-5 of a plane: nearly dependent columns, condition ~ 1e10."""
    p = smooth_manufactured(3)
    pts = rng.uniform(-1, 1, (300, 3))
    pts[:, 2] *= 1e-5
    with pytest.warns(ConditioningWarning, match="ill-conditioned"):
        sol = hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls(3), discount=p.discount,
                                   settings=hjb.PolynomialSettings(degree=4, minimizer="exact", points=pts, progress=False))
    assert not sol.converged and sol.condition > hjb.polynomial.CONDITION_LIMIT
    assert "ill-conditioned" in sol.message
    # a regularization restores a well-conditioned problem
    sol = hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls(3), discount=p.discount,
                               settings=hjb.PolynomialSettings(degree=4, minimizer="exact", points=pts, regularization=1e-3, progress=False))
    assert sol.condition < hjb.polynomial.CONDITION_LIMIT


def test_invalid_arguments():
    p = smooth_manufactured(2)
    args = (p.f, p.g, (p.lo, p.hi), p.controls(3))
    S = hjb.PolynomialSettings
    with pytest.raises(ValueError, match=r"minimizer must be one of \['set', 'exact'\]"):
        S(minimizer="argmin")
    with pytest.raises(ValueError, match=r"index_set must be one of \['total', 'hyperbolic'\]"):
        S(index_set="sparse")
    with pytest.raises(ValueError, match=r"weighting must be one of"):
        S(weighting="none")
    with pytest.raises(ValueError, match="degree=0 must be an int >= 1"):
        S(degree=0)
    with pytest.raises(TypeError, match="tolerance"):
        S(tolerance=1e-3)
    with pytest.raises(ValueError, match=r"refine must be one of \['none', 'rollout', 'gradient'\]"):
        S(refine="rollouts")
    with pytest.raises(ValueError, match=r"rollout_controls must be one of \['set', 'box'\]"):
        S(rollout_controls="grid")
    with pytest.raises(ValueError, match=r"policy_update must be one of \['relaxed', 'switch'\]"):
        S(policy_update="damped")
    with pytest.raises(ValueError, match="rollout_rounds=0 must be an int >= 1"):
        S(refine="rollout", rollout_rounds=0)
    with pytest.raises(ValueError, match="indicator_tol=-1 must be finite and > 0"):
        S(indicator_tol=-1)
    with pytest.raises(ValueError, match="rollout_tol=0 must be finite and > 0"):
        S(rollout_tol=0)
    with pytest.raises(ValueError, match=r"rollout_controls='box' needs a product control set"):
        hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), np.array([[-1.0], [1.0]]),
                             discount=p.discount,
                             settings=S(degree=3, refine="rollout", rollout_controls="box",
                                        progress=False))
    with pytest.raises(ValueError, match="fewer than the 9 basis functions"):
        hjb.solve_polynomial(*args, discount=p.discount, settings=S(degree=3, points=5, progress=False))
    with pytest.raises(TypeError, match="settings must be an hjb.PolynomialSettings"):
        hjb.solve_polynomial(*args, discount=p.discount, settings=hjb.GridSettings())
    with pytest.raises(TypeError, match="keyword"):  # the options live in the settings now
        hjb.solve_polynomial(*args, discount=p.discount, degree=3)
    with pytest.raises(TypeError, match=r"box must be a pair \(lo, hi\)"):
        hjb.solve_polynomial(p.f, p.g, p.lo, p.controls(3), discount=p.discount)
    with pytest.raises(ValueError, match="minimizer='exact' needs a control-affine problem"):
        hjb.solve_polynomial(p.f, lambda X, U: p.g(X, U) + (U**4).sum(axis=1), (p.lo, p.hi),
                             p.controls(3), discount=p.discount,
                             settings=S(degree=3, minimizer="exact", progress=False))


def test_discount_zero_needs_an_equilibrium():
    lq = linear_quadratic(-np.eye(2), np.eye(2), np.eye(2), np.eye(2))
    shifted = lambda X, U: lq.g(X, U) + 1.0  # noqa: E731  (no zero-cost state)
    with pytest.raises(ValueError, match="not a zero-cost equilibrium"):
        hjb.solve_polynomial(lq.f, shifted, (-np.ones(2), np.ones(2)),
                             np.array([[-1.0, -1.0], [1.0, 1.0]]), discount=0.0,
                             settings=hjb.PolynomialSettings(degree=2, minimizer="exact", progress=False))


# ----- honest status: cycles, stagnation and the a-posteriori indicator ----------------------
def test_a_set_minimizer_that_alternates_is_stopped_as_a_cycle():
    """b = 4, one input, 21 controls, degree 6 in d = 3: the improvement returns the policy of
    an earlier evaluation (measured at iteration 5, residual 7e-6 > tol)."""
    p = smooth_manufactured(3, m=1, b=4.0)
    with pytest.warns(hjb.ConvergenceWarning, match=r"policy iteration cycle: policy improvement"):
        sol = hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls(21), discount=p.discount,
                                   settings=hjb.PolynomialSettings(degree=6, progress=False,
                                                                   policy_update="switch"))
    assert sol.status == "cycle" and not sol.converged
    assert sol.iterations < 50 and sol.residual > sol.tol
    assert "not converged (cycle)" in sol.message


def test_relaxed_policy_update_ends_the_cycle():
    """The same problem with the default relaxed update: past the cycle the policy's (f, g) are
    convex combinations over the set; the residual meets tol, V stays where the cycle was."""
    p = smooth_manufactured(3, m=1, b=4.0)
    S = hjb.PolynomialSettings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", hjb.ConvergenceWarning)
        cyc = hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls(21), discount=p.discount,
                                   settings=S(degree=6, progress=False, policy_update="switch"))
    with warnings.catch_warnings():
        warnings.simplefilter("error", hjb.ConvergenceWarning)
        sol = hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls(21), discount=p.discount,
                                   settings=S(degree=6, progress=False))
    assert sol.settings.policy_update == "relaxed"
    assert sol.status == "converged" and sol.converged and sol.residual <= sol.tol
    assert sol.iterations > cyc.iterations  # it went on past the cycle
    np.testing.assert_array_equal(sol.residuals[:cyc.iterations], cyc.residuals)
    Z = p.test_points(100)
    assert np.abs(sol.value(Z) - cyc.value(Z)).max() < 1e-3 * p.value(Z).max()
    # the mean control of the relaxed policy lies in the set's bounding box, between its values
    assert np.all(sol.policy >= p.control_lo - 1e-12) and np.all(sol.policy <= p.control_hi + 1e-12)
    assert not np.all(np.isin(sol.policy, p.controls(21)))


def test_indicator_small_on_the_exact_solution_and_large_on_a_wrong_one():
    import dataclasses

    from hjb.polynomial import error_indicator

    p = manufactured(3)
    sol = hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls, discount=p.discount,
                               settings=hjb.PolynomialSettings(degree=4, minimizer="exact",
                                                               progress=False))
    assert sol.status == "converged" and sol.indicator < 1e-8 and sol.indicator_max < 1e-7
    assert error_indicator(sol) == (sol.indicator, sol.indicator_max)
    wrong = dataclasses.replace(sol, coefficients=1.1 * sol.coefficients)
    assert error_indicator(wrong)[0] > 0.05  # V 10 % off: the residual is ~10 % of g
    # asking for an accuracy the space cannot give: not converged, and said so
    q = smooth_manufactured(3)
    with pytest.warns(hjb.ConvergenceWarning, match="a-posteriori check: indicator"):
        low = hjb.solve_polynomial(q.f, q.g, (q.lo, q.hi), q.controls(3), discount=q.discount,
                                   settings=hjb.PolynomialSettings(
                                       degree=2, minimizer="exact", indicator_tol=1e-3,
                                       progress=False))
    assert low.status == "inaccurate" and not low.converged and low.indicator > 1e-3


# ----- the rollout refit reaches the best fit of its space -----------------------------------
def _best_fit_error(sol, p, Z):
    from hjb.polynomial import RELATIVE_FLOOR, _least_squares

    V = p.value(sol.points)
    w = 1.0 / (V + RELATIVE_FLOOR * V.max())
    c, _, _ = _least_squares(sol.space.basis_values(sol.points) * w[:, None], V * w, 0.0, sol.space)
    return float(np.mean(np.abs(sol.space.evaluate(c, Z) - p.value(Z)) / p.value(Z)))


@pytest.mark.parametrize("minimizer", ["exact", "set"])
def test_rollout_refit_is_within_2x_of_the_best_fit(minimizer):
    """b = 1 fixed, one input, d = 3, degree 6: the collocated policy iteration alone is
    several times above the best weighted fit of the true V; the rollout refit within 2x."""
    p = smooth_manufactured(3, m=1, b=1.0)
    Z = p.test_points(200)
    errors = {}
    for refine in ("none", "rollout"):
        settings = hjb.PolynomialSettings(
            degree=6, minimizer=minimizer, refine=refine, progress=False,
            rollout_controls="box" if minimizer == "set" else "set")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", hjb.ConvergenceWarning)  # the set minimizer may cycle
            sol = hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls(21), discount=p.discount,
                                       settings=settings)
        errors[refine] = float(np.mean(np.abs(sol.value(Z) - p.value(Z)) / p.value(Z)))
    best = _best_fit_error(sol, p, Z)
    assert sol.refine == "rollout" and sol.rollout_fits.shape == (1,) and sol.rollout_steps > 0
    assert errors["rollout"] <= 2.0 * best, (errors, best)
    assert errors["none"] > 2.0 * best, (errors, best)  # what the refit is for


def test_saturating_manufactured_problem_is_an_exact_solution():
    p = smooth_manufactured(3, m=1, b=1.0, saturation=0.3)
    X = np.random.default_rng(0).uniform(-1, 1, (40, 3))
    U = p.optimal_control(X)
    assert np.mean(np.abs(U[:, 0]) >= p.control_hi[0] - 1e-12) > 0.2  # the bound binds
    us = np.linspace(p.control_lo[0], p.control_hi[0], 4001)[:, None]
    DV = p.gradient(X)
    for x, dv, u in zip(X, DV, U):
        XX = np.repeat(x[None], len(us), axis=0)
        H = p.f(XX, us) @ dv + p.g(XX, us)
        h_star = p.f(x[None], u[None]) @ dv + p.g(x[None], u[None])
        assert h_star[0] <= H.min() + 1e-12
        assert abs(p.discount * p.value(x[None])[0] - h_star[0]) < 1e-10


# ----- the gradient-augmented regression path --------------------------------------------------
@pytest.mark.slow  # 25-29 s: closed-loop rollouts at step 2e-3 (the default run's longest test)
def test_gradient_regression_path_reproduces_the_exact_lq_value_and_gradient(rng):
    """LQ in d = 3 (degree 2 holds x'Px): the simulated closed-loop cost and its gradient (the
    costate at t = 0, by the variational equation) are x'Px and 2Px to 1e-8, and the joint fit
    of V and grad V (refine="gradient") reproduces them to 1e-8."""
    import math

    from hjb.polynomial import closed_loop_values, rollout_start_count

    d = 3
    A = 0.3 * rng.standard_normal((d, d)) - 0.2 * np.eye(d)
    B = rng.standard_normal((d, 2))
    lq = linear_quadratic(A, B, np.eye(d), np.diag([1.0, 0.5]), discount=0.5)
    controls = np.array([[-50.0, -50.0], [50.0, 50.0]])  # bounds that never bind on the box
    sol = hjb.solve_polynomial(lq.f, lq.g, (-np.ones(d), np.ones(d)), controls, discount=0.5,
                               settings=hjb.PolynomialSettings(degree=2, minimizer="exact",
                                                               refine="gradient", rollout_step=2e-3,
                                                               progress=False))
    assert sol.status == "converged" and sol.refine == "gradient"
    assert sol.rollout_fits.shape == (1,) and sol.rollout_steps > 0
    M, K = sol.points.shape[0], sol.size
    assert rollout_start_count(M, K, d, sol.settings) == math.ceil(M / (1 + d))
    Z = rng.uniform(-1, 1, (40, d))
    V, G, steps = closed_loop_values(sol, Z, step=2e-3)
    exact_V, exact_G = lq.value(Z), 2.0 * Z @ lq.P
    assert steps > 100
    assert np.abs(V - exact_V).max() <= 1e-8 * np.abs(exact_V).max()
    assert np.abs(G - exact_G).max() <= 1e-8 * np.abs(exact_G).max()
    assert np.abs(sol.value(Z) - exact_V).max() <= 1e-8 * np.abs(exact_V).max()
    assert np.abs(sol.gradient(Z) - exact_G).max() <= 1e-8 * np.abs(exact_G).max()
    with pytest.raises(ValueError, match=r"step=0 must be finite and > 0"):
        closed_loop_values(sol, Z, step=0)



def test_settings_round_trip_and_older_dicts_without_the_new_fields():
    S = hjb.PolynomialSettings
    s = S(refine="gradient", rollout_points=10, policy_update="switch")
    d = s.to_dict()
    assert d["policy_update"] == "switch" and d["rollout_points"] == 10
    assert S.from_dict(d) == s
    older = {k: v for k, v in d.items() if k not in ("policy_update", "rollout_points")}
    loaded = S.from_dict(older)
    assert loaded.policy_update == "relaxed" and loaded.rollout_points is None
    with pytest.raises(ValueError, match=r"rollout_points=0 must be an int >= 1"):
        S(rollout_points=0)
