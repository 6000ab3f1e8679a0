"""hjb.Grid, hjb.control_grid, hjb.snap and the interpolants."""
import dataclasses

import numpy as np
import pytest

import hjb


def test_grid_uniform_nodes_spacing_and_order():
    grid = hjb.Grid.uniform([-1, 0], [1, 2], [3, 5])
    assert grid.ndim == 2 and grid.size == 15 and grid.shape == (3, 5)
    assert grid.spacing == pytest.approx((1.0, 0.5))
    X = grid.nodes()
    assert X.shape == (15, 2)
    # C order: the last axis varies fastest; node k sits at unravel_index(k, shape).
    k = 7
    i, j = np.unravel_index(k, grid.shape)
    np.testing.assert_allclose(X[k], [grid.axes[0][i], grid.axes[1][j]])
    assert grid.node_index(X[k]) == k
    assert grid.node_index(X[k] + [0.1, 0.0]) is None
    assert grid.node_index([5.0, 0.0]) is None


def test_grid_is_frozen():
    grid = hjb.Grid.uniform([0], [1], [3])
    with pytest.raises(dataclasses.FrozenInstanceError):
        grid.shape = (4,)


def test_grid_clip_projects_onto_box():
    grid = hjb.Grid.uniform([-1, -1], [1, 2], [3, 3])
    np.testing.assert_allclose(grid.clip([[5.0, -7.0], [0.5, 0.5]]), [[1.0, -1.0], [0.5, 0.5]])


@pytest.mark.parametrize(
    "lo, hi, shape, match",
    [
        ([0, 1], [1, 1], [3, 3], r"lo\[1\]=1.0 must be below hi\[1\]=1.0"),
        ([0, 2], [1, 1], [3, 3], r"lo\[1\]=2.0 must be below hi\[1\]"),
        ([0, 0], [1, 1], [3, 1], r"shape\[1\]=1 is below 2"),
        ([0, 0], [1, 1], [3], "same positive length"),
        ([0, np.nan], [1, 1], [3, 3], "finite"),
    ],
)
def test_grid_rejects_bad_input(lo, hi, shape, match):
    with pytest.raises(ValueError, match=match):
        hjb.Grid.uniform(lo, hi, shape)


def test_grid_rejects_fractional_shape():
    with pytest.raises(TypeError, match="integers"):
        hjb.Grid.uniform([0], [1], [3.5])


def test_control_grid_product_and_explicit_axes():
    U = hjb.control_grid((-1, 1, 3), [0.0, 2.0])
    assert U.shape == (6, 2)
    np.testing.assert_allclose(U[:2], [[-1, 0], [-1, 2]])  # last component fastest
    assert {tuple(u) for u in U} == {(a, b) for a in (-1, 0, 1) for b in (0, 2)}
    np.testing.assert_allclose(hjb.control_grid((-2, 2, 301))[:, 0], np.linspace(-2, 2, 301))


def test_control_grid_rejects_bad_axes():
    with pytest.raises(ValueError, match="at least one axis"):
        hjb.control_grid()
    with pytest.raises(ValueError, match="count must be an int >= 1"):
        hjb.control_grid((0, 1, 0))
    with pytest.raises(ValueError, match="non-empty 1-D"):
        hjb.control_grid([])


def test_snap_picks_nearest_and_saturates():
    U = hjb.control_grid((-1, 1, 5), (0, 10, 3))
    idx = hjb.snap(U, [[0.4, 4.0], [7.0, -3.0]])
    np.testing.assert_allclose(U[idx], [[0.5, 5.0], [1.0, 0.0]])


@pytest.mark.parametrize("kind, degree", [("linear", 1), ("cubic", 3)])
def test_interpolant_reproduces_polynomials_of_its_degree(kind, degree, rng):
    grid = hjb.Grid.uniform([-1, -2, 0], [1, 2, 1], [5, 6, 4])
    I = hjb.Interpolator.on(grid, kind)

    def p(X):  # tensor polynomial of degree `degree` per axis
        x, y, z = X.T
        return (1 + x + 2 * y - z + x * y * z) + (degree == 3) * (x**3 * y**2 - z**3 * y + y**3)

    def dp(X):
        x, y, z = X.T
        c = degree == 3
        return np.stack([1 + y * z + c * 3 * x**2 * y**2,
                         2 + x * z + c * (2 * x**3 * y - z**3 + 3 * y**2),
                         -1 + x * y + c * (-3 * z**2 * y)], axis=1)

    V = p(grid.nodes())
    X = rng.uniform(grid.lo, grid.hi, (500, 3))
    np.testing.assert_allclose(I(V, X), p(X), atol=1e-12)
    np.testing.assert_allclose(I.gradient(V, X), dp(X), atol=1e-10)
    np.testing.assert_allclose(I.matrix(X) @ V, p(X), atol=1e-12)
    np.testing.assert_allclose(I.at(X)(V), p(X), atol=1e-12)


@pytest.mark.parametrize("kind, order", [("linear", 2), ("cubic", 4)])
def test_interpolation_error_order_from_fitted_slope(kind, order, rng):
    X = rng.uniform(-1, 1, (2000, 2))
    fun = lambda X: np.sin(2 * X[:, 0]) * np.cos(1.5 * X[:, 1])
    ns = np.array([9, 17, 33, 65])
    errs = []
    for n in ns:
        grid = hjb.Grid.uniform([-1, -1], [1, 1], [n, n])
        errs.append(np.abs(hjb.Interpolator.on(grid, kind)(fun(grid.nodes()), X) - fun(X)).max())
    slope = np.polyfit(np.log(2.0 / (ns - 1)), np.log(errs), 1)[0]
    assert abs(slope - order) < 0.3, (slope, errs)


def test_min_over_controls_matches_brute_force(rng):
    grid = hjb.Grid.uniform([-1, -1], [1, 1], [7, 8])
    I = hjb.Interpolator.on(grid, "cubic")
    V = rng.standard_normal(grid.size)
    feet = rng.uniform(-1, 1, (30, 9, 2))
    costs = rng.uniform(size=(30, 9))
    current = rng.integers(0, 9, 30)
    qmin, arg, qcur = I.min_over_controls(V, feet, costs, 0.9, current=current)
    Q = np.stack([0.9 * I(V, feet[:, k]) + costs[:, k] for k in range(9)], axis=1)
    np.testing.assert_allclose(qmin, Q.min(axis=1), atol=1e-13)
    np.testing.assert_array_equal(arg, Q.argmin(axis=1))
    np.testing.assert_allclose(qcur, Q[np.arange(30), current], atol=1e-13)


def test_interpolator_needs_four_nodes_for_cubic():
    with pytest.raises(ValueError, match="at least 4 nodes per axis"):
        hjb.Interpolator.on(hjb.Grid.uniform([0], [1], [3]), "cubic")
    with pytest.raises(ValueError, match=r"interpolation must be one of \['cubic', 'linear'\]"):
        hjb.Interpolator.on(hjb.Grid.uniform([0], [1], [5]), "quintic")
