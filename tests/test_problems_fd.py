"""Finite-difference building blocks against hand-built matrices."""
import numpy as np
import pytest

import problems as pr


def hand_second(n, h):
    D = np.zeros((n, n))
    for i in range(n):
        D[i, i] = -2.0
        if i > 0:
            D[i, i - 1] = 1.0
        if i < n - 1:
            D[i, i + 1] = 1.0
    return D / h**2


def test_mesh1d_nodes():
    mesh = pr.Mesh1D.dirichlet(-1.0, 1.0, 61)
    assert mesh.h == pytest.approx(2.0 / 62)
    np.testing.assert_allclose(mesh.x, -1.0 + mesh.h * np.arange(1, 62), atol=1e-15)
    assert mesh.points.shape == (61, 1)


@pytest.mark.parametrize("n", [3, 7, 61])
def test_second_derivative_equals_hand_built(n):
    mesh = pr.Mesh1D.dirichlet(0.0, 2.0, n)
    np.testing.assert_allclose(mesh.second_derivative().full(), hand_second(n, mesh.h), atol=1e-12, rtol=0)


def test_first_derivatives_equal_hand_built():
    n = 9
    mesh = pr.Mesh1D.dirichlet(-1.0, 1.0, n)
    h = mesh.h
    back = (np.eye(n) - np.eye(n, k=-1)) / h
    fwd = (np.eye(n, k=1) - np.eye(n)) / h
    cen = (np.eye(n, k=1) - np.eye(n, k=-1)) / (2 * h)
    for scheme, ref in [("backward", back), ("forward", fwd), ("central", cen)]:
        np.testing.assert_allclose(mesh.first_derivative(scheme=scheme).full(), ref, atol=1e-12, rtol=0)
    np.testing.assert_allclose(mesh.upwind_derivative(2.0).full(), back, atol=1e-12, rtol=0)
    np.testing.assert_allclose(mesh.upwind_derivative(-2.0).full(), fwd, atol=1e-12, rtol=0)


def test_second_derivative_is_second_order():
    # Max error of D2 sin(pi x) on (0, 1) against -pi^2 sin(pi x); fitted slope 2.
    errs, hs = [], []
    for n in [15, 31, 63, 127]:
        mesh = pr.Mesh1D.dirichlet(0.0, 1.0, n)
        w = np.sin(np.pi * mesh.x)
        errs.append(np.abs(mesh.second_derivative().full() @ w + np.pi**2 * w).max())
        hs.append(mesh.h)
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert slope == pytest.approx(2.0, abs=0.05)


def test_indicator_and_weights():
    mesh = pr.Mesh1D.dirichlet(-1.0, 1.0, 61)
    b = mesh.indicator(-0.5, -0.1)
    x = mesh.x
    np.testing.assert_array_equal(b, ((x >= -0.5) & (x <= -0.1)).astype(float))
    assert b.shape == (61,)
    c = mesh.average_weights(0.1, 0.6)
    assert c.shape == (1, 61)
    np.testing.assert_allclose(c[0], mesh.h * ((x >= 0.1) & (x <= 0.6)) / 0.5, atol=1e-15)
    # the integral weights integrate a smooth function vanishing at the boundary to O(h^2)
    w = 1 - x**2
    assert (mesh.integral_weights() @ w)[0] == pytest.approx(4.0 / 3.0, rel=1e-3)


def test_laplacian_2d_equals_hand_built():
    mesh = pr.Mesh2D.dirichlet((0.0, 1.0), (0.0, 2.0), (4, 5))
    nx, ny = mesh.shape
    hx, hy = mesh.h
    L = np.zeros((mesh.n, mesh.n))
    for j in range(ny):
        for i in range(nx):
            k = i + nx * j
            L[k, k] = -2 / hx**2 - 2 / hy**2
            if i > 0:
                L[k, k - 1] = 1 / hx**2
            if i < nx - 1:
                L[k, k + 1] = 1 / hx**2
            if j > 0:
                L[k, k - nx] = 1 / hy**2
            if j < ny - 1:
                L[k, k + nx] = 1 / hy**2
    np.testing.assert_allclose(mesh.laplacian().full(), L, atol=1e-12, rtol=0)
    pts = mesh.points
    assert pts.shape == (20, 2)
    np.testing.assert_allclose(pts[1] - pts[0], [hx, 0.0])
    np.testing.assert_allclose(pts[nx] - pts[0], [0.0, hy])


def test_indicator_and_average_2d():
    mesh = pr.Mesh2D.dirichlet((0.0, 1.0), (0.0, 1.0), (9, 9))
    ind = mesh.indicator((0.2, 0.5), (0.2, 0.5))
    pts = mesh.points
    inside = (pts[:, 0] >= 0.2 - 1e-12) & (pts[:, 0] <= 0.5 + 1e-12) & (pts[:, 1] >= 0.2 - 1e-12) & (pts[:, 1] <= 0.5 + 1e-12)
    np.testing.assert_array_equal(ind, inside.astype(float))
    c = mesh.average_weights((0.0, 1.0), (0.0, 1.0))
    w = np.sin(np.pi * pts[:, 0]) * np.sin(np.pi * pts[:, 1])  # mean 4 / pi^2
    # rectangle (= trapezoidal) rule: relative error about 2 * pi^2 h^2 / 12 = 1.6 %
    assert (c @ w)[0] == pytest.approx(4 / np.pi**2, rel=2 * np.pi**2 * 0.1**2 / 12 * 1.05)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: pr.Mesh1D.dirichlet(1.0, 1.0, 10), "empty or inverted"),
        (lambda: pr.Mesh1D.dirichlet(1.0, -1.0, 10), "empty or inverted"),
        (lambda: pr.Mesh1D.dirichlet(-1.0, 1.0, 2), "n=2"),
        (lambda: pr.Mesh1D.dirichlet(-1.0, 1.0, 5).indicator(0.3, 0.2), "subinterval"),
        (lambda: pr.Mesh1D.dirichlet(-1.0, 1.0, 5).indicator(0.01, 0.02), "contains no node"),
        (lambda: pr.Mesh1D.dirichlet(-1.0, 1.0, 5).first_derivative(scheme="upwnd"), "scheme must be one of"),
        (lambda: pr.Mesh2D.dirichlet((0, 1), (1, 0), (4, 4)), "y_interval"),
        (lambda: pr.Mesh2D.dirichlet((0, 1), (0, 1), (4, 2)), r"shape\[1\]"),
    ],
)
def test_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_n_must_be_int():
    with pytest.raises(TypeError, match="n must be an int"):
        pr.Mesh1D.dirichlet(-1.0, 1.0, 10.5)
