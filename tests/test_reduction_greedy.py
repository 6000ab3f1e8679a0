"""The greedy multi-point Riccati basis: one point is the Riccati basis, the union is the
eigenbasis of the weighted sum of the points' P, failed AREs are skipped, indicators."""

import casadi as ca
import numpy as np
import pytest

import problems
import reduction
from reduction.greedy import GreedySettings, LQRResidual, compress_factors, greedy_riccati_basis, riccati_factor


@pytest.fixture(scope="module")
def allen():
    return problems.allen_cahn(n=21)


@pytest.fixture(scope="module")
def candidates(allen):
    x = allen.mesh.x
    return np.array([a * np.cos(np.pi * x / 2) for a in (0.25, 0.5, 0.75, 1.0)]
                    + [0.5 * np.sin(np.pi * (x + 1) / 2) ** 3])


def _lqr_P(problem, y):
    lin = problem.linearize(y)
    return reduction.lqr(lin.A, lin.B, lin.Q, lin.R, S=lin.S, discount=lin.discount).P


def test_one_point_is_the_riccati_basis(allen, candidates):
    ref = reduction.riccati_basis(allen, 3)
    b = greedy_riccati_basis(allen, 3, candidates=candidates, settings=GreedySettings(max_points=1))
    assert b.method == "RiccGreedy" and b.rank == 3
    np.testing.assert_array_equal(b.trial, ref.trial)
    np.testing.assert_array_equal(b.values, ref.values)
    assert b.info["points"] == (-1,) and b.info["message"] == "max_points=1 reached"
    assert b.info["steps"] == () and len(b.info["indicator_history"]) == 1


def test_compressing_one_factor_gives_the_riccati_basis_up_to_sign(allen):
    ref = reduction.riccati_basis(allen, 5)
    F, w, res = riccati_factor(allen)
    U, s2 = compress_factors([F])
    np.testing.assert_allclose(s2[:5], ref.values[:5], rtol=1e-10)
    # the same leading vectors (eigenvalues well separated), signs fixed the same way
    np.testing.assert_allclose(U[:, :5], ref.V, atol=1e-8)
    assert res.residual < 1e-8


def test_union_is_the_eigenbasis_of_the_weighted_sum(allen, candidates):
    b = greedy_riccati_basis(allen, 3, candidates=candidates,
                             settings=GreedySettings(acceptance="always", max_points=3))
    states = b.info["states"]
    assert len(b.info["points"]) == 3 and b.info["points"][0] == -1
    np.testing.assert_array_equal(states[1:], candidates[list(b.info["points"][1:])])
    Ps = [_lqr_P(allen, y) for y in states]
    S = sum(P / np.linalg.eigvalsh(P).max() for P in Ps)  # weighting='normalized'
    w, U = np.linalg.eigh(S)
    w, U = w[::-1], U[:, ::-1]
    np.testing.assert_allclose(b.values[:6], w[:6], rtol=1e-8)
    # the rank-3 subspace is the top-3 eigenspace: all principal cosines 1
    cos = np.linalg.svd(U[:, :3].T @ b.V, compute_uv=False)
    np.testing.assert_allclose(cos, 1.0, atol=1e-9)
    for r in b.info["are_residuals"]:
        assert r < 1e-8


def test_every_direction_is_orthonormal_to_the_others(allen, candidates):
    b = greedy_riccati_basis(allen, 3, candidates=candidates,
                             settings=GreedySettings(acceptance="always", max_points=4, weighting="eigenvalues"))
    assert b.galerkin and b.available == allen.n and len(b.info["points"]) == 4
    G = b.trial.T @ b.trial
    assert np.abs(G - np.eye(b.available)).max() < 1e-12
    assert b.biorthogonality_error() < 1e-13
    assert np.all(np.diff(b.values) <= 0)


def test_improve_keeps_only_points_that_lower_the_mean_indicator(allen, candidates):
    b = greedy_riccati_basis(allen, 2, candidates=candidates, settings=GreedySettings(max_trials=5))
    h = np.array(b.info["indicator_history"])
    assert np.all(np.diff(h) < 0)
    accepted = [s for s in b.info["steps"] if s.status == "accepted"]
    rejected = [s for s in b.info["steps"] if s.status == "rejected"]
    assert accepted and rejected and len(accepted) == len(b.info["points"]) - 1
    np.testing.assert_allclose([s.mean for s in accepted], h[1:])
    for s in rejected:  # a rejected trial did not lower the mean it was compared with
        before = h[sum(a.iteration < s.iteration for a in accepted)]
        assert s.mean >= before
    np.testing.assert_allclose(np.mean(b.info["indicator_values"]), h[-1])


def test_lqr_residual_vanishes_for_the_full_basis_of_a_linear_problem():
    # y' = Ay + Bu, g = y'Qy + u'Ru, no control bounds: x'Px solves the HJB exactly
    rng = np.random.default_rng(0)
    n = 6
    A = rng.standard_normal((n, n)) - 2.0 * np.eye(n)
    B = rng.standard_normal((n, 1))
    y, u = ca.SX.sym("y", n), ca.SX.sym("u")
    p = problems.Problem(state=y, control=u, rhs=ca.DM(A) @ y + ca.DM(B) @ u,
                         cost=ca.sumsqr(y) + 0.5 * u**2, discount=0.3)
    X = rng.standard_normal((10, n))
    full = reduction.riccati_basis(p, n)
    ind = LQRResidual.for_problem(p)
    r_full, info = ind(p, full, X)
    H0 = np.abs(np.einsum("ni,ij,nj->n", X, _lqr_P(p, np.zeros(n)), X))
    assert np.max(r_full / H0) < 1e-10 and info["reduced_are_residual"] < 1e-10
    r_two, _ = ind(p, full.truncate(2), X)
    assert np.min(r_two / H0) > 1e-6


def test_unstabilizable_point_is_skipped_and_the_loop_goes_on():
    # y1' = y1 + (1 - y2) u, y2' = -y2: at y2 = 1 the control has no effect on the
    # unstable y1, so that point's ARE has no stabilizing solution
    y, u = ca.SX.sym("y", 2), ca.SX.sym("u")
    p = problems.Problem(state=y, control=u, rhs=ca.vertcat(y[0] + (1 - y[1]) * u, -y[1]),
                         cost=ca.sumsqr(y) + u**2, discount=0.0)
    X = np.array([[0.0, 1.0], [0.5, 0.2], [0.1, -0.3]])

    def indicator(problem, basis, candidates):
        return np.array([3.0, 2.0, 1.0])

    b = greedy_riccati_basis(p, 1, candidates=X, indicator=indicator,
                             settings=GreedySettings(acceptance="always", max_points=2))
    first = b.info["steps"][0]
    assert first.candidate == 0 and first.status == "skipped"
    assert np.isnan(first.are_residual)
    assert b.info["skipped"][0][0] == 0 and "not stabilizable" in b.info["skipped"][0][1]
    assert b.info["points"] == (-1, 1)


def test_indicator_info_and_bad_indicators(allen, candidates):
    def good(problem, basis, X):
        return np.linalg.norm(X - basis.lift(basis.reduce(X)), axis=1), {"rank": basis.rank}

    b = greedy_riccati_basis(allen, 2, candidates=candidates, indicator=good,
                             settings=GreedySettings(max_points=2))
    assert b.info["indicator_info"][0] == {"rank": 2} and b.info["indicator"] == "function"
    with pytest.raises(ValueError, match=r"returned shape \(3,\) for 5 candidates"):
        greedy_riccati_basis(allen, 2, candidates=candidates, indicator=lambda p, b, X: np.ones(3))
    with pytest.raises(ValueError, match=r"indicator of the one-point Riccati basis is not finite"):
        greedy_riccati_basis(allen, 2, candidates=candidates,
                             indicator=lambda p, b, X: np.full(X.shape[0], np.nan))
    with pytest.raises(TypeError, match=r"indicator must be one of \['lqr_residual'\] or a callable"):
        greedy_riccati_basis(allen, 2, candidates=candidates, indicator=3)


@pytest.mark.parametrize("kwargs, exc, match", [
    (dict(weighting="sum"), ValueError, r"weighting must be one of \['normalized', 'eigenvalues'\], got 'sum'"),
    (dict(acceptance="best"), ValueError, r"acceptance must be one of \['improve', 'always'\], got 'best'"),
    (dict(indicator="hjb"), ValueError, r"indicator must be one of \['lqr_residual'\], got 'hjb'"),
    (dict(max_points=0), ValueError, r"max_points=0 must be an int >= 1"),
    (dict(candidates=np.ones((2, 5))), ValueError, r"candidates must have shape \(N, 21\)"),
    (dict(candidates=np.full((2, 21), np.nan)), ValueError, r"candidates contain NaN"),
    (dict(loop_rank=0), ValueError, r"loop_rank=0 must be an int >= 1 or None"),
    (dict(loop_rank=30), ValueError, r"rank=30 exceeds the 21 states"),
    (dict(settings=dict(max_points=2)), TypeError, r"settings must be a reduction.GreedySettings, got dict"),
])
def test_bad_arguments_name_the_argument(allen, candidates, kwargs, exc, match):
    fields = {"weighting", "acceptance", "max_points", "loop_rank"}
    args = dict(candidates=candidates) | {k: v for k, v in kwargs.items() if k not in fields}
    with pytest.raises(exc, match=match):
        greedy_riccati_basis(allen, 2, **args,
                             **({"settings": GreedySettings(**{k: v for k, v in kwargs.items()
                                                                if k in fields})}
                                if fields & set(kwargs) else {}))


def test_lqr_residual_without_control_structure_needs_bounds():
    y, u = ca.SX.sym("y"), ca.SX.sym("u")
    p = problems.Problem(state=y, control=u, rhs=-y + ca.sin(u), cost=y**2 + u**2)
    with pytest.raises(ValueError, match=r"needs finite control_bounds"):
        LQRResidual.for_problem(p)
    q = problems.Problem(state=y, control=u, rhs=-y + ca.sin(u), cost=y**2 + u**2,
                         control_bounds=(-1.0, 1.0))
    ind = LQRResidual.for_problem(q)
    assert ind.control_cost is None and ind.controls.shape == (21, 1)


def test_compute_basis_and_the_registry_know_the_greedy_basis(allen, candidates):
    from workbench.registry import METHODS

    b = reduction.compute_basis(allen, "RiccGreedy", 2, options={"candidates": candidates,
                                                                  "settings": GreedySettings(max_points=1)})
    np.testing.assert_array_equal(b.V, reduction.riccati_basis(allen, 2).V)
    assert "RiccGreedy" in METHODS and "RiccGreedy" not in METHODS.names
    assert METHODS.optional_names == ("RiccGreedy",)
    with pytest.raises(ValueError, match=r"got 'PCA' \(or an optional entry: \['RiccGreedy'\]\)"):
        METHODS.check("PCA")
    with pytest.raises(ValueError, match=r"or an optional entry: \['RiccGreedy'\]"):
        reduction.compute_basis(allen, "Greedy", 2)


def test_hjb_residual_indicator_drives_the_loop(allen, candidates):
    from workbench import GridHJB
    from workbench.greedy import HJBResidual

    ind = HJBResidual(hjb=GridHJB(21))
    values, info = ind(allen, reduction.riccati_basis(allen, 1), candidates)
    assert values.shape == (5,) and np.all(values >= 0) and info["converged"]
    b = greedy_riccati_basis(allen, 1, candidates=candidates, indicator=ind,
                             settings=GreedySettings(max_trials=3))
    h = b.info["indicator_history"]
    assert h[0] == pytest.approx(np.mean(values)) and len(h) >= 2 and all(np.diff(h) < 0)
    assert b.info["indicator"] == "hjb_residual"
    with pytest.raises(TypeError, match=r"hjb must be a workbench.GridHJB or PolynomialHJB"):
        HJBResidual(hjb="poly")


def test_closed_loop_gap_is_the_relative_gap_to_the_open_loop_optimum():
    from workbench import GridHJB
    from workbench.greedy import ClosedLoopGap, HJBResidual

    p = problems.allen_cahn(n=11)
    X = np.array([np.cos(np.pi * p.mesh.x / 2), 0.5 * np.cos(np.pi * p.mesh.x / 2)])
    gap = ClosedLoopGap.from_states(p, X, T=1.0, dt=0.05, hold=0.1,
                                    hjb_settings=HJBResidual(hjb=GridHJB(21, minimizer="exact")))
    assert gap.optima.shape == (2,) and np.all(np.abs(gap.objectives - gap.optima) < 1e-2 * gap.optima)
    basis = reduction.riccati_basis(p, 1)
    values, info = gap(p, basis, X)
    np.testing.assert_allclose(values, (info["costs"] - gap.optima) / gap.optima)
    # a bounded held feedback cannot beat the open-loop optimum on the same intervals
    assert np.all(values > -1e-4) and info["converged"]
    with pytest.raises(ValueError, match=r"knows the optima of its 2 states only"):
        gap(p, basis, X[:1])
    b = greedy_riccati_basis(p, 1, candidates=X, indicator=gap,
                             settings=GreedySettings(max_trials=1))
    assert b.info["indicator"] == "closed_loop_gap" and len(b.info["steps"]) == 1
