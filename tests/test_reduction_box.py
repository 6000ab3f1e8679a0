"""reduction.reduced_box: the lift of its corners to full states, and the warning about it."""
import itertools
import warnings

import numpy as np
import pytest

import reduction
from reduction.box import MAX_LIFT, BoxWarning, lifted_radius


def _basis(n=40, l=3, skew=0.0, seed=0):
    # V orthonormal, W = V + skew * (a part orthogonal to V): W'V = I, |V| fixed, |W| grows.
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((n, 2 * l)))
    V, E = Q[:, :l], Q[:, l:]
    return reduction.Basis.from_vectors(V, V + skew * E)


@pytest.mark.parametrize("l", [1, 2, 3, 4])
def test_lifted_radius_is_the_largest_corner(l):
    basis = _basis(l=l, skew=2.0, seed=l)
    rng = np.random.default_rng(10 + l)
    lo = -rng.uniform(0.1, 1.0, l)
    hi = rng.uniform(0.1, 1.0, l)
    corners = np.array(list(itertools.product(*zip(lo, hi))))
    brute = np.abs(corners @ basis.V.T).max()
    assert lifted_radius(basis, lo, hi) == pytest.approx(brute, rel=1e-12)
    inside = rng.uniform(lo, hi, (2000, l))
    assert np.abs(inside @ basis.V.T).max() <= brute


def test_reduced_box_warns_when_the_box_lifts_far_outside():
    a = 0.2
    tame = _basis(skew=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", BoxWarning)
        lo, hi = reduction.reduced_box(tame, a)
    assert lifted_radius(tame, lo, hi) <= MAX_LIFT * a
    wild = _basis(skew=30.0)
    lo, hi = reduction.reduced_box(wild, a, max_lift=np.inf)  # silenced
    lift = lifted_radius(wild, lo, hi)
    assert lift > MAX_LIFT * a
    with pytest.warns(BoxWarning, match=rf"'paper' box .* \|V y\|_inf up to {lift:.3g} = "
                                        rf"{lift / a:.3g} a at its corners \(a=0.2.*"
                                        "method='sampled'"):
        reduction.reduced_box(wild, a)
    # The sampled box lifts less far; with a low enough bound it warns as well.
    slo, shi = reduction.reduced_box(wild, a, method="sampled", samples=2000, max_lift=np.inf)
    slift = lifted_radius(wild, slo, shi)
    assert slift < lift
    with pytest.warns(BoxWarning, match="'sampled' box .* smaller a, coverage or margin"):
        reduction.reduced_box(wild, a, method="sampled", samples=2000,
                              max_lift=0.5 * slift / a)


@pytest.mark.parametrize("bad", [0.0, -1.0, "10"])
def test_max_lift_is_validated(bad):
    with pytest.raises(ValueError, match="max_lift"):
        reduction.reduced_box(_basis(), 0.2, max_lift=bad)


def test_lifted_radius_checks_shapes():
    with pytest.raises(ValueError, match=r"lo and hi must have shape \(3,\)"):
        lifted_radius(_basis(), [0.0], [1.0])


def test_box_from_states_warns_when_its_corners_lift_far_from_the_states():
    # States along the first axis only; W = e1, V = e1 + 30 e2 (W'V = 1): the box of W'x is
    # [-1.2, 1.2] (margin 0.1 of the width 2) and lifts to |V y|_inf = 36, 36 times the
    # states' extent.
    n = 4
    V, W = np.zeros((n, 1)), np.zeros((n, 1))
    V[0, 0], V[1, 0], W[0, 0] = 1.0, 30.0, 1.0
    wild = reduction.Basis.from_vectors(V, W)
    X = np.zeros((21, n))
    X[:, 0] = np.linspace(-1, 1, 21)
    lo, hi = reduction.box_from_states(wild, X, max_lift=np.inf)
    lift = lifted_radius(wild, lo, hi)
    assert lift == pytest.approx(36.0)
    with pytest.warns(BoxWarning, match=rf"fitted to 21 states lifts to full states with \|V y\|_inf "
                                        rf"up to 36 = 36 times the states' largest \|x\|_inf = 1"):
        reduction.box_from_states(wild, X)
    tame = _basis(n=n, l=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error", BoxWarning)
        reduction.box_from_states(tame, X)
    with pytest.raises(ValueError, match="max_lift"):
        reduction.box_from_states(tame, X, max_lift=0)
